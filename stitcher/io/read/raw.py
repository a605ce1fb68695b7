"""Camera raws (DNG, CR2/CR3, NEF, ARW, RAF, ORF, RW2, PEF, …) through LibRaw (rawpy).

Demosaiced with the camera's white balance into 16-bit RGB, either sRGB-encoded (sRGB primaries
and tone curve: what a photo shows) or linear (sRGB primaries, no curve), without LibRaw's
automatic brightening (which would give each frame of a set its own exposure); the file's
orientation is applied.  The focal length in pixels comes from the EXIF tags of a TIFF-based raw
(DNG, CR2, NEF, ARW, PEF, …: FocalLength with FocalPlaneXResolution, or the 35 mm equivalent);
LibRaw knows the focal
length in millimetres of every raw but not the sensor's size, so a raw without those tags (RAF,
CR3) starts its camera from the pair homographies, as a photo without EXIF does.  The tags are read
by tifffile's TIFF parser (:func:`tags`): Pillow, which reads the EXIF of every other photo, does
not open a TIFF whose image data is a colour-filter mosaic.  When the photo was taken comes from
EXIF, or else from LibRaw.
"""

from __future__ import annotations

import threading
from pathlib import Path

from .image import Image, check_pixels

__all__ = ["SUFFIXES", "read", "decode", "tags"]

SUFFIXES = (".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf", ".rw2", ".rwl",
            ".pef", ".srw", ".x3f", ".3fr", ".fff", ".iiq", ".kdc", ".dcr", ".erf", ".mef", ".mos", ".mrw")


def _library():
    try:
        import rawpy
    except ImportError:  # pragma: no cover - a dependency; an environment without it says so
        from ...errors import InputError

        raise InputError("reading camera raws needs the rawpy package (pip install rawpy)") from None
    return rawpy


#: LibRaw holds about three times its output while it develops a raw (the sensor data, a
#: four-channel working image, the output): one raw at a time, so that a set of 45 MP raws read
#: on every thread does not add several of those at once to the frames already kept.
_DEVELOPING = threading.Lock()


def decode(p: Path, mode: str = "srgb"):
    """``(pixels, timestamp)``: the raw demosaiced to (H, W, 3) uint16 (see the module's docstring)
    and when LibRaw says it was taken (POSIX seconds, or None)."""
    rawpy = _library()
    with _DEVELOPING, rawpy.imread(str(p)) as r:
        gamma = (1.0, 1.0) if mode == "linear" else (2.4, 12.92)  # the sRGB curve: power 1/2.4, slope 12.92
        rgb = r.postprocess(use_camera_wb=True, output_bps=16, gamma=gamma, no_auto_bright=True,
                            output_color=rawpy.ColorSpace.sRGB)
        stamp = getattr(getattr(r, "other", None), "timestamp", None)
    taken = stamp.timestamp() if stamp is not None and hasattr(stamp, "timestamp") and stamp.year > 1970 else None
    return rgb, taken


def tags(p: Path) -> tuple[dict, dict]:
    """The main IFD's tags and its EXIF sub-IFD's, by number, of a TIFF-based raw (tifffile's
    parser, a stitcher dependency, reads the structure of DNG, CR2, NEF, ARW, PEF, … whatever their
    image data); two empty dicts for another layout."""
    import tifffile

    try:
        with tifffile.TiffFile(p) as tf:
            page = tf.pages[0]
            ifd0 = {t.code: t.value for t in page.tags.values()}
    except Exception:  # not a TIFF structure (RAF, CR3, X3F, ...): no tags to read this way
        return {}, {}
    exif = ifd0.pop(34665, None)
    sub = {}
    if isinstance(exif, dict):  # tifffile gives the EXIF sub-IFD by tag name
        codes = {name: code for code, name in tifffile.TIFF.TAGS.items()}
        sub = {codes[name]: v for name, v in exif.items() if name in codes}
    return ifd0, sub


def read(p: Path, index: int, options) -> Image:
    """One raw file as an :class:`Image` (see the module's docstring)."""
    from .exif import camera_from_tags, exposure_from_tags

    rgb, stamp = decode(p, getattr(options, "raw", "srgb"))
    a = check_pixels(rgb, f"image {index} ({p.name})")
    found = tags(p)
    focal, camera, taken = camera_from_tags(*found, a.shape)
    return Image(index, p.name, a, p, focal=focal, camera=camera, taken=taken if taken is not None else stamp,
                 exposure=exposure_from_tags(*found))

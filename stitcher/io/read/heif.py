"""HEIC and HEIF photos (the iPhone's default, and some Android phones') through pillow-heif.

The primary image of the file is read, upright (libheif applies the file's rotation and mirror;
pillow-heif then reports EXIF orientation 1, so nothing is turned twice), 8-bit, or 16-bit for a 10-
or 12-bit file (its values in the top bits).  EXIF gives the focal length and camera as for a JPEG;
a file holding more images (a burst, a depth map's companions are not images) says so in the
image's ``note``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .image import Image, check_pixels

__all__ = ["SUFFIXES", "read"]

SUFFIXES = (".heic", ".heif", ".hif")


def _library():
    try:
        import pillow_heif
    except ImportError:  # pragma: no cover - a dependency; an environment without it says so
        from ...errors import InputError

        raise InputError("reading HEIC/HEIF needs the pillow-heif package (pip install pillow-heif)") from None
    return pillow_heif


def _tags(info: dict) -> tuple[dict, dict]:
    """The main IFD's and the EXIF sub-IFD's tags of an image's EXIF block (empty without one),
    with the orientation the file had before libheif turned the pixels upright (the sensor's
    axes, which FocalPlaneXResolution and PixelXDimension describe)."""
    from PIL import Image as PILImage

    ifd0, sub = {}, {}
    if info.get("exif"):
        try:
            exif = PILImage.Exif()
            exif.load(info["exif"])
            ifd0, sub = dict(exif), dict(exif.get_ifd(0x8769))
        except Exception:  # a damaged EXIF block: the photo without its metadata
            ifd0, sub = {}, {}
    if info.get("original_orientation"):
        ifd0[0x0112] = info["original_orientation"]
    return ifd0, sub


def read(p: Path, index: int, options) -> Image:
    """One HEIF file's primary image as an :class:`Image` (see the module's docstring)."""
    from .exif import camera_from_tags, exposure_from_tags

    pillow_heif = _library()
    heif = pillow_heif.open_heif(p, convert_hdr_to_8bit=False)
    primary = heif[heif.primary_index]
    a = np.asarray(primary)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    a = check_pixels(a, f"image {index} ({p.name})")
    found = _tags(primary.info)
    focal, camera, taken = camera_from_tags(*found, a.shape)
    note = (f"{p.name} holds {len(heif)} images; its primary one (image {heif.primary_index + 1}) is stitched"
            if len(heif) > 1 else None)
    return Image(index, p.name, a, p, focal=focal, camera=camera, taken=taken, exposure=exposure_from_tags(*found),
                 note=note)

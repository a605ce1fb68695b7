"""Reading images: one interface for every format — a reader per file suffix, each returning the
same :class:`~stitcher.io.read.image.Image` record (pixels as the file shows them, EXIF orientation
applied, and what its metadata says: focal length, camera, when it was taken).

Photos (JPEG, PNG, TIFF, WebP, BMP, AVIF) are read here; HEIC/HEIF (:mod:`.heif`) and camera raws
(:mod:`.raw`) by their own modules, each importing its library only when a file of its kind is read;
videos stand for their keyframes (:mod:`.video`).  Every failure is an
:class:`~stitcher.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...options import RAW_MODES, ReadOptions
from . import heif, raw
from .exif import exif_camera, exif_orientation, orientation_of, oriented
from .image import Image, check_pixels
from .suffixes import VIDEO_SUFFIXES

__all__ = ["ReadOptions", "Reader", "READERS", "IMAGE_SUFFIXES", "INPUT_SUFFIXES", "read_image", "as_image", "list_images",
           "read_thumbnail", "RAW_MODES", "VIDEO_SUFFIXES"]

#: A reader: ``(path, index, options) -> Image``.  It may raise anything for a file it cannot
#: decode; :func:`read_image` turns that into an InputError naming the file.
Reader = Callable[[Path, int, ReadOptions], Image]


def _read_pillow(p: Path) -> np.ndarray:
    """A JPEG or PNG (its first frame) through Pillow directly, as imageio's Pillow reader gives it
    (EXIF orientation applied; CMYK to RGB, gray or palette + alpha to RGBA, a palette to its
    colours, 16-bit gray as uint16); imageio's plugin discovery and Pillow's full set of format
    modules, ~0.1 s of a small stitch, are then not imported."""
    from PIL import Image as PILImage

    with PILImage.open(p) as im:
        orientation = orientation_of(im)
        if im.mode == "CMYK":
            im = im.convert("RGB")
        elif im.mode in ("LA", "La", "PA"):
            im = im.convert("RGBA")
        elif im.mode == "P":
            im = im.convert(im.palette.mode)
        elif im.format == "PNG" and im.mode == "I":
            im = im.convert("I;16")
        a = np.asarray(im)
    return oriented(a, orientation)


def _is_deep_colour_png(p: Path) -> bool:
    """A PNG with 16 bits per sample and colour (RGB, RGBA or gray + alpha), from its header."""
    with open(p, "rb") as f:
        head = f.read(26)
    # signature (8), IHDR length and type (8), width and height (8), bit depth, colour type
    return len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[24] == 16 and head[25] in (2, 4, 6)


def _read_tiff(p: Path) -> np.ndarray:
    """A TIFF's first image at its own depth.

    tifffile decodes uncompressed, Deflate and PackBits data by itself but needs the
    ``imagecodecs`` package for LZW and JPEG, the compressions most photo editors write.  Those
    files are decoded by Pillow when they have 8 bits per sample, and by OpenCV's libtiff
    (imageio's OpenCV plugin, channels as RGB(A)) otherwise: Pillow reduces 16-bit colour to 8
    bits, and OpenCV premultiplies 8-bit alpha.
    """
    import imageio.v3 as iio
    import tifffile

    try:
        return iio.imread(p, plugin="tifffile")
    except ValueError as exc:
        if "imagecodecs" not in str(exc):
            raise
    with tifffile.TiffFile(p) as tf:
        bits = tf.pages[0].bitspersample
    if bits == 8:
        return iio.imread(p, plugin="pillow", **_pillow_mode(p))
    import cv2

    return iio.imread(p, plugin="opencv", flags=cv2.IMREAD_UNCHANGED)


def _pillow_mode(p: Path) -> dict:
    """Keyword for imageio's Pillow reader that converts a layout we do not take as it is."""
    from PIL import Image as PILImage

    with PILImage.open(p) as im:  # reads the header only
        mode = im.mode
    return {"mode": "RGB"} if mode == "CMYK" else {"mode": "RGBA"} if mode in ("LA", "La", "PA") else {}


def _photo(p: Path, index: int, options: ReadOptions) -> Image:
    """JPEG, PNG, TIFF, WebP, BMP (and any other format Pillow reads), EXIF orientation applied;
    a multi-frame file (GIF, multi-page TIFF) gives its first frame."""
    if p.suffix.lower() in (".tif", ".tiff"):
        a = oriented(_read_tiff(p), exif_orientation(p))
    elif _is_deep_colour_png(p):
        # Pillow reads 16-bit colour PNGs as 8-bit; OpenCV's reader keeps the depth, but knows
        # nothing of EXIF orientation, which is then applied here
        import cv2
        import imageio.v3 as iio

        a = oriented(iio.imread(p, plugin="opencv", flags=cv2.IMREAD_UNCHANGED), exif_orientation(p))
    elif p.suffix.lower() in (".jpg", ".jpeg", ".png"):
        a = _read_pillow(p)
    else:
        # EXIF orientation, as a viewer shows it; layouts the pipeline does not know are
        # converted by Pillow: CMYK (print JPEGs; its 4th channel is no alpha) to RGB, gray
        # or palette + alpha to RGBA
        import imageio.v3 as iio

        a = iio.imread(p, plugin="pillow", rotate=True, **_pillow_mode(p))
    a = np.asarray(a)
    if a.ndim == 4:  # multi-frame (GIF, multi-page TIFF): the first frame
        a = a[0]
    a = check_pixels(a, f"image {index} ({p.name})")
    focal, camera, taken, exposure = exif_camera(p, a.shape)
    return Image(index, p.name, a, p, focal=focal, camera=camera, taken=taken, exposure=exposure)


def read_thumbnail(path, side: int = 256) -> np.ndarray | None:
    """A grey (h, w) uint8 thumbnail of a photo, its longest side at most ``side`` pixels, upright
    as EXIF says: a JPEG is decoded at a fraction of its size (Pillow's draft mode), so it costs a
    fraction of a full read; None when Pillow cannot make one."""
    from PIL import Image as PILImage
    from PIL import ImageOps

    try:
        with PILImage.open(path) as im:
            im.draft("L", (max(1, im.width // 8), max(1, im.height // 8)))
            im = ImageOps.exif_transpose(im.convert("L"))
            im.thumbnail((side, side))
            return np.asarray(im)
    except Exception:
        return None


def _avif(p: Path, index: int, options: ReadOptions) -> Image:
    """AVIF through Pillow's own decoder (Pillow 11.2 and later bundle libavif), as other photos."""
    from PIL import __version__, features

    if not features.check("avif"):
        raise InputError(f"image {index} ({p.name}): reading AVIF needs Pillow 11.2 or later, built with AVIF "
                         f"(this is Pillow {__version__}): pip install -U pillow")
    return _photo(p, index, options)


#: The readers by (lower-case) file suffix.
READERS: dict[str, Reader] = {
    **{s: _photo for s in (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")},
    **{s: heif.read for s in heif.SUFFIXES},
    ".avif": _avif,
    **{s: raw.read for s in raw.SUFFIXES},
}
#: Image files stitcher reads.
IMAGE_SUFFIXES = tuple(READERS)


#: Every input file stitcher reads: images and videos.
INPUT_SUFFIXES = IMAGE_SUFFIXES + VIDEO_SUFFIXES


def list_images(folder: str | os.PathLike) -> list[Path]:
    """The files directly inside ``folder`` that stitcher reads (images of every format a reader
    is registered for, and videos), sorted by name."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder")
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in INPUT_SUFFIXES)


def read_image(path: str | os.PathLike, index: int = 0, options: ReadOptions = ReadOptions()) -> Image:
    """Read one image file with the reader its suffix names (:data:`READERS`; Pillow for others).

    Raises
    ------
    InputError
        The file is missing, empty, not an image, or an unsupported layout — naming the file.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"image {index} ({p}): is a folder, not an image file")
    if not p.is_file():
        raise InputError(f"image {index} ({p}): no such file")
    if p.stat().st_size == 0:
        raise InputError(f"image {index} ({p.name}): the file is empty")
    reader = READERS.get(p.suffix.lower(), _photo)
    try:
        return reader(p, index, options)
    except InputError:
        raise
    except Exception as exc:  # the libraries raise many types; all mean "not a readable image"
        raise InputError(f"image {index} ({p.name}): cannot be read as an image ({exc.__class__.__name__}: {exc})"
                         ) from None


def as_image(item: object, index: int, options: ReadOptions = ReadOptions()) -> Image:
    """A path, an ndarray, a video's frame (:class:`~stitcher.io.read.video.FrameRef`), an Image, or a
    source that reads itself (an object with ``read(index, options) -> Image``, such as a Hugin
    project's image with its exposure: :class:`~stitcher.io.projects.hugin_import.ProjectImage`) →
    :class:`Image` at position ``index``."""
    if isinstance(item, Image):
        return replace(item, index=index, input_index=None)
    if callable(getattr(item, "read", None)) and not isinstance(item, (str, os.PathLike, np.ndarray)):
        return item.read(index, options)
    from .video import FrameRef, is_video, read_frame

    if isinstance(item, FrameRef):
        return Image(index, item.name, check_pixels(read_frame(item), f"image {index} ({item.name})"), Path(item.path),
                     frame=item.frame, time_s=item.time_s, sharpness=item.sharpness, track=item.track)
    if is_video(item):
        raise InputError(f"image {index} ({Path(item).name}): a video stands for its keyframes; give it to "
                         "stitch() (or the stitcher command), which chooses them")
    if isinstance(item, np.ndarray):
        return Image(index, f"array {index}", check_pixels(item, f"image {index} (array)"))
    if isinstance(item, (str, os.PathLike)):
        return read_image(item, index, options)
    raise InputError(f"image {index}: expected a file path or a numpy array, got {type(item).__name__}")

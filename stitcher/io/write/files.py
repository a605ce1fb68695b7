"""Files: listing a folder's inputs, and writing outputs atomically (a temporary file in the
destination folder, renamed into place, so that an interrupted or failed run never leaves a partial
output behind); inputs are never written over."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ...errors import InputError, OutputError
from ..read.image import unit_rgb

__all__ = ["TEMP_MARK", "OUTPUT_SUFFIXES", "RADIANCE_SUFFIXES", "publish", "writable", "write_flat", "write_error", "temporary_beside",
           "write_text", "write_json", "checked_output", "check_output"]

#: Temporary files are named ``.<final name>.part-<random><suffix>`` in the destination folder:
#: this mark finds what an interrupted run left (a killed process cannot remove its own).
TEMP_MARK = ".part-"

#: The image formats a panorama can be written in.
OUTPUT_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp", ".dzi", ".exr", ".hdr")
#: Formats of radiance (float): OpenEXR (half, or float past half's range) and Radiance RGBE.
RADIANCE_SUFFIXES = (".exr", ".hdr")


def publish(tmp: str | os.PathLike, out: str | os.PathLike) -> None:
    """Give a finished temporary file the permissions a new file would get, and rename it into place.

    ``mkstemp`` creates files readable by the owner only; an output should honour the umask.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, out)


def to_8bit(pixels: np.ndarray) -> np.ndarray:
    """8-bit pixels for a format that holds no more: 16-bit keeps its top byte, float (white 1.0,
    as stitcher reads and composes float images) is scaled by 255 and rounded; one rule for whole
    images and for a pyramid's strips."""
    if pixels.dtype == np.uint8:
        return pixels
    if pixels.dtype == np.uint16:
        return (pixels >> 8).astype(np.uint8)
    if pixels.dtype.kind == "f":
        return np.clip(np.rint(pixels.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    return np.clip(pixels, 0, 255).astype(np.uint8)


def writable(path: str | os.PathLike, protect: tuple[Path, ...] = ()) -> Path:
    """``path`` as a Path, checked before anything is written: not one of the inputs ``protect``
    lists, a suffix of :data:`OUTPUT_SUFFIXES`, in a folder that exists."""
    out = Path(path)
    target = out.resolve()
    for q in protect:
        if q is not None and Path(q).resolve() == target:
            raise InputError(f"refusing to write the output over input file {q}; choose another output path")
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise InputError(f"output {out}: unknown image format {out.suffix!r}; use one of {', '.join(OUTPUT_SUFFIXES)}")
    if not out.parent.exists():
        raise InputError(f"output {out}: folder {out.parent} does not exist")
    return out


def write_flat(path: str | os.PathLike, pixels: np.ndarray, *, protect: tuple[Path, ...] = (),
               xmp: bytes | None = None) -> Path:
    """Write ``pixels`` to ``path``, an image file of one of the flat formats, atomically
    (temporary file in the same folder + rename); a Deep Zoom pyramid is written by
    :func:`stitcher.io.sinks.output.write_image`.

    ``protect`` lists input files; writing over one of them is refused.  The format follows the
    suffix; PNG and TIFF keep 16 bits (TIFF also float32), JPEG, WebP and BMP output of 16-bit data
    is reduced to 8 bits, float data (white 1.0) elsewhere becomes 8-bit (:func:`to_8bit`), and
    alpha is dropped for JPEG.
    ``xmp``: an XMP packet to embed (JPEG and PNG; e.g. a photo sphere's,
    :func:`stitcher.io.read.xmp.gpano_xmp`).
    """
    out = writable(path, protect)
    suffix = out.suffix.lower()
    if suffix == ".dzi":
        raise InputError(f"output {out}: a Deep Zoom pyramid is written by stitcher.io.write_image")
    data = pixels
    if suffix in (".jpg", ".jpeg", ".webp", ".bmp") and data.dtype == np.uint16:
        data = (data >> 8).astype(np.uint8)  # 8-bit formats
    if suffix in (".jpg", ".jpeg") and data.ndim == 3 and data.shape[2] == 4:
        data = data[..., :3]
    if suffix in RADIANCE_SUFFIXES:
        data = np.ascontiguousarray(unit_rgb(data))  # RGB float, white 1.0
    elif data.dtype.kind == "f" and suffix not in (".tif", ".tiff"):  # TIFF holds float32 as it is
        data = to_8bit(data)
    tmp = temporary_beside(out)
    try:
        if suffix == ".png" and data.dtype == np.uint16 and data.ndim == 3:
            # Pillow cannot write 16-bit colour PNGs; OpenCV's writer can (imageio swaps to BGR)
            import imageio.v3 as iio

            iio.imwrite(tmp, data, plugin="opencv")
        elif suffix == ".hdr":
            import cv2

            if not cv2.imwrite(tmp, cv2.cvtColor(data, cv2.COLOR_RGB2BGR)):
                raise OSError("OpenCV could not write the Radiance file")
        elif suffix == ".exr":
            _write_exr(tmp, data)
        elif suffix in (".jpg", ".jpeg"):
            # Pillow directly, as imageio would call it (its defaults: quality 75), without
            # imageio's plugin discovery and Pillow's every format module (~0.1 s of a small stitch)
            from PIL import Image as PILImage

            PILImage.fromarray(np.ascontiguousarray(data)).save(tmp, format="JPEG")
        else:
            import imageio.v3 as iio

            iio.imwrite(tmp, data, extension=out.suffix)
        if xmp is not None:
            from ..read.xmp import XMP_SUFFIXES, embed_xmp

            if suffix in XMP_SUFFIXES:
                embed_xmp(tmp, suffix, xmp)
        publish(tmp, out)
    except Exception as exc:
        Path(tmp).unlink(missing_ok=True)
        raise write_error(out, exc) from None
    return out


def _write_exr(path: str, rgb: np.ndarray) -> None:
    """An OpenEXR file of RGB radiance (ZIP compressed): half floats when every value fits
    half's range, else 32-bit floats."""
    try:
        import OpenEXR
    except ImportError:
        raise InputError("writing OpenEXR needs the openexr package: pip install openexr") from None
    half = float(np.abs(rgb).max(initial=0)) < 65000
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": rgb.astype(np.float16 if half else np.float32)}) as f:
        f.write(path)


def write_error(out: Path, exc: BaseException) -> OutputError:
    """The :class:`OutputError` for a failed write of ``out`` (the system's errno kept)."""
    no = getattr(exc, "errno", None)
    if no is None and isinstance(exc.__context__, OSError):  # a library that wrapped the OSError
        no = exc.__context__.errno
    return OutputError(f"output {out}: could not be written ({exc})", errno=no)


def temporary_beside(out: Path) -> str:
    """A new temporary file beside ``out`` (marked, so an interrupted run's leftovers can be found)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}{TEMP_MARK}", suffix=out.suffix, dir=out.parent)
    except OSError as exc:
        raise write_error(out, exc) from None
    os.close(fd)
    return tmp


def write_text(path: str | os.PathLike, text: str, *, protect: tuple[Path, ...] = ()) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (temporary file in the same folder + rename);
    refuses to write over one of the ``protect`` files."""
    out = Path(path)
    if any(Path(p).resolve() == out.resolve() for p in protect):
        raise InputError(f"refusing to write {out} over an input file; choose another path")
    if not out.parent.exists():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    tmp = temporary_beside(out)
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        publish(tmp, out)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise write_error(out, exc) from None
        raise
    return out


def write_json(path: str | os.PathLike, data, *, protect: tuple[Path, ...] = ()) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (see :func:`write_text`)."""
    import json

    return write_text(path, json.dumps(data, indent=2), protect=protect)


def checked_output(output, protect, alpha: bool = False) -> tuple[Path | None, tuple[Path, ...]]:
    """The output's path, checked before any work, and the files it must not be."""
    protect = tuple(Path(p) for p in protect if isinstance(p, (str, os.PathLike)))
    if output is None:
        return None, protect
    out = Path(output)
    check_output(out, protect, alpha)
    return out, protect


def check_output(out: Path, inputs: Sequence[Path], alpha: bool = False) -> None:
    """Refuse an output path before any work: one of the inputs, a missing folder, an unknown
    format, or a format without transparency for ``alpha``."""
    out = Path(out)
    if any(out.resolve() == Path(p).resolve() for p in inputs):
        raise InputError(f"output {out} is one of the input files; choose another output path")
    if not out.parent.exists():
        raise InputError(f"output {out}: folder {out.parent} does not exist")
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        raise InputError(f"output {out}: unknown image format {out.suffix!r}; use one of {', '.join(OUTPUT_SUFFIXES)}")
    if alpha and out.suffix.lower() not in (".png", ".tif", ".tiff", ".webp", ".dzi"):
        raise InputError(f"--alpha needs an output format with transparency (PNG, TIFF, WebP, a .dzi of PNG tiles), "
                         f"not {out.suffix}")

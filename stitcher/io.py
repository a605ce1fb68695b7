"""Reading images (EXIF orientation, 8/16-bit, gray/RGB/RGBA), listing folders, atomic writes.

Every failure here is a :class:`~stitcher.errors.InputError` naming the file.  Inputs are never
modified; outputs are written to a temporary file in the destination folder and renamed into place,
so an interrupted or failed run never leaves a partial output behind.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .errors import InputError, OutputError

__all__ = ["Image", "IMAGE_SUFFIXES", "read_image", "as_image", "list_images", "write_image", "write_json", "write_text", "publish",
           "exif_camera", "TEMP_MARK", "SourceCache"]

#: Temporary files are named ``.<final name>.part-<random><suffix>`` in the destination folder:
#: this mark finds what an interrupted run left (a killed process cannot remove its own).
TEMP_MARK = ".part-"

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")


@dataclass(frozen=True)
class Image:
    """One input image.

    Attributes
    ----------
    index : int
        Position in the input list.
    name : str
        File name (or ``"array <index>"`` for arrays passed in memory).
    pixels : (H, W) or (H, W, C) ndarray
        uint8, uint16 or float32; C is 3 (RGB) or 4 (RGBA).
    path : Path or None
    input_index : int or None
        Position in the caller's list when ``index`` is a processing position (see
        :func:`stitcher.pipeline.stitch`); messages always name the caller's position.
    focal : float or None
        Focal length in pixels of this image, from its EXIF data (:func:`exif_camera`).
    camera : str or None
        Camera make, model and focal length from EXIF: images with the same string were taken
        by one camera at one focal length.
    frame, time_s, sharpness : int, float, float or None
        For a keyframe of a video (``path`` is the video): its frame index, time and sharpness.
    track : (x, y) or None
        For a keyframe of a video: where the video's motion track puts its content, full-resolution
        pixels from the first frame's (:class:`stitcher.video.FrameRef`).
    taken : float or None
        When the photo was taken (EXIF DateTimeOriginal, seconds since 1970, as the camera's clock
        says); None without it.
    """

    index: int
    name: str
    pixels: np.ndarray
    path: Path | None = None
    input_index: int | None = None
    focal: float | None = None
    camera: str | None = None
    frame: int | None = None
    time_s: float | None = None
    sharpness: float | None = None
    track: tuple[float, float] | None = None
    taken: float | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return self.pixels.shape[:2]

    @property
    def label(self) -> str:
        """How messages name this image: ``image 4 (IMG_0042.jpg)``."""
        return f"image {self.index if self.input_index is None else self.input_index} ({self.name})"


def _check_pixels(a: np.ndarray, what: str) -> np.ndarray:
    if a.size == 0:
        raise InputError(f"{what}: cannot be read as an image (no pixels; the file is damaged or not an image)")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise InputError(f"{what}: expected a gray, RGB or RGBA image, got an array of shape {a.shape}")
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        return a
    if a.dtype == np.bool_:
        return a.astype(np.uint8) * 255
    if np.issubdtype(a.dtype, np.integer):
        # other integer types carry no bit depth: values within 0-255 are taken as 8-bit (they
        # would be nearly black as 16-bit), anything larger as 16-bit
        if a.size and a.min() >= 0 and a.max() <= 255:
            return a.astype(np.uint8)
        return np.clip(a, 0, 65535).astype(np.uint16)
    if np.issubdtype(a.dtype, np.floating):
        if not np.isfinite(a).all():
            raise InputError(f"{what}: image contains NaN or infinite values")
        return a.astype(np.float32)
    raise InputError(f"{what}: unsupported pixel type {a.dtype}")


def read_image(path: str | os.PathLike, index: int = 0) -> Image:
    """Read one image file, applying its EXIF orientation.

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
    try:
        # name the plugin: letting imageio guess tries every format it knows (DICOM, …) on junk
        if p.suffix.lower() in (".tif", ".tiff"):
            a = _oriented(_read_tiff(p), _exif_orientation(p))
        elif _is_deep_colour_png(p):
            # Pillow reads 16-bit colour PNGs as 8-bit; OpenCV's reader keeps the depth, but knows
            # nothing of EXIF orientation, which is then applied here
            import cv2
            import imageio.v3 as iio

            a = _oriented(iio.imread(p, plugin="opencv", flags=cv2.IMREAD_UNCHANGED), _exif_orientation(p))
        elif p.suffix.lower() in (".jpg", ".jpeg", ".png"):
            a = _read_pillow(p)
        else:
            # EXIF orientation, as a viewer shows it; layouts the pipeline does not know are
            # converted by Pillow: CMYK (print JPEGs; its 4th channel is no alpha) to RGB, gray
            # or palette + alpha to RGBA
            import imageio.v3 as iio

            a = iio.imread(p, plugin="pillow", rotate=True, **_pillow_mode(p))
    except Exception as exc:  # imageio raises many types; all mean "not a readable image"
        raise InputError(f"image {index} ({p.name}): cannot be read as an image ({exc.__class__.__name__}: {exc})") from None
    a = np.asarray(a)
    if a.ndim == 4:  # multi-frame (GIF, multi-page TIFF): the first frame
        a = a[0]
    a = _check_pixels(a, f"image {index} ({p.name})")
    focal, camera, taken = exif_camera(p, a.shape)
    return Image(index, p.name, a, p, focal=focal, camera=camera, taken=taken)


def _read_pillow(p: Path) -> np.ndarray:
    """A JPEG or PNG (its first frame) through Pillow directly, as imageio's Pillow reader gives it
    (EXIF orientation applied; CMYK to RGB, gray or palette + alpha to RGBA, a palette to its
    colours, 16-bit gray as uint16); imageio's plugin discovery and Pillow's full set of format
    modules, ~0.1 s of a small stitch, are then not imported."""
    from PIL import Image as PILImage

    with PILImage.open(p) as im:
        orientation = _orientation_of(im)
        if im.mode == "CMYK":
            im = im.convert("RGB")
        elif im.mode in ("LA", "La", "PA"):
            im = im.convert("RGBA")
        elif im.mode == "P":
            im = im.convert(im.palette.mode)
        elif im.format == "PNG" and im.mode == "I":
            im = im.convert("I;16")
        a = np.asarray(im)
    return _oriented(a, orientation)


def _orientation_of(im) -> int:
    """The EXIF orientation tag of an open Pillow image (1 when there is none or it is unreadable)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "corrupt EXIF data": the pixels' reader judges the file
            return int(im.getexif().get(0x0112, 1))
    except Exception:
        return 1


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


def _exif_orientation(p: Path) -> int:
    """The EXIF/TIFF orientation tag of an image file (1 when there is none or it is unreadable)."""
    from PIL import Image as PILImage

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "corrupt EXIF data": the pixels' reader judges the file
            with PILImage.open(p) as im:
                return _orientation_of(im)
    except Exception:  # a layout Pillow cannot parse: the pixels' reader decides whether it is an image
        return 1


#: FocalPlaneResolutionUnit → millimetres per unit (EXIF: 2 inch, 3 cm, 4 mm, 5 µm).
_MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


def exif_camera(p: Path, shape: tuple[int, ...]) -> tuple[float | None, str | None, float | None]:
    """The focal length in pixels of an image file of ``shape`` (h, w, as shown), a string naming
    its camera and focal length, and when it was taken (DateTimeOriginal with its sub-seconds, in
    seconds since 1970 on the camera's clock), from EXIF; None for each it does not give.

    The focal length in pixels comes from FocalLength (mm) and FocalPlaneXResolution (pixels per
    FocalPlaneResolutionUnit of the sensor), scaled when the image has fewer pixels than the
    camera recorded (PixelXDimension), or else from FocalLengthIn35mmFilm (the 43.3 mm diagonal of
    35 mm film spans the image's diagonal).  FocalLength alone says nothing without the sensor's
    size.
    """
    from PIL import Image as PILImage

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with PILImage.open(p) as im:
                exif = im.getexif()
                sub = exif.get_ifd(0x8769)
    except Exception:
        return None, None, None
    taken = _taken(sub)
    mm = sub.get(0x920A)
    make, model = exif.get(0x010F), exif.get(0x0110)
    if make and model and str(model).startswith(str(make)):
        make = None  # "Canon" + "Canon EOS 40D"
    camera = " ".join(str(x) for x in (make, model, f"{float(mm):g} mm") if x) if mm and (make or model) else None
    h, w = shape[:2]
    if exif.get(0x0112, 1) in (5, 6, 7, 8):  # shown turned a quarter: the sensor's x is the image's y
        h, w = w, h
    try:
        xres, unit = sub.get(0xA20E), sub.get(0xA210, 2)
        if mm and xres and unit in _MM_PER_UNIT:
            f = float(mm) * float(xres) / _MM_PER_UNIT[unit]
            recorded = sub.get(0xA002)
            if recorded and float(recorded) > 0:
                f *= w / float(recorded)
            return (f if f > 0 else None), camera, taken
        f35 = sub.get(0xA405)
        if f35:
            return float(f35) * float(np.hypot(w, h)) / 43.27, camera, taken
    except (TypeError, ValueError, ZeroDivisionError):
        pass
    return None, camera, taken


def _taken(sub) -> float | None:
    """DateTimeOriginal (``YYYY:MM:DD HH:MM:SS``) and SubSecTimeOriginal of an EXIF sub-IFD, as
    seconds since 1970 (the clock's own time zone); None when missing or malformed."""
    import datetime

    text = sub.get(0x9003)
    if not text:
        return None
    try:
        t = datetime.datetime.strptime(str(text).strip("\x00 ")[:19], "%Y:%m:%d %H:%M:%S")
        frac = str(sub.get(0x9291, "") or "").strip("\x00 ")
        return t.replace(tzinfo=datetime.timezone.utc).timestamp() + (float("0." + frac) if frac.isdigit() else 0.0)
    except (ValueError, OverflowError):
        return None


def _oriented(a: np.ndarray, orientation: int) -> np.ndarray:
    """Pixels (H, W[, C]) turned as EXIF orientation ``orientation`` says a viewer shows them."""
    t = {2: lambda x: x[:, ::-1], 3: lambda x: x[::-1, ::-1], 4: lambda x: x[::-1],
         5: lambda x: x.swapaxes(0, 1), 6: lambda x: np.rot90(x, -1), 7: lambda x: x.swapaxes(0, 1)[::-1, ::-1],
         8: lambda x: np.rot90(x, 1)}.get(orientation)
    return a if t is None else np.ascontiguousarray(t(a))


def as_image(item: object, index: int) -> Image:
    """A path or an ndarray → :class:`Image`."""
    if isinstance(item, Image):
        return replace(item, index=index, input_index=None)
    from .video import FrameRef, is_video, read_frame

    if isinstance(item, FrameRef):
        return Image(index, item.name, _check_pixels(read_frame(item), f"image {index} ({item.name})"), Path(item.path),
                     frame=item.frame, time_s=item.time_s, sharpness=item.sharpness, track=item.track)
    if is_video(item):
        raise InputError(f"image {index} ({Path(item).name}): a video stands for its keyframes; give it to "
                         "stitch() (or the stitcher command), which chooses them")
    if isinstance(item, np.ndarray):
        return Image(index, f"array {index}", _check_pixels(item, f"image {index} (array)"))
    if isinstance(item, (str, os.PathLike)):
        return read_image(item, index)
    raise InputError(f"image {index}: expected a file path or a numpy array, got {type(item).__name__}")


class SourceCache:
    """Keeps decoded images within a byte budget: past it, an image's pixels move to a
    memory-mapped file in a temporary folder, which the system pages in as tiles need them and
    can drop again, instead of holding them in memory.  Arrays a caller passed in stay as they are
    (they are the caller's memory already).  Use as a context manager: the folder goes at exit.
    """

    def __init__(self, budget: int) -> None:
        import threading

        self.budget = int(budget)
        self.used = 0
        self.spilled = 0
        self._lock = threading.Lock()
        self._dir: tempfile.TemporaryDirectory | None = None

    def __enter__(self) -> "SourceCache":
        return self

    def __exit__(self, *exc) -> None:
        if self._dir is not None:
            self._dir.cleanup()  # mappings still in use stay valid until they are dropped
            self._dir = None

    def keep(self, img: Image) -> Image:
        """``img``, its pixels memory-mapped when they would take the budget past its limit."""
        if img.path is None:
            return img
        n = img.pixels.nbytes
        with self._lock:
            if self.used + n <= self.budget:
                self.used += n
                return img
            if self._dir is None:
                self._dir = tempfile.TemporaryDirectory(prefix="stitcher-cache-")
            self.spilled += 1
            path = Path(self._dir.name) / f"{img.index}.npy"
        mm = np.lib.format.open_memmap(path, mode="w+", dtype=img.pixels.dtype, shape=img.pixels.shape)
        mm[...] = img.pixels
        mm.flush()
        del mm
        pixels = np.load(path, mmap_mode="r")
        return Image(img.index, img.name, pixels, img.path, img.input_index, img.focal, img.camera)


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image and video files directly inside ``folder``, sorted by name."""
    from .video import VIDEO_SUFFIXES

    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder")
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES)


def publish(tmp: str | os.PathLike, out: str | os.PathLike) -> None:
    """Give a finished temporary file the permissions a new file would get, and rename it into place.

    ``mkstemp`` creates files readable by the owner only; an output should honour the umask.
    """
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, out)


def write_image(path: str | os.PathLike, pixels: np.ndarray, *, protect: tuple[Path, ...] = ()) -> Path:
    """Write ``pixels`` to ``path`` atomically (temporary file in the same folder + rename).

    ``protect`` lists input files; writing over one of them is refused.  The format follows the
    suffix; PNG and TIFF keep 16 bits (TIFF also float32), JPEG, WebP and BMP output of 16-bit data
    is reduced to 8 bits, float data elsewhere becomes 8-bit, and alpha is dropped for JPEG.
    """
    out = Path(path)
    target = out.resolve()
    for q in protect:
        if q is not None and Path(q).resolve() == target:
            raise InputError(f"refusing to write the output over input file {q}; choose another output path")
    suffix = out.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise InputError(f"output {out}: unknown image format {out.suffix!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    if not out.parent.exists():
        raise InputError(f"output {out}: folder {out.parent} does not exist")
    data = pixels
    if suffix in (".jpg", ".jpeg", ".webp", ".bmp") and data.dtype == np.uint16:
        data = (data >> 8).astype(np.uint8)  # 8-bit formats
    if suffix in (".jpg", ".jpeg") and data.ndim == 3 and data.shape[2] == 4:
        data = data[..., :3]
    if data.dtype == np.float32 and suffix not in (".tif", ".tiff"):  # TIFF holds float32 as it is
        data = np.clip(data * (255.0 if data.max(initial=0) <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    tmp = temporary_beside(out)
    try:
        if suffix == ".png" and data.dtype == np.uint16 and data.ndim == 3:
            # Pillow cannot write 16-bit colour PNGs; OpenCV's writer can (imageio swaps to BGR)
            import imageio.v3 as iio

            iio.imwrite(tmp, data, plugin="opencv")
        elif suffix in (".jpg", ".jpeg"):
            # Pillow directly, as imageio would call it (its defaults: quality 75), without
            # imageio's plugin discovery and Pillow's every format module (~0.1 s of a small stitch)
            from PIL import Image as PILImage

            PILImage.fromarray(np.ascontiguousarray(data)).save(tmp, format="JPEG")
        else:
            import imageio.v3 as iio

            iio.imwrite(tmp, data, extension=out.suffix)
        publish(tmp, out)
    except Exception as exc:
        Path(tmp).unlink(missing_ok=True)
        raise write_error(out, exc) from None
    return out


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
    if out.suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(f"output {out}: unknown image format {out.suffix!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    if alpha and out.suffix.lower() not in (".png", ".tif", ".tiff", ".webp"):
        raise InputError(f"--alpha needs an output format with transparency (PNG, TIFF, WebP), not {out.suffix}")

"""What a photo's EXIF (and TIFF) tags say: how a viewer turns it, its focal length in pixels, its
camera, and when it was taken."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .image import Exposure

__all__ = ["exif_camera", "camera_from_tags", "exposure_from_tags", "exif_exposure", "exif_orientation",
           "orientation_of", "oriented"]


def orientation_of(im) -> int:
    """The EXIF orientation tag of an open Pillow image (1 when there is none or it is unreadable)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "corrupt EXIF data": the pixels' reader judges the file
            return int(im.getexif().get(0x0112, 1))
    except Exception:
        return 1


def exif_orientation(p: Path) -> int:
    """The EXIF/TIFF orientation tag of an image file (1 when there is none or it is unreadable)."""
    from PIL import Image as PILImage

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "corrupt EXIF data": the pixels' reader judges the file
            with PILImage.open(p) as im:
                return orientation_of(im)
    except Exception:  # a layout Pillow cannot parse: the pixels' reader decides whether it is an image
        return 1


#: FocalPlaneResolutionUnit → millimetres per unit (EXIF: 2 inch, 3 cm, 4 mm, 5 µm).
_MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


def exif_camera(p: Path, shape: tuple[int, ...]) -> tuple[float | None, str | None, float | None, Exposure | None]:
    """The focal length in pixels of an image file of ``shape`` (h, w, as shown), a string naming
    its camera and focal length, when it was taken (:func:`camera_from_tags`) and its exposure
    (:func:`exposure_from_tags`), from the EXIF tags Pillow reads; None for each it does not give."""
    tags = _tags(p)
    if tags is None:
        return None, None, None, None
    ifd0, sub, _ = tags
    return (*camera_from_tags(ifd0, sub, shape), exposure_from_tags(ifd0, sub))


def _tags(p, png_header_only: bool = False) -> tuple[dict, dict, tuple[int, int]] | None:
    """A file's main IFD, EXIF sub-IFD and (height, width) as shown, as Pillow reads them (None
    when it cannot).  ``png_header_only``: a PNG whose EXIF is not before its pixels counts as
    having none (Pillow would decode the whole image to look behind them)."""
    from PIL import Image as PILImage

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with PILImage.open(p) as im:
                if png_header_only and im.format == "PNG" and "exif" not in im.info:
                    return None
                exif = im.getexif()
                w, h = im.size
                if orientation_of(im) in (5, 6, 7, 8):
                    w, h = h, w
                return dict(exif), dict(exif.get_ifd(0x8769)), (h, w)
    except Exception:
        return None


def exif_exposure(p) -> tuple[Exposure | None, float | None, str | None, tuple[int, int] | None]:
    """What finding brackets needs of a file before its pixels are decoded: its exposure, when it
    was taken, its camera and its (height, width) as shown; None for each it does not give."""
    tags = _tags(p, png_header_only=True)
    if tags is None:
        return None, None, None, None
    ifd0, sub, shape = tags
    _, camera, taken = camera_from_tags(ifd0, sub, shape)
    return exposure_from_tags(ifd0, sub), taken, camera, shape


def exposure_from_tags(ifd0: dict, sub: dict) -> Exposure | None:
    """ExposureTime, FNumber, ISO and ExposureBiasValue from a file's tags by number (as
    :func:`camera_from_tags` reads them); None when it gives neither a time nor a bias."""
    def get(tag):
        return _number(sub.get(tag, ifd0.get(tag)))

    time_s, f_number, iso, bias = get(0x829A), get(0x829D), get(0x8827), get(0x9204)
    positive = [v if v is not None and v > 0 and np.isfinite(v) else None for v in (time_s, f_number, iso)]
    if positive[0] is None and (bias is None or not np.isfinite(bias)):
        return None
    return Exposure(*positive, bias if bias is not None and np.isfinite(bias) else None)


def camera_from_tags(ifd0: dict, sub: dict, shape: tuple[int, ...]) -> tuple[float | None, str | None, float | None]:
    """``(focal px, camera, taken)`` from a file's tags by number: ``ifd0`` (the main IFD) and
    ``sub`` (its EXIF sub-IFD; tags found in neither are looked for in the other, as some TIFF and
    DNG writers keep them in the main IFD).  Rationals may be numbers or (numerator, denominator).

    The focal length in pixels comes from FocalLength (mm) and FocalPlaneXResolution (pixels per
    FocalPlaneResolutionUnit of the sensor), scaled when the image has fewer pixels than the
    camera recorded (PixelXDimension), or else from FocalLengthIn35mmFilm (the 43.3 mm diagonal of
    35 mm film spans the image's diagonal).  FocalLength alone says nothing without the sensor's
    size.  When it was taken: DateTimeOriginal with its sub-seconds, in seconds since 1970 on the
    camera's clock.
    """
    def get(tag, default=None):
        v = sub.get(tag, ifd0.get(tag, default))
        return v

    taken = _taken(get)
    mm = _number(get(0x920A))
    make, model = get(0x010F), get(0x0110)
    make, model = (str(v).strip("\x00 ") if v else None for v in (make, model))
    if make and model and model.startswith(make):
        make = None  # "Canon" + "Canon EOS 40D"
    camera = " ".join(str(x) for x in (make, model, f"{mm:g} mm") if x) if mm and (make or model) else None
    h, w = shape[:2]
    if _number(ifd0.get(0x0112, 1)) in (5, 6, 7, 8):  # shown turned a quarter: the sensor's x is the image's y
        h, w = w, h
    xres, unit = _number(get(0xA20E)), _number(get(0xA210, 2))
    if mm and xres and unit in _MM_PER_UNIT:
        f = mm * xres / _MM_PER_UNIT[unit]
        recorded = _number(get(0xA002))
        if recorded and recorded > 0:
            f *= w / recorded
        return (f if f > 0 and np.isfinite(f) else None), camera, taken
    f35 = _number(get(0xA405))
    if f35:
        return f35 * float(np.hypot(w, h)) / 43.27, camera, taken
    return None, camera, taken


def _number(v) -> float | None:
    """A tag's value as a float: a number, a rational (Pillow's, or a (numerator, denominator)
    pair), or the first of a sequence; None when it is not one."""
    try:
        if isinstance(v, (tuple, list)):
            if len(v) == 2 and all(isinstance(x, (int, np.integer)) for x in v):
                return float(v[0]) / float(v[1]) if v[1] else None
            return _number(v[0]) if v else None
        return float(v) if v is not None else None
    except (TypeError, ValueError, ZeroDivisionError):
        return None


def _taken(get) -> float | None:
    """DateTimeOriginal (``YYYY:MM:DD HH:MM:SS``) and SubSecTimeOriginal (``get(tag)``), as
    seconds since 1970 (the clock's own time zone); None when missing or malformed."""
    import datetime

    text = get(0x9003)
    if not text:
        return None
    try:
        t = datetime.datetime.strptime(str(text).strip("\x00 ")[:19], "%Y:%m:%d %H:%M:%S")
        frac = str(get(0x9291, "") or "").strip("\x00 ")
        return t.replace(tzinfo=datetime.timezone.utc).timestamp() + (float("0." + frac) if frac.isdigit() else 0.0)
    except (ValueError, OverflowError):
        return None


def oriented(a: np.ndarray, orientation: int) -> np.ndarray:
    """Pixels (H, W[, C]) turned as EXIF orientation ``orientation`` says a viewer shows them."""
    t = {2: lambda x: x[:, ::-1], 3: lambda x: x[::-1, ::-1], 4: lambda x: x[::-1],
         5: lambda x: x.swapaxes(0, 1), 6: lambda x: np.rot90(x, -1), 7: lambda x: x.swapaxes(0, 1)[::-1, ::-1],
         8: lambda x: np.rot90(x, 1)}.get(orientation)
    return a if t is None else np.ascontiguousarray(t(a))

"""The files cameras write, made from rendered views: DNG raws and HEIC photos with the EXIF a
camera would put in them (focal length, sensor resolution, orientation, time taken).

A DNG here is what a camera's raw holds: a 16-bit RGGB colour-filter mosaic of the scene's
*linear* light, with the DNG tags LibRaw needs to develop it (the colour matrix that makes the
camera's colours sRGB's, the white balance as shot, black and white levels).  Developed with the
camera's white balance into sRGB, it gives back the view it was made from, up to demosaicing.

The EXIF tags sit in the main IFD (tifffile writes no EXIF sub-IFD), where several DNG writers put
them too; :func:`stitcher.io.read.exif.camera_from_tags` looks in both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["srgb_to_linear", "mosaic", "write_dng", "write_heic", "exif_block", "SENSOR_WIDTH_MM"]

#: The sensor's width the files claim (a full-frame camera's): the focal length in millimetres is
#: chosen so that, with this width, it is the view's focal length in pixels.
SENSOR_WIDTH_MM = 36.0

#: XYZ (D65) → linear sRGB: the DNG ColorMatrix1 of a camera whose colours are sRGB's.
_XYZ_TO_SRGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                         [-0.9692660, 1.8760108, 0.0415560],
                         [0.0556434, -0.2040259, 1.0572252]])


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """8- or 16-bit sRGB-encoded pixels → linear light in [0, 1] (float64, same shape)."""
    a = np.asarray(rgb, dtype=np.float64) / (255.0 if np.asarray(rgb).dtype == np.uint8 else 65535.0)
    return np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)


def mosaic(linear: np.ndarray, white: int = 65535) -> np.ndarray:
    """Linear RGB (H, W, 3) in [0, 1] → the RGGB colour-filter mosaic (H, W) uint16 a sensor
    records (R at even rows and columns, B at odd ones, G between)."""
    h, w = linear.shape[:2]
    v = np.clip(linear, 0.0, 1.0) * white
    cfa = np.empty((h, w), dtype=np.float64)
    cfa[0::2, 0::2] = v[0::2, 0::2, 0]
    cfa[0::2, 1::2] = v[0::2, 1::2, 1]
    cfa[1::2, 0::2] = v[1::2, 0::2, 1]
    cfa[1::2, 1::2] = v[1::2, 1::2, 2]
    return np.round(cfa).astype(np.uint16)


def _rational(x: float, den: int = 10000) -> tuple[int, int]:
    return int(round(x * den)), den


def write_dng(path: str | Path, rgb: np.ndarray, *, focal_px: float | None = None, orientation: int = 1,
              taken: str | None = None, make: str = "Synthetic", model: str = "Sensor 1",
              sensor_width_mm: float = SENSOR_WIDTH_MM) -> Path:
    """Write a view as a camera's DNG raw.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 or uint16
        The view as shown (sRGB-encoded), as the sensor saw it before ``orientation``: the file
        stores it so, and a reader turns it as the tag says.  H and W must be even.
    focal_px : float, optional
        The focal length in pixels the EXIF tags give (FocalLength in mm with
        FocalPlaneXResolution, the sensor ``sensor_width_mm`` wide); none without it.
    orientation : int
        The EXIF/TIFF Orientation tag (1 upright, 6 turned a quarter clockwise to show, ...).
    taken : str, optional
        DateTimeOriginal, ``"YYYY:MM:DD HH:MM:SS"``.
    """
    import tifffile

    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        raise ValueError("a colour-filter mosaic needs an even number of rows and columns")
    cfa = mosaic(srgb_to_linear(rgb))
    srat = [v for x in _XYZ_TO_SRGB.ravel() for v in _rational(float(x))]
    tags = [
        (33421, "H", 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, "B", 4, (0, 1, 1, 2), True),  # CFAPattern: R G / G B
        (50706, "B", 4, (1, 4, 0, 0), True),  # DNGVersion
        (50707, "B", 4, (1, 1, 0, 0), True),  # DNGBackwardVersion
        (50708, "s", 0, f"{make} {model}", True),  # UniqueCameraModel
        (50714, "H", 1, 0, True),  # BlackLevel
        (50717, "H", 1, 65535, True),  # WhiteLevel
        (50721, "q", 9, tuple(srat), True),  # ColorMatrix1 (SRATIONAL)
        (50728, "2I", 3, (1, 1, 1, 1, 1, 1), True),  # AsShotNeutral: the camera's white is neutral
        (50778, "H", 1, 21, True),  # CalibrationIlluminant1: D65
        (271, "s", 0, make, True),  # Make
        (272, "s", 0, model, True),  # Model
        (274, "H", 1, int(orientation), True),  # Orientation
    ]
    if focal_px:
        sensor_w_px = w  # the stored image is the sensor's: its width is the sensor's x
        mm = float(focal_px) * sensor_width_mm / sensor_w_px
        tags += [(37386, "2I", 1, _rational(mm), True),  # FocalLength
                 (41486, "2I", 1, _rational(sensor_w_px / sensor_width_mm), True),  # FocalPlaneXResolution
                 (41487, "2I", 1, _rational(sensor_w_px / sensor_width_mm), True),  # FocalPlaneYResolution
                 (41488, "H", 1, 4, True)]  # FocalPlaneResolutionUnit: millimetres
    if taken:
        tags.append((36867, "s", 0, taken, True))  # DateTimeOriginal
    # "q" is not a tifffile type code: SRATIONAL is 10
    tags = [(c, 10, n, v, o) if t == "q" else (c, t, n, v, o) for c, t, n, v, o in tags]
    path = Path(path)
    tifffile.imwrite(path, cfa, photometric="cfa", compression=None, extratags=tags)
    return path


def exif_block(focal_px: float | None = None, width: int | None = None, height: int | None = None,
               orientation: int = 1, taken: str | None = None, make: str = "Apple",
               model: str = "iPhone 15") -> bytes:
    """An EXIF block as a phone writes it: Make, Model, Orientation, DateTimeOriginal, and the
    focal length as FocalLength with its 35 mm equivalent (phones give no sensor resolution)
    for an image ``width`` × ``height`` as stored."""
    from PIL import Image as PILImage

    exif = PILImage.Exif()
    exif[271], exif[272], exif[274] = make, model, int(orientation)
    sub = exif.get_ifd(0x8769)
    if taken:
        sub[36867] = taken
    if focal_px and width and height:
        f35 = float(focal_px) * 43.27 / float(np.hypot(width, height))
        sub[37386] = f35 / 7.0  # a phone's small sensor: about 7× crop
        sub[41989] = int(round(f35))
    return exif.tobytes()


def write_heic(path: str | Path, rgb: np.ndarray, *, exif: bytes | None = None, quality: int = 90,
               bits: int = 8, extra: tuple = ()) -> Path:
    """Write a view as a HEIC photo (pillow-heif): 8-bit from uint8, or ``bits`` 10 or 12 from
    uint16; ``exif`` as :func:`exif_block` makes it; ``extra`` further images after the primary
    one (a burst)."""
    import pillow_heif

    a = np.ascontiguousarray(rgb)
    mode = "RGB" if a.dtype == np.uint8 else "RGB;16"
    heif = pillow_heif.from_bytes(mode=mode, size=(a.shape[1], a.shape[0]), data=a.tobytes())
    for im in extra:
        im = np.ascontiguousarray(im)
        heif.add_frombytes(mode="RGB" if im.dtype == np.uint8 else "RGB;16", size=(im.shape[1], im.shape[0]),
                           data=im.tobytes())
    kwargs = {"quality": quality, "exif": exif} if exif else {"quality": quality}
    if a.dtype == np.uint16:
        pillow_heif.options.SAVE_HDR_TO_12_BIT = bits == 12
    path = Path(path)
    heif.save(path, **kwargs)
    return path

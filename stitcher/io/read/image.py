"""The image record every reader returns: pixels with what the file says about them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import InputError

__all__ = ["Image", "Exposure", "check_pixels", "unit_rgb"]


@dataclass(frozen=True)
class Exposure:
    """A shot's exposure as its EXIF gives it (None for a tag it lacks): ExposureTime (seconds),
    FNumber, ISO (PhotographicSensitivity) and ExposureBiasValue (EV)."""

    time_s: float | None = None
    f_number: float | None = None
    iso: float | None = None
    bias_ev: float | None = None

    @property
    def value(self) -> float | None:
        """Relative exposure: time × ISO / 100 / f-number² (a missing ISO or f-number counts as
        the same for every shot), or 2 ** bias without a time; None without either."""
        if self.time_s:
            return self.time_s * (self.iso or 100.0) / 100.0 / (self.f_number or 1.0) ** 2
        if self.bias_ev is not None:
            return 2.0 ** self.bias_ev
        return None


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
        :func:`stitcher.run.pipeline.stitch`); messages always name the caller's position.
    focal : float or None
        Focal length in pixels of this image, from its EXIF data (:func:`~stitcher.io.read.exif.exif_camera`).
    camera : str or None
        Camera make, model and focal length from EXIF: images with the same string were taken
        by one camera at one focal length.
    frame, time_s, sharpness : int, float, float or None
        For a keyframe of a video (``path`` is the video): its frame index, time and sharpness.
    track : (x, y) or None
        For a keyframe of a video: where the video's motion track puts its content, full-resolution
        pixels from the first frame's (:class:`stitcher.io.read.video.FrameRef`).
    taken : float or None
        When the photo was taken (EXIF DateTimeOriginal, seconds since 1970, as the camera's clock
        says); None without it.
    exposure : Exposure or None
        The exposure settings EXIF gives (brackets are found from them:
        :mod:`stitcher.registration.brackets`); None without any.
    note : str or None
        What the reader has to say of the file (a HEIF file holding several images, of which
        the primary one is used).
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
    exposure: Exposure | None = None
    note: str | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return self.pixels.shape[:2]

    @property
    def label(self) -> str:
        """How messages name this image: ``image 4 (IMG_0042.jpg)``."""
        return f"image {self.index if self.input_index is None else self.input_index} ({self.name})"


def check_pixels(a: np.ndarray, what: str) -> np.ndarray:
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


def unit_rgb(pixels: np.ndarray) -> np.ndarray:
    """RGB float32 (H, W, 3) of an image's pixels on a 0–1 scale (white 1.0): integers divided by
    their type's white, float as it is; grey repeated into three channels, alpha dropped."""
    a = pixels[..., :3] if pixels.ndim == 3 else np.repeat(pixels[..., None], 3, axis=2)
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    if a.dtype == np.uint16:
        return a.astype(np.float32) / 65535.0
    return np.ascontiguousarray(a, np.float32)

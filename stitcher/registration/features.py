"""Feature detection (OpenCV detectors) at a work resolution, keypoints in full-res (x, y)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..errors import InputError
from ..types import Features

__all__ = ["DETECTOR_FACTORIES", "detect", "to_gray8", "work_scale_for", "thumbnail", "THUMBNAIL_PIXELS"]

#: Pixels of the grey thumbnail each image's features carry (pair verification compares the two
#: images of a pair over their whole overlap at this resolution, where a few pixels of parallax
#: or blur are under one pixel).
THUMBNAIL_PIXELS = 12_000

#: SIFT's default contrast threshold, and the lower ones tried, in turn, on an image where it finds
#: few features (low-contrast sea and sky: diamondhead-04 has 17 at the default, 868 at 0.01).
SIFT_CONTRAST = (0.04, 0.01, 0.004)


def _sift(n: int, contrast: float = SIFT_CONTRAST[0]):
    # precise upscaling: OpenCV's default doubling of the image puts every keypoint 0.25 pixels
    # (of the detection resolution) off, right and down
    return cv2.SIFT_create(nfeatures=n, contrastThreshold=contrast, enable_precise_upscale=True)


#: Detector name → (factory(max_features), binary descriptors?)
DETECTOR_FACTORIES = {
    "sift": (_sift, False),
    "orb": (lambda n: cv2.ORB_create(nfeatures=n or 5000), True),
    "akaze": (lambda n: _akaze(), True),
}


def _akaze():
    if not hasattr(cv2, "AKAZE_create"):  # OpenCV 5 moved AKAZE out of the main package
        raise InputError(f"AKAZE is not available in this OpenCV ({cv2.__version__}); use --detector sift or orb, "
                         "or install opencv-python-headless<5 as stitcher's requirements ask")
    return cv2.AKAZE_create()


#: Percentiles of a 16-bit or float image's luma that its detection copy is stretched between.
STRETCH_PERCENTILES = (0.1, 99.9)


def to_gray8(image: np.ndarray, stretch: bool = False) -> np.ndarray:
    """(H, W[, C]) image of any supported dtype → (H, W) uint8 for the detectors.

    Colour is reduced to luma (0.299 R + 0.587 G + 0.114 B) in the image's own dtype and only
    then scaled to 8 bits: uint16 by its top byte, float by ×255 when its values lie in [0, 1]
    (else taken as 0–255).  An alpha channel is ignored.  With ``stretch``, a 16-bit or float
    image is instead scaled from its own range (:data:`STRETCH_PERCENTILES` of its luma) to
    0–255: a 12-bit camera's or a microscope's tiles fill a low part of the container (data
    peaking at 3000 of 65535 kept 11 grey levels of its top byte, and no features), and what a
    detector needs is the contrast the data have.  8-bit images are taken as they are.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[..., :3]
        if img.shape[2] == 1:
            img = img[..., 0]
    if img.dtype not in (np.uint8, np.uint16):
        img = img.astype(np.float32)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    if img.dtype == np.uint8:
        return img
    if stretch and img.size:
        step = max(1, int(np.sqrt(img.size / 250_000)))  # the percentiles of ~0.25 MP
        lo, hi = np.percentile(img[::step, ::step], STRETCH_PERCENTILES)
        if hi > lo:
            out = (img.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / (hi - lo)) + np.float32(0.5)
            return np.clip(out, 0, 255).astype(np.uint8)
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    if img.max(initial=0) <= 1.0:
        img = img * 255.0
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


#: Images (at the work resolution) narrower than this either way hold no usable features.
MIN_SIDE = 8


def too_small(shape: tuple[int, ...]) -> bool:
    """An image of ``shape`` (h, w[, c]) is a sliver, a line or a thumbnail: under
    :data:`MIN_SIDE` pixels across or down."""
    return min(shape[:2]) < MIN_SIDE


def work_scale_for(shape: tuple[int, ...], work_megapix: float) -> float:
    """Scale (≤ 1) that brings an image of ``shape`` to about ``work_megapix`` megapixels."""
    h, w = shape[:2]
    if work_megapix <= 0:
        return 1.0
    return min(1.0, math.sqrt(work_megapix * 1e6 / (h * w)))


def detect(
    image: np.ndarray,
    index: int = 0,
    *,
    detector: str = "sift",
    work_megapix: float = 1.0,
    mask: np.ndarray | None = None,
    max_features: int = 0,
) -> Features:
    """Detect keypoints and descriptors in one image.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
        Full-resolution image, any of uint8/uint16/float.
    index : int
        Image index recorded in the result.
    detector : {"sift", "orb", "akaze"}
    work_megapix : float
        Detection resolution in megapixels (≤ 0: full resolution).  Keypoints are mapped back to
        full-resolution pixels with pixel centres at integers.
    mask : (H, W) ndarray, optional
        Non-zero where features may be detected (full resolution).
    max_features : int
        Cap on the number of features (0: the detector's default / unlimited for SIFT).

    Returns
    -------
    Features
        ``keypoints`` (N, 2) float64 (x, y) and ``sizes`` (N,) diameters, in full-resolution
        pixels.
    """
    if detector not in DETECTOR_FACTORIES:
        raise InputError(f"unknown detector {detector!r}; choose one of {sorted(DETECTOR_FACTORIES)}")
    gray = to_gray8(image, stretch=True)
    scale = work_scale_for(gray.shape, work_megapix)
    if scale < 1.0:
        size = (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale)))
        work = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    else:
        work = gray
    # the scale each axis was resized by: whole pixels make it differ from ``scale`` (1024 px at
    # 0.7565 → 775 px, 0.05 % more: half a pixel across a 1024 px tile's step, if mapped back by
    # ``scale``)
    axes = np.array([work.shape[1] / gray.shape[1], work.shape[0] / gray.shape[0]])
    work_mask = None
    if mask is not None:
        m = np.asarray(mask)
        if m.shape[:2] != gray.shape:
            raise InputError(
                f"feature mask of image {index} has size {m.shape[1]}x{m.shape[0]}, "
                f"but the image is {gray.shape[1]}x{gray.shape[0]}; masks must match their image"
            )
        m = (to_gray8(m) > 0).astype(np.uint8) * 255
        work_mask = cv2.resize(m, (work.shape[1], work.shape[0]), interpolation=cv2.INTER_NEAREST)
    factory, binary = DETECTOR_FACTORIES[detector]
    tiny = min(work.shape[:2]) < MIN_SIDE  # a sliver or a thumbnail: nothing a detector can use
    kps, desc = ((), None) if tiny else factory(max_features).detectAndCompute(work, work_mask)
    if detector == "sift" and not tiny:
        # a low-contrast image (sea, sky, haze) yields few features at SIFT's default threshold;
        # a lower one finds the faint texture it has (a blank image still has none)
        enough = max(64, (max_features or 2000) // 4)
        for contrast in SIFT_CONTRAST[1:]:
            if len(kps) >= enough:
                break
            more = _sift(max_features, contrast).detectAndCompute(work, work_mask)
            if len(more[0]) > len(kps):
                kps, desc = more
    thumb = None if tiny else thumbnail(work)
    if desc is None or len(kps) == 0:
        d = 61 if detector == "akaze" else (32 if binary else 128)
        return Features(index, np.zeros((0, 2)), np.zeros((0, d), np.uint8), scale, binary, np.zeros(0), thumb)
    if desc.dtype == np.float32:
        # SIFT's values are whole numbers 0-255 (OpenCV rounds and saturates them): a quarter of the
        # memory as uint8, exactly (a thousand images' features: 0.25 GB, not 1 GB)
        desc = desc.astype(np.uint8)
    pts = np.array([kp.pt for kp in kps], dtype=np.float64)
    # work pixel centre u maps to full-res ((u + 0.5) / s − 0.5) when centres sit at integers
    pts = (pts + 0.5) / axes - 0.5
    sizes = np.array([kp.size for kp in kps], dtype=np.float64) / float(np.sqrt(axes.prod()))
    return Features(index, pts, desc, scale, binary, sizes, thumb)


def thumbnail(gray: np.ndarray, pixels: int = THUMBNAIL_PIXELS) -> np.ndarray:
    """``gray`` (H, W) uint8 area-averaged to about ``pixels`` pixels (at least 8 a side; never
    enlarged).  Its scale to the full image is each side's ratio of lengths (see
    :func:`stitcher.registration.evidence.photometric`)."""
    h, w = gray.shape[:2]
    s = min(1.0, math.sqrt(pixels / max(h * w, 1)))
    size = (max(8, round(w * s)), max(8, round(h * s)))
    if size == (w, h):
        return np.ascontiguousarray(gray)
    return cv2.resize(gray, size, interpolation=cv2.INTER_AREA)

"""Fidelity: how faithfully a panorama shows each of its photos, by a measure any stitcher's
output can be scored by (after Qureshi et al.'s stitched-image quality measures).

Each photo is found in the panorama by its own features (SIFT, putative matches, a RANSAC
homography), then the panorama is warped back into the photo's frame and compared with the photo
by SSIM where the panorama covers it.  Nothing of the stitcher that made the panorama is used,
so stitcher's, cv2.Stitcher's and Hugin's results are scored alike.

A homography is exact only for a planar panorama; on a cylinder or a sphere a photo's content is
curved.  The map from photo to panorama is therefore the homography plus a smooth cubic
correction fitted to the same inliers (20 coefficients a coordinate over the photo): it follows
a projection's curvature across one photo, but not a building doubled or cut at a seam, which is
local and which the photo's features on each side disagree on.

Reported per photo: ``found`` (at least :data:`MIN_INLIERS` inliers that fill a tenth of the
photo's frame), ``ssim`` (mean SSIM over the covered pixels, grey, at the photo's size brought to
:data:`WORK_PIXELS`), ``covered`` (the share of the photo the panorama shows: a crop lowers it,
not the SSIM) and the inliers.  All coordinates are pixels (x, y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .geometry.homography import apply_homography, find_homography

__all__ = ["PhotoFidelity", "photo_fidelity", "fidelity", "summary", "WORK_PIXELS", "MIN_INLIERS"]

#: Photos are compared at about this many pixels (SSIM depends on the scale it is taken at).
WORK_PIXELS = 500_000
#: The panorama's features are found at most at this size (it is matched once for all photos).
PANORAMA_PIXELS = 12_000_000
#: A photo is found when its homography keeps this many inliers ...
MIN_INLIERS = 25
#: ... spread over at least this share of the photo's frame (their bounding box).
MIN_SPREAD = 0.1


@dataclass(frozen=True)
class PhotoFidelity:
    """One photo's fidelity in a panorama.

    Attributes
    ----------
    found : bool
    ssim : float
        Mean SSIM over the covered pixels (nan when not found).
    covered : float
        Share of the photo's pixels the panorama shows (0 when not found).
    inliers : int
    note : str
        Why a photo was not found, else empty.
    """

    found: bool
    ssim: float
    covered: float
    inliers: int
    note: str = ""

    def to_json(self) -> dict:
        def num(v):
            return None if not math.isfinite(v) else round(float(v), 4)

        return {"found": self.found, "ssim": num(self.ssim), "covered": num(self.covered), "inliers": self.inliers,
                "note": self.note}


def _gray(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY) if a.shape[2] == 3 else a[..., 0]
    if a.dtype != np.uint8:
        top = 65535.0 if a.dtype == np.uint16 else (255.0 if a.max(initial=0) > 1.5 else 1.0)
        a = np.clip(a.astype(np.float32) * (255.0 / top), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)


def _resized(a: np.ndarray, pixels: int) -> tuple[np.ndarray, float]:
    s = min(1.0, math.sqrt(pixels / max(1, a.shape[0] * a.shape[1])))
    if s >= 1.0:
        return a, 1.0
    size = (max(8, round(a.shape[1] * s)), max(8, round(a.shape[0] * s)))
    return cv2.resize(a, size, interpolation=cv2.INTER_AREA), size[0] / a.shape[1]


@dataclass(frozen=True)
class _Found:
    points: np.ndarray  # (N, 2) keypoints, pixels of the image given
    descriptors: np.ndarray  # (N, 128) float32


def _features(gray: np.ndarray, n: int, mask: np.ndarray | None = None) -> _Found:
    kps, desc = cv2.SIFT_create(nfeatures=n, enable_precise_upscale=True).detectAndCompute(gray, mask)
    if desc is None or not kps:
        return _Found(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    return _Found(np.array([k.pt for k in kps], np.float64), desc)


def _matches(a: _Found, b: _Found, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lowe-ratio matches of a's features to b's: (src (M, 2), dst (M, 2), ratio (M,))."""
    if len(a.points) < 4 or len(b.points) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(a.descriptors, b.descriptors, k=2)
    rows = [(m[0].queryIdx, m[0].trainIdx, m[0].distance / max(m[1].distance, 1e-9)) for m in knn if len(m) == 2]
    rows = [r for r in rows if r[2] < ratio]
    if not rows:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    q, t, r = (np.array(c) for c in zip(*rows))
    return a.points[q.astype(int)], b.points[t.astype(int)], r.astype(np.float64)


def _cubic_terms(p: np.ndarray, w: float, h: float) -> np.ndarray:
    """(N, 10) monomials up to degree 3 of the photo's coordinates scaled to [-1, 1]."""
    x, y = (p[:, 0] / w) * 2 - 1, (p[:, 1] / h) * 2 - 1
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y, x ** 3, x * x * y, x * y * y, y ** 3], 1)


def _fit_map(src: np.ndarray, dst: np.ndarray, H: np.ndarray, w: float, h: float):
    """The map photo → panorama: ``H`` plus a cubic correction of its residuals on the inliers
    (kept when it lowers their median residual), as a function of points (N, 2)."""
    base = apply_homography(H, src)
    if len(src) < 30:
        return lambda p: apply_homography(H, p)
    A = _cubic_terms(src, w, h)
    coef, *_ = np.linalg.lstsq(A, dst - base, rcond=None)
    before = np.median(np.linalg.norm(dst - base, axis=1))
    after = np.median(np.linalg.norm(dst - base - A @ coef, axis=1))
    if not after < before:
        return lambda p: apply_homography(H, p)
    return lambda p: apply_homography(H, p) + _cubic_terms(p, w, h) @ coef


def _ssim_map(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SSIM of two float32 images (H, W) at every pixel (Gaussian window σ 1.5, Wang et al.'s
    constants for 8-bit data)."""
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x):
        return cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

    ma, mb = blur(a), blur(b)
    va, vb, cov = blur(a * a) - ma * ma, blur(b * b) - mb * mb, blur(a * b) - ma * mb
    return ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2))


class PanoramaIndex:
    """A panorama prepared for finding photos in it: its grey pixels, coverage and features.

    Parameters
    ----------
    panorama : (H, W) or (H, W, C) ndarray
    mask : (H, W) ndarray, optional
        Non-zero where the panorama has content (default: an alpha channel if there is one, else
        every pixel that is not exactly black).
    """

    def __init__(self, panorama: np.ndarray, mask: np.ndarray | None = None) -> None:
        pano = np.asarray(panorama)
        if mask is None:
            if pano.ndim == 3 and pano.shape[2] in (2, 4):
                mask = pano[..., -1] > 0
            else:
                mask = (pano.reshape(pano.shape[0], pano.shape[1], -1) > 0).any(axis=2)
        self.gray = _gray(pano)
        self.mask = (np.asarray(mask) > 0).astype(np.uint8) * 255
        small, self.scale = _resized(self.gray, PANORAMA_PIXELS)
        small_mask = cv2.resize(self.mask, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
        n = int(min(60_000, max(4000, 8000 * small.size / 1e6)))
        f = _features(small, n, small_mask)
        self.features = _Found(f.points / self.scale, f.descriptors)


def photo_fidelity(photo: np.ndarray, index: PanoramaIndex, seed: int = 0) -> PhotoFidelity:
    """How faithfully the panorama of ``index`` shows ``photo`` (see the module's text)."""
    gray = _gray(photo)
    work, s = _resized(gray, WORK_PIXELS)
    h, w = work.shape
    f = _features(work, 3000)
    src, dst, ratio = _matches(f, index.features)
    if len(src) < MIN_INLIERS:
        return PhotoFidelity(False, math.nan, 0.0, 0, f"{len(src)} matches to the panorama")
    fit = find_homography(src, dst, threshold=3.0 / s, scores=ratio, seed=seed)
    inl = fit.inliers if fit.success else np.zeros(len(src), bool)
    n = int(inl.sum())
    if n < MIN_INLIERS:
        return PhotoFidelity(False, math.nan, 0.0, n, f"{n} inliers of {len(src)} matches")
    span = np.ptp(src[inl], axis=0)
    if span[0] * span[1] < MIN_SPREAD * w * h:
        return PhotoFidelity(False, math.nan, 0.0, n, f"{n} inliers, all in a small part of the photo")
    to_pano = _fit_map(src[inl], dst[inl], fit.H, w, h)
    # the panorama sampled at every photo pixel (area-averaged first where it is much finer)
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    p = to_pano(np.stack([gx.ravel(), gy.ravel()], 1))
    step = np.median(np.linalg.norm(to_pano(np.array([[w / 2 + 1, h / 2]])) - to_pano(np.array([[w / 2, h / 2]])),
                                    axis=1))
    pano, pmask, k = index.gray, index.mask, 1.0
    if step > 1.5:
        k = 1.0 / step
        size = (max(8, round(pano.shape[1] * k)), max(8, round(pano.shape[0] * k)))
        pano = cv2.resize(pano, size, interpolation=cv2.INTER_AREA)
        pmask = cv2.resize(pmask, size, interpolation=cv2.INTER_AREA)
    mx = (p[:, 0] * k).reshape(h, w).astype(np.float32)
    my = (p[:, 1] * k).reshape(h, w).astype(np.float32)
    back = cv2.remap(pano, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    cov = cv2.remap(pmask, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0) >= 250
    covered = float(cov.mean())
    inner = cv2.erode(cov.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0  # SSIM's window inside the coverage
    if not inner.any():
        return PhotoFidelity(True, math.nan, covered, n, "the panorama covers too little of the photo to compare")
    ssim = _ssim_map(work.astype(np.float32), back.astype(np.float32))
    return PhotoFidelity(True, float(ssim[inner].mean()), covered, n)


def fidelity(photos: Sequence[np.ndarray], panorama: np.ndarray, mask: np.ndarray | None = None,
             seed: int = 0) -> list[PhotoFidelity]:
    """Every photo's fidelity in ``panorama`` (see :func:`photo_fidelity`)."""
    index = PanoramaIndex(panorama, mask)
    return [photo_fidelity(p, index, seed) for p in photos]


def summary(scores: Sequence[PhotoFidelity]) -> dict:
    """Mean SSIM over the photos found, their mean covered share, and the photos not found."""
    found = [s for s in scores if s.found and math.isfinite(s.ssim)]
    return {"mean_ssim": float(np.mean([s.ssim for s in found])) if found else math.nan,
            "mean_covered": float(np.mean([s.covered for s in found])) if found else 0.0,
            "missing": [k for k, s in enumerate(scores) if not s.found],
            "worst": min(range(len(scores)), key=lambda k: scores[k].ssim if scores[k].found else -2.0)
            if scores else None}

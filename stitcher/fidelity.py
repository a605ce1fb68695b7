"""Fidelity: how faithfully a panorama shows each of its photos, by a measure any stitcher's
output can be scored by (after Qureshi et al.'s stitched-image quality measures).

Each photo is found in the panorama by its own features (SIFT, putative matches, a RANSAC
homography), then the panorama is warped back into the photo's frame and compared with the photo
by SSIM where the panorama covers it.  Nothing of the stitcher that made the panorama is used,
so stitcher's, cv2.Stitcher's and Hugin's results are scored alike.

Where the photo and the panorama differ by parallax (the photo was taken from elsewhere than the
point the panorama shows, or the stitcher moved content), one homography's consensus settles on
one depth or another by chance; the map is therefore the most faithful of :data:`TRIES` seeded
RANSAC consensuses (every other one searching the matches the earlier ones left), so that a score
does not depend on the seed's luck.

A homography is exact only for a planar panorama; on a cylinder or a sphere a photo's content is
curved.  The map from photo to panorama is therefore the homography plus a smooth cubic
correction fitted to the same inliers (20 coefficients a coordinate over the photo): it follows
a projection's curvature across one photo, but not a building doubled or cut at a seam, which is
local and which the photo's features on each side disagree on.

Reported per photo: ``found`` (at least :data:`MIN_INLIERS` inliers that fill a tenth of the
photo's frame), ``ssim`` (mean SSIM over the covered pixels, grey, at the photo's size brought to
:data:`WORK_PIXELS`), ``structure`` (the same once the photo's exposure is matched to the
panorama's by a gain and an offset: a stitcher that evens out a set's exposures changes every
photo's brightness, which plain SSIM counts as a loss), ``covered`` (the share of the photo the panorama shows: a crop lowers it,
not the SSIM) and the inliers.  All coordinates are pixels (x, y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .geometry.homography import apply_homography, find_homography
from .registration.features import to_gray8

__all__ = ["PhotoFidelity", "PanoramaIndex", "photo_fidelity", "find_photo", "placed_fidelity", "fidelity", "summary", "overall",
           "WORK_PIXELS",
           "REPORT_PIXELS", "MIN_INLIERS"]

#: Photos are compared at about this many pixels (SSIM depends on the scale it is taken at).
WORK_PIXELS = 500_000
#: The report's per-photo fidelity (the photo's place known) is measured at this size: cheaper.
REPORT_PIXELS = 200_000
#: The photo-to-panorama map is evaluated on a grid of this step (work pixels) and interpolated.
GRID_STEP = 8
#: The panorama's features are found at most at this size (it is matched once for all photos).
PANORAMA_PIXELS = 12_000_000
#: A photo is found when its homography keeps this many inliers ...
MIN_INLIERS = 25
#: ... spread over at least this share of the photo's frame (their bounding box).
MIN_SPREAD = 0.1
#: Seeded RANSAC maps tried per photo, the most faithful kept: where the photo and the panorama
#: differ by parallax, one homography's consensus settles on one depth or another by chance, and
#: fine texture's SSIM follows it (one render's photo: 0.36 or 0.54 by the seed).
TRIES = 5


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
    structure : float
        The same SSIM once the photo's exposure is matched to the panorama's (a gain and an
        offset fitted over the covered pixels): what is left when the stitcher's evening out of
        exposures is not counted (nan when not found).
    """

    found: bool
    ssim: float
    covered: float
    inliers: int
    note: str = ""
    structure: float = math.nan

    def to_json(self) -> dict:
        def num(v):
            return None if not math.isfinite(v) else round(float(v), 4)

        return {"found": self.found, "ssim": num(self.ssim), "structure": num(self.structure),
                "covered": num(self.covered), "inliers": self.inliers, "note": self.note}


def _gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 luma of an image (grey with alpha: its grey channel), as the detectors take it."""
    a = np.asarray(image)
    return to_gray8(a[..., :1] if a.ndim == 3 and a.shape[2] == 2 else a)


def _work_size(h: int, w: int, pixels: int) -> tuple[int, int] | None:
    """(width, height) an (h, w) image is area-averaged to for about ``pixels``; None when it is
    that small already."""
    s = min(1.0, math.sqrt(pixels / max(1, h * w)))
    return None if s >= 1.0 else (max(8, round(w * s)), max(8, round(h * s)))


def _resized(a: np.ndarray, pixels: int) -> tuple[np.ndarray, float]:
    size = _work_size(a.shape[0], a.shape[1], pixels)
    if size is None:
        return a, 1.0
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
    """A panorama prepared for finding photos in it: its grey pixels, coverage and (on first use)
    its features.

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
        self._features: _Found | None = None
        self._shrunk: dict[int, tuple] = {}

    def shrunk(self, step: float) -> tuple[np.ndarray, np.ndarray, float]:
        """The grey pixels and coverage area-averaged for photos that sample the panorama every
        ``step`` pixels (unchanged below 1.5), and the factor applied; photos of one set share
        one copy (the factor is rounded to 10 % steps)."""
        if not step > 1.5:
            return self.gray, self.mask, 1.0
        key = round(math.log(step) / math.log(1.1))
        if key not in self._shrunk:
            k = 1.1 ** -key
            size = (max(8, round(self.gray.shape[1] * k)), max(8, round(self.gray.shape[0] * k)))
            self._shrunk[key] = (cv2.resize(self.gray, size, interpolation=cv2.INTER_AREA),
                                 cv2.resize(self.mask, size, interpolation=cv2.INTER_AREA), size[0] / self.gray.shape[1])
        return self._shrunk[key]

    @property
    def features(self) -> _Found:
        if self._features is None:
            small, scale = _resized(self.gray, PANORAMA_PIXELS)
            small_mask = cv2.resize(self.mask, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
            f = _features(small, int(min(60_000, max(4000, 8000 * small.size / 1e6))), small_mask)
            self._features = _Found(f.points / scale, f.descriptors)
        return self._features


def _sample_back(shape: tuple[int, int], work_pixels: int, to_pano, index: PanoramaIndex,
                 wrap_width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The panorama's grey pixels and coverage (uint8, 255 covered) sampled where ``to_pano`` maps
    the pixels of a photo of ``shape`` (h, w) (points (N, 2) → panorama pixels (N, 2)), at every
    pixel of the photo, then area-averaged to about ``work_pixels``: sampling a shrunk panorama
    instead aliases fine texture differently at every shrink factor (budapest: SSIM moving by
    ±0.04 between factors 1 % apart)."""
    h, w = shape
    g = GRID_STEP * max(1, round(math.sqrt(h * w / work_pixels)))  # the map is smooth: a grid, interpolated
    nx, ny = -(-(w - 1) // g) + 1, -(-(h - 1) // g) + 1
    gx, gy = np.meshgrid(np.arange(nx, dtype=np.float64) * g, np.arange(ny, dtype=np.float64) * g)
    with np.errstate(all="ignore"):
        coarse = to_pano(np.stack([gx.ravel(), gy.ravel()], 1))
        centre = to_pano(np.array([[w / 2, h / 2], [w / 2 + 1, h / 2]]))
    coarse = np.where(np.isfinite(coarse), coarse, -1e6).reshape(ny, nx, 2)
    if wrap_width:  # unwrapped across the seam, so that interpolation does not jump a turn
        coarse[..., 0] = np.unwrap(coarse[..., 0], period=wrap_width, axis=1)
    step = float(np.linalg.norm(centre[1] - centre[0])) if np.isfinite(centre).all() else 1.0
    pano, pmask, k = index.shrunk(step)
    fx, fy = np.meshgrid(np.arange(w, dtype=np.float32) / g, np.arange(h, dtype=np.float32) / g)
    mx, my = (cv2.remap(np.ascontiguousarray(coarse[..., c] * k, np.float32), fx, fy, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE) for c in (0, 1))
    if wrap_width:
        mx = np.mod(mx, np.float32(wrap_width * k))
    back = cv2.remap(pano, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    cov = cv2.remap(pmask, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    size = _work_size(h, w, work_pixels)  # the photo's own work size (:func:`_resized`)
    if size is not None:
        back = cv2.resize(back, size, interpolation=cv2.INTER_AREA)
        cov = cv2.resize(cov, size, interpolation=cv2.INTER_AREA)
    return back, cov


def _compare(gray: np.ndarray, work_pixels: int, to_pano, index: PanoramaIndex, inliers: int,
             wrap_width: int | None = None) -> PhotoFidelity:
    """SSIM of the photo (grey, full resolution (h, w)) and the panorama sampled where ``to_pano``
    maps the photo's pixels (:func:`_sample_back`), over the covered pixels."""
    back, cov = _sample_back(gray.shape, work_pixels, to_pano, index, wrap_width)
    work, _ = _resized(gray, work_pixels)
    cov = cov >= 250
    covered = float(cov.mean())
    inner = cv2.erode(cov.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0  # SSIM's window inside the coverage
    if not inner.any():
        return PhotoFidelity(True, math.nan, covered, inliers, "the panorama covers too little of the photo to compare")
    a, b = work.astype(np.float32), back.astype(np.float32)
    ssim = float(_ssim_map(a, b)[inner].mean())
    # the photo's exposure brought to the panorama's (a gain and an offset over the covered
    # pixels): evening out exposures is not a loss of fidelity, a step or a doubled edge is
    x, y = a[inner].astype(np.float64), b[inner].astype(np.float64)
    var = x.var()
    gain = float(((x - x.mean()) * (y - y.mean())).mean() / var) if var > 1e-6 else 1.0
    matched = np.clip(gain * (a - np.float32(x.mean())) + np.float32(y.mean()), 0, 255).astype(np.float32)
    structure = float(_ssim_map(matched, b)[inner].mean())
    return PhotoFidelity(True, ssim, covered, inliers, structure=structure)


def photo_fidelity(photo: np.ndarray, index: PanoramaIndex, seed: int = 0, tries: int = TRIES) -> PhotoFidelity:
    """How faithfully the panorama of ``index`` shows ``photo``, the photo found in it by its own
    features (see the module's text); the best of ``tries`` seeded RANSAC maps."""
    return find_photo(photo, index, seed, tries)[0]


def find_photo(photo: np.ndarray, index: PanoramaIndex, seed: int = 0, tries: int = TRIES):
    """:func:`photo_fidelity` and the map it chose: ``(PhotoFidelity, to_pano)``, ``to_pano``
    taking the photo's full-resolution pixels (N, 2) to panorama pixels (N, 2), None when the
    photo was not found."""
    gray = _gray(photo)
    work, s = _resized(gray, WORK_PIXELS)
    h, w = work.shape
    f = _features(work, 3000)
    src, dst, ratio = _matches(f, index.features)
    if len(src) < MIN_INLIERS:
        return PhotoFidelity(False, math.nan, 0.0, 0, f"{len(src)} matches to the panorama"), None
    best, best_map, seen, why = None, None, set(), ""
    rest = np.ones(len(src), bool)  # every other try searches the matches no map has taken yet
    for t in range(max(1, tries)):
        pool = rest if t % 2 == 1 and rest.sum() >= MIN_INLIERS else np.ones(len(src), bool)
        fit = find_homography(src[pool], dst[pool], threshold=3.0 / s, scores=ratio[pool], seed=seed + t)
        inl = np.zeros(len(src), bool)
        if fit.success:
            inl[np.flatnonzero(pool)[fit.inliers]] = True
        rest &= ~inl
        n = int(inl.sum())
        if n < MIN_INLIERS:
            why = why or f"{n} inliers of {len(src)} matches"
            continue
        span = np.ptp(src[inl], axis=0)
        if span[0] * span[1] < MIN_SPREAD * w * h:
            why = why or f"{n} inliers, all in a small part of the photo"
            continue
        key = np.packbits(inl).tobytes()
        if key in seen:  # the same consensus again: the same map
            continue
        seen.add(key)
        to_pano = _fit_map(src[inl], dst[inl], fit.H, w, h)
        full = (lambda p, m=to_pano: m((p + 0.5) * s - 0.5))  # full → work pixels
        r = _compare(gray, WORK_PIXELS, full, index, n)
        if best is None or (math.isfinite(r.ssim) and not r.ssim <= best.ssim):
            best, best_map = r, full
    return (best, best_map) if best is not None else (PhotoFidelity(False, math.nan, 0.0, 0, why), None)


def placed_fidelity(photo: np.ndarray, to_panorama, index: PanoramaIndex, wrap_width: int | None = None,
                    work_pixels: int = REPORT_PIXELS) -> PhotoFidelity:
    """The same comparison where the photo's place in the panorama is known: ``to_panorama`` maps
    the photo's pixels (N, 2) to panorama pixels (N, 2) (NaN where it cannot show them), e.g.
    the stitcher's own geometry; ``wrap_width`` the columns of a full turn.  Cheaper (no
    features) and blind to nothing the panorama shows: a seam through a misaligned building or a
    step in the sky lowers it as it does :func:`photo_fidelity`."""
    return _compare(_gray(photo), work_pixels, to_panorama, index, 0, wrap_width)


def fidelity(photos: Sequence[np.ndarray], panorama: np.ndarray, mask: np.ndarray | None = None,
             seed: int = 0) -> list[PhotoFidelity]:
    """Every photo's fidelity in ``panorama`` (see :func:`photo_fidelity`)."""
    index = PanoramaIndex(panorama, mask)
    return [photo_fidelity(p, index, seed) for p in photos]


def summary(scores: Sequence[PhotoFidelity]) -> dict:
    """Mean SSIM, structure and covered share over the photos found (:func:`overall`), the photos
    not found, and the worst photo (one not found counts as worst)."""
    o = overall(dict(enumerate(scores)))
    return {"mean_ssim": o.mean_ssim if o else math.nan, "mean_structure": o.mean_structure if o else math.nan,
            "mean_covered": o.mean_covered if o else 0.0,
            "missing": [k for k, s in enumerate(scores) if not s.found],
            "worst": min(range(len(scores)), key=lambda k: scores[k].ssim if scores[k].found else -2.0)
            if scores else None}


@dataclass(frozen=True)
class Overall:
    """The means over the photos measured and the one shown least faithfully (its key)."""

    mean_ssim: float
    mean_structure: float
    mean_covered: float
    worst: object
    worst_ssim: float


def overall(scores) -> Overall | None:
    """:class:`Overall` of a mapping key → :class:`PhotoFidelity` (None when no photo was measured)."""
    measured = {k: f for k, f in scores.items() if f.found and math.isfinite(f.ssim)}
    if not measured:
        return None
    worst = min(measured, key=lambda k: measured[k].ssim)
    return Overall(float(np.mean([f.ssim for f in measured.values()])),
                   float(np.mean([f.structure for f in measured.values()])),
                   float(np.mean([f.covered for f in measured.values()])), worst, float(measured[worst].ssim))

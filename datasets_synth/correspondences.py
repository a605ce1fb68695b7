"""Synthetic correspondences under a known homography.

Everything is (x, y) float64 pixels; a "size" is ``(width, height)``.  Score estimates with
:func:`datasets_synth.metrics.grid_distance`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import apply

__all__ = ["CorrespondenceCase", "random_homography", "make_correspondences"]


def _homography_from_corners(src4: np.ndarray, dst4: np.ndarray) -> np.ndarray:
    """Exact homography of 4 point pairs (8×8 linear system, h33 = 1); small and independent
    of the code under test."""
    A = np.zeros((8, 8))
    b = np.zeros(8)
    for k, ((x, y), (u, v)) in enumerate(zip(src4, dst4)):
        A[2 * k] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        A[2 * k + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * k], b[2 * k + 1] = u, v
    return np.append(np.linalg.solve(A, b), 1.0).reshape(3, 3)


def random_homography(rng: np.random.Generator, size=(1000, 1000), jitter: float = 0.15) -> np.ndarray:
    """A well-conditioned homography: the image corners moved by up to ``jitter`` × size,
    plus a random shift of up to half the image."""
    w, h = size
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    moved = corners + rng.uniform(-jitter, jitter, (4, 2)) * [w, h]
    moved += rng.uniform(-0.5, 0.5, 2) * [w, h]
    return _homography_from_corners(corners, moved)


@dataclass(frozen=True)
class CorrespondenceCase:
    """Correspondences with ground truth.

    ``src``, ``dst`` (N, 2); ``inlier`` (N,) bool ground-truth labels; ``H`` the true src→dst map;
    ``scores`` (N,) a noisy quality score, lower for inliers on average (as a Lowe ratio is).
    """

    src: np.ndarray
    dst: np.ndarray
    inlier: np.ndarray
    H: np.ndarray
    scores: np.ndarray
    size: tuple[int, int]


def make_correspondences(
    n: int,
    inlier_ratio: float,
    sigma: float,
    *,
    outliers: str = "uniform",
    seed: int = 0,
    size=(1000, 1000),
    H: np.ndarray | None = None,
) -> CorrespondenceCase:
    """Draw ``n`` correspondences, a share ``inlier_ratio`` of them exact under ``H`` plus
    Gaussian noise ``sigma`` (px) in dst.

    ``outliers="uniform"``: outliers' dst uniform over the image.  ``"structured"``: outliers in
    groups, each consistent with its own random homography (and spatially clustered in src), every
    group smaller than half the inlier set — the coherent false structure of repeated texture.
    """
    rng = np.random.default_rng(seed)
    H = random_homography(rng, size) if H is None else H
    w, h = size
    n_in = int(round(n * inlier_ratio))
    src = rng.uniform(0, 1, (n, 2)) * [w - 1, h - 1]
    dst = apply(H, src) + rng.normal(0, sigma, (n, 2))
    inlier = np.zeros(n, bool)
    inlier[:n_in] = True
    n_out = n - n_in
    if n_out:
        if outliers == "uniform":
            dst[n_in:] = rng.uniform(0, 1, (n_out, 2)) * [w - 1, h - 1]
        elif outliers == "structured":
            group = max(4, min(n_out, max(1, n_in // 2)))
            starts = range(n_in, n, group)
            for s in starts:
                e = min(n, s + group)
                centre = rng.uniform(0.2, 0.8, 2) * [w, h]
                src[s:e] = np.clip(centre + rng.normal(0, 0.12, (e - s, 2)) * [w, h], 0, [w - 1, h - 1])
                Hk = random_homography(rng, size, jitter=0.3)
                dst[s:e] = apply(Hk, src[s:e]) + rng.normal(0, sigma, (e - s, 2))
        else:
            raise ValueError(f"outliers must be 'uniform' or 'structured', got {outliers!r}")
    scores = np.where(inlier, rng.beta(2, 5, n), rng.beta(5, 2, n)) * 0.8 + 0.1
    perm = rng.permutation(n)
    return CorrespondenceCase(src[perm], dst[perm], inlier[perm], H, scores[perm], (w, h))

"""Scoring an estimated map against the truth: the one grid distance that tests, benchmarks and
the synthetic data use.

Homographies are compared by where they send points of the image, never entry by entry.  Sizes
are ``(width, height)``; points are (x, y) pixels with pixel centres at integers.
"""

from __future__ import annotations

import numpy as np

from .depth import true_correspondence

__all__ = ["apply", "grid", "grid_distance", "overlap_distances", "overlap_error", "overlap_summary", "panorama_rays"]


def apply(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points (N, 2) mapped by the (3, 3) homography ``H`` (inf/nan where sent to infinity)."""
    q = np.c_[p, np.ones(len(p))] @ np.asarray(H, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:, :2] / q[:, 2:]


def grid(size, n: int = 10) -> np.ndarray:
    """An n×n grid of points (n², 2) spanning an image of ``size`` (width, height), corners included."""
    w, h = size
    return np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(-1, 2)


def grid_distance(H_est, H_true, size, n: int = 10, *, within=None) -> float:
    """Mean distance (px) between the points of an n×n grid over an image of ``size`` mapped by
    ``H_est`` and by ``H_true``.  ``H_est`` is a (3, 3) homography or a function mapping points
    (N, 2) → (N, 2) (e.g. a camera model's pair map).

    ``within`` (a destination size (width, height)) keeps only the grid points that ``H_true``
    sends inside that image, i.e. the pair's overlap (all points when fewer than 4 land there).
    ``inf`` when ``H_est`` is None or not finite, or a point is sent to infinity.
    """
    if H_est is None or (not callable(H_est) and not np.all(np.isfinite(H_est))):
        return float("inf")
    g = grid(size, n)
    t = apply(H_true, g)
    if within is not None:
        w, h = within
        inside = (t[:, 0] >= 0) & (t[:, 0] <= w - 1) & (t[:, 1] >= 0) & (t[:, 1] <= h - 1)
        if inside.sum() >= 4:
            g, t = g[inside], t[inside]
    d = np.linalg.norm((H_est(g) if callable(H_est) else apply(H_est, g)) - t, axis=1)
    return float(d.mean()) if np.all(np.isfinite(d)) else float("inf")


def overlap_distances(folder, truth: dict, project, members, n: int = 40, pairs=None) -> dict:
    """The true misalignment of a panorama of a :func:`~datasets_synth.render.render_handheld`
    set in the overlaps: for every two views ``a``, ``b`` among ``members`` ({index: file name}),
    the points of an n×n grid over ``a`` that ``b`` also sees (from the depth maps), and the
    distance between where the panorama shows them through ``a`` and through ``b``:
    ``project(index, points)`` gives panorama pixels (e.g. ``Panorama.project``); ``pairs``
    limits it to those index pairs (e.g. the verified ones: the overlaps that are blended).  Returns
    ``{(a, b): distances (K,)}`` (px, where the panorama shows both) for the pairs that share at
    least 20 points."""
    out = {}
    keys = sorted(members)
    size = tuple(truth["size"])
    for x, a in enumerate(keys):
        for b in keys[x + 1:]:
            if pairs is not None and (a, b) not in pairs:
                continue
            p = grid(size, n)
            q = true_correspondence(folder, truth, members[a], members[b], p)
            seen = np.isfinite(q).all(1)
            if seen.sum() < 20:
                continue
            d = np.asarray(project(a, p[seen])) - np.asarray(project(b, q[seen]))
            e = np.hypot(d[:, 0], d[:, 1])
            out[(a, b)] = e[np.isfinite(e)]
    return out


def overlap_error(folder, truth: dict, project, members, n: int = 40, pairs=None) -> dict:
    """``{(a, b): (RMS px, points)}`` of :func:`overlap_distances`."""
    return {k: (float(np.sqrt(np.mean(e ** 2))), int(len(e)))
            for k, e in overlap_distances(folder, truth, project, members, n, pairs).items()}


def overlap_summary(folder, truth: dict, project, members, n: int = 40, pairs=None) -> tuple[float, float]:
    """``(RMS, median)`` px of :func:`overlap_distances` over all its pairs together."""
    e = np.concatenate(list(overlap_distances(folder, truth, project, members, n, pairs).values()) or [np.zeros(0)])
    return (float(np.sqrt(np.mean(e ** 2))), float(np.median(e))) if len(e) else (float("nan"), float("nan"))


def panorama_rays(pano, K: np.ndarray | None = None) -> np.ndarray:
    """(h, w, 3) viewing directions of a panorama's pixels in its reference camera's frame (what
    :func:`datasets_synth.render.true_view` and ``brackets.true_radiance`` render along).  A
    homography panorama's world is its reference image's pixel plane: give that image's true
    ``K`` for it."""
    h, w = pano.image.shape[:2]
    cx, cy = pano.crop[:2] if pano.crop else (0, 0)
    c, r = np.meshgrid(np.arange(w) + cx, np.arange(h) + cy)
    uv = np.asarray(pano.offset) + np.c_[c.ravel(), r.ravel()] / pano.scale
    X = pano.projection.inverse(uv)
    t = pano.alignment.transforms[pano.alignment.reference]
    d = X @ t.R.T if hasattr(t, "R") else X @ np.linalg.inv(K).T
    return d.reshape(h, w, 3)


def panorama_tables(pano) -> dict:
    """Per member image of a stitcher panorama (by its name): the (x, y) positions in that image
    ((h, w) float32 each, −1 where it does not reach) of the panorama's pixels, through the
    panorama's own geometry (any model, local warps included)."""
    from stitcher.compositing.warping import Canvas, remap_tables

    h, w = pano.image.shape[:2]
    cx, cy = (int(v) for v in (pano.crop[:2] if pano.crop else (0, 0)))
    canvas = Canvas(tuple(float(v) for v in pano.offset), cx + w, cy + h, float(pano.scale))
    return {pano.names[k]: remap_tables(pano.alignment.transforms[k], pano.projection, canvas, (cx, cy, cx + w, cy + h))
            for k in pano.alignment.members}

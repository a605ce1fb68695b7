"""The truth of scenes with depth (:func:`~datasets_synth.render.render_handheld`): where each
pixel of one view shows in another, from the views' depth maps and cameras."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["true_correspondence"]


def true_correspondence(folder: str | Path, truth: dict, a: str, b: str, points: np.ndarray) -> np.ndarray:
    """Where pixels ``points`` (N, 2) of view ``a`` of a
    :func:`~datasets_synth.render.render_handheld` set show in view
    ``b`` (N, 2): each pixel's surface point (from ``a``'s depth) projected into ``b``; NaN where
    ``b`` does not see it (outside the frame, behind, occluded, or sky)."""
    folder = Path(folder)
    ta, tb = truth["images"][a], truth["images"][b]
    Ka, Ra, Ca = (np.array(ta[n], float) for n in ("K", "R", "centre"))
    Kb, Rb, Cb = (np.array(tb[n], float) for n in ("K", "R", "centre"))
    da = np.load(folder / ta["depth"])
    db = np.load(folder / tb["depth"])
    p = np.asarray(points, float).reshape(-1, 2)
    ix = np.clip(np.rint(p).astype(int), 0, [da.shape[1] - 1, da.shape[0] - 1])
    t = da[ix[:, 1], ix[:, 0]].astype(float)
    ray = np.c_[p, np.ones(len(p))] @ np.linalg.inv(Ka).T @ Ra  # world directions of a's pixels
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    X = Ca + t[:, None] * ray
    q = (X - Cb) @ Rb.T
    with np.errstate(all="ignore"):
        x = q @ Kb.T
        xb = x[:, :2] / x[:, 2:3]
    h, w = db.shape
    inside = np.isfinite(t) & (q[:, 2] > 0) & (xb[:, 0] >= 0) & (xb[:, 0] <= w - 1) & (xb[:, 1] >= 0) & (xb[:, 1] <= h - 1)
    out = np.full_like(xb, np.nan)
    jb = np.clip(np.rint(np.nan_to_num(xb)).astype(int), 0, [w - 1, h - 1])
    seen = db[jb[:, 1], jb[:, 0]].astype(float)
    dist = np.linalg.norm(X - Cb, axis=1)
    visible = inside & (np.abs(seen - dist) <= 0.02 * dist)  # not hidden behind a nearer surface
    out[visible] = xb[visible]
    return out

"""Putative matching: nearest neighbour with Lowe's ratio test and a mutual check."""

from __future__ import annotations

import numpy as np

from .types import Features, Matches

__all__ = ["putative", "descriptor_distances"]

_CHUNK = 2048  # rows of the distance matrix computed at once (bounds memory at ~CHUNK × Nj × 4 B)


def _as_vectors(desc: np.ndarray, binary: bool) -> np.ndarray:
    """Descriptors as float32 vectors whose squared L2 distance is the matching distance."""
    if binary:
        # Hamming distance of bit strings == squared L2 distance of their 0/1 bit vectors
        return np.unpackbits(np.ascontiguousarray(desc, dtype=np.uint8), axis=1).astype(np.float32)
    return np.asarray(desc, dtype=np.float32)


def descriptor_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances (Na, Nb) between rows of two float32 vector sets (one BLAS product)."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


def putative(fi: Features, fj: Features, *, ratio: float = 0.8, mutual: bool = True) -> Matches:
    """Match features of image i to image j.

    A match ``(a, b)`` is kept when ``d1 / d2 < ratio`` (Lowe; L2 distance for float
    descriptors, Hamming for binary ones) and, with ``mutual``, ``a`` is also the nearest
    neighbour of ``b`` among image i's features.  The ratio is kept as the match score (lower is
    better).

    Returns
    -------
    Matches
        ``pairs`` (M, 2) rows (index in i, index in j), ``scores`` (M,) float64.
    """
    ni, nj = len(fi), len(fj)
    if ni < 2 or nj < 2:
        return Matches(fi.index, fj.index, np.zeros((0, 2), np.int64), np.zeros(0))
    va = _as_vectors(fi.descriptors, fi.binary)
    vb = _as_vectors(fj.descriptors, fj.binary)
    best = np.empty(ni, np.int64)
    d1 = np.empty(ni)
    d2 = np.empty(ni)
    col_best = np.full(nj, np.inf)
    col_arg = np.zeros(nj, np.int64)
    rows = np.arange(_CHUNK)
    for s in range(0, ni, _CHUNK):  # chunks of rows, not a loop over points
        D = descriptor_distances(va[s : s + _CHUNK], vb)
        m = len(D)
        two = np.argpartition(D, 1, axis=1)[:, :2]
        dv = D[rows[:m, None], two]
        swap = dv[:, 1] < dv[:, 0]
        two[swap] = two[swap][:, ::-1]
        dv[swap] = dv[swap][:, ::-1]
        best[s : s + m] = two[:, 0]
        d1[s : s + m] = dv[:, 0]
        d2[s : s + m] = dv[:, 1]
        cmin = D.argmin(0)
        cval = D[cmin, np.arange(nj)]
        upd = cval < col_best
        col_best[upd] = cval[upd]
        col_arg[upd] = cmin[upd] + s
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(np.where(d2 > 0, d1 / d2, np.where(d1 > 0, 1.0, 0.0)))
    keep = r < ratio
    if mutual:
        keep &= col_arg[best] == np.arange(ni)
    a = np.flatnonzero(keep)
    pairs = np.stack([a, best[a]], axis=1)
    return Matches(fi.index, fj.index, pairs, r[a].astype(np.float64))

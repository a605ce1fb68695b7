"""Putative matching: nearest neighbour with Lowe's ratio test and a mutual check."""

from __future__ import annotations

import numpy as np

from .types import Features, Matches

__all__ = ["putative", "guided", "descriptor_distances", "pair_distances"]

#: Distance-matrix entries computed at once: 16 M float32 = 64 MB per block, whatever the counts.
_BLOCK = 16_000_000


def _as_vectors(desc: np.ndarray, binary: bool) -> np.ndarray:
    """Descriptors as float32 vectors whose squared L2 distance is the matching distance."""
    if binary:
        # Hamming distance of bit strings == squared L2 distance of their 0/1 bit vectors
        return np.unpackbits(np.ascontiguousarray(desc, dtype=np.uint8), axis=1).astype(np.float32)
    return np.asarray(desc, dtype=np.float32)


def pair_distances(fi: Features, fj: Features, pairs: np.ndarray) -> np.ndarray:
    """Descriptor distances (K,) of matched keypoint pairs (K, 2): L2, or √Hamming for binary."""
    va = _as_vectors(fi.descriptors[pairs[:, 0]], fi.binary)
    vb = _as_vectors(fj.descriptors[pairs[:, 1]], fj.binary)
    return np.sqrt(((va - vb) ** 2).sum(1))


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
    chunk = max(64, _BLOCK // nj)
    rows = np.arange(chunk)
    for s in range(0, ni, chunk):  # blocks of rows, not a loop over points
        D = descriptor_distances(va[s : s + chunk], vb)
        m = len(D)
        cmin = D.argmin(0)  # column minima first: the row pass below overwrites D
        cval = D[cmin, np.arange(nj)]
        upd = cval < col_best
        col_best[upd] = cval[upd]
        col_arg[upd] = cmin[upd] + s
        # two argmin passes are several times faster than argpartition on long rows
        b1 = D.argmin(1)
        d1[s : s + m] = D[rows[:m], b1]
        D[rows[:m], b1] = np.inf
        d2[s : s + m] = D.min(1)
        best[s : s + m] = b1
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.sqrt(np.where(d2 > 0, d1 / d2, np.where(d1 > 0, 1.0, 0.0)))
    keep = r < ratio
    if mutual:
        keep &= col_arg[best] == np.arange(ni)
    a = np.flatnonzero(keep)
    pairs = np.stack([a, best[a]], axis=1)
    return Matches(fi.index, fj.index, pairs, r[a].astype(np.float64))


def _grouped_best_two(q: np.ndarray, d: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For candidate rows ``(q, d)`` (query index, distance), the best and second-best per query.

    Returns ``best_pos`` (n,) index into the candidate arrays or −1, ``d1`` (n,), ``d2`` (n,)
    (inf when missing), and the number of candidates per query.
    """
    order = np.lexsort((d, q))
    qs = q[order]
    starts = np.flatnonzero(np.r_[True, qs[1:] != qs[:-1]]) if len(qs) else np.zeros(0, np.int64)
    counts = np.diff(np.r_[starts, len(qs)])
    best_pos = np.full(n, -1, np.int64)
    d1 = np.full(n, np.inf)
    d2 = np.full(n, np.inf)
    qq = qs[starts]
    best_pos[qq] = order[starts]
    d1[qq] = d[order[starts]]
    two = counts >= 2
    d2[qq[two]] = d[order[starts[two] + 1]]
    cnt = np.zeros(n, np.int64)
    cnt[qq] = counts
    return best_pos, d1, d2, cnt


def guided(
    fi: Features,
    fj: Features,
    H: np.ndarray,
    *,
    radius: float,
    ratio: float = 0.9,
    max_distance: float = np.inf,
) -> Matches:
    """Guided matching: search each keypoint's partner near its position transferred by ``H``.

    For keypoint ``a`` of image i at ``x_a``, the candidates are the keypoints of image j within
    ``radius`` pixels of ``π(H x_a)``.  The nearest candidate in descriptor space is accepted when
    its descriptor distance is at most ``max_distance`` and, if there is a second candidate, the
    ratio of the two distances is below ``ratio``.  Each keypoint of j keeps only its best partner
    (one-to-one).

    Candidates are found without a dense Ni × Nj matrix: keypoints of j sorted by x, each query
    takes the x-range [px − r, px + r] by binary search, and only those pairs are tested, so the
    cost is proportional to the number of spatial candidates.

    Parameters
    ----------
    H : (3, 3) ndarray
        Maps full-resolution (x, y) of image i to image j.
    radius : float
        Search radius in image j, full-resolution pixels.
    max_distance : float
        Largest accepted descriptor distance (L2 for float descriptors, Hamming for binary).

    Returns
    -------
    Matches
        ``scores`` are the ratios (1 for single candidates; lower is better).
    """
    from .homography import apply_homography

    ni, nj = len(fi), len(fj)
    empty = Matches(fi.index, fj.index, np.zeros((0, 2), np.int64), np.zeros(0))
    if ni == 0 or nj == 0:
        return empty
    proj = apply_homography(H, fi.keypoints)
    ok = np.isfinite(proj).all(1)
    qidx = np.flatnonzero(ok)
    proj = proj[ok]
    order = np.argsort(fj.keypoints[:, 0], kind="stable")
    xs = fj.keypoints[order, 0]
    lo = np.searchsorted(xs, proj[:, 0] - radius, side="left")
    hi = np.searchsorted(xs, proj[:, 0] + radius, side="right")
    cnt = hi - lo
    total = int(cnt.sum())
    if total == 0:
        return empty
    q = np.repeat(np.arange(len(qidx)), cnt)
    offs = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    cand = order[np.repeat(lo, cnt) + offs]
    dxy = fj.keypoints[cand] - proj[q]
    near = (dxy[:, 0] ** 2 + dxy[:, 1] ** 2) <= radius * radius
    q, cand = q[near], cand[near]
    if len(q) == 0:
        return empty
    dist = pair_distances(fi, fj, np.stack([qidx[q], cand], axis=1))
    best_pos, d1, d2, _ = _grouped_best_two(q, dist, len(qidx))
    with np.errstate(divide="ignore", invalid="ignore"):
        rr = np.where(np.isfinite(d2), np.where(d2 > 0, d1 / d2, 1.0), 1.0)
    keep = (best_pos >= 0) & (d1 <= max_distance) & ((rr < ratio) | ~np.isfinite(d2))
    sel = np.flatnonzero(keep)
    if len(sel) == 0:
        return empty
    a = qidx[sel]
    b = cand[best_pos[sel]]
    sc = rr[sel]
    # one-to-one: among the a's that chose the same b, keep the lowest ratio, then distance
    o = np.lexsort((d1[sel], sc, b))
    a, b, sc = a[o], b[o], sc[o]
    first = np.r_[True, b[1:] != b[:-1]]
    a, b, sc = a[first], b[first], sc[first]
    o = np.argsort(a, kind="stable")
    return Matches(fi.index, fj.index, np.stack([a[o], b[o]], axis=1), sc[o].astype(np.float64))

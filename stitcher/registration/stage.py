"""Tiles from a stage: nominal positions, neighbours registered by phase correlation, and tiles
that match nothing placed where the stage put them.

A microscope stage (or a scanner) moves by a grid whose step is known to a few percent: the
tiles of ``--grid ROWSxCOLS --overlap F`` lie at ``(c, r) · (1 − F) · tile size`` in acquisition
order (row by row, column by column, or snake: every other row reversed).  That bounds the
pairs worth registering to the grid's neighbours and tells where their overlap is, which is
what a tile with little texture needs: its features may be too few to verify a pair, but the
overlap's pixels still line up under one shift.

Phase correlation (windowed FFT of the two overlap strips, widened by the stage's error; the
normalised cross-power spectrum's peaks) proposes shifts; each of the strongest peaks, in each
of its wrap-around readings, is checked by the normalised correlation of the pixels the shift
makes overlap, and the best within the stage's error is refined to a fraction of a pixel (a
parabola through that correlation at the shift and its neighbours).  A shift whose overlap correlates at least
:data:`MIN_NCC` becomes a verified pair whose correspondences are a grid of points across the
overlap, as if matched, so the global solve (:mod:`.planar`) weighs it with the feature pairs.
A tile no pair reaches is placed at its stage position, moved by the median offset between the
solved and the nominal positions of the placed tiles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..config import GRID_ORDERS
from ..errors import InputError
from ..types import Features, PairGeometry
from .exclusions import listed
from .features import to_gray8

__all__ = ["GRID_ORDERS", "grid_positions", "neighbours", "correlate", "correlate_neighbours", "place_unmatched",
           "MIN_NCC", "stage_positions", "stage_error", "place_on_stage"]

#: An overlap correlating at least this under the found shift is a verified pair.
MIN_NCC = 0.5
#: Peaks of the cross-power spectrum examined per pair.
PEAKS = 5
#: Points per side of the grid of correspondences a correlated pair contributes.
POINTS = 5
#: Overlap strips narrower than this (pixels) are not correlated.
MIN_STRIP = 8


def grid_positions(n: int, rows: int, cols: int, overlap: float, order: str,
                   shapes: Sequence[tuple[int, ...]]) -> dict[int, tuple[float, float]]:
    """Nominal top-left corners (x, y) of tiles 0 … n − 1 (acquisition order) on a ``rows × cols``
    grid with ``overlap`` (share of a tile's side), stepping by the first tile's size."""
    if order not in GRID_ORDERS:
        raise ValueError(f"unknown grid order {order!r}; use one of {', '.join(GRID_ORDERS)}")
    h, w = shapes[0][:2]
    out = {}
    for k in range(min(n, rows * cols)):
        if order == "column":
            c, r = divmod(k, rows)
        else:
            r, c = divmod(k, cols)
            if order == "snake" and r % 2:
                c = cols - 1 - c
        out[k] = (c * w * (1 - overlap), r * h * (1 - overlap))
    return out


def _overlaps(positions: Mapping[int, tuple[float, float]], shapes):
    """The tiles' keys (sorted) and how far every two nominal frames overlap across and down:
    ``(keys, ox, oy)``, each (n, n) in pixels (negative where they are apart)."""
    keys = sorted(positions)
    x, y = (np.array([positions[k][d] for k in keys], np.float64) for d in (0, 1))
    h, w = (np.array([shapes[k][d] for k in keys], np.float64) for d in (0, 1))
    ox = np.minimum.outer(x + w, x + w) - np.maximum.outer(x, x)
    oy = np.minimum.outer(y + h, y + h) - np.maximum.outer(y, y)
    return keys, ox, oy


def neighbours(positions: Mapping[int, tuple[float, float]], shapes, slack: float) -> list[tuple[int, int]]:
    """Pairs (i < j) whose nominal frames overlap by more than ``slack`` pixels each way."""
    keys, ox, oy = _overlaps(positions, shapes)
    a, b = np.nonzero(np.triu((ox > slack) & (oy > slack), 1))
    return [(keys[p], keys[q]) for p, q in zip(a, b)]


def _side_by_side(positions, shapes) -> list[tuple[int, int]]:
    """The neighbours (i < j, overlapping by more than :data:`MIN_STRIP` each way) that share an
    edge on the grid (their nominal overlap runs along at least half a side), not only a corner:
    a corner's small overlap correlates less surely."""
    keys, ox, oy = _overlaps(positions, shapes)
    h, w = (np.array([shapes[k][d] for k in keys], np.float64) for d in (0, 1))
    edge = (ox >= 0.5 * np.minimum.outer(w, w)) | (oy >= 0.5 * np.minimum.outer(h, h))
    a, b = np.nonzero(np.triu((ox > MIN_STRIP) & (oy > MIN_STRIP) & edge, 1))
    return [(keys[p], keys[q]) for p, q in zip(a, b)]


@dataclass(frozen=True)
class Correlation:
    """A pair's shift found by phase correlation: ``shift`` (dx, dy) = where image j's origin lies
    in image i's pixels, ``ncc`` the overlap's normalised correlation under it."""

    shift: tuple[float, float]
    ncc: float


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    d = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / d) if d > 0 else 0.0


def _overlap(gi: np.ndarray, gj: np.ndarray, dx: int, dy: int):
    """The pixels of i and j that an integer shift (j's origin at (dx, dy) in i) lays over each other."""
    hi, wi = gi.shape
    hj, wj = gj.shape
    x0, y0, x1, y1 = max(0, dx), max(0, dy), min(wi, dx + wj), min(hi, dy + hj)
    if x1 - x0 < MIN_STRIP or y1 - y0 < MIN_STRIP:
        return None
    return gi[y0:y1, x0:x1], gj[y0 - dy:y1 - dy, x0 - dx:x1 - dx]


def correlate(gi: np.ndarray, gj: np.ndarray, expected: tuple[float, float], error: float) -> Correlation | None:
    """The shift of j against i near ``expected`` (within ``error`` pixels each way), from
    float32 grey tiles ``gi`` (hi, wi) and ``gj`` (hj, wj); None when no shift is found."""
    ex, ey = int(round(expected[0])), int(round(expected[1]))
    e = int(np.ceil(error))
    hi, wi = gi.shape
    hj, wj = gj.shape
    # the strips: the expected overlap, widened by the error (clipped to both tiles)
    x0, y0 = max(0, ex - e), max(0, ey - e)
    x1, y1 = min(wi, ex + wj + e), min(hi, ey + hj + e)
    if x1 - x0 < MIN_STRIP or y1 - y0 < MIN_STRIP:
        return None
    a = gi[y0:y1, x0:x1]
    bx0, by0 = x0 - ex, y0 - ey  # the same window in j's pixels, at the expected shift
    bj = np.zeros_like(a)
    sx0, sy0 = max(0, bx0), max(0, by0)
    sx1, sy1 = min(wj, bx0 + a.shape[1]), min(hj, by0 + a.shape[0])
    if sx1 <= sx0 or sy1 <= sy0:
        return None
    bj[sy0 - by0:sy1 - by0, sx0 - bx0:sx1 - bx0] = gj[sy0:sy1, sx0:sx1]
    win = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_32F)
    fa = np.fft.rfft2((a - a.mean()) * win)
    fb = np.fft.rfft2((bj - bj[bj != 0].mean() if (bj != 0).any() else bj) * win)
    cross = fa * np.conj(fb)
    cross /= np.maximum(np.abs(cross), 1e-12)
    surface = np.fft.irfft2(cross, s=a.shape)
    H, W = surface.shape
    flat = np.argsort(surface.ravel())[::-1][:PEAKS]
    best = None
    for idx in flat:
        py, px = divmod(int(idx), W)
        for cy in (py, py - H):
            for cx in (px, px - W):
                if abs(cx) > e or abs(cy) > e:
                    continue
                dx, dy = ex + cx, ey + cy
                ov = _overlap(gi, gj, dx, dy)
                if ov is None:
                    continue
                score = _ncc(*ov)
                if best is None or score > best[0]:
                    best = (score, dx, dy, py, px)
    if best is None:
        return None
    score, dx, dy, py, px = best
    # the phase surface's peaks are coarse on a strip a few pixels thick (its window leaves
    # little of it): climb the overlap's own correlation to its peak, a pixel at a time
    for _ in range(2 * e + 2):
        moves = [(dx + sx, dy + sy) for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                 if abs(dx + sx - ex) <= e and abs(dy + sy - ey) <= e]
        scored = [(_ncc(*ov), x, y) for x, y in moves if (ov := _overlap(gi, gj, x, y)) is not None]
        top = max(scored, default=None)
        if top is None or top[0] <= score:
            break
        score, dx, dy = top
    # a fraction of a pixel: a parabola through the correlation at the best integer shift and
    # its neighbours, each way (the phase surface's own peak is biased by the window), over one
    # fixed part of i — the best shift's overlap less a pixel all round — so every shift compares
    # the same pixels (a 10-pixel strip's own overlap grows and shrinks by a tenth a pixel, and
    # its vertex went up to 1.5 px astray across the strip)
    hi, wi = gi.shape
    hj, wj = gj.shape
    ox0, oy0 = max(0, dx) + 1, max(0, dy) + 1
    ox1, oy1 = min(wi, dx + wj) - 1, min(hi, dy + hj) - 1
    fixed = gi[oy0:oy1, ox0:ox1] if ox1 - ox0 >= MIN_STRIP and oy1 - oy0 >= MIN_STRIP else None

    def at(x, y):
        if fixed is None:
            ov = _overlap(gi, gj, x, y)
            return score if (x, y) == (dx, dy) else (_ncc(*ov) if ov is not None else -1.0)
        return _ncc(fixed, gj[oy0 - y:oy1 - y, ox0 - x:ox1 - x])

    def vertex(m, c, p):
        if min(m, c, p) > 0:  # a Gaussian's peak (a parabola in the logarithm): sharp peaks too
            m, c, p = np.log(m), np.log(c), np.log(p)
        den = m - 2 * c + p
        return 0.0 if den >= -1e-12 else float(np.clip(0.5 * (m - p) / den, -0.5, 0.5))

    centre = at(dx, dy)
    fx = vertex(at(dx - 1, dy), centre, at(dx + 1, dy))
    fy = vertex(at(dx, dy - 1), centre, at(dx, dy + 1))
    return Correlation((dx + fx, dy + fy), score)


def correlate_neighbours(imgs, feats: list[Features], pairs: list[PairGeometry],
                         positions: Mapping[int, tuple[float, float]], error: float
                         ) -> tuple[list[Features], list[PairGeometry], dict]:
    """Phase correlation of every pair of grid neighbours that features left unverified.

    ``imgs`` (with ``.pixels`` and ``.shape``) and ``feats`` by processing index, ``positions``
    the nominal corners by processing index.  Returns the features (a correlated pair's
    correspondences appended as keypoints), the pairs (the correlated ones now verified) and,
    per pair found, its normalised correlation."""
    shapes = {k: imgs[k].shape for k in positions}
    verified = {(p.i, p.j) for p in pairs if p.verified}
    todo = [(i, j) for i, j in _side_by_side(positions, shapes) if (i, j) not in verified]
    if not todo:
        return feats, pairs, {}
    # each tile's grey copy (8-bit, stretched to its own range) is kept only until its last pair
    # is correlated: a 30 x 30 grid of 1024^2 tiles held them all as float32 (3.7 GB)
    uses: dict[int, int] = {}
    for i, j in todo:
        uses[i], uses[j] = uses.get(i, 0) + 1, uses.get(j, 0) + 1
    gray: dict[int, np.ndarray] = {}

    def g(k):
        if k not in gray:
            gray[k] = to_gray8(imgs[k].pixels, stretch=True)
        out = gray[k].astype(np.float32)
        uses[k] -= 1
        if not uses[k]:
            del gray[k]
        return out

    extra: dict[int, list[np.ndarray]] = {}
    count = {k: len(f.keypoints) for k, f in enumerate(feats)}
    found, scores = {}, {}
    for i, j in todo:
        expected = (positions[j][0] - positions[i][0], positions[j][1] - positions[i][1])
        c = correlate(g(i), g(j), expected, error)
        if c is None or c.ncc < MIN_NCC:
            continue
        dx, dy = c.shift
        hi, wi = shapes[i][:2]
        hj, wj = shapes[j][:2]
        x0, y0, x1, y1 = max(0, dx), max(0, dy), min(wi, dx + wj), min(hi, dy + hj)
        gx, gy = np.meshgrid(np.linspace(x0 + 0.1 * (x1 - x0), x1 - 0.1 * (x1 - x0), POINTS),
                             np.linspace(y0 + 0.1 * (y1 - y0), y1 - 0.1 * (y1 - y0), POINTS))
        pi = np.c_[gx.ravel(), gy.ravel()]
        pj = pi - [dx, dy]
        a0 = count[i] + sum(len(v) for v in extra.get(i, []))
        b0 = count[j] + sum(len(v) for v in extra.get(j, []))
        extra.setdefault(i, []).append(pi)
        extra.setdefault(j, []).append(pj)
        n = len(pi)
        H = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy], [0.0, 0.0, 1.0]])  # i's pixels → j's
        found[(i, j)] = PairGeometry(i, j, H, np.c_[a0 + np.arange(n), b0 + np.arange(n)], n, (n,), True,
                                     note=f"phase correlation: overlap NCC {c.ncc:.2f}")
        scores[(i, j)] = c.ncc
    if not found:
        return feats, pairs, {}
    out_feats = list(feats)
    for k, pts in extra.items():
        f = feats[k]
        add = np.concatenate(pts)
        desc = np.zeros((len(add), f.descriptors.shape[1] if f.descriptors.ndim == 2 else 128), f.descriptors.dtype)
        sizes = None if f.sizes is None else np.r_[f.sizes, np.full(len(add), 8.0)]
        out_feats[k] = replace(f, keypoints=np.r_[f.keypoints, add] if len(f.keypoints) else add,
                               descriptors=np.r_[f.descriptors, desc] if len(f.descriptors) else desc, sizes=sizes)
    out_pairs = [found.pop((p.i, p.j), p) for p in pairs]
    out_pairs += list(found.values())
    return out_feats, out_pairs, scores


def place_unmatched(alignment, positions: Mapping[int, tuple[float, float]], n_images: int):
    """``alignment`` (planar maps onto its reference's pixels) with every tile of ``positions``
    it lacks placed at its nominal position, moved by the median offset between the placed tiles'
    solved and nominal positions; and the indices so placed."""
    from ..geometry.transforms import Homography

    ref = alignment.reference
    if ref not in positions:
        return alignment, []
    rx, ry = positions[ref]
    offsets = []
    for m in alignment.members:
        if m in positions:
            H = alignment.transforms[m].linear
            offsets.append((H[0, 2] - (positions[m][0] - rx), H[1, 2] - (positions[m][1] - ry)))
    ox, oy = np.median(np.array(offsets), axis=0) if offsets else (0.0, 0.0)
    missing = [k for k in sorted(positions) if k not in alignment.members and k < n_images]
    if not missing:
        return alignment, []
    transforms = dict(alignment.transforms)
    for k in missing:
        transforms[k] = Homography(np.array([[1.0, 0.0, positions[k][0] - rx + ox],
                                             [0.0, 1.0, positions[k][1] - ry + oy], [0.0, 0.0, 1.0]]))
    members = tuple(sorted(set(alignment.members) | set(missing)))
    return replace(alignment, members=members, transforms=transforms), missing


def stage_positions(imgs, cfg, positions: Mapping | None = None) -> dict | None:
    """The tiles' nominal corners by processing index: ``positions`` by file name, else the
    grid's (``cfg.grid``, in the caller's acquisition order); None with neither."""
    if positions is not None:
        def name(im):
            return Path(im.path).name if im.path is not None else im.name

        missing = [im.label for im in imgs if name(im) not in positions]
        if missing:
            raise InputError(f"the stage positions have no entry for {listed(missing)}; give a position for "
                             "every tile (matched by file name)")
        return {k: tuple(map(float, positions[name(im)])) for k, im in enumerate(imgs)}
    if cfg.grid is None:
        return None
    by_input = {im.input_index if im.input_index is not None else k: k for k, im in enumerate(imgs)}
    first = imgs[by_input[min(by_input)]].shape
    rows, cols = cfg.grid
    nominal = grid_positions(len(imgs), rows, cols, cfg.grid_overlap, cfg.grid_order, [first])
    return {by_input[p]: xy for p, xy in nominal.items() if p in by_input}


def stage_error(imgs, cfg, stage: dict) -> float:
    """How far a tile may lie from its stage position: ``cfg.stage_error``, else half the
    neighbours' typical (median) overlap strip."""
    if cfg.stage_error is not None:
        return float(cfg.stage_error)
    _, ox, oy = _overlaps(stage, {k: im.shape for k, im in enumerate(imgs)})
    near = np.triu((ox > 0) & (oy > 0), 1)
    strips = np.minimum(ox, oy)[near]
    return max(4.0, 0.5 * float(np.median(strips))) if strips.size else 4.0


def place_on_stage(alignments: list, stage: dict, imgs) -> list:
    """The main mosaic with every grid tile it lacks placed at its stage position (said in its
    note); the pieces those tiles formed are no panoramas of their own."""
    main, placed = place_unmatched(alignments[0], stage, len(imgs))
    if not placed:
        return alignments
    names = listed([imgs[k].label for k in placed])
    main = replace(main, note="; ".join(x for x in (main.note, f"{len(placed)} tile(s) placed at their stage position "
                                                                f"(no verified pair reached them): {names}") if x))
    return [main] + [a for a in alignments[1:] if not set(a.members) & set(placed)]

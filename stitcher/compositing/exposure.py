"""Exposure compensation: a gain per image, or per image and colour channel (Brown & Lowe), and
optionally a coarse grid of gains over each image (for vignetting and uneven light), from the
overview.  One gain per image (the default) changes no photo's colours: a gain per channel also
evens out white balance, and so shows a colour no photo shows wherever one photo alone shows a
place (a warm shot made neutral).

Gains: for every pair of images, the mean intensities ``I_ij`` of image i and ``I_ji`` of image j
over their overlap (``N_ij`` pixels) should agree once gained, and every gain should stay near 1:

    minimise  Σ_ij N_ij [ (g_i I_ij − g_j I_ji)² / σ_N² + (1 − g_i)² / σ_g² ]

with σ_N = 10 grey levels of 255 (Brown & Lowe 2007), a small linear least-squares problem per
channel.  Brown & Lowe's σ_g = 0.1 pulls the gains a quarter of the way back to 1 when two shots
differ by 30 % (their steps stay visible); σ_g = 1 only fixes the overall level (the gains
average about 1) and leaves the ratios between images within 1 % of the data's.  Pixels near
black or white in either image are left out of the means: clipping hides their true ratio.  Block gains then do the same on a grid of ``BLOCKS`` × ``BLOCKS`` cells over
each image, on the luminance left after the channel gains, with neighbouring cells tied together
(smoothness) — the field is interpolated bilinearly over the image when rendering.  They are
solved in logarithms (log g_i,a − log g_j,b = log of the means' ratio): the linear form rewards
shrinking every gain towards 0 when its many small cells disagree by noise, which only a strong
prior would hold back.

Clipped highlights: where an image clips a channel white and a neighbour shows the same place
brighter than that clip level (once gained), the clipped pixels take the neighbour's colour
(:func:`_highlights`), so a sky one exposure burns out does not come out a neutral grey band
beside the other's colour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .overview import Overview, meeting

__all__ = ["Gains", "GainCompensator", "NoCompensator", "COMPENSATORS", "solve_gains", "BLOCKS", "highlight_weight",
           "within_white"]

#: Overlap pixels per pair used to fit the vignetting model (a random subset beyond this).
VIGNETTING_SAMPLES = 4000
#: Cells of the block-gain grid along each side of an image.
BLOCKS = 8
SIGMA_N = 10.0 / 255.0
SIGMA_G = 1.0
#: Overview values (0–1) beyond which a pixel counts as clipped.
CLIPPED = (0.02, 0.98)
#: How strongly neighbouring block gains are tied (a difference of this much weighs as one
#: overlap's mismatch of σ_N).
SIGMA_SMOOTH = 0.02


def radius2(x: np.ndarray, y: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Squared distance of source positions from the image centre, 1 at the corners."""
    h, w = shape[:2]
    cx, cy = (w - 1) / 2, (h - 1) / 2
    return ((x - cx) ** 2 + (y - cy) ** 2) / (cx * cx + cy * cy)


@dataclass(frozen=True)
class Gains:
    """Per image: ``channel[k]`` (C,) gains, and ``blocks[k]`` a (BLOCKS, BLOCKS) grid of gains over
    image k's frame (rows top to bottom) or None; ``vignetting`` (a, b) the shared correction
    ``exp(a r² + b r⁴)`` of the lens's fall-off (r = 1 at an image's corners) or None."""

    channel: dict
    blocks: dict
    vignetting: tuple[float, float] | None = None
    highlights: dict = field(default_factory=dict)

    def field(self, k: int, mx: np.ndarray, my: np.ndarray, shape: tuple[int, int]) -> np.ndarray | None:
        """Image k's gain over its frame (vignetting × block gains) at source positions (mx, my)
        (float32, same shape), or None when it has none."""
        out = None
        if self.vignetting is not None:
            a, b = self.vignetting
            r2 = radius2(mx, my, shape)
            out = np.exp((a + b * r2) * r2).astype(np.float32)
        grid = self.blocks.get(k)
        if grid is not None:
            h, w = shape[:2]
            B = grid.shape[0]
            # cell centres at ((i + 0.5) w / B): bilinear between them, constant beyond the outer ones
            gx = (mx * (B / w) - 0.5).astype(np.float32)
            gy = (my * (B / h) - 0.5).astype(np.float32)
            g = cv2.remap(grid.astype(np.float32), gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out = g if out is None else out * g
        return out

    def lift(self, k: int, pixels: np.ndarray, mx: np.ndarray, my: np.ndarray, shape: tuple[int, int],
             white: float) -> np.ndarray | None:
        """Image k's correction of its clipped pixels: ``pixels`` (h, w[, C]) warped from source
        positions (mx, my) (h, w each); (h, w, C) float32 factors, or None when it has none.

        Each channel near white takes the colour a neighbour shows there where one gives
        evidence (:func:`_highlights`, channel by channel: :func:`highlight_weight`); a pixel
        white in every channel where no neighbour gives evidence keeps the photo's
        white (each channel's factor ``1 / g``, at least 1): a gain below 1 would show it grey,
        a colour no photo shows there.  The white fades in over a cell or two of the grid."""
        grid = self.highlights.get(k)
        if grid is None:
            return None
        h, w = shape[:2]
        gh, gw = grid.shape[:2]
        gx = (mx * (gw / w) - 0.5).astype(np.float32)
        gy = (my * (gh / h) - 0.5).astype(np.float32)
        at = cv2.remap(grid, gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        factors, free = at[..., :-1], at[..., -1]
        t = highlight_weight(pixels, white)
        t = t if t.ndim == 3 else t[..., None]
        out = 1.0 + t.max(axis=2, keepdims=True) * (factors - 1.0)  # the whole pixel: its hue with it
        restore = np.maximum(1.0, 1.0 / np.maximum(np.asarray(self.channel[k], np.float32), 1e-6))
        if (restore > 1.0).any():
            whole = (t.min(axis=2) * free)[..., None]  # white in every channel, no neighbour's evidence
            out *= 1.0 + whole * (restore - 1.0)
        return out


#: A pixel of an overlap whose two images disagree by more than this (relative, after the
#: pair's typical ratio) shows different things — a moved object, a misregistered edge — and is
#: left out of the means.
OUTLIER = 0.15

#: Overview pixels an overlap's box is sampled down to (every t-th row and column), which bounds
#: a large set's cost (90 views: 2.3 s with every pixel, 1.5 s).  The gains move with the
#: sample: by up to 0.5 % at this size on halfdome, boat and budapest against every pixel
#: (2 % at 4096).
SAMPLE_PIXELS = 16384

_EMPTY = np.zeros(0, np.float32)


@dataclass(frozen=True)
class _Overlap:
    """The overview pixels two images i < j both show well: their values ``pi``, ``pj`` (M, C)
    and each one's source positions (M,) ``xi, yi``, ``xj, yj``; or, where only the means are
    needed, ``pi`` and ``pj`` (1, C) the means of ``n`` pixels and no positions."""

    i: int
    j: int
    pi: np.ndarray
    pj: np.ndarray
    xi: np.ndarray
    yi: np.ndarray
    xj: np.ndarray
    yj: np.ndarray
    n: int = 0

    @property
    def count(self) -> int:
        return self.n or len(self.pi)


def _overlaps(ov: Overview, positions: bool = True) -> list[_Overlap]:
    """Every pair of overlapping images' shared pixels: away from either image's edge (where
    interpolation blurs), not clipped in either, and not disagreeing beyond :data:`OUTLIER`;
    views of one image across a seam count together.  Without ``positions`` (the plain gains
    need none) the source positions are left empty."""
    keys = sorted(ov.views)
    # each view's usable pixels once, not once per pair it is in
    usable = {id(v): (v.weight > 1.0) & _unclipped(v.pixels) for k in keys for v in ov.views[k]}
    out = []
    for i, j in meeting(ov.views):
        parts = []
        for vi in ov.views[i]:
            for vj in ov.views[j]:
                shared = _shared(vi, vj, SAMPLE_PIXELS)
                if shared is None:
                    continue
                si, sj = shared
                both = usable[id(vi)][si] & usable[id(vj)][sj]
                if not both.any():
                    continue
                if positions:
                    parts.append((vi.pixels[si][both], vj.pixels[sj][both], vi.mx[si][both], vi.my[si][both],
                                  vj.mx[sj][both], vj.my[sj][both]))
                else:
                    parts.append((vi.pixels[si][both], vj.pixels[sj][both]) + (_EMPTY,) * 4)
        if not parts:
            continue
        pi, pj, xi, yi, xj, yj = (np.concatenate(c) for c in zip(*parts))
        li, lj = _luma(pi), _luma(pj)
        ratio = np.median(li / lj)
        keep = np.abs(li - ratio * lj) <= OUTLIER * np.maximum(li, ratio * lj)
        n = int(keep.sum())
        if n >= 16 and positions:
            out.append(_Overlap(i, j, pi[keep], pj[keep], xi[keep], yi[keep], xj[keep], yj[keep]))
        elif n >= 16:  # the means are all the plain gains need (a large set's pixels took 0.3 GB)
            mi, mj = pi[keep].mean(axis=0, keepdims=True), pj[keep].mean(axis=0, keepdims=True)
            out.append(_Overlap(i, j, mi, mj, _EMPTY, _EMPTY, _EMPTY, _EMPTY, n))
    return out


def _shared(vi, vj, sample: int | None = None) -> tuple[tuple, tuple] | None:
    """Slices of two views' arrays over the intersection of their boxes (None when they do not
    meet); with ``sample``, every t-th row and column so that about that many pixels remain."""
    c0, r0 = max(vi.box[0], vj.box[0]), max(vi.box[1], vj.box[1])
    c1, r1 = min(vi.box[2], vj.box[2]), min(vi.box[3], vj.box[3])
    if c0 >= c1 or r0 >= r1:
        return None
    t = max(1, int(np.sqrt((c1 - c0) * (r1 - r0) / sample))) if sample else 1
    si = (slice(r0 - vi.box[1], r1 - vi.box[1], t), slice(c0 - vi.box[0], c1 - vi.box[0], t))
    sj = (slice(r0 - vj.box[1], r1 - vj.box[1], t), slice(c0 - vj.box[0], c1 - vj.box[0], t))
    return si, sj


def _unclipped(p: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels of an overview view (h, w, C) with no channel near black or white."""
    # channel by channel: a reduction over a short last axis is several times slower in NumPy
    lo, hi = p[..., 0].copy(), p[..., 0].copy()
    for c in range(1, p.shape[2]):
        np.minimum(lo, p[..., c], out=lo)
        np.maximum(hi, p[..., c], out=hi)
    return (lo > CLIPPED[0]) & (hi < CLIPPED[1])


def _channel_gains(keys, overlaps: list[_Overlap], channels: int, per_channel: bool = True) -> dict:
    """Brown & Lowe's gains per channel: least squares over every overlap's means (weighted by
    its pixels) with a prior of 1 per pair and image, solved through the normal equations, which
    are assembled pair by pair in one vectorised sum (a dense least-squares problem over a
    thousand images' pairs took 5 s).  Without ``per_channel``, one gain per image from the
    means' luminance, the same for every channel (C values each)."""
    lut = {k: n for n, k in enumerate(keys)}
    n_img = len(keys)
    out = np.ones((n_img, channels))
    if not overlaps:
        return {k: out[lut[k]] for k in keys}
    i = np.array([lut[o.i] for o in overlaps])
    j = np.array([lut[o.j] for o in overlaps])
    n = np.array([o.count for o in overlaps], np.float64)
    mi = np.array([o.pi.mean(axis=0) for o in overlaps], np.float64)  # (P, C)
    mj = np.array([o.pj.mean(axis=0) for o in overlaps], np.float64)
    if not per_channel and channels > 1:  # one gain from the luminance, repeated per channel below
        mi, mj = _luma(mi)[:, None], _luma(mj)[:, None]
    out = np.ones((n_img, mi.shape[1]))
    wd, wp = n / SIGMA_N ** 2, n / SIGMA_G ** 2
    seen = np.zeros(n_img, bool)
    seen[i] = seen[j] = True
    for c in range(mi.shape[1]):
        a, b = mi[:, c], -mj[:, c]
        normal = np.zeros((n_img, n_img))
        np.add.at(normal, (i, i), wd * a * a + wp)
        np.add.at(normal, (j, j), wd * b * b + wp)
        np.add.at(normal, (i, j), wd * a * b)
        np.add.at(normal, (j, i), wd * a * b)
        rhs = np.zeros(n_img)
        np.add.at(rhs, i, wp)
        np.add.at(rhs, j, wp)
        normal[~seen, ~seen] = 1.0  # an image in no overlap keeps the gain of 1
        rhs[~seen] = 1.0
        out[:, c] = np.linalg.solve(normal, rhs)
    if out.shape[1] != channels:
        out = np.repeat(out, channels, axis=1)
    return {k: out[lut[k]] for k in keys}


def _luma(p: np.ndarray) -> np.ndarray:
    return p[..., 0] if p.shape[-1] == 1 else p @ np.array([0.299, 0.587, 0.114], np.float32)


def _block_gains(overlaps: list[_Overlap], keys, channel: dict, shapes) -> dict:
    """The block-gain grids: sums over overlapping overview pixels per (image, cell) pair."""
    B = BLOCKS
    lut = {k: n for n, k in enumerate(keys)}
    nb = B * B
    acc: dict[tuple[int, int], list] = {}
    for o in overlaps:
        i, j = o.i, o.j
        li = _luma(o.pi * channel[i].astype(np.float32))
        lj = _luma(o.pj * channel[j].astype(np.float32))
        hi, wi = shapes[i][:2]
        hj, wj = shapes[j][:2]
        ci = np.clip(o.yi * B / hi, 0, B - 1).astype(int) * B + np.clip(o.xi * B / wi, 0, B - 1).astype(int)
        cj = np.clip(o.yj * B / hj, 0, B - 1).astype(int) * B + np.clip(o.xj * B / wj, 0, B - 1).astype(int)
        pair = ci * nb + cj
        order, at = np.unique(pair, return_inverse=True)
        n = np.bincount(at, minlength=len(order))
        mi = np.bincount(at, weights=li, minlength=len(order))
        mj = np.bincount(at, weights=lj, minlength=len(order))
        acc.setdefault((i, j), []).append((order // nb, order % nb, n, mi, mj))
    # the system, row blocks at once: data terms (g_i,a · mean_i − g_j,b · mean_j) / σ_N per cell
    # pair, priors (g − 1) / σ_g and smoothness (g − g_neighbour) / σ_s per cell
    # the normal equations AᵀA g = Aᵀb, summed row block by row block (each row has one or two terms)
    P = len(keys) * nb
    ata_idx, ata_val, atb_idx, atb_val = [], [], [], []

    def add(cols_by_term, vals_by_term, values):
        m = len(values)
        terms = [(np.broadcast_to(c, (m,)), np.broadcast_to(v, (m,))) for c, v in zip(cols_by_term, vals_by_term)]
        for ca, va in terms:
            atb_idx.append(ca)
            atb_val.append(va * values)
            for cb, vb in terms:
                ata_idx.append(ca.astype(np.int64) * P + cb)
                ata_val.append(va * vb)

    for (i, j), parts in acc.items():
        for ci, cj, n, si, sj in parts:
            keep = (n >= 4) & (si > 0) & (sj > 0)
            if not keep.any():
                continue
            n, ci, cj, si, sj = n[keep], ci[keep], cj[keep], si[keep], sj[keep]
            mi, mj = si / n, sj / n
            # in logs: log g_i,a − log g_j,b = log m_j − log m_i, weighted like σ_N at these means
            w = np.sqrt(n) * (mi + mj) / 2 / SIGMA_N
            add([lut[i] * nb + ci, lut[j] * nb + cj], [w, -w], w * (np.log(mj) - np.log(mi)))
    cells = np.arange(len(keys) * nb)
    add([cells], [np.full(len(cells), 1.0 / SIGMA_G)], np.zeros(len(cells)))
    x = cells % B
    y = (cells // B) % B
    for nxt, ok in ((cells + 1, x + 1 < B), (cells + B, y + 1 < B)):
        a, b = cells[ok], nxt[ok]
        add([a, b], [np.full(len(a), 1.0 / SIGMA_SMOOTH), np.full(len(a), -1.0 / SIGMA_SMOOTH)], np.zeros(len(a)))
    g = np.exp(_solve_normal(np.concatenate(ata_idx), np.concatenate(ata_val), np.concatenate(atb_idx),
                             np.concatenate(atb_val), P))
    return {k: g[lut[k] * nb:(lut[k] + 1) * nb].reshape(B, B) for k in keys}


#: Block-gain systems up to this many unknowns (64 per image: 62 images) are solved dense, without
#: SciPy's import (0.15 s of a small set's start); larger ones sparse.
DENSE_UNKNOWNS = 4000


def _solve_normal(ata_idx: np.ndarray, ata_val: np.ndarray, atb_idx: np.ndarray, atb_val: np.ndarray,
                  P: int) -> np.ndarray:
    """x (P,) of the normal equations AᵀA x = Aᵀb given as summed entries: AᵀA's flat indices
    (row · P + column) with values, Aᵀb's indices with values (the priors make AᵀA definite)."""
    atb = np.bincount(atb_idx, weights=atb_val, minlength=P)
    if P <= DENSE_UNKNOWNS:
        return np.linalg.solve(np.bincount(ata_idx, weights=ata_val, minlength=P * P).reshape(P, P), atb)
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    ata = coo_matrix((ata_val, (ata_idx // P, ata_idx % P)), shape=(P, P)).tocsc()
    return spsolve(ata, atb)


def _vignetting(overlaps: list[_Overlap], keys, shapes) -> tuple[float, float] | None:
    """The shared fall-off correction (a, b): with λ_k each image's log level,

        λ_i + a r_i² + b r_i⁴ + log l_i  =  λ_j + a r_j² + b r_j⁴ + log l_j

    over the overlaps' pixels (luminance l, r from each image's centre), in least squares
    weighted like σ_N, then once more without the pixels it leaves beyond 3 robust σ.  None
    when the overlaps do not constrain it (every pair seen at the same radii)."""
    lut = {k: n for n, k in enumerate(keys)}
    n = len(keys)
    rng = np.random.default_rng(0)
    blocks = []
    for o in overlaps:
        take = np.arange(len(o.pi))
        if len(take) > VIGNETTING_SAMPLES:
            take = rng.choice(len(take), VIGNETTING_SAMPLES, replace=False)
        li, lj = _luma(o.pi[take]).astype(np.float64), _luma(o.pj[take]).astype(np.float64)
        ri = radius2(o.xi[take], o.yi[take], shapes[o.i])
        rj = radius2(o.xj[take], o.yj[take], shapes[o.j])
        A = np.zeros((len(take), n + 2))
        A[:, lut[o.i]], A[:, lut[o.j]] = 1.0, -1.0
        A[:, n], A[:, n + 1] = ri - rj, ri * ri - rj * rj
        w = (li + lj) / 2 / SIGMA_N
        blocks.append((A, np.log(lj) - np.log(li), w))
    if not blocks:
        return None
    A = np.concatenate([b[0] for b in blocks])
    y = np.concatenate([b[1] for b in blocks])
    w = np.concatenate([b[2] for b in blocks])
    if np.ptp(A[:, n]) < 0.05:
        return None
    prior = np.eye(n + 2) * 1e-3  # the levels' common offset (and a, b where unseen) stay put
    keep = np.ones(len(y), bool)
    for _ in range(2):
        Aw = A[keep] * w[keep, None]
        x = np.linalg.lstsq(np.r_[Aw, prior], np.r_[y[keep] * w[keep], np.zeros(n + 2)], rcond=None)[0]
        res = A @ x - y
        keep = np.abs(res) <= 3 * 1.4826 * np.median(np.abs(res[keep])) + 1e-9
    return float(x[n]), float(x[n + 1])


def _corrected(overlaps: list[_Overlap], vignetting, shapes) -> list[_Overlap]:
    """The overlaps' values with the vignetting corrected."""
    if vignetting is None:
        return overlaps
    a, b = vignetting
    out = []
    for o in overlaps:
        ri = radius2(o.xi, o.yi, shapes[o.i])
        rj = radius2(o.xj, o.yj, shapes[o.j])
        ci = np.exp((a + b * ri) * ri).astype(np.float32)[:, None]
        cj = np.exp((a + b * rj) * rj).astype(np.float32)[:, None]
        out.append(_Overlap(o.i, o.j, o.pi * ci, o.pj * cj, o.xi, o.yi, o.xj, o.yj))
    return out


@dataclass(frozen=True)
class GainCompensator:
    """Exposure compensation from the overlaps of an overview: a gain per image, or per image and
    colour channel when ``per_channel`` (Brown & Lowe), fitted after the lens's shared radial fall-off when ``vignetting``, and
    refined by a smooth grid of luminance gains over each image when ``blocks``."""

    name: str = "gain"
    vignetting: bool = False
    blocks: bool = False
    per_channel: bool = False

    def solve(self, ov: Overview, shapes) -> Gains:
        """Gains for every image of the overview (all 1 when it holds fewer than two)."""
        keys = sorted(ov.views)
        if len(keys) < 2:
            return NoCompensator().solve(ov, shapes)
        overlaps = _overlaps(ov, positions=self.vignetting or self.blocks)
        vignetting = _vignetting(overlaps, keys, shapes) if self.vignetting else None
        overlaps = _corrected(overlaps, vignetting, shapes)
        channel = _channel_gains(keys, overlaps, ov.channels, self.per_channel)
        blocks = _block_gains(overlaps, keys, channel, shapes) if self.blocks else {}
        return Gains(channel, blocks, vignetting, _highlights(ov, channel, shapes))


#: Cells of an image's highlight grid along its longer side.
HIGHLIGHT_CELLS = 24
#: The highlight grid is spread from its samples by a Gaussian of this many cells: it smooths
#: the samples of one overlap, and does not carry a neighbour's colour over the part of a photo
#: that no neighbour shows (the palace's sky: a blue spread over a white sky six cells away
#: came out teal and green where no photo shows either).
HIGHLIGHT_SPREAD = 1.5
#: A channel's correction is kept only when this many overview pixels gave it a sample.
HIGHLIGHT_MIN_SAMPLES = 50
#: Samples whose factor falls outside this range (noise allowed below 1) are left out: a
#: neighbour can show a clipped sky brighter than the clip level by as much as the two shots'
#: exposures differ (the palace's backlit shots: 1.7).
HIGHLIGHT_RATIO = (0.97, 4.0)


def _highlights(ov: Overview, channel: dict, shapes) -> dict:
    """Per image that clips white where a neighbour does not: a grid over its frame of per-channel
    factors for its clipped pixels, so that they take the colour the neighbour shows there.

    One gain per channel cannot give back what the sensor clipped: a brighter shot's sky is
    white where the darker one's is pink-grey, and after the gains it stays a neutral grey beside
    the other's colour (the clipped-sky render: 15 grey levels from smooth).  Where image k clips
    an overview pixel and image j shows it unclipped, the factor per channel is
    ``g_j p_j / (g_k p_k)``, smoothed over a cell or two.  The renderer applies each channel's
    factor only where that channel is near white (:func:`highlight_weight`).

    A pixel is evidence only where the neighbour shows it unclipped, at least as bright as the
    clip in every clipped channel and alike in the others (within :data:`OUTLIER`), and only the
    cells with such evidence take the neighbour's colour: carried across a sky no neighbour
    shows, or lifted in a clipped channel where the unclipped ones disagree (the gains do not hold
    there), a blue came out teal, green and violet (the palace).  Elsewhere the photo's own colour
    stands: its white stays white (:meth:`Gains.lift`), its other colours take its gain."""
    out = {}
    keys = sorted(ov.views)
    near: dict[int, list[int]] = {k: [] for k in keys}
    for i, j in meeting(ov.views):
        near[i].append(j)
        near[j].append(i)
    for k in keys:
        h, w = shapes[k][:2]
        gw = HIGHLIGHT_CELLS if w >= h else max(2, round(HIGHLIGHT_CELLS * w / h))
        gh = HIGHLIGHT_CELLS if h > w else max(2, round(HIGHLIGHT_CELLS * h / w))
        num = np.zeros((gh * gw, ov.channels))
        den = np.zeros((gh * gw, ov.channels))
        gk = np.asarray(channel[k], np.float64)
        for vk in ov.views[k]:
            white_k = (vk.pixels >= CLIPPED[1]).any(axis=2) & (vk.weight > 0)
            if not white_k.any():
                continue
            for j in sorted(near[k]):
                gj = np.asarray(channel[j], np.float64)
                for vj in ov.views[j]:
                    shared = _shared(vk, vj)
                    if shared is None:
                        continue
                    sk, sj = shared
                    both = white_k[sk] & _unclipped(vj.pixels[sj]) & (vj.weight[sj] > 1.0)
                    if both.sum() < 4:
                        continue
                    pk, pj = vk.pixels[sk][both].astype(np.float64), vj.pixels[sj][both].astype(np.float64)
                    ratio = (pj * gj) / np.maximum(pk * gk, 1e-3)
                    cx = np.clip(vk.mx[sk][both] * gw / w, 0, gw - 1).astype(int)
                    cy = np.clip(vk.my[sk][both] * gh / h, 0, gh - 1).astype(int)
                    cell = cy * gw + cx
                    # a clipped channel's truth is at least its clipped value: a neighbour showing any
                    # of them darker contradicts the gains or the registration (an edge, parallax, a
                    # reflection), and its pixel is no evidence of the colour the sensor lost; the
                    # channels k did not clip must agree (else the gains do not hold here: a sky's
                    # tone curve), or lifting only the clipped ones shifts the hue (the palace's teal)
                    clip = pk >= CLIPPED[1]
                    bad = (clip & (ratio < HIGHLIGHT_RATIO[0])) | (ratio > HIGHLIGHT_RATIO[1])
                    use = ~bad.any(axis=1)
                    for c in range(ov.channels):
                        den[:, c] += np.bincount(cell[use], minlength=gh * gw)
                        num[:, c] += np.bincount(cell[use], weights=ratio[use, c], minlength=gh * gw)
        # where a neighbour shows the place unclipped and brighter, the neighbour's colour; the
        # last plane: the share of the cell with no such evidence (there the photo keeps its own
        # white, see Gains.lift)
        grid = np.ones((gh, gw, ov.channels + 1), np.float32)
        evidence = np.zeros((gh, gw), np.float32)
        for c in range(ov.channels):
            if den[:, c].sum() < HIGHLIGHT_MIN_SAMPLES:
                continue
            d = cv2.GaussianBlur(den[:, c].reshape(gh, gw).astype(np.float32), (0, 0), HIGHLIGHT_SPREAD,
                                 borderType=cv2.BORDER_REPLICATE)
            n = cv2.GaussianBlur(num[:, c].reshape(gh, gw).astype(np.float32), (0, 0), HIGHLIGHT_SPREAD,
                                 borderType=cv2.BORDER_REPLICATE)
            sampled = den[:, c].reshape(gh, gw) > 0
            grid[..., c] = np.where(sampled, n / np.maximum(d, 1e-12), 1.0)
            evidence = np.maximum(evidence, sampled)
        # smoothed as the factors are, so that the photo's own white fades in over a cell or two:
        # stepping at a cell's edge, a sunlit pavement next to the neighbours' came out a white
        # block (the palace)
        free = (1.0 - evidence).astype(np.float32)
        grid[..., -1] = cv2.GaussianBlur(free, (0, 0), HIGHLIGHT_SPREAD, borderType=cv2.BORDER_REPLICATE)
        clipped = any((vk.pixels >= CLIPPED[1]).all(axis=2).any() for vk in ov.views[k])
        if (grid[..., :-1] != 1.0).any() or (clipped and (gk < 1.0).any()):
            out[k] = grid
    return out


def highlight_weight(pixels: np.ndarray, white: float) -> np.ndarray:
    """How near white each channel of a warped pixel is (the pixels' shape, float32): 0 below 90 %
    of white, 1 from 98 %, smoothly between (a clipped cloud's edge then has no seam of its own).
    :meth:`Gains.lift` corrects a pixel as a whole by its brightest channel's weight: corrected
    channel by channel, a sky that clips green and blue and not red changed its hue."""
    return np.clip((pixels.astype(np.float32) / np.float32(white) - 0.9) / 0.08, 0, 1)


def within_white(pixels: np.ndarray, field: np.ndarray | None, gain, white: float) -> np.ndarray | None:
    """``field`` (h, w) or (h, w, C) (None: 1) scaled down wherever ``pixels`` (h, w[, C]) times
    ``gain`` (per channel) times ``field`` would pass ``white`` in any channel, so that such a
    pixel reaches white in its brightest channel and keeps its photo's hue.

    A gain above 1 on a darker shot of a bright blue sky passes white in green and blue first:
    clipped channel by channel, (140, 190, 240) × 1.34 is a cyan (188, 255, 255) no photo shows
    (the palace's teal sky); scaled as a whole it is the photo's blue, brighter."""
    g = np.asarray(gain, np.float32).reshape(-1)
    bound = float(g.max()) * (1.0 if field is None else float(field.max())) * float(pixels.max())
    if bound <= white:
        return field
    p = pixels.astype(np.float32)
    v = p * g if p.ndim == 3 else p[..., None] * g
    if field is not None:
        v *= field if field.ndim == 3 else field[..., None]
    m = v.max(axis=2)
    over = m > white
    if not over.any():
        return field
    cut = np.where(over, np.float32(white) / np.maximum(m, 1e-12), np.float32(1)).astype(np.float32)
    if field is None:
        return cut
    return field * (cut if field.ndim == 2 else cut[..., None])


@dataclass(frozen=True)
class NoCompensator:
    """No exposure compensation: every gain 1."""

    name: str = "none"

    def solve(self, ov: Overview, shapes) -> Gains:
        return Gains({k: np.ones(ov.channels) for k in sorted(ov.views)}, {})


#: The exposure compensators by their ``exposure`` setting.
COMPENSATORS = {"gain": GainCompensator(), "channels": GainCompensator("channels", per_channel=True),
                "vignetting": GainCompensator("vignetting", vignetting=True),
                "blocks": GainCompensator("blocks", vignetting=True, blocks=True), "none": NoCompensator()}


def solve_gains(ov: Overview, mode: str, shapes) -> Gains:
    """Gains for every image of the overview by the compensator of ``mode`` (:data:`COMPENSATORS`)."""
    if mode not in COMPENSATORS:
        raise ValueError(f"exposure must be one of {', '.join(COMPENSATORS)}, got {mode!r}")
    return COMPENSATORS[mode].solve(ov, shapes)

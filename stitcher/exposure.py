"""Exposure compensation: a gain per image and colour channel (Brown & Lowe), and optionally a
coarse grid of gains over each image (for vignetting and uneven light), from the overview.

Gains: for every pair of images, the mean intensities ``I_ij`` of image i and ``I_ji`` of image j
over their overlap (``N_ij`` pixels) should agree once gained, and every gain should stay near 1:

    minimise  Σ_ij N_ij [ (g_i I_ij − g_j I_ji)² / σ_N² + (1 − g_i)² / σ_g² ]

with σ_N = 10 grey levels of 255 and σ_g = 0.1 (Brown & Lowe 2007), a small linear least-squares
problem per channel.  Block gains then do the same on a grid of ``BLOCKS`` × ``BLOCKS`` cells over
each image, on the luminance left after the channel gains, with neighbouring cells tied together
(smoothness) — the field is interpolated bilinearly over the image when rendering.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .overview import Overview

__all__ = ["Gains", "solve_gains", "EXPOSURE_MODES", "BLOCKS"]

EXPOSURE_MODES = ("gain", "blocks", "none")
#: Cells of the block-gain grid along each side of an image.
BLOCKS = 8
SIGMA_N = 10.0 / 255.0
SIGMA_G = 0.1
#: How strongly neighbouring block gains are tied (a difference of this much weighs as one
#: overlap's mismatch of σ_N).
SIGMA_SMOOTH = 0.02


@dataclass(frozen=True)
class Gains:
    """Per image: ``channel[k]`` (C,) gains, and ``blocks[k]`` a (BLOCKS, BLOCKS) grid of gains over
    image k's frame (rows top to bottom) or None."""

    channel: dict
    blocks: dict

    def field(self, k: int, mx: np.ndarray, my: np.ndarray, shape: tuple[int, int]) -> np.ndarray | None:
        """Image k's block gain at source positions (mx, my) (float32, same shape), or None."""
        grid = self.blocks.get(k)
        if grid is None:
            return None
        h, w = shape[:2]
        B = grid.shape[0]
        # cell centres at ((i + 0.5) w / B): bilinear between them, constant beyond the outer ones
        gx = (mx * (B / w) - 0.5).astype(np.float32)
        gy = (my * (B / h) - 0.5).astype(np.float32)
        return cv2.remap(grid.astype(np.float32), gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _overlaps(ov: Overview):
    """For every pair (i, j) of overlapping images: the overlap's pixel count and each image's
    mean there (C,); views of one image across a seam count together."""
    keys = sorted(ov.views)
    stats = {}
    for a in range(len(keys)):
        for b in range(a + 1, len(keys)):
            i, j = keys[a], keys[b]
            n, si, sj = 0, 0.0, 0.0
            for vi in ov.views[i]:
                for vj in ov.views[j]:
                    c0, r0 = max(vi.box[0], vj.box[0]), max(vi.box[1], vj.box[1])
                    c1, r1 = min(vi.box[2], vj.box[2]), min(vi.box[3], vj.box[3])
                    if c0 >= c1 or r0 >= r1:
                        continue
                    wi = vi.weight[r0 - vi.box[1]: r1 - vi.box[1], c0 - vi.box[0]: c1 - vi.box[0]]
                    wj = vj.weight[r0 - vj.box[1]: r1 - vj.box[1], c0 - vj.box[0]: c1 - vj.box[0]]
                    both = (wi > 1.0) & (wj > 1.0)  # away from the edges, where interpolation blurs
                    m = int(both.sum())
                    if not m:
                        continue
                    pi = vi.pixels[r0 - vi.box[1]: r1 - vi.box[1], c0 - vi.box[0]: c1 - vi.box[0]][both]
                    pj = vj.pixels[r0 - vj.box[1]: r1 - vj.box[1], c0 - vj.box[0]: c1 - vj.box[0]][both]
                    n += m
                    si = si + pi.sum(0)
                    sj = sj + pj.sum(0)
            if n >= 16:
                stats[(i, j)] = (n, np.asarray(si) / n, np.asarray(sj) / n)
    return keys, stats


def _channel_gains(keys, stats, channels: int) -> dict:
    lut = {k: n for n, k in enumerate(keys)}
    out = np.ones((len(keys), channels))
    for c in range(channels):
        rows, rhs = [], []
        for (i, j), (n, mi, mj) in stats.items():
            r = np.zeros(len(keys))
            r[lut[i]], r[lut[j]] = mi[c], -mj[c]
            rows.append(np.sqrt(n) * r / SIGMA_N)
            rhs.append(0.0)
            for k in (i, j):  # the prior, once per pair and image (as Brown & Lowe weigh it)
                p = np.zeros(len(keys))
                p[lut[k]] = 1.0
                rows.append(np.sqrt(n) * p / SIGMA_G)
                rhs.append(np.sqrt(n) / SIGMA_G)
        if rows:
            g, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
            out[:, c] = g
    return {k: out[lut[k]] for k in keys}


def _luma(p: np.ndarray) -> np.ndarray:
    return p[..., 0] if p.shape[-1] == 1 else p @ np.array([0.299, 0.587, 0.114], np.float32)


def _block_gains(ov: Overview, keys, channel: dict, shapes) -> dict:
    """The block-gain grids: sums over overlapping overview pixels per (image, cell) pair."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import lsqr

    B = BLOCKS
    lut = {k: n for n, k in enumerate(keys)}
    nb = B * B
    acc: dict[tuple[int, int], list] = {}
    for a in range(len(keys)):
        for b in range(a + 1, len(keys)):
            i, j = keys[a], keys[b]
            for vi in ov.views[i]:
                for vj in ov.views[j]:
                    c0, r0 = max(vi.box[0], vj.box[0]), max(vi.box[1], vj.box[1])
                    c1, r1 = min(vi.box[2], vj.box[2]), min(vi.box[3], vj.box[3])
                    if c0 >= c1 or r0 >= r1:
                        continue
                    si = (slice(r0 - vi.box[1], r1 - vi.box[1]), slice(c0 - vi.box[0], c1 - vi.box[0]))
                    sj = (slice(r0 - vj.box[1], r1 - vj.box[1]), slice(c0 - vj.box[0], c1 - vj.box[0]))
                    both = (vi.weight[si] > 1.0) & (vj.weight[sj] > 1.0)
                    if not both.any():
                        continue
                    li = _luma(vi.pixels[si][both] * channel[i].astype(np.float32))
                    lj = _luma(vj.pixels[sj][both] * channel[j].astype(np.float32))
                    hi, wi = shapes[i][:2]
                    hj, wj = shapes[j][:2]
                    ci = (np.clip(vi.my[si][both] * B / hi, 0, B - 1).astype(int) * B
                          + np.clip(vi.mx[si][both] * B / wi, 0, B - 1).astype(int))
                    cj = (np.clip(vj.my[sj][both] * B / hj, 0, B - 1).astype(int) * B
                          + np.clip(vj.mx[sj][both] * B / wj, 0, B - 1).astype(int))
                    pair = ci * nb + cj
                    order = np.unique(pair)
                    n = np.bincount(np.searchsorted(order, pair), minlength=len(order))
                    mi = np.bincount(np.searchsorted(order, pair), weights=li, minlength=len(order))
                    mj = np.bincount(np.searchsorted(order, pair), weights=lj, minlength=len(order))
                    acc.setdefault((i, j), []).append((order // nb, order % nb, n, mi, mj))
    # the system, row blocks at once: data terms (g_i,a · mean_i − g_j,b · mean_j) / σ_N per cell
    # pair, priors (g − 1) / σ_g and smoothness (g − g_neighbour) / σ_s per cell
    rows, cols, vals, rhs = [], [], [], []
    r = 0

    def add(cols_by_term, vals_by_term, values):
        nonlocal r
        m = len(values)
        idx = r + np.arange(m)
        for c, v in zip(cols_by_term, vals_by_term):
            rows.append(idx)
            cols.append(np.broadcast_to(c, (m,)))
            vals.append(np.broadcast_to(v, (m,)))
        rhs.append(np.broadcast_to(values, (m,)))
        r += m

    for (i, j), parts in acc.items():
        for ci, cj, n, si, sj in parts:
            keep = n >= 4
            if not keep.any():
                continue
            n, ci, cj, si, sj = n[keep], ci[keep], cj[keep], si[keep], sj[keep]
            w = np.sqrt(n) / SIGMA_N
            add([lut[i] * nb + ci, lut[j] * nb + cj], [w * si / n, -w * sj / n], np.zeros(len(n)))
    cells = np.arange(len(keys) * nb)
    add([cells], [np.full(len(cells), 1.0 / SIGMA_G)], np.full(len(cells), 1.0 / SIGMA_G))
    x = cells % B
    y = (cells // B) % B
    for nxt, ok in ((cells + 1, x + 1 < B), (cells + B, y + 1 < B)):
        a, b = cells[ok], nxt[ok]
        add([a, b], [np.full(len(a), 1.0 / SIGMA_SMOOTH), np.full(len(a), -1.0 / SIGMA_SMOOTH)], np.zeros(len(a)))
    A = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(r, len(keys) * nb)).tocsr()
    g = lsqr(A, np.concatenate(rhs), atol=1e-10, btol=1e-10, iter_lim=5000)[0]
    return {k: g[lut[k] * nb:(lut[k] + 1) * nb].reshape(B, B) for k in keys}


def solve_gains(ov: Overview, mode: str, shapes) -> Gains:
    """Gains for every image of the overview: ``mode`` ``"gain"`` (per channel), ``"blocks"``
    (per channel, then a block grid of luminance gains) or ``"none"`` (all 1)."""
    keys = sorted(ov.views)
    if mode == "none" or len(keys) < 2:
        return Gains({k: np.ones(ov.channels) for k in keys}, {})
    keys, stats = _overlaps(ov)
    channel = _channel_gains(keys, stats, ov.channels)
    blocks = _block_gains(ov, keys, channel, shapes) if mode == "blocks" else {}
    return Gains(channel, blocks)

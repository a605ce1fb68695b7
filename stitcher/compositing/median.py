"""Passers-by removed: where three or more photos cover a place, the panorama shows what most of
them agree on — the median of their exposure-corrected pixels, channel by channel, as
``hugin_stacker --mode median`` does for a stack of aligned shots.  Someone who walks through
stands in a different place in every shot, so at any place most photos show the empty scene and
the median is it.  Where fewer than three photos cover a place there is no majority: the
seams and the blend decide there as always (with two, the whole-object rule of
:mod:`~stitcher.compositing.objects` still shows a moving thing once or not at all).

It runs after a tile's blend, on the tile's own pixels: each photo's warped pixels times its
gains (what the blender is fed), counted only where the photo covers the pixel fully (not at
its feathered edge, not in a removed region of :mod:`~stitcher.compositing.masks`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MAJORITY", "median_over"]

#: Photos that must cover a place for its median to be taken.
MAJORITY = 3


def median_over(parts: list, inner: tuple[int, int, int, int], out: np.ndarray, channels: int, white: float,
                kept: list | None = None) -> None:
    """Overwrite ``out`` ((h, w, ≥ channels) in the output dtype, the canvas box ``inner`` =
    (c0, r0, c1, r1)) with the median of the parts that cover each pixel fully, where
    :data:`MAJORITY` or more do.  ``parts``: (index, box, warped, coverage, gain) as fed to the
    blender (warped (h', w'[, C]) over ``box``, gain per channel or one for grey); ``kept``: per
    part its kept region over its box (or None), where the photo keeps the place instead."""
    c0, r0, c1, r1 = inner
    h, w = r1 - r0, c1 - c0
    layers = []
    claimed = np.zeros((h, w), bool)
    for n, (_, b, warped, cov, g) in enumerate(parts):
        x0, y0, x1, y1 = max(b[0], c0), max(b[1], r0), min(b[2], c1), min(b[3], r1)
        if x0 >= x1 or y0 >= y1:
            continue
        sl = (slice(y0 - b[1], y1 - b[1]), slice(x0 - b[0], x1 - b[0]))
        if kept is not None and kept[n] is not None:
            claimed[y0 - r0:y1 - r0, x0 - c0:x1 - c0] |= kept[n][sl]
        full = cov[sl] >= 1.0
        if not full.any():
            continue
        layer = np.full((h, w, channels), np.nan, np.float32)
        px = np.asarray(warped[sl], np.float32)
        if px.ndim == 2:
            px = px[..., None]
        if px.shape[2] != channels:  # a grey photo in a colour panorama counts in every channel
            px = np.repeat(px, channels, axis=2)
        val = px * np.asarray(g, np.float32).reshape(-1)[:channels]
        dst = layer[y0 - r0:y1 - r0, x0 - c0:x1 - c0]
        dst[full] = val[full]
        layers.append(layer)
    if len(layers) < MAJORITY:
        return
    stack = np.stack(layers)
    count = np.isfinite(stack[..., 0]).sum(axis=0)
    where = (count >= MAJORITY) & ~claimed
    if not where.any():
        return
    med = np.nanmedian(stack[:, where], axis=0)  # (n, C)
    target = out[..., :channels]
    if target.dtype == np.float32:
        target[where] = med
    else:
        target[where] = np.rint(np.clip(med, 0, white)).astype(target.dtype)

"""Masks for compositing: what a photo must show, and what it must never show.

A compositing mask has its photo's size, one byte a pixel: :data:`KEEP` (white) where the photo
is to show that place, :data:`REMOVE` (black) where it must not (a tripod leg, the photographer's
shadow, a passer-by), anything between neutral (the seams decide), as Hugin's and PTGui's
include and exclude masks are.

- A removed region is taken out of its photo before anything is decided: it is transparent
  (alpha 0) from then on, so the exposure gains, the seams and every pixel of the blend are made
  without it, and interpolation never reaches into it.  Where another photo covers the place,
  that photo shows it; where none does, the panorama has a hole there.
- A kept region wins the seam: on the overview the seam labels give it to its photo, and at full
  resolution every pixel it covers (nearest source pixel) is that photo's alone.  Where two
  photos' kept regions meet, the first photo (in processing order) keeps the place.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

__all__ = ["KEEP", "REMOVE", "NEUTRAL", "combine", "split", "without_removed", "keep_in_labels", "keep_at"]

KEEP, REMOVE, NEUTRAL = 255, 0, 128
#: Where a grey value counts as keep (at or above) or remove (at or below).
KEEP_FROM, REMOVE_UP_TO = 192, 63


def combine(keep: np.ndarray | None, remove: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """One compositing mask (h, w) uint8 from a keep and a remove mask (bool, either may be None);
    where both mark a pixel, remove wins."""
    out = np.full(shape, NEUTRAL, np.uint8)
    if keep is not None:
        out[keep] = KEEP
    if remove is not None:
        out[remove] = REMOVE
    return out


def split(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The keep and remove parts (bool, (h, w) each) of a grey compositing mask."""
    return mask >= KEEP_FROM, mask <= REMOVE_UP_TO


def without_removed(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The photo with its removed region transparent: grey or colour gains an alpha channel (0
    there, full elsewhere); an existing alpha channel is cleared there.  The photo is copied only
    when something is removed."""
    _, removed = split(mask)
    if not removed.any():
        return pixels
    pixels = np.asarray(pixels)
    white = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(pixels.dtype, 1.0)
    if pixels.ndim == 3 and pixels.shape[2] in (2, 4):
        out = pixels.copy()
    else:
        colour = pixels if pixels.ndim == 3 else pixels[..., None]
        out = np.concatenate([colour, np.full(colour.shape[:2] + (1,), white, colour.dtype)], axis=2)
    out[..., -1][removed] = 0
    return out


def keep_in_labels(labels: np.ndarray, views: Mapping[int, list], keep: Mapping[int, np.ndarray]) -> np.ndarray:
    """Seam labels (H, W) int32 with every overview pixel a photo's kept region covers (its view's
    source position, nearest pixel) given to that photo; the first photo in ``keep``'s order
    keeps a place two claim.  ``views``: the overview's (index → list of View)."""
    out = labels.copy()
    taken = np.zeros(labels.shape, bool)
    for k in sorted(keep):
        for v in views.get(k, ()):
            c0, r0, c1, r1 = v.box
            kept = keep_at(keep[k], v.mx, v.my) & (v.weight > 0) & ~taken[r0:r1, c0:c1]
            out[r0:r1, c0:c1][kept] = k
            taken[r0:r1, c0:c1] |= kept
    return out


def keep_at(keep: np.ndarray | None, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """(h, w) bool: whether the source positions (mx, my) (float32, full-resolution pixels, −1
    off the photo) fall in the kept region (nearest pixel)."""
    if keep is None:
        return np.zeros(mx.shape, bool)
    k8 = keep.astype(np.uint8)
    return cv2.remap(k8, np.ascontiguousarray(mx, np.float32), np.ascontiguousarray(my, np.float32),
                     cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0


def kept_shares(parts: list, kept: list) -> list:
    """The blender's parts (k, box, warped, share, gain) with every pixel a part keeps (``kept``:
    per part an (h, w) bool over its box, or None) given to it alone: its share 1 there, every
    other part's 0; a place two parts keep goes to the first."""
    if not any(m is not None and m.any() for m in kept):
        return parts
    c0 = min(p[1][0] for p in parts)
    r0 = min(p[1][1] for p in parts)
    c1 = max(p[1][2] for p in parts)
    r1 = max(p[1][3] for p in parts)
    owner = np.full((r1 - r0, c1 - c0), -1, np.int32)
    for n, ((k, b, *_), m) in enumerate(zip(parts, kept)):
        if m is not None:
            sl = owner[b[1] - r0:b[3] - r0, b[0] - c0:b[2] - c0]
            sl[m & (sl < 0)] = n
    out = []
    for n, (k, b, warped, share, g) in enumerate(parts):
        own = owner[b[1] - r0:b[3] - r0, b[0] - c0:b[2] - c0]
        claimed = own >= 0
        if claimed.any():
            share = np.where(claimed, np.where(own == n, np.float32(1), np.float32(0)), share).astype(np.float32)
        out.append((k, b, warped, share, g))
    return out

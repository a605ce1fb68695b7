"""Flat field: the illumination profile that every tile of a stage shares, estimated from the
tiles and divided out.

A microscope's (or a scanner's) tiles are darker towards their corners, by the same profile in
every tile (15–30 % is common).  Gains per tile cannot remove it, and the blend hides it only in
the overlaps: a mosaic of such tiles shows a grid of dark corners.  As BaSiC and ASHLAR's
profile estimation do, the profile is estimated from the tiles themselves: at each pixel the
median over the tiles of that pixel (the specimen changes from tile to tile, the illumination
does not), fitted by a smooth surface (a polynomial of degree 2 in x and y: a profile has no
detail of its own), normalised to a mean of 1, and every tile divided by it.  Where the content
is sparse (point sources, nuclei on a dark background) the median sees the illumination (within
1 % and 6–9 % on the renders); where it fills every tile (a photograph) it does not (19 % off),
so the estimate is asked for, not made by default.  It needs enough tiles for the median to see past the content:
:data:`MIN_TILES`; a profile can also be given as an image file.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

__all__ = ["estimate_flatfield", "apply_flatfield", "flatten", "MIN_TILES"]

#: Tiles the median needs at least.
MIN_TILES = 8
#: Tiles sampled for the estimate at most (evenly over the set).
MAX_TILES = 200
#: The profile is a polynomial of this degree in x and y, fitted to the median (a Gaussian blur
#: of it flattened the corners: a 30 % fall-off came out as 13 %; degree 4 follows what the
#: content leaves in the median into the corners: 29 % off on one tissue render, 9 % at degree 2).
DEGREE = 2
#: The estimate is made at most this many pixels a side (then enlarged).
SIDE = 256


def _gray(p: np.ndarray) -> np.ndarray:
    a = p.astype(np.float32)
    if a.ndim == 3:
        a = a[..., :3].mean(axis=2)
    return a


def estimate_flatfield(tiles: Sequence[np.ndarray]) -> np.ndarray | None:
    """The shared illumination profile (h, w) float32, mean 1, of same-sized ``tiles`` (h, w[, C]);
    None with fewer than :data:`MIN_TILES` tiles or tiles of different sizes."""
    if len(tiles) < MIN_TILES or len({t.shape[:2] for t in tiles}) != 1:
        return None
    h, w = tiles[0].shape[:2]
    s = min(1.0, SIDE / max(h, w))
    size = (max(8, round(w * s)), max(8, round(h * s)))
    pick = np.linspace(0, len(tiles) - 1, min(len(tiles), MAX_TILES)).round().astype(int)
    stack = np.stack([cv2.resize(_gray(tiles[k]), size, interpolation=cv2.INTER_AREA) for k in pick])
    median = np.median(stack, axis=0).astype(np.float64)
    sw, sh = size
    def centres(n):  # pixel centres across the frame, −1 … 1 at its edges, at any resolution
        return (np.arange(n) + 0.5) / n * 2 - 1

    u, v = np.meshgrid(centres(sw), centres(sh))
    terms = [(a, b) for a in range(DEGREE + 1) for b in range(DEGREE + 1 - a)]
    A = np.stack([(u ** a * v ** b).ravel() for a, b in terms], axis=1)
    coef, *_ = np.linalg.lstsq(A, median.ravel(), rcond=None)
    U, V = np.meshgrid(centres(w), centres(h))
    profile = sum(c * U ** a * V ** b for c, (a, b) in zip(coef, terms))
    mean = float(profile.mean())
    if not mean > 0:
        return None
    return np.clip(profile / mean, 0.05, None).astype(np.float32)


def apply_flatfield(pixels: np.ndarray, profile: np.ndarray) -> np.ndarray:
    """``pixels`` (h, w[, C]) divided by ``profile`` (h, w), in their own dtype (integers rounded
    and clipped to their range; an alpha channel kept as it is)."""
    a = pixels.astype(np.float32)
    if a.ndim == 3:
        colour = a[..., :3] / profile[..., None]
        a = np.concatenate([colour, a[..., 3:]], axis=2) if a.shape[2] == 4 else colour
    else:
        a = a / profile
    if pixels.dtype == np.uint8 or pixels.dtype == np.uint16:
        top = np.iinfo(pixels.dtype).max
        return np.clip(np.rint(a), 0, top).astype(pixels.dtype)
    return a.astype(pixels.dtype)


def flatten(imgs, how: str) -> tuple[list, str]:
    """The images divided by their shared illumination profile (``how``: ``auto`` to estimate it
    from them, else an image file of it), and a note saying what was done."""
    if how == "auto":
        profile = estimate_flatfield([im.pixels for im in imgs])
        if profile is None:
            return imgs, (f"no flat field: it needs {MIN_TILES} tiles or more, all of one size" if len(imgs) < MIN_TILES
                          else "no flat field: the tiles differ in size")
        source = f"estimated from {len(imgs)} tiles"
    else:
        from ..io import read_image  # an image file of the profile

        p = read_image(how).pixels.astype(np.float32)
        p = p[..., :3].mean(axis=2) if p.ndim == 3 else p
        sizes = {im.shape for im in imgs}
        if len(sizes) != 1 or p.shape != next(iter(sizes)) or not p.mean() > 0:
            raise InputError(f"flat field {how}: it must be an image of the tiles' size "
                             f"({', '.join(f'{w}x{h}' for h, w in sorted(sizes))}), not {p.shape[1]}x{p.shape[0]}")
        profile = np.clip(p / p.mean(), 0.05, None).astype(np.float32)
        source = f"from {Path(how).name}"
    h, w = profile.shape
    corners = float(np.mean([profile[0, 0], profile[0, -1], profile[-1, 0], profile[-1, -1]]) / profile[h // 2, w // 2])
    flat = [replace(im, pixels=apply_flatfield(im.pixels, profile)) for im in imgs]
    return flat, f"flat field {source} divided out (its corners at {100 * corners:.0f} % of its centre)"

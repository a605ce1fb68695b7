"""Colour consistency: whether a panorama shows colours its photos do not.

A panorama can hold every photo in the right place and still invent colour: exposure
compensation that tints a clipped sky teal, or greys it in blocks, shows a colour no photo shows
there.  Two measures, taken where the panorama is smooth (a colour measured across an edge says
more of the registration than of the colour):

- ``invented``: the share of the panorama's smooth, covered area whose chroma (CIELAB a*, b* of
  the colour brought to one brightness: a gain moves neither) is
  more than :data:`INVENTED_DE` from that of every photo that shows the place, and from every
  blend of two of them (a seam's transition mixes the colours of the photos on either side);
- ``steps``: the share of it where the panorama's chroma changes by more than :data:`STEP_DE`
  per :data:`STEP_PX` pixels of the grid while no photo that shows the place changes there by
  half as much: a colour step at a seam.

Each photo is found in the panorama by its own features (:func:`stitcher.fidelity.find_photo`),
so any stitcher's output is scored alike; the panorama is compared at about
:data:`GRID_PIXELS`.  Lightness is left out: evening out exposures changes it on purpose.
All coordinates are pixels (x, y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .fidelity import PanoramaIndex, find_photo

__all__ = ["ColourConsistency", "colour_consistency", "INVENTED_DE", "STEP_DE"]

#: The panorama is compared at about this many pixels.
GRID_PIXELS = 250_000
#: A chroma difference (CIELAB ΔC*ab) beyond this is another colour (2.3 is just noticeable; a
#: white balance a few percent apart moves a red wall's a* by 2-3).
INVENTED_DE = 10.0
#: A chroma change beyond this over STEP_PX grid pixels is a step.
STEP_DE = 8.0
STEP_PX = 2
#: Smooth: the lightness changes by less than this (L*, 0-100) over STEP_PX grid pixels.
SMOOTH_L = 4.0
#: Colours are compared at this brightness (their largest channel, 0-1).
BRIGHTNESS = 0.8
#: Below this lightness (L*) chroma is noise.
DARK_L = 12.0


@dataclass(frozen=True)
class ColourConsistency:
    """What :func:`colour_consistency` found: ``invented`` and ``steps`` (shares of the smooth
    area compared, 0-1), the share of the panorama's covered grid that was ``compared``, and
    the photos ``found`` of those given."""

    invented: float
    steps: float
    compared: float
    found: int
    photos: int
    #: with ``maps``: (h, w) bool grids of the invented and the stepped cells (the panorama at
    #: the comparison's scale), else None
    invented_map: np.ndarray | None = None
    steps_map: np.ndarray | None = None


def _lab(rgb: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32: the CIELAB lightness L* of RGB pixels (uint8, uint16 or float in 0-1;
    grey is repeated) and the a*, b* of their colour at one brightness (the largest channel at
    :data:`BRIGHTNESS`), so that a gain, which scales a pixel's values, leaves them alone."""
    a = np.asarray(rgb)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    white = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(a.dtype, 1.0)
    a = np.ascontiguousarray(a[..., :3], np.float32) / np.float32(white)
    out = cv2.cvtColor(a, cv2.COLOR_RGB2Lab)
    top = a.max(axis=2, keepdims=True)
    level = cv2.cvtColor(np.ascontiguousarray(a * (np.float32(BRIGHTNESS) / np.maximum(top, 1e-6))), cv2.COLOR_RGB2Lab)
    out[..., 1:] = level[..., 1:]
    return out


def _change(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the largest change of lightness and of chroma to the pixels STEP_PX away
    (right and down, and from the left and above): (h, w) each."""
    d_l = np.zeros(lab.shape[:2], np.float32)
    d_c = np.zeros(lab.shape[:2], np.float32)
    k = STEP_PX
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(k, None), slice(None, -k)
        dl = np.abs(lab[tuple(a)][..., 0] - lab[tuple(b)][..., 0])
        dc = np.hypot(lab[tuple(a)][..., 1] - lab[tuple(b)][..., 1], lab[tuple(a)][..., 2] - lab[tuple(b)][..., 2])
        for target in (tuple(a), tuple(b)):
            np.maximum(d_l[target], dl, out=d_l[target])
            np.maximum(d_c[target], dc, out=d_c[target])
    return d_l, d_c


def _to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (M,) of points ``p`` (M, 2) from the segments ``a``–``b`` (M, 2 each)."""
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
    return np.hypot(*(p - a - t[:, None] * d).T).astype(np.float32)


def colour_consistency(photos: Sequence[np.ndarray], panorama: np.ndarray, mask: np.ndarray | None = None,
                       seed: int = 0, maps: bool = False) -> ColourConsistency:
    """Invented colour and colour steps of ``panorama`` (H, W[, C]) against its ``photos`` (see
    the module's text); ``mask`` (H, W) non-zero where the panorama has content; ``maps``: also
    where (a picture of what was counted)."""
    index = PanoramaIndex(panorama, mask)
    H, W = index.gray.shape
    s = min(1.0, math.sqrt(GRID_PIXELS / (H * W)))
    size = (max(8, round(W * s)), max(8, round(H * s)))
    s = size[0] / W
    lab = _lab(cv2.resize(np.asarray(panorama)[..., :3] if np.asarray(panorama).ndim == 3 else panorama, size,
                          interpolation=cv2.INTER_AREA))
    covered = cv2.resize(index.mask, size, interpolation=cv2.INTER_AREA) >= 250
    d_l, d_c = _change(lab)
    smooth = covered & (d_l < SMOOTH_L) & (lab[..., 0] > DARK_L)
    nearest = np.full(size[::-1], np.inf, np.float32)  # per cell: the least chroma distance to a photo
    photo_change = np.zeros(size[::-1], np.float32)  # per cell: the largest chroma change a photo shows
    seen = np.zeros(size[::-1], bool)
    shown = []  # per photo found: the cells it covers (M,) and its chroma there (M, 2)
    found = 0
    for photo in photos:
        _, to_pano = find_photo(photo, index, seed)
        if to_pano is None:
            continue
        found += 1
        h, w = np.asarray(photo).shape[:2]
        centre = to_pano(np.array([[w / 2, h / 2], [w / 2 + 1, h / 2]], np.float64))
        step = float(np.linalg.norm(centre[1] - centre[0])) * s if np.isfinite(centre).all() else 1.0
        f = min(1.0, 1.5 * step)  # a little finer than the grid: every cell it covers gets a sample
        small = cv2.resize(np.asarray(photo), (max(2, round(w * f)), max(2, round(h * f))), interpolation=cv2.INTER_AREA)
        plab = _lab(small)
        _, p_change = _change(plab)
        gy, gx = np.mgrid[0:small.shape[0], 0:small.shape[1]]
        pts = np.c_[(gx.ravel() + 0.5) / f - 0.5, (gy.ravel() + 0.5) / f - 0.5]
        with np.errstate(all="ignore"):
            q = to_pano(pts) * s
        cx, cy = np.round(q[:, 0]).astype(np.int64, copy=False), np.round(q[:, 1]).astype(np.int64, copy=False)
        ok = np.isfinite(q).all(axis=1) & (cx >= 0) & (cx < size[0]) & (cy >= 0) & (cy < size[1])
        cell = cy[ok] * size[0] + cx[ok]
        np.maximum.at(photo_change.reshape(-1), cell, p_change.reshape(-1)[ok])
        seen.reshape(-1)[cell] = True
        # the photo's mean chroma per cell it covers
        at, inverse = np.unique(cell, return_inverse=True)
        count = np.bincount(inverse)
        ab = np.c_[np.bincount(inverse, plab.reshape(-1, 3)[ok, 1]), np.bincount(inverse, plab.reshape(-1, 3)[ok, 2])]
        shown.append((at, (ab / count[:, None]).astype(np.float32)))
    pano_ab = lab.reshape(-1, 3)[:, 1:]
    for at, ab in shown:  # the nearest colour a photo shows, or a blend of two that do
        np.minimum.at(nearest.reshape(-1), at, np.hypot(*(pano_ab[at] - ab).T))
    for x in range(len(shown)):
        for y in range(x + 1, len(shown)):
            common, ix, iy = np.intersect1d(shown[x][0], shown[y][0], assume_unique=True, return_indices=True)
            if len(common):
                np.minimum.at(nearest.reshape(-1), common,
                              _to_segment(pano_ab[common], shown[x][1][ix], shown[y][1][iy]))
    compared = smooth & seen
    n = int(compared.sum())
    if n == 0:
        return ColourConsistency(math.nan, math.nan, 0.0, found, len(photos))
    inv = compared & (nearest > INVENTED_DE)
    step = compared & (d_c > STEP_DE) & (photo_change < STEP_DE / 2)
    return ColourConsistency(float(inv.sum() / n), float(step.sum() / n), n / max(1, int(covered.sum())), found,
                             len(photos), inv if maps else None, step if maps else None)

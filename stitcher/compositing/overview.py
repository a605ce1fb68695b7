"""The overview: every image warped onto a low-resolution copy of the canvas.

Exposure compensation, seams and the crop rectangle are decided on it, so their cost and memory
do not grow with the output's size.  Each image is first shrunk (area averaging) to about the
overview's resolution, then warped; the overview keeps, per image and within its box, the warped
pixels (float32, values 0–1 in the image's own scale), its coverage weight (the feather weight,
0 outside) and the source position of each overview pixel (for gains that vary over an image).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry.projections import Projection
from ..geometry.transforms import Transform
from .warping import Canvas, image_boxes, premultiply, remap_tables

__all__ = ["View", "Overview", "build_overview", "OVERVIEW_MEGAPIX", "OVERVIEW_TOTAL_MEGAPIX", "meeting"]

#: Pixels of the overview per image (like OpenCV's seam resolution of 0.1 MP an image): enough
#: for gains and seams, small for any number of images.
OVERVIEW_MEGAPIX = 0.1
#: All images' views together hold at most about this many pixels: past 200 images each gets
#: less (a 1000-frame grid 0.02 MP a frame), so the overview, 24 bytes a pixel, stays near
#: 0.5 GB however many images there are; the seams work on 4 MP of it whatever its size.
OVERVIEW_TOTAL_MEGAPIX = 20.0


@dataclass(frozen=True)
class View:
    """One image on the overview: ``pixels`` (h, w, C) float32 in [0, 1], ``weight`` (h, w)
    float32 (0 where the image does not reach), ``mx``, ``my`` (h, w) its source positions in
    full-resolution pixels (−1 outside), all over the box ``(c0, r0, c1, r1)`` of the overview."""

    pixels: np.ndarray
    weight: np.ndarray
    mx: np.ndarray
    my: np.ndarray
    box: tuple[int, int, int, int]


@dataclass(frozen=True)
class Overview:
    """The low-resolution canvas and each image's views on it (an image across a wrapping
    canvas's seam has two); ``factor`` = overview pixels per full canvas pixel."""

    canvas: Canvas
    factor: float
    views: dict  # index → list of View
    channels: int

    def coverage(self) -> np.ndarray:
        """(H, W) bool: where any image reaches."""
        cov = np.zeros((self.canvas.height, self.canvas.width), bool)
        for vs in self.views.values():
            for v in vs:
                c0, r0, c1, r1 = v.box
                cov[r0:r1, c0:c1] |= v.weight > 0
        return cov


def overview_factor(canvas: Canvas, shapes: Mapping[int, tuple[int, int]], native: Mapping[int, float],
                    megapix: float = OVERVIEW_MEGAPIX, total: float = OVERVIEW_TOTAL_MEGAPIX) -> float:
    """Overview pixels per canvas pixel: the images at about ``megapix`` each (their median), or
    less where that would make more than ``total`` megapixels of views, never more than the
    canvas itself."""
    megapix = min(megapix, total / max(1, len(shapes)))
    ratios = []
    for k, shape in shapes.items():
        h, w = shape[:2]
        # s: the image's pixels per canvas pixel; shrunk to megapix, it has s·√(megapix / its
        # pixels) pixels per canvas pixel
        s = native.get(k, canvas.scale) / canvas.scale
        ratios.append(s * min(1.0, np.sqrt(megapix * 1e6 / (h * w))))
    return float(min(1.0, np.median(ratios))) if ratios else 1.0


def build_overview(images: Mapping[int, np.ndarray], transforms: Mapping[int, Transform], projection: Projection,
                   canvas: Canvas, factor: float, white: Mapping[int, float]) -> Overview:
    """Warp every image onto the overview canvas (``factor`` × the canvas's resolution).

    ``white`` gives each image's full-scale value (255 for uint8, …) so that all views share one
    0–1 scale; colour images give 3 channels, grey ones 1 (and a colour overview repeats them).
    """
    ow = max(8, int(round(canvas.width * factor)))
    oh = max(8, int(round(canvas.height * factor)))
    # one factor both ways (a canvas's pixels are square): the width's, which the rounding of
    # the height may leave a fraction of a pixel off
    fx = ow / canvas.width
    small = Canvas(canvas.offset, ow, oh, canvas.scale * fx, canvas.wrap)
    channels = 3 if any(np.asarray(p).ndim == 3 and np.asarray(p).shape[2] >= 3 for p in images.values()) else 1
    views: dict[int, list[View]] = {}
    for k, pixels in images.items():
        pixels = np.asarray(pixels)
        h, w = pixels.shape[:2]
        t = transforms[k]
        valid = None
        if pixels.ndim == 3 and pixels.shape[2] in (2, 4):  # with alpha: premultiplied, divided out below
            pixels, valid = premultiply(pixels)
            valid = valid.astype(np.float32) * np.float32(1 / 255)
        # shrink the source to about the overview's sampling first (area averaging, no aliasing),
        # in its own type: a 10 MP photo is not converted to floats whole
        boxes = image_boxes(t, (h, w), projection, small)
        if not boxes:
            continue
        area = sum((b[2] - b[0]) * (b[3] - b[1]) for b in boxes)
        shrink = min(1.0, np.sqrt(area / (h * w)) * 1.5)
        img = np.ascontiguousarray(pixels)
        if shrink < 1.0:
            sw, sh = max(2, int(round(w * shrink))), max(2, int(round(h * shrink)))
            img = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA)
            if valid is not None:
                valid = cv2.resize(valid, (sw, sh), interpolation=cv2.INTER_AREA)
        img = img.astype(np.float32) * np.float32(1.0 / white[k])
        if img.ndim == 2:
            img = img[..., None]
        if channels == 3 and img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        sy, sx = img.shape[0] / h, img.shape[1] / w
        vs = []
        for box in boxes:
            mx, my = remap_tables(t, projection, small, box)
            # full-resolution source positions → positions in the shrunk image (pixel centres at integers)
            smx = (mx + 0.5) * sx - 0.5
            smy = (my + 0.5) * sy - 0.5
            warped = cv2.remap(img, smx, smy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            if warped.ndim == 2:
                warped = warped[..., None]
            d = np.minimum(np.minimum(mx + 1.0, w - mx), np.minimum(my + 1.0, h - my))
            weight = np.maximum(d, 0.0).astype(np.float32)
            if valid is not None:
                v = cv2.remap(valid, smx, smy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                weight *= v
                warped = warped * np.divide(1.0, v, out=np.zeros_like(v), where=v > 1e-3)[..., None]
            vs.append(View(warped.astype(np.float32), weight, mx, my, box))
        views[k] = vs
    return Overview(small, fx, views, channels)


def meeting(views: Mapping[int, list]) -> list[tuple[int, int]]:
    """The pairs of images (i < j) whose views' boxes meet, from one vectorised test over every
    pair of boxes (a thousand images' million pairs in a fraction of a second, where testing them
    one by one in Python took most of the gains' 40 s)."""
    keys = np.array([k for k in sorted(views) for _ in views[k]], np.int64)
    if len(keys) < 2:
        return []
    b = np.array([v.box for k in sorted(views) for v in views[k]], np.int64).reshape(-1, 4)
    meet = ((np.maximum(b[:, None, 0], b[None, :, 0]) < np.minimum(b[:, None, 2], b[None, :, 2]))
            & (np.maximum(b[:, None, 1], b[None, :, 1]) < np.minimum(b[:, None, 3], b[None, :, 3])))
    a, c = np.nonzero(meet)
    i, j = keys[a], keys[c]
    keep = i < j
    return sorted({(int(x), int(y)) for x, y in zip(i[keep], j[keep])})

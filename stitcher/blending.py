"""Feather blending, streamed by canvas strips: prepare → feed → blend.

``feed`` only registers an image (its pixels are not copied or converted); ``blend`` renders the
canvas in horizontal strips of bounded size.  For each strip, every image that reaches it is
remapped straight from its own pixels (any dtype) and added with its feather weight to a
float32 strip accumulator; the strip is then normalised and written, in the output dtype, into
the output image.  Memory is the output image plus one strip accumulator per thread, whatever
the number of images and however large the canvas (a whole-canvas float32 accumulator is
16 bytes a pixel for colour; the uint8 output is 3).  Strips are independent, so they can be
rendered in parallel, and every pixel still sums its images in feed order: the result does not
depend on the threads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .warping import Canvas, bbox_on_canvas, remap_maps

__all__ = ["FeatherBlender", "feather_weights"]

#: Strip accumulator size bound, pixels (× (channels + 1) float32 each: 16 MB for colour).  Smaller
#: strips were also faster (halfdome render 0.20 → 0.14 s, weir 0.12 → 0.07 s on 2 threads: the
#: per-strip temporaries stay in cache and the two threads share the work more evenly).
_STRIP_PIXELS = 1_000_000
#: cv2.remap handles at most 32767 pixels on a side; wider strips are remapped in pieces.
_TILE_COLS = 8192

_WHITE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def feather_weights(mx: np.ndarray, my: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Distance-to-edge weights at source positions ``(mx, my)`` of an image of ``shape``.

    The weight of source pixel (x, y) is its distance to the image edge counted in pixels, 1 on
    the border row/column, ``min(x + 1, w − x, y + 1, h − y)``; evaluated at the (sub-pixel)
    source position of each canvas pixel it is what bilinear interpolation of that weight image
    would give, 0 half a pixel beyond the border and outside.  Computed from the maps, so no
    weight image is stored or remapped.
    """
    h, w = shape
    d = np.minimum(mx + 1.0, w - mx)
    np.minimum(d, my + 1.0, out=d)
    np.minimum(d, h - my, out=d)
    return np.maximum(d, 0.0, out=d)


@dataclass(frozen=True)
class _Source:
    pixels: np.ndarray  # (h, w) or (h, w, 3) colour, native dtype
    valid: np.ndarray | None  # (h, w) uint8, 255 where the image has content
    scale: np.float32  # native value → output value
    H_canvas: np.ndarray
    box: tuple[int, int, int, int]


class FeatherBlender:
    """Weighted average of the warped images, each weighted by its distance to its own edge.

    Parameters
    ----------
    canvas : Canvas
    channels : {1, 3}
        Output colour channels; grey images in a colour output count as grey in all three.
    dtype : numpy dtype
        Output dtype (uint8, uint16 or float32), with ``white`` its full-scale value.
    alpha : bool
        Append an alpha channel (``white`` where any image covers the pixel, else 0).
    """

    def __init__(self, canvas: Canvas, channels: int, dtype=np.uint8, white: float = 255.0, alpha: bool = False) -> None:
        self.canvas = canvas
        self.channels = channels
        self.dtype = np.dtype(dtype)
        self.white = float(white)
        self.alpha = alpha
        self.sources: list[_Source] = []

    def feed(self, pixels: np.ndarray, H_canvas: np.ndarray) -> None:
        """Add one image (kept by reference, not copied).

        Parameters
        ----------
        pixels : (h, w), (h, w, 3) or (h, w, 4) ndarray, uint8/uint16/float32
            The image; a 4th channel is alpha, and only pixels with alpha > 0 count.  Integer
            images are scaled from their own full scale to the output's.
        H_canvas : (3, 3)
            Maps the image's pixels to canvas pixels.
        """
        pixels = np.asarray(pixels)
        shape = pixels.shape[:2]
        box = bbox_on_canvas(H_canvas, shape, self.canvas)
        if box is None:
            return
        valid = None
        if pixels.ndim == 3 and pixels.shape[2] == 4:
            valid = np.where(pixels[..., 3] > 0, np.uint8(255), np.uint8(0))
            pixels = pixels[..., :3]
        elif pixels.ndim == 3 and pixels.shape[2] == 1:
            pixels = pixels[..., 0]
        if pixels.dtype not in (np.uint8, np.uint16, np.float32):
            pixels = pixels.astype(np.float32)
        if self.channels == 1 and pixels.ndim == 3:  # colour into a grey panorama: its luma
            pixels = cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)
        scale = np.float32(self.white / _WHITE.get(pixels.dtype, self.white))
        self.sources.append(_Source(np.ascontiguousarray(pixels), valid, scale, np.asarray(H_canvas, float), box))

    def strips(self) -> list[tuple[int, int]]:
        """Row ranges ``(r0, r1)`` of the canvas that :meth:`render_strip` renders."""
        rows = max(8, _STRIP_PIXELS // max(self.canvas.width, 1))
        return [(r0, min(self.canvas.height, r0 + rows)) for r0 in range(0, self.canvas.height, rows)]

    def render_strip(self, r0: int, r1: int, out: np.ndarray, mask: np.ndarray) -> None:
        """Blend canvas rows ``r0:r1`` into ``out`` and ``mask`` (disjoint rows: thread-safe)."""
        c = self.channels
        width = self.canvas.width
        acc = np.zeros((r1 - r0, width, c), np.float32)
        wsum = np.zeros((r1 - r0, width), np.float32)
        for src in self.sources:  # feed order, the same for every strip and thread
            c0, b0, c1, b1 = src.box
            t0, t1 = max(r0, b0), min(r1, b1)
            if t0 >= t1:
                continue
            for u0 in range(c0, c1, _TILE_COLS):
                u1 = min(c1, u0 + _TILE_COLS)
                mx, my = remap_maps(src.H_canvas, u0, t0, u1, t1)
                warped = cv2.remap(src.pixels, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                w = feather_weights(mx, my, src.pixels.shape[:2])
                if src.valid is not None:
                    v = cv2.remap(src.valid, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                    w *= v.astype(np.float32) * np.float32(1 / 255)
                ws = w * src.scale
                part = acc[t0 - r0 : t1 - r0, u0:u1]
                if warped.ndim == 2:  # a grey image: the same value in every output channel
                    part += (warped * ws)[..., None]
                else:
                    part += warped * ws[..., None]
                wsum[t0 - r0 : t1 - r0, u0:u1] += w
        covered = wsum > 0
        np.divide(acc, wsum[..., None], out=acc, where=covered[..., None])
        target = out[r0:r1, :, :c]
        if self.dtype == np.float32:
            target[...] = acc
        else:
            np.clip(acc, 0, self.white, out=acc)
            np.rint(acc, out=acc)
            target[...] = acc  # exact: integral values within the dtype's range
        if self.alpha:
            out[r0:r1, :, c] = np.where(covered, self.dtype.type(self.white), 0)
        mask[r0:r1] = covered

    def blend(self, run: Callable | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render the panorama.

        Parameters
        ----------
        run : callable(function, list of (r0, r1)), optional
            Runs ``function(r0, r1)`` for every strip, e.g. on a thread pool (``lambda f, s:
            list(pool.map(lambda rr: f(*rr), s))``) and in any order; default: one by one.

        Returns
        -------
        image : (H, W, channels [+ 1 alpha]) ndarray of the output dtype
        mask : (H, W) bool, where any image covers the canvas
        """
        h, w = self.canvas.height, self.canvas.width
        out = np.zeros((h, w, self.channels + (1 if self.alpha else 0)), self.dtype)
        mask = np.zeros((h, w), bool)

        def one(r0: int, r1: int) -> None:
            self.render_strip(r0, r1, out, mask)

        if run is None:
            for r0, r1 in self.strips():
                one(r0, r1)
        else:
            run(one, self.strips())
        return out, mask

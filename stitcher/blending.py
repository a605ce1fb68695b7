"""Blenders: warped pixels in, one blended region out (prepare → feed → blend).

A blender never warps: it is fed pixels already warped onto the canvas (:func:`stitcher.warping.warp`)
with a weight mask and the canvas position of their top-left pixel, as OpenCV's
``detail::Blender::feed(img, mask, tl)`` is.  It blends one region at a time (a strip or tile of
the canvas, :mod:`stitcher.compositing` streams them), so its memory is that region's
accumulators, whatever the size of the panorama.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FeatherBlender"]


class FeatherBlender:
    """Weighted average of the warped images, each weighted by its feather weight.

    Parameters
    ----------
    channels : {1, 3}
        Colour channels of the output; grey pixels fed into a colour output count in all three.
    dtype : numpy dtype
        Output dtype (uint8, uint16 or float32), with ``white`` its full-scale value.
    alpha : bool
        Append an alpha channel (``white`` where any image covers the pixel, else 0).
    """

    def __init__(self, channels: int, dtype=np.uint8, white: float = 255.0, alpha: bool = False) -> None:
        self.channels = channels
        self.dtype = np.dtype(dtype)
        self.white = float(white)
        self.alpha = alpha
        self.roi: tuple[int, int, int, int] | None = None

    def prepare(self, roi: tuple[int, int, int, int]) -> None:
        """Start a region ``roi`` = (c0, r0, c1, r1) of the canvas (exclusive ends)."""
        c0, r0, c1, r1 = roi
        self.roi = roi
        self.acc = np.zeros((r1 - r0, c1 - c0, self.channels), np.float32)
        self.wsum = np.zeros((r1 - r0, c1 - c0), np.float32)

    def feed(self, pixels: np.ndarray, weight: np.ndarray, tl: tuple[int, int], gain: float = 1.0) -> None:
        """Add warped pixels.

        Parameters
        ----------
        pixels : (h, w) or (h, w, channels) ndarray
            Warped pixels, any dtype; grey into a colour output counts in every channel.
        weight : (h, w) float32 ndarray
            Feather weight, 0 where these pixels show nothing.
        tl : (c, r)
            Canvas position of ``pixels[0, 0]``; the pixels must lie inside the prepared region.
        gain : float
            Multiplies the pixel values (their dtype's scale to the output's, exposure).
        """
        c0, r0 = self.roi[:2]
        x, y = tl[0] - c0, tl[1] - r0
        h, w = weight.shape
        ws = weight * np.float32(gain)
        part = self.acc[y : y + h, x : x + w]
        if pixels.ndim == 2:  # a grey image: the same value in every output channel
            part += (pixels * ws)[..., None]
        else:
            part += pixels * ws[..., None]
        self.wsum[y : y + h, x : x + w] += weight

    def blend(self, out: np.ndarray | None = None, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The blended region in the output dtype, and where any image covered it.

        ``out`` ((h, w, channels [+ 1 alpha]), output dtype) and ``mask`` ((h, w) bool) may be
        given to write into (e.g. views of the whole panorama); else they are allocated.
        """
        c0, r0, c1, r1 = self.roi
        shape = (r1 - r0, c1 - c0)
        if out is None:
            out = np.zeros(shape + (self.channels + (1 if self.alpha else 0),), self.dtype)
        if mask is None:
            mask = np.zeros(shape, bool)
        acc, wsum, c = self.acc, self.wsum, self.channels
        covered = wsum > 0
        np.divide(acc, wsum[..., None], out=acc, where=covered[..., None])
        target = out[..., :c]
        if self.dtype == np.float32:
            target[...] = acc
        else:
            np.clip(acc, 0, self.white, out=acc)
            np.rint(acc, out=acc)
            target[...] = acc  # exact: integral values within the dtype's range
        if self.alpha:
            out[..., c] = np.where(covered, self.dtype.type(self.white), 0)
        mask[...] = covered
        self.acc = self.wsum = None
        return out, mask

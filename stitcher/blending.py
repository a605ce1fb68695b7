"""Feather blending, streamed: prepare → feed one image at a time → blend.

Memory is the canvas accumulators (float32 colour sums + weights) plus one image's tile at a time;
it does not grow with the number of images.
"""

from __future__ import annotations

import cv2
import numpy as np

from .warping import Canvas, bbox_on_canvas, remap_maps

__all__ = ["FeatherBlender", "feather_weights"]

# Canvas tile remapped at once: bounds the per-image temporaries (and stays below cv2.remap's
# 32767-pixel limit on a side).
_TILE_ROWS = 512
_TILE_COLS = 4096


def feather_weights(shape: tuple[int, int]) -> np.ndarray:
    """Distance-to-edge weights (H, W) float32: 1 px at the border, rising to the centre."""
    h, w = shape
    wx = np.minimum(np.arange(1, w + 1), np.arange(w, 0, -1)).astype(np.float32)
    wy = np.minimum(np.arange(1, h + 1), np.arange(h, 0, -1)).astype(np.float32)
    return np.minimum(wy[:, None], wx[None, :])


class FeatherBlender:
    """Weighted average of the warped images, each weighted by its distance to its own edge."""

    def __init__(self, canvas: Canvas, channels: int) -> None:
        self.canvas = canvas
        self.channels = channels
        self.acc = np.zeros((canvas.height, canvas.width, channels), np.float32)
        self.wsum = np.zeros((canvas.height, canvas.width), np.float32)

    def feed(self, pixels: np.ndarray, valid: np.ndarray | None, H_canvas: np.ndarray) -> None:
        """Add one image.

        Parameters
        ----------
        pixels : (h, w, channels) float32
            Image in the output's value range.
        valid : (h, w) bool, optional
            Where the image has content (alpha > 0); None: everywhere.
        H_canvas : (3, 3)
            Maps the image's pixels to canvas pixels.
        """
        shape = pixels.shape[:2]
        box = bbox_on_canvas(H_canvas, shape, self.canvas)
        if box is None:
            return
        weight = feather_weights(shape)
        if valid is not None:
            weight = weight * valid
        c0, r0, c1, r1 = box
        for t0 in range(r0, r1, _TILE_ROWS):
            t1 = min(r1, t0 + _TILE_ROWS)
            for u0 in range(c0, c1, _TILE_COLS):
                u1 = min(c1, u0 + _TILE_COLS)
                mx, my = remap_maps(H_canvas, u0, t0, u1, t1)
                img = cv2.remap(pixels, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                w = cv2.remap(weight, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                if img.ndim == 2:
                    img = img[..., None]
                self.acc[t0:t1, u0:u1] += img * w[..., None]
                self.wsum[t0:t1, u0:u1] += w

    def blend(self) -> tuple[np.ndarray, np.ndarray]:
        """The blended float32 image (H, W, channels) and the coverage mask (H, W) bool.

        Normalises the colour sums in place (uncovered pixels stay 0), so the blender is spent
        afterwards: a second canvas-sized float array would double the peak memory.
        """
        mask = self.wsum > 0
        np.divide(self.acc, self.wsum[..., None], out=self.acc, where=mask[..., None])
        out, self.acc = self.acc, None
        self.wsum = None
        return out, mask

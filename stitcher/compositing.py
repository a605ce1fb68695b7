"""Rendering a panorama, streamed by canvas strips.

For each strip, every image that reaches it is warped from its own pixels (any dtype) onto the
strip (:func:`stitcher.warping.warp`) and fed to a fresh blender (:mod:`stitcher.blending`),
whose result is written into the output image.  Memory is the output image plus one strip's
accumulators per thread, whatever the number of images (a whole-canvas float accumulator is 16
bytes a pixel for colour; the uint8 output is 3).  Strips are independent, so they can be rendered
in parallel, and every pixel sums its images in the same order: threads change no pixel.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .blending import FeatherBlender
from .projections import Projection
from .types import Transform
from .warping import Canvas, image_boxes, warp

__all__ = ["output_format", "render"]

#: Strip accumulator size bound, pixels (× (channels + 1) float32 each: 16 MB for colour).  Smaller
#: strips were also faster (halfdome render 0.20 → 0.14 s, weir 0.12 → 0.07 s on 2 threads: the
#: per-strip temporaries stay in cache and the two threads share the work more evenly).
_STRIP_PIXELS = 1_000_000

_WHITE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def output_format(images: Sequence[np.ndarray]) -> tuple[int, np.dtype, float]:
    """Channels (1 or 3), dtype and white level of a panorama of these images: colour if any
    is, and the deepest of their types (float32 > uint16 > uint8)."""
    colour = any(im.ndim == 3 for im in images)
    dtypes = {im.dtype for im in images}
    channels = 3 if colour else 1
    if np.dtype(np.float32) in dtypes:
        return channels, np.dtype(np.float32), 1.0
    if np.dtype(np.uint16) in dtypes:
        return channels, np.dtype(np.uint16), 65535.0
    return channels, np.dtype(np.uint8), 255.0


@dataclass(frozen=True)
class _Source:
    pixels: np.ndarray  # (h, w) or (h, w, 3) colour, native dtype
    valid: np.ndarray | None  # (h, w) uint8, 255 where the image has content
    gain: np.float32  # native value → output value
    transform: Transform
    boxes: list  # (c0, r0, c1, r1) on the canvas: two for an image across a wrapping canvas's seam


def _source(pixels: np.ndarray, transform: Transform, projection: Projection, canvas: Canvas,
            white: float) -> _Source | None:
    """An image ready to warp (its alpha as validity), or None when it misses the canvas.  Pixels
    are kept by reference, not copied or converted."""
    pixels = np.asarray(pixels)
    boxes = image_boxes(transform, pixels.shape[:2], projection, canvas)
    if not boxes:
        return None
    valid = None
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        valid = np.where(pixels[..., 3] > 0, np.uint8(255), np.uint8(0))
        pixels = pixels[..., :3]
    elif pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[..., 0]
    if pixels.dtype not in (np.uint8, np.uint16, np.float32):
        pixels = pixels.astype(np.float32)
    gain = np.float32(white / _WHITE.get(pixels.dtype, white))
    return _Source(np.ascontiguousarray(pixels), valid, gain, transform, boxes)


def strips(canvas: Canvas) -> list[tuple[int, int]]:
    """Row ranges ``(r0, r1)`` of the canvas rendered one at a time (about 1 MP each)."""
    rows = max(8, _STRIP_PIXELS // max(canvas.width, 1))
    return [(r0, min(canvas.height, r0 + rows)) for r0 in range(0, canvas.height, rows)]


def render(
    images: Mapping[int, np.ndarray],
    transforms: Mapping[int, Transform],
    projection: Projection,
    canvas: Canvas,
    alpha: bool = False,
    run: Callable | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render the panorama of ``images`` (index → pixels) with their ``transforms``.

    Parameters
    ----------
    run : callable(function, list of (r0, r1)), optional
        Runs ``function(r0, r1)`` for every strip, e.g. on a thread pool, in any order;
        default: one by one.

    Returns
    -------
    image : (H, W[, C]) ndarray
        The input bit depth (see :func:`output_format`); grey stays 2-D unless ``alpha``.
    mask : (H, W) bool
        Where any image covers the canvas.
    """
    members = sorted(transforms)
    channels, dtype, white = output_format([images[k] for k in members])
    sources = [s for k in members
               if (s := _source(images[k], transforms[k], projection, canvas, white)) is not None]
    out = np.zeros((canvas.height, canvas.width, channels + (1 if alpha else 0)), dtype)
    mask = np.zeros((canvas.height, canvas.width), bool)

    def strip(r0: int, r1: int) -> None:  # strips cover disjoint rows: threads cannot collide
        blender = FeatherBlender(channels, dtype, white, alpha)
        blender.prepare((0, r0, canvas.width, r1))
        for src in sources:  # the same order for every strip and thread
            for c0, b0, c1, b1 in src.boxes:
                t0, t1 = max(r0, b0), min(r1, b1)
                if t0 >= t1:
                    continue
                warped, weight = warp(src.pixels, src.valid, src.transform, projection, canvas, (c0, t0, c1, t1))
                blender.feed(warped, weight, (c0, t0), src.gain)
        blender.blend(out[r0:r1], mask[r0:r1])

    if run is None:
        for r0, r1 in strips(canvas):
            strip(r0, r1)
    else:
        run(strip, strips(canvas))
    if channels == 1 and not alpha:
        out = out[..., 0]
    return out, mask

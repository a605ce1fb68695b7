"""Warping into a panorama: the canvas, each image's box on it, remap tables, warped pixels.

Coordinates are full-resolution pixels (x, y) with pixel centres at integers.  The canvas is a
window of a projection's coordinates ``uv`` (:mod:`stitcher.geometry.projections`), sampled ``scale``
canvas pixels per unit: canvas pixel (c, r) is ``uv = offset + (c, r) / scale`` (on the plane,
``uv`` are reference-image pixels).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import CanvasTooLargeError
from ..geometry.deformation import Warped
from ..geometry.projections import PER_EDGE, Projection, outline, periodic_extent, turn_coverage
from ..geometry.transforms import Transform, reference_to_raster

__all__ = ["Canvas", "plan_canvas", "image_box", "image_boxes", "remap_tables", "remap_maps", "warp",
           "feather_weights", "premultiply"]

#: cv2.remap handles at most 32767 pixels on a side; wider regions are remapped in pieces.
PIECE_COLS = 8192


@dataclass(frozen=True)
class Canvas:
    """Output raster: ``width`` × ``height`` pixels, pixel (0, 0) at projection point ``offset``,
    ``scale`` pixels per unit of the projection's coordinates.  With ``wrap`` the canvas is
    exactly one turn wide (``width = 2π · scale``) and its last column meets its first."""

    offset: tuple[float, float]
    width: int
    height: int
    scale: float = 1.0
    wrap: bool = False

    @property
    def megapixels(self) -> float:
        return self.width * self.height / 1e6

    def to_canvas(self) -> np.ndarray:
        """(3, 3) map from projection coordinates to canvas pixels (a translation, then the scale)."""
        return reference_to_raster(self.offset, self.scale)


def plan_canvas(
    transforms: Mapping[int, Transform],
    shapes: Mapping[int, tuple[int, int]],
    labels: Mapping[int, str],
    max_megapix: float,
    scale: float,
    projection: Projection,
    setting: float | None = None,
) -> Canvas:
    """The bounding box of every image's outline in the projection, sampled ``scale`` canvas
    pixels per unit (``setting``: the ``--scale`` that gave it, for messages; default ``scale``).

    On a periodic projection (cylindrical, spherical) the box starts where the images leave the
    largest gap around the turn; when they leave none (a full 360° turn) the canvas is exactly one
    turn wide — the scale adjusted so that a whole number of columns makes the turn — and wraps,
    its seam opposite the reference.

    Raises
    ------
    CanvasTooLargeError
        When an image's outline leaves what the projection can show (a plane's horizon), or the
        canvas would exceed ``max_megapix`` — before allocating anything.
    """
    setting = scale if setting is None else setting
    if getattr(projection, "periodic", False):
        return _plan_periodic(transforms, shapes, labels, max_megapix, scale, projection, setting)
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for k, t in transforms.items():
        pts = projection.image_points(t, outline(shapes[k]))
        if not np.isfinite(pts).all():
            raise CanvasTooLargeError(
                f"{labels[k]} lies beyond the horizon of the {projection.name} projection: the images span too "
                "wide a field of view for it; use --projection cylindrical or spherical, or stitch a narrower subset"
                if projection.name != "plane" or getattr(projection, "to_plane", None) is not None else
                f"{labels[k]} lies beyond the horizon of the reference image's plane: the images span "
                "too wide a field of view for a flat (planar) panorama; stitch a narrower subset, or use "
                "a rotating-camera projection (cylindrical/spherical) when available"
            )
        lo = np.minimum(lo, pts.min(0) * scale)
        hi = np.maximum(hi, pts.max(0) * scale)
    # an outline within a thousandth of a pixel of a pixel centre does not open a new column
    # (rounding in a near-identity map would otherwise widen the canvas by one)
    x0, y0 = np.floor(lo + 1e-3)
    x1, y1 = np.ceil(hi - 1e-3)
    width, height = int(x1 - x0) + 1, int(y1 - y0) + 1
    _check_size(width, height, max_megapix, setting, projection)
    return Canvas((float(x0) / scale, float(y0) / scale), width, height, float(scale))


def _check_size(width: int, height: int, max_megapix: float, setting: float, projection: Projection) -> None:
    """Refuse a canvas over ``max_megapix``; ``setting`` is the user's ``--scale``."""
    mp = width * height / 1e6
    if mp > max_megapix:
        what = ("the images span too wide a view for a flat (planar) panorama, or the alignment is wrong"
                if projection.name == "plane" else f"the {projection.name} panorama is that large at this scale")
        fits = setting * np.sqrt(max_megapix / mp) * 0.99  # pixels scale with its square
        step = 10.0 ** (np.floor(np.log10(fits)) - 1)
        fits = np.floor(fits / step) * step  # two significant digits, rounded down so that it fits
        raise CanvasTooLargeError(
            f"the panorama would be {width}x{height} pixels ({mp:.0f} MP), more than the limit of "
            f"{max_megapix:g} MP: {what}; stitch fewer images, or raise --max-canvas-megapix if you have the memory"
            + (f" (or lower --scale to about {fits:.2g}; it is {setting:g})" if setting > 1 else "")
        )


def _plan_periodic(transforms, shapes, labels, max_megapix, scale, projection, setting) -> Canvas:
    ext = {k: periodic_extent(projection, t, shapes[k]) for k, t in transforms.items()}
    for k, e in ext.items():
        if not np.all(np.isfinite(e[:4])):
            raise CanvasTooLargeError(f"{labels[k]} reaches too near the vertical for the {projection.name} projection "
                                      "(it cannot show straight up or down); use --projection spherical")
    turn = 2 * np.pi
    start, gap, full = turn_coverage(list(ext.values()))
    full = full or gap * scale < 1.0  # no gap worth a column: the images go all the way round
    v_lo = min(e[2] for e in ext.values())
    v_hi = max(e[3] for e in ext.values())
    if full:
        width = max(8, int(round(turn * scale)))
        scale = width / turn  # a whole number of columns makes the turn
        ref_u = 0.0  # the straightened world looks ahead (u = 0) where the reference does
        u0 = ref_u - np.pi
    else:
        u0 = start
        x1 = np.ceil((turn - gap) * scale - 1e-3)
        width = int(x1) + 1
    y0 = np.floor(v_lo * scale + 1e-3)
    y1 = np.ceil(v_hi * scale - 1e-3)
    height = int(y1 - y0) + 1
    _check_size(width, height, max_megapix, setting, projection)
    # u0 is a multiple-free angle: keep it in (-π, π] so the report reads naturally
    u0 = (u0 + np.pi) % turn - np.pi
    return Canvas((float(u0), float(y0) / scale), width, height, float(scale), bool(full))


def image_boxes(transform: Transform, shape: tuple[int, int], projection: Projection,
                canvas: Canvas) -> list[tuple[int, int, int, int]]:
    """Pixel boxes ``(c0, r0, c1, r1)`` (exclusive ends) of the warped image on the canvas: one,
    or two for an image across the seam of a canvas that wraps; none when it misses the canvas."""
    if getattr(projection, "periodic", False):
        u_lo, u_hi, v_lo, v_hi, full = periodic_extent(projection, transform, shape)
        if not np.isfinite([u_lo, u_hi, v_lo, v_hi]).all():  # as in image_box: the tables mark what it shows
            return [(0, 0, canvas.width, canvas.height)]
        s = canvas.scale
        r0 = max(int(np.floor((v_lo - canvas.offset[1]) * s)), 0)
        r1 = min(int(np.ceil((v_hi - canvas.offset[1]) * s)) + 1, canvas.height)
        if r0 >= r1:
            return []
        turn = 2 * np.pi
        if full and canvas.wrap:
            return [(0, r0, canvas.width, r1)]
        # bring the interval's start to the canvas's turn
        shift = np.floor((u_lo - canvas.offset[0]) / turn + 1e-9) * turn if canvas.wrap else \
            np.round((u_lo + u_hi) / 2 / turn - (canvas.offset[0] + canvas.width / s / 2) / turn) * turn
        c0 = int(np.floor((u_lo - shift - canvas.offset[0]) * s))
        c1 = int(np.ceil((u_hi - shift - canvas.offset[0]) * s)) + 1
        if not canvas.wrap:
            c0, c1 = max(c0, 0), min(c1, canvas.width)
            return [(c0, r0, c1, r1)] if c0 < c1 else []
        c0 = max(c0, 0)
        if c1 - c0 >= canvas.width:
            return [(0, r0, canvas.width, r1)]
        if c1 <= canvas.width:
            return [(c0, r0, c1, r1)]
        return [(c0, r0, canvas.width, r1), (0, r0, c1 - canvas.width, r1)]
    box = image_box(transform, shape, projection, canvas)
    return [] if box is None else [box]


def image_box(transform: Transform, shape: tuple[int, int], projection: Projection,
              canvas: Canvas) -> tuple[int, int, int, int] | None:
    """Pixel box ``(c0, r0, c1, r1)`` (exclusive ends) of the warped image on a canvas of a
    non-periodic projection, or None when it misses the canvas."""
    H = projection.homography(transform)
    if H is not None:
        pts = _apply(canvas.to_canvas() @ H, outline(shape))
    else:
        uv = projection.image_points(transform, outline(shape, PER_EDGE))
        pts = (uv - np.asarray(canvas.offset)) * canvas.scale
    if not np.isfinite(pts).all():  # part of the image beyond the projection's horizon (a fisheye on a
        return 0, 0, canvas.width, canvas.height  # given canvas): the tables mark what it does not show
    c0, r0 = np.floor(pts.min(0)).astype(int)
    c1, r1 = np.ceil(pts.max(0)).astype(int) + 1
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, canvas.width), min(r1, canvas.height)
    if c0 >= c1 or r0 >= r1:
        return None
    return int(c0), int(r0), int(c1), int(r1)


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.c_[pts, np.ones(len(pts))] @ H.T
    return q[:, :2] / np.where(q[:, 2:] == 0, np.nan, q[:, 2:])


def remap_maps(H_canvas: np.ndarray, c0: int, r0: int, c1: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-mapping tables for ``cv2.remap`` of a homography: source (x, y) of canvas pixels
    [r0:r1, c0:c1] for ``H_canvas`` (source pixels → canvas pixels).

    Returns two float32 arrays of shape (r1 − r0, c1 − c0); pixels that map to infinity get −1
    (outside every image).
    """
    Hi = np.linalg.inv(H_canvas)
    # float32 is ample: cv2.remap itself quantises positions to 1/32 px, and float32 keeps
    # ~1e-3 px at canvas coordinates of 10⁴; it halves the memory traffic of this hot loop.
    cs = np.arange(c0, c1, dtype=np.float32)
    rs = np.arange(r0, r1, dtype=np.float32)[:, None]
    h = Hi.astype(np.float32)
    w = h[2, 0] * cs + (h[2, 1] * rs + h[2, 2])
    behind = w <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(1.0, w, out=w)
        mx = h[0, 0] * cs + (h[0, 1] * rs + h[0, 2])
        mx *= w
        my = h[1, 0] * cs + (h[1, 1] * rs + h[1, 2])
        my *= w
    if behind.any():  # points behind the camera map to no pixel
        mx[behind] = -1.0
        my[behind] = -1.0
    return mx, my


def remap_tables(transform: Transform, projection: Projection, canvas: Canvas,
                 box: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Source (x, y) float32 tables (r1 − r0, c1 − c0) of the canvas pixels in ``box`` = (c0, r0,
    c1, r1) for an image with ``transform``; −1 where a pixel shows no point of it."""
    if isinstance(transform, Warped):  # the global model's tables, then the warp's inverse
        return transform.mesh.inverse_maps(*remap_tables(transform.base, projection, canvas, box))
    c0, r0, c1, r1 = box
    H = projection.homography(transform)
    if H is not None:
        return remap_maps(canvas.to_canvas() @ H, c0, r0, c1, r1)
    us = canvas.offset[0] + np.arange(c0, c1) / canvas.scale
    vs = canvas.offset[1] + np.arange(r0, r1) / canvas.scale
    parts = projection.separable(us, vs) if hasattr(transform, "from_world_sum") else None
    with np.errstate(all="ignore"):
        mx, my = transform.from_world_sum(*parts) if parts is not None else \
            transform.from_world_grid(*projection.grid(us, vs))
        bad = ~(np.isfinite(mx) & np.isfinite(my))
    if bad.any():
        mx[bad] = -1.0
        my[bad] = -1.0
    return mx, my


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


def premultiply(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An RGBA (or grey + alpha) image's colour premultiplied by its alpha, and its alpha as uint8
    0–255 validity: interpolation then never mixes in the colour of transparent pixels, which
    may hold anything; :func:`warp` divides it out again."""
    colour, alpha = pixels[..., :-1], pixels[..., -1]
    white = 65535.0 if pixels.dtype == np.uint16 else 255.0 if pixels.dtype == np.uint8 else 1.0
    if pixels.dtype == np.uint8:
        valid = alpha
    else:
        valid = np.clip(np.rint(alpha.astype(np.float32) * (255.0 / white)), 0, 255).astype(np.uint8)
    a = alpha.astype(np.float32) * np.float32(1.0 / white)
    if colour.shape[2] == 1:
        colour = colour[..., 0]
    else:
        a = a[..., None]
    out = colour * a
    if colour.dtype != np.float32:
        out = np.rint(out).astype(colour.dtype)
    return np.ascontiguousarray(out), np.ascontiguousarray(valid)


def warp(pixels: np.ndarray, valid: np.ndarray | None, transform: Transform, projection: Projection,
         canvas: Canvas, box: tuple[int, int, int, int], return_maps: bool = False,
         shape: tuple[int, int] | None = None, piece_cols: int = PIECE_COLS):
    """An image's pixels warped onto the canvas region ``box`` = (c0, r0, c1, r1), with a weight.

    Parameters
    ----------
    pixels : (h, w) or (h, w, 3) ndarray
        Source pixels, any dtype cv2.remap takes (bilinear, 0 outside).
    valid : (h, w) uint8 ndarray or None
        The image's alpha (255 where it has content), or None for all of it; then ``pixels``
        are premultiplied by it (:func:`premultiply`).
    shape : (h, w), optional
        The full-resolution image's size when ``pixels`` (and ``valid``) are a shrunk copy of it
        (low-pass filtered for a coarse panorama); the transform maps full-resolution pixels.
    piece_cols : int
        Columns remapped at once (cv2.remap takes maps of at most 32767 columns).

    Returns
    -------
    warped : (r1 − r0, c1 − c0[, 3]) ndarray, the source dtype (float32 with ``valid``: the
        colour divided by the warped alpha again)
    weight : (r1 − r0, c1 − c0) float32
        Its feather weight (:func:`feather_weights`, times the interpolated validity): 0 where
        the image does not reach, so it is also its mask.
    mx, my : (r1 − r0, c1 − c0) float32
        With ``return_maps``: each canvas pixel's source position.
    """
    c0, r0, c1, r1 = box
    full = pixels.shape[:2] if shape is None else tuple(shape[:2])
    sx, sy = pixels.shape[1] / full[1], pixels.shape[0] / full[0]
    out_shape = (r1 - r0, c1 - c0)
    warped = np.empty(out_shape + pixels.shape[2:], pixels.dtype if valid is None else np.float32)
    weight = np.empty(out_shape, np.float32)
    maps = (np.empty(out_shape, np.float32), np.empty(out_shape, np.float32)) if return_maps else None
    for u0 in range(c0, c1, piece_cols):
        u1 = min(c1, u0 + piece_cols)
        mx, my = remap_tables(transform, projection, canvas, (u0, r0, u1, r1))
        part = slice(u0 - c0, u1 - c0)
        if (sx, sy) == (1.0, 1.0):
            qx, qy = mx, my
        else:  # full-resolution positions → the shrunk copy's (pixel centres at integers)
            qx = mx * np.float32(sx) + np.float32((sx - 1) / 2)
            qy = my * np.float32(sy) + np.float32((sy - 1) / 2)
        p = cv2.remap(pixels, qx, qy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        w = feather_weights(mx, my, full)
        if valid is not None:
            v = cv2.remap(valid, qx, qy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            v = v.astype(np.float32) * np.float32(1 / 255)
            w *= v
            inv = np.divide(1.0, v, out=np.zeros_like(v), where=v > 0)
            p = p * (inv[..., None] if p.ndim == 3 else inv)  # un-premultiply
        warped[:, part] = p
        weight[:, part] = w
        if maps is not None:
            maps[0][:, part] = mx
            maps[1][:, part] = my
    return (warped, weight, *maps) if maps is not None else (warped, weight)

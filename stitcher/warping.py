"""Projection onto the reference plane: canvas from warped outlines, and remap maps.

Coordinates are full-resolution pixels (x, y) with pixel centres at integers.  The canvas is a
window of the reference image's pixel plane, sampled ``scale`` canvas pixels per reference pixel:
canvas pixel (c, r) is reference point ``(offset_x + c / scale, offset_y + r / scale)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import CanvasTooLargeError
from .types import reference_to_raster

__all__ = ["Canvas", "outline", "plan_canvas", "bbox_on_canvas", "remap_maps", "native_scale"]


@dataclass(frozen=True)
class Canvas:
    """Output raster: ``width`` × ``height`` pixels, pixel (0, 0) at reference point ``offset``,
    ``scale`` pixels per reference pixel."""

    offset: tuple[float, float]
    width: int
    height: int
    scale: float = 1.0

    @property
    def megapixels(self) -> float:
        return self.width * self.height / 1e6

    def to_canvas(self) -> np.ndarray:
        """(3, 3) map from reference pixels to canvas pixels (a translation, then the scale)."""
        return reference_to_raster(self.offset, self.scale)


def outline(shape: tuple[int, int], per_edge: int = 16) -> np.ndarray:
    """Points (4·per_edge, 2) along the border of an image of ``shape`` (h, w), clockwise."""
    h, w = shape
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    top = np.c_[t * (w - 1), np.zeros_like(t)]
    right = np.c_[np.full_like(t, w - 1), t * (h - 1)]
    bottom = np.c_[(1 - t) * (w - 1), np.full_like(t, h - 1)]
    left = np.c_[np.zeros_like(t), (1 - t) * (h - 1)]
    return np.concatenate([top, right, bottom, left])


def _project(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = np.c_[pts, np.ones(len(pts))] @ H.T
    return q[:, :2] / np.where(q[:, 2:] == 0, np.nan, q[:, 2:]), q[:, 2]


def _magnification(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous depth ``w`` and local area magnification ``det H / w³`` of ``H`` at the
    points ``pts`` (N, 2); both (N,)."""
    w = H[2, 0] * pts[:, 0] + H[2, 1] * pts[:, 1] + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return w, np.linalg.det(H) / w**3


def plane_stretch(H: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest local area magnification of an image mapped onto the reference plane by ``H``.

    Evaluated along the image's outline (the extremes of a projective map over a convex region lie
    on its border): ``det H / w³``.  ``inf`` when part of the image lies beyond the plane's horizon
    or is mirrored (a negative magnification).
    """
    w, mag = _magnification(H, outline(shape))
    if np.any(w <= 0):
        return float("inf")
    return float(mag.max()) if np.all(mag > 0) else float("inf")


def fit_on_plane(
    homographies: dict[int, np.ndarray], shapes: dict[int, tuple[int, int]], max_stretch: float
) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """Split a panorama's images into those a flat panorama can hold and those it cannot.

    A rotating camera's view at angle θ from the reference is magnified about 1/cos³θ on the
    reference plane and crosses its horizon at 90°; views magnified more than ``max_stretch``
    (30 ≈ 72°) would be mostly interpolated blur and make the canvas explode.

    Returns ``(kept homographies, {dropped index: stretch})``.
    """
    kept, dropped = {}, {}
    for k, H in homographies.items():
        st = plane_stretch(H, shapes[k])
        if st <= max_stretch:
            kept[k] = H
        else:
            dropped[k] = st
    return kept, dropped


def plan_canvas(
    homographies: dict[int, np.ndarray],
    shapes: dict[int, tuple[int, int]],
    labels: dict[int, str],
    max_megapix: float,
    scale: float = 1.0,
) -> Canvas:
    """Bounding box of every member's warped outline on the reference plane, sampled ``scale``
    canvas pixels per reference pixel.

    Raises
    ------
    CanvasTooLargeError
        When an image's outline crosses the reference plane's horizon (the set spans more than a
        plane can hold), or the canvas would exceed ``max_megapix`` — before allocating anything.
    """
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for k, H in homographies.items():
        pts, w = _project(H, outline(shapes[k]))
        if np.any(w <= 0) or not np.isfinite(pts).all():
            raise CanvasTooLargeError(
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
    mp = width * height / 1e6
    if mp > max_megapix:
        raise CanvasTooLargeError(
            f"the panorama would be {width}x{height} pixels ({mp:.0f} MP), more than the limit of "
            f"{max_megapix:g} MP: the images span too wide a view for a flat (planar) panorama, or the "
            "alignment is wrong; stitch fewer images, or raise --max-canvas-megapix if you have the memory"
            + (f" (or lower --scale, now {scale:g})" if scale > 1 else "")
        )
    return Canvas((float(x0) / scale, float(y0) / scale), width, height, float(scale))


def native_scale(H: np.ndarray, shape: tuple[int, int]) -> float:
    """Canvas pixels per reference pixel at which image pixels keep their own size, at the
    image's centre: ``1 / sqrt(local area magnification)`` of ``H`` (image → reference).

    About 2 for an image with twice the reference's resolution, 1 for the reference itself,
    below 1 for views that the reference plane stretches (off-axis).
    """
    h, w = shape
    z, mag = _magnification(H, np.array([[(w - 1) / 2.0, (h - 1) / 2.0]]))
    return float(1.0 / np.sqrt(mag[0])) if z[0] > 0 and mag[0] > 0 else 0.0


def bbox_on_canvas(H_canvas: np.ndarray, shape: tuple[int, int], canvas: Canvas) -> tuple[int, int, int, int] | None:
    """Pixel box ``(c0, r0, c1, r1)`` (exclusive ends) of the warped image on the canvas."""
    pts, _ = _project(H_canvas, outline(shape))
    c0, r0 = np.floor(pts.min(0)).astype(int)
    c1, r1 = np.ceil(pts.max(0)).astype(int) + 1
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, canvas.width), min(r1, canvas.height)
    if c0 >= c1 or r0 >= r1:
        return None
    return int(c0), int(r0), int(c1), int(r1)


def remap_maps(H_canvas: np.ndarray, c0: int, r0: int, c1: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-mapping tables for ``cv2.remap``: source (x, y) of canvas pixels [r0:r1, c0:c1].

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

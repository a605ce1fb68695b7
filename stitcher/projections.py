"""Projections: how the world of a panorama is laid out on its flat canvas.

A projection maps homogeneous world coordinates (N, 3) to its own 2-D coordinates ``uv`` (N, 2)
(``forward``) and back (``inverse``).  A canvas samples those coordinates: canvas pixel (c, r) is
``uv = offset + (c, r) / scale`` (:class:`stitcher.warping.Canvas`).  Canvas planning, rendering
and the report all go through these objects.

A projection may also limit what it can hold (:meth:`Projection.fit`): a plane cannot show a
view at 90° from its axis and magnifies views well before that, so the plane leaves such images
out; projections of the whole sphere hold every view.

Under the homography model the world is the reference image's pixel plane (x, y, 1), and the
plane projection's coordinates are reference-image pixels.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping

import numpy as np

from .types import Transform

__all__ = ["Projection", "PlaneProjection", "outline", "plane_stretch"]


def outline(shape: tuple[int, int], per_edge: int = 16) -> np.ndarray:
    """Points (4·per_edge, 2) along the border of an image of ``shape`` (h, w), clockwise."""
    h, w = shape
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    top = np.c_[t * (w - 1), np.zeros_like(t)]
    right = np.c_[np.full_like(t, w - 1), t * (h - 1)]
    bottom = np.c_[(1 - t) * (w - 1), np.full_like(t, h - 1)]
    left = np.c_[np.zeros_like(t), (1 - t) * (h - 1)]
    return np.concatenate([top, right, bottom, left])


def magnification(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous depth ``w`` and local area magnification ``det H / w³`` of the homography ``H``
    at the points ``pts`` (N, 2); both (N,)."""
    w = H[2, 0] * pts[:, 0] + H[2, 1] * pts[:, 1] + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return w, np.linalg.det(H) / w**3


def plane_stretch(H: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest local area magnification of an image mapped onto a plane by ``H``.

    Evaluated along the image's outline (the extremes of a projective map over a convex region lie
    on its border): ``det H / w³``.  ``inf`` when part of the image lies beyond the plane's horizon
    or is mirrored (a negative magnification).
    """
    w, mag = magnification(H, outline(shape))
    if np.any(w <= 0):
        return float("inf")
    return float(mag.max()) if np.all(mag > 0) else float("inf")


class Projection(ABC):
    """A projection of the world onto a panorama's 2-D coordinates ``uv``."""

    #: Its name in the report and on the command line.
    name: str = ""

    @abstractmethod
    def forward(self, X: np.ndarray) -> np.ndarray:
        """World coordinates (N, 3) → ``uv`` (N, 2); NaN for directions it cannot show."""

    @abstractmethod
    def inverse(self, uv: np.ndarray) -> np.ndarray:
        """``uv`` (N, 2) → world coordinates (N, 3) (any positive scale)."""

    def homography(self, transform: Transform) -> np.ndarray | None:
        """The (3, 3) map from the image's pixels to ``uv`` when it is a homography, else None
        (then maps are computed point by point through the world)."""
        return None

    def image_points(self, transform: Transform, points: np.ndarray) -> np.ndarray:
        """Image pixels (N, 2) → ``uv`` (N, 2) (NaN where not shown)."""
        return self.forward(transform.to_world(points))

    def fit(self, transforms: Mapping[int, Transform], shapes) -> tuple[dict, dict[int, float]]:
        """Split the images into those this projection can hold and those it cannot.

        Returns ``(kept transforms, {left-out index: measure})``; this base holds every image.
        """
        return dict(transforms), {}

    def hold(self, transforms: Mapping[int, Transform], shapes) -> tuple[int, float]:
        """How well this projection holds a set: ``(images held, worst measure among them)``
        (a plane: the largest stretch; lower is better)."""
        return len(transforms), 0.0


class PlaneProjection(Projection):
    """The flat (rectilinear) panorama: the world seen on one plane, ``uv`` = that plane's pixels.

    Parameters
    ----------
    max_stretch : float
        Its limit (:meth:`fit`): images that it would magnify more than this in area are left out,
        and so is any image crossing its horizon.  A rotating camera's view at angle θ from the
        plane's axis is magnified about 1/cos³θ and crosses the horizon at 90°; 30 is about 72°.
    to_plane : (3, 3) ndarray, optional
        World → plane pixels (default: the identity, the homography model's world).
    """

    name = "plane"

    def __init__(self, max_stretch: float = float("inf"), to_plane: np.ndarray | None = None) -> None:
        self.max_stretch = float(max_stretch)
        self.to_plane = None if to_plane is None else np.asarray(to_plane, dtype=np.float64)

    def forward(self, X: np.ndarray) -> np.ndarray:
        q = np.asarray(X, dtype=np.float64)
        if self.to_plane is not None:
            q = q @ self.to_plane.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = q[:, :2] / q[:, 2:3]
        uv[q[:, 2] <= 0] = np.nan  # behind the plane: not shown
        return uv

    def inverse(self, uv: np.ndarray) -> np.ndarray:
        p = np.c_[np.asarray(uv, dtype=np.float64), np.ones(len(uv))]
        return p if self.to_plane is None else p @ np.linalg.inv(self.to_plane).T

    def homography(self, transform: Transform) -> np.ndarray | None:
        M = transform.linear
        if M is None:
            return None
        return M if self.to_plane is None else self.to_plane @ M

    def image_points(self, transform: Transform, points: np.ndarray) -> np.ndarray:
        H = self.homography(transform)
        if H is None:
            return super().image_points(transform, points)
        q = np.c_[points, np.ones(len(points))] @ H.T
        return q[:, :2] / np.where(q[:, 2:] <= 0, np.nan, q[:, 2:])

    def stretch(self, transform: Transform, shape: tuple[int, int]) -> float:
        """The largest area magnification of an image on this plane (inf beyond its horizon)."""
        H = self.homography(transform)
        if H is None:
            raise NotImplementedError("the plane's stretch of a non-linear transform")
        return plane_stretch(H, shape)

    def hold(self, transforms: Mapping[int, Transform], shapes) -> tuple[int, float]:
        held = [x for x in (self.stretch(t, shapes[k]) for k, t in transforms.items()) if x <= self.max_stretch]
        return len(held), max(held, default=float("inf"))

    def fit(self, transforms: Mapping[int, Transform], shapes) -> tuple[dict, dict[int, float]]:
        kept, dropped = {}, {}
        for k, t in transforms.items():
            st = self.stretch(t, shapes[k])
            if st <= self.max_stretch:
                kept[k] = t
            else:
                dropped[k] = st
        return kept, dropped

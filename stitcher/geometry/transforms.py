"""One transform per image: how its pixels relate to its panorama's world.

Whatever the model — a homography to the reference image's plane, or a camera (:mod:`.cameras`)
— an image's transform maps its pixels to homogeneous world coordinates and back; the pair map
from image i to image j is ``T_j.from_world(T_i.to_world(p))`` (:func:`transfer`).  The grid
helpers turn world directions into remap tables (float32, −1 where a direction has no pixel).
All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..frozen import freeze
from .homography import apply_homography

__all__ = ["Transform", "Homography", "transfer", "sum_grid", "matrix_grid", "divide", "linear_grid", "reference_to_raster"]


# --------------------------------------------------------------------------------------------
@runtime_checkable
class Transform(Protocol):
    """How an image's pixels relate to its panorama's world.

    ``to_world`` maps pixels (N, 2) to homogeneous world coordinates (N, 3) and ``from_world``
    back (``from_world_grid`` the same for grids of directions, float32, for remap tables); the pair map from image i to image j is ``T_j.from_world(T_i.to_world(p))`` whatever
    the model (:func:`transfer`).  ``linear`` is the (3, 3) matrix of ``to_world`` when it is a
    homography (image pixels → world), else None: projections and checks then take exact
    shortcuts.
    """

    def to_world(self, points: np.ndarray) -> np.ndarray: ...

    def from_world(self, X: np.ndarray) -> np.ndarray: ...

    def from_world_grid(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    @property
    def linear(self) -> np.ndarray | None: ...


@dataclass(frozen=True)
class Homography:
    """The homography model's transform: ``H`` (3, 3) maps an image's pixels to the reference
    image's pixels, so the world is the reference image's plane (homogeneous (x, y, 1))."""

    H: np.ndarray

    def __post_init__(self) -> None:
        freeze(self, "H")

    @property
    def linear(self) -> np.ndarray:
        return self.H

    def to_world(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return np.c_[p, np.ones(len(p))] @ self.H.T

    def from_world(self, X: np.ndarray) -> np.ndarray:
        q = np.asarray(X, dtype=np.float64) @ np.linalg.inv(self.H).T
        with np.errstate(divide="ignore", invalid="ignore"):
            return q[:, :2] / q[:, 2:3]

    def from_world_grid(self, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
        return linear_grid(np.linalg.inv(self.H), X, Y, Z)

    def from_world_sum(self, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`from_world_grid` for the directions ``cols[:, c] + rows[:, r]``."""
        return divide(*sum_grid(np.linalg.inv(self.H), cols, rows))


def sum_grid(M: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """``M @ d`` for the grid of directions ``d[r, c] = cols[:, c] + rows[:, r]`` ((3, C) and
    (3, R)): three float32 (R, C) arrays, each one broadcast sum (a cylinder's or a sphere's
    directions are such sums, so their remap tables cost a few operations per pixel)."""
    a = (M @ cols).astype(np.float32)
    b = (M @ rows).astype(np.float32)
    return tuple(np.add(a[i][None, :], b[i][:, None]) for i in range(3))


def divide(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous (x, y, w) → pixels x/w, y/w in place; −1 where w ≤ 0 (behind, at infinity)."""
    behind = ~(w > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        np.divide(1.0, w, out=w)
        x *= w
        y *= w
    x[behind] = -1.0
    y[behind] = -1.0
    return x, y


def matrix_grid(M: np.ndarray, X, Y, Z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``M @ (X, Y, Z)`` for directions given as three grids: three arrays of their shape (in the
    precision of ``M`` and the grids)."""
    return tuple(M[i, 0] * X + M[i, 1] * Y + M[i, 2] * Z for i in range(3))


def linear_grid(M: np.ndarray, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (two float32 arrays) of world directions given as grids X, Y, Z, through the
    world → pixel matrix ``M`` (3, 3); −1 where a direction is behind (or at infinity)."""
    return divide(*matrix_grid(M.astype(np.float32), X, Y, Z))


def transfer(transforms: Mapping[int, Transform], i: int, j: int, points: np.ndarray) -> np.ndarray:
    """Image ``i``'s pixels (N, 2) mapped into image ``j`` by the two images' transforms (inf or
    nan where a point has no image)."""
    ti, tj = transforms[i], transforms[j]
    if ti.linear is not None and tj.linear is not None:
        return apply_homography(np.linalg.inv(tj.linear) @ ti.linear, points)
    return tj.from_world(ti.to_world(points))


def reference_to_raster(offset, scale: float = 1.0) -> np.ndarray:
    """(3, 3) map from reference pixels to the pixels of a raster whose pixel (0, 0) is reference
    point ``offset`` (x, y), sampled ``scale`` raster pixels per reference pixel: a translation,
    then the scale."""
    s = float(scale)
    return np.array([[s, 0, -s * offset[0]], [0, s, -s * offset[1]], [0, 0, 1.0]])

"""The PanoTools lens model, as Hugin and PTGui describe an image: a lens projection (rectilinear
or one of the fisheyes), a field of view, the ``a, b, c`` radial polynomial, the ``d, e`` shift of
the optical centre, and a rotation — so that a Hugin project renders here exactly as it does in
Hugin (:mod:`stitcher.io.projects.hugin`).

For an image ``w`` × ``h`` the ideal (undistorted) image point of a direction at angle θ from the
optical axis lies ``ρ = f g(θ)`` pixels from the centre, ``g`` the lens's projection (tan θ for a
rectilinear lens, θ for an equidistant fisheye, …) and ``f = (w / 2) / g(v / 2)`` for the
horizontal field of view ``v``.  The pixel is the ideal point moved radially by the polynomial
``P(t) = a t³ + b t² + c t + (1 − a − b − c)`` — source = ideal · P(|ideal| / r₀), r₀ = half the
image's shorter side — then by ``(d, e)``, from the image centre ``((w − 1) / 2, (h − 1) / 2)``
(pixel centres at integers, as everywhere here and in Hugin).  A radius past the first turning
point of ``ρ P(ρ / r₀)`` shows nothing (PanoTools' limit too).

The rotation: a camera with yaw ψ, pitch θ and roll φ (degrees, PanoTools' signs: yaw to the
right, pitch up, roll clockwise as seen) maps camera directions to the world by
``Ry(ψ) Rx(θ) Rz(φ)`` in stitcher's axes (x right, y down, z ahead); :class:`LensCamera` keeps
the inverse, ``R`` (world → camera), as :class:`~stitcher.geometry.cameras.Camera` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..frozen import readonly
from .transforms import matrix_grid, sum_grid

__all__ = ["LENSES", "LensCamera", "ypr_to_matrix", "matrix_to_ypr", "lens_focal"]


def _rect(t):
    return np.tan(t)


def _rect_inv(r):
    return np.arctan(r)


#: Lens projections by PanoTools code: name, g(θ), its inverse, the largest θ it shows.
LENSES = {
    0: ("rectilinear", _rect, _rect_inv, np.pi / 2),
    2: ("circular fisheye", lambda t: t, lambda r: r, np.pi),
    3: ("full-frame fisheye", lambda t: t, lambda r: r, np.pi),
    8: ("orthographic fisheye", np.sin, np.arcsin, np.pi / 2),
    10: ("stereographic fisheye", lambda t: 2 * np.tan(t / 2), lambda r: 2 * np.arctan(r / 2), np.pi),
    21: ("equisolid fisheye", lambda t: 2 * np.sin(t / 2), lambda r: 2 * np.arcsin(r / 2), np.pi),
}


def lens_focal(lens: int, width: int, hfov_deg: float) -> float:
    """The focal length in pixels of a lens ``lens`` (:data:`LENSES`) whose image ``width`` pixels
    wide spans ``hfov_deg`` degrees."""
    g = LENSES[lens][1]
    return float((width / 2.0) / g(np.radians(hfov_deg) / 2.0))


def _axis(k: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if k == 0:  # pitch: about x, ahead (z) turning up (−y)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if k == 1:  # yaw: about y, ahead turning right (+x)
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])  # roll: about z, the image's top turning right


def ypr_to_matrix(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """World → camera rotation (3, 3) of PanoTools' yaw, pitch, roll (degrees)."""
    M = _axis(1, np.radians(yaw)) @ _axis(0, np.radians(pitch)) @ _axis(2, np.radians(roll))
    return M.T


def matrix_to_ypr(R: np.ndarray) -> tuple[float, float, float]:
    """PanoTools' (yaw, pitch, roll) in degrees of a world → camera rotation ``R`` (3, 3)."""
    M = np.asarray(R, dtype=np.float64).T  # camera → world = Ry(ψ) Rx(θ) Rz(φ)
    pitch = np.arcsin(np.clip(-M[1, 2], -1.0, 1.0))
    yaw = np.arctan2(M[0, 2], M[2, 2])
    roll = np.arctan2(M[1, 0], M[1, 1])
    return float(np.degrees(yaw)), float(np.degrees(pitch)), float(np.degrees(roll))


def _limit(a: float, b: float, c: float) -> float:
    """The first radius t > 0 (in units of r₀) where ``t P(t)`` stops growing: the smallest
    positive root of its derivative ``4a t³ + 3b t² + 2c t + d``; inf when there is none."""
    d = 1.0 - a - b - c
    roots = np.roots([4 * a, 3 * b, 2 * c, d]) if (a or b or c) else []
    real = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
    return min(real, default=float("inf"))


@dataclass(frozen=True)
class LensCamera:
    """An image's camera in the PanoTools model (see the module's docstring).

    Attributes
    ----------
    R : (3, 3) ndarray
        World → camera rotation (stitcher's axes).
    size : (w, h)
        The image's size in pixels.
    lens : int
        PanoTools lens code (:data:`LENSES`).
    focal : float
        ``f`` in pixels of the ideal image (from the field of view: :func:`lens_focal`).
    abc : (a, b, c)
        The radial polynomial.
    shift : (d, e)
        The optical centre's offset from the image centre, pixels.
    """

    R: np.ndarray
    size: tuple[int, int]
    lens: int = 0
    focal: float = 1.0
    abc: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shift: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.lens not in LENSES:
            raise ValueError(f"lens {self.lens} is not one of {sorted(LENSES)}")
        object.__setattr__(self, "R", readonly(np.asarray(self.R, dtype=np.float64)))
        object.__setattr__(self, "abc", tuple(float(v) for v in self.abc))
        object.__setattr__(self, "shift", tuple(float(v) for v in self.shift))

    # -- the radial polynomial ------------------------------------------------------------
    @property
    def _r0(self) -> float:
        return min(self.size) / 2.0

    @property
    def _tmax(self) -> float:
        return _limit(*self.abc)

    def _distort(self, ideal_r):
        """Ideal radius (pixels) → source radius; NaN past the polynomial's turning point."""
        a, b, c = self.abc
        if not (a or b or c):
            return ideal_r
        t = ideal_r / self._r0
        d = 1.0 - a - b - c
        out = ideal_r * (((a * t + b) * t + c) * t + d)
        return np.where(t < self._tmax, out, np.nan)

    def _undistort(self, src_r: np.ndarray) -> np.ndarray:
        """Source radius (pixels) → ideal radius, by Newton's method (PanoTools' inverse)."""
        a, b, c = self.abc
        if not (a or b or c):
            return src_r
        d = 1.0 - a - b - c
        t = src_r / self._r0
        s = t.copy()
        for _ in range(30):
            f = (((a * s + b) * s + c) * s + d) * s
            df = ((4 * a * s + 3 * b) * s + 2 * c) * s + d
            with np.errstate(divide="ignore", invalid="ignore"):
                s = s - (f - t) / df
        bad = ~(np.abs((((a * s + b) * s + c) * s + d) * s - t) < 1e-9) | ~(s < self._tmax)
        s = np.where(bad, np.nan, s)
        return s * self._r0

    @property
    def centre(self) -> np.ndarray:
        """The optical centre in pixels (2,): the image centre moved by ``shift``."""
        w, h = self.size
        return np.array([(w - 1) / 2.0 + self.shift[0], (h - 1) / 2.0 + self.shift[1]])

    # -- Transform --------------------------------------------------------------------------
    @property
    def linear(self) -> np.ndarray | None:
        """Pixels → world as a matrix for a rectilinear lens without distortion, else None."""
        if self.lens != 0 or any(self.abc):
            return None
        return self.pinhole

    @property
    def K(self) -> np.ndarray:
        """The intrinsics (3, 3) of the lens as a pinhole: focal ``focal``, centre :attr:`centre`."""
        cx, cy = self.centre
        return np.array([[self.focal, 0, cx], [0, self.focal, cy], [0, 0, 1.0]])

    @property
    def pinhole(self) -> np.ndarray:
        """Pixels → world directions of the lens as a pinhole (its distortion and fisheye
        projection left out): ``Rᵀ K⁻¹`` (3, 3)."""
        return self.R.T @ np.linalg.inv(self.K)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) → world directions (N, 3) (unit length; NaN where no direction)."""
        p = np.asarray(points, dtype=np.float64) - self.centre
        r = np.hypot(p[:, 0], p[:, 1])
        ideal = self._undistort(r)
        with np.errstate(divide="ignore", invalid="ignore"):
            unit = np.where(r[:, None] > 0, p / np.where(r > 0, r, 1.0)[:, None], 0.0)
        _, _, g_inv, top = LENSES[self.lens]
        with np.errstate(invalid="ignore"):  # beyond an orthographic or equisolid lens's reach: NaN
            theta = g_inv(ideal / self.focal)
        theta = np.where(theta <= top, theta, np.nan)
        d = np.c_[unit * np.sin(theta)[:, None], np.cos(theta)]
        return d @ self.R

    def _project(self, x, y, z, dtype=np.float64):
        """Camera-frame directions (arrays) → pixels (two arrays); NaN where not shown."""
        if self.lens == 0:
            return self._project_rectilinear(x, y, z, dtype)
        name, g, _, top = LENSES[self.lens]
        rxy = np.hypot(x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = np.arctan2(rxy, z)
            ideal = self.focal * g(theta)
            src = self._distort(ideal)
            s = np.where(rxy > 0, src / rxy, 0.0)
            px = x * s + self.centre[0]
            py = y * s + self.centre[1]
        hidden = ~(theta < top) | ~np.isfinite(src)
        px = np.where(hidden, np.nan, px).astype(dtype, copy=False)
        py = np.where(hidden, np.nan, py).astype(dtype, copy=False)
        return px, py

    def _project_rectilinear(self, x, y, z, dtype):
        """:meth:`_project` for a rectilinear lens, without trigonometry: the ideal radius is
        f·r/z, so a direction's pixel is its (x, y) times f/z and the distortion polynomial."""
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(z > 0, self.focal / z, np.nan)  # behind the camera: not shown
            a, b, c = self.abc
            if a or b or c:
                t = np.hypot(x, y) * s / self._r0
                poly = ((a * t + b) * t + c) * t + (1.0 - a - b - c)
                s = np.where(t < self._tmax, s * poly, np.nan)
            px = (x * s + self.centre[0]).astype(dtype, copy=False)
            py = (y * s + self.centre[1]).astype(dtype, copy=False)
        return px, py

    def from_world(self, X: np.ndarray) -> np.ndarray:
        """World directions (N, 3) → pixels (N, 2); NaN for directions the lens does not show."""
        q = np.asarray(X, dtype=np.float64) @ self.R.T
        px, py = self._project(q[:, 0], q[:, 1], q[:, 2])
        return np.c_[px, py]

    def _grid_pixels(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        px, py = self._project(x.astype(np.float64), y.astype(np.float64), z.astype(np.float64), np.float32)
        bad = ~np.isfinite(px) | ~np.isfinite(py)
        px[bad] = -1.0
        py[bad] = -1.0
        return px, py

    def from_world_grid(self, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (two float32 arrays) of world directions given as grids; −1 where not shown."""
        return self._grid_pixels(*matrix_grid(self.R, X, Y, Z))

    def from_world_sum(self, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`from_world_grid` for the directions ``cols[:, c] + rows[:, r]``."""
        return self._grid_pixels(*sum_grid(self.R, cols, rows))

    def axis(self) -> np.ndarray:
        """The viewing direction (3,) in the world."""
        return self.R[2].copy()

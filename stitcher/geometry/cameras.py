"""The rotating-camera model: cameras (K, R, lens distortion), focal estimates, rotations,
straightening.

A camera maps a world direction X to pixels by ``x ~ K · D(R X)``: R (3, 3) is the rotation from
the world to the camera (x right, y down, z forward), D the radial lens distortion of the
focal-normalised image point n = (x, y) / z, ``D(n) = n (1 + k1 r² + k2 r⁴ + k3 r⁶)`` with
``r = |n|``, and ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with square pixels and the principal
point at the image centre ``((w − 1) / 2, (h − 1) / 2)`` unless told otherwise.  Pixels are
full-resolution (x, y) with pixel centres at integers, as everywhere.

Two cameras see the same world direction at pixels related by ``H = K_j R_j R_iᵀ K_i⁻¹`` (without
distortion): a homography.  :func:`focals_from_homography` inverts that relation for the focal
lengths (Szeliski & Shum), :func:`relative_rotation` for the rotation.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ..errors import DegenerateError
from ..frozen import readonly
from .homography.estimation import HomographyFit
from .ransac import Ransac, RansacOptions, in_input_order, prepared_points
from .transforms import divide, linear_grid, matrix_grid, sum_grid

__all__ = ["Camera", "intrinsics", "distort", "undistort", "rotvec_to_matrix", "matrix_to_rotvec",
           "left_jacobian", "focals_from_homography", "relative_rotation", "rotation_from_rays", "rays",
           "straighten", "angle_between", "RotationEstimator", "RotationFit", "find_rotation"]


def intrinsics(f: float, shape: tuple[int, int], principal: tuple[float, float] | None = None) -> np.ndarray:
    """K (3, 3) for focal ``f`` pixels and an image of ``shape`` (h, w); principal point at the
    image centre unless given as (cx, cy)."""
    h, w = shape[:2]
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if principal is None else principal
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------
# Lens distortion
# --------------------------------------------------------------------------------------------
def _poly(r2: np.ndarray, k) -> tuple[np.ndarray, np.ndarray]:
    """s(r²) = 1 + k1 r² + k2 r⁴ + k3 r⁶ and its derivative by r²."""
    k1, k2, k3 = k
    s = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ds = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    return s, ds


def distort(n: np.ndarray, k) -> np.ndarray:
    """Focal-normalised points (N, 2) through the radial distortion ``k`` = (k1, k2, k3)."""
    r2 = np.einsum("ij,ij->i", n, n)
    s, _ = _poly(r2, k)
    return n * s[:, None]


def distortion_jacobian(n: np.ndarray, k) -> np.ndarray:
    """∂D/∂n (N, 2, 2) at focal-normalised points ``n``: ``s I + 2 s' n nᵀ``."""
    r2 = np.einsum("ij,ij->i", n, n)
    s, ds = _poly(r2, k)
    J = 2.0 * ds[:, None, None] * n[:, :, None] * n[:, None, :]
    J[:, 0, 0] += s
    J[:, 1, 1] += s
    return J


def undistort(d: np.ndarray, k, iterations: int = 8) -> np.ndarray:
    """The focal-normalised points n (N, 2) with ``D(n) = d``, by Newton's method from ``n = d``.

    Converges for the distortion of ordinary lenses (|k1| r² well below 1 over the image); points
    where it does not come out as NaN."""
    d = np.asarray(d, dtype=np.float64)
    if not any(k):
        return d.copy()
    n = d.copy()
    for _ in range(iterations):
        J = distortion_jacobian(n, k)
        e = distort(n, k) - d
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (J[:, 1, 1] * e[:, 0] - J[:, 0, 1] * e[:, 1]) / det
            dy = (J[:, 0, 0] * e[:, 1] - J[:, 1, 0] * e[:, 0]) / det
        n[:, 0] -= dx
        n[:, 1] -= dy
    bad = ~(np.abs(distort(n, k) - d).max(axis=1) < 1e-9 * (1 + np.abs(d).max(axis=1)))
    n[bad] = np.nan
    return n


# --------------------------------------------------------------------------------------------
# Cameras
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Camera:
    """One image's camera under the rotating-camera model.

    Attributes
    ----------
    K : (3, 3) ndarray
        Intrinsics, ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``, full-resolution pixels.
    R : (3, 3) ndarray
        Rotation from the world to the camera.
    distortion : (k1, k2, k3) or None
        Radial distortion of focal-normalised points (None: a pinhole).
    """

    K: np.ndarray
    R: np.ndarray
    distortion: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", readonly(np.asarray(self.K, dtype=np.float64)))
        object.__setattr__(self, "R", readonly(np.asarray(self.R, dtype=np.float64)))
        if self.distortion is not None:
            k = tuple(float(v) for v in self.distortion) + (0.0,) * (3 - len(self.distortion))
            object.__setattr__(self, "distortion", None if not any(k) else k)

    @property
    def focal(self) -> float:
        return float(self.K[0, 0])

    @property
    def pinhole(self) -> np.ndarray:
        """Pixels → world directions of the camera without its distortion: ``Rᵀ K⁻¹`` (3, 3)."""
        return self.R.T @ np.linalg.inv(self.K)

    @property
    def linear(self) -> np.ndarray | None:
        """Pixels → world directions as a (3, 3) matrix ``Rᵀ K⁻¹`` (None with distortion)."""
        return None if self.distortion else self.pinhole

    def normalised(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) → undistorted focal-normalised points (N, 2)."""
        p = np.asarray(points, dtype=np.float64)
        d = (p - self.K[:2, 2]) / self.focal
        return undistort(d, self.distortion) if self.distortion else d

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) → world directions (N, 3) (not unit length)."""
        n = self.normalised(points)
        return np.c_[n, np.ones(len(n))] @ self.R

    def from_world(self, X: np.ndarray) -> np.ndarray:
        """World directions (N, 3) → pixels (N, 2); NaN for directions behind the camera."""
        q = np.asarray(X, dtype=np.float64) @ self.R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            n = q[:, :2] / q[:, 2:3]
        n[q[:, 2] <= 0] = np.nan
        if self.distortion:
            n = distort(n, self.distortion)
        return n * self.focal + self.K[:2, 2]

    def from_world_grid(self, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (two float32 arrays) of world directions given as grids X, Y, Z; −1 where a
        direction is behind the camera."""
        if not self.distortion:
            return linear_grid(self.K @ self.R, X, Y, Z)
        return self._distorted(*matrix_grid(self.R.astype(np.float32), X, Y, Z))

    def from_world_sum(self, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`from_world_grid` for the directions ``cols[:, c] + rows[:, r]`` ((3, C),
        (3, R)): a few operations per pixel (:func:`~stitcher.geometry.transforms.sum_grid`)."""
        if not self.distortion:
            return divide(*sum_grid(self.K @ self.R, cols, rows))
        return self._distorted(*sum_grid(self.R, cols, rows))

    def _distorted(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame directions (x, y, z) (float32 grids) → distorted pixels; −1 behind."""
        behind = ~(z > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.float32(1.0) / z
            x = x * inv
            y = y * inv
            r2 = x * x + y * y
            k1, k2, k3 = (np.float32(v) for v in self.distortion)
            s = np.float32(self.focal) * (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            px = x * s + np.float32(self.K[0, 2])
            py = y * s + np.float32(self.K[1, 2])
        px[behind] = -1.0
        py[behind] = -1.0
        return px, py

    def axis(self) -> np.ndarray:
        """The viewing direction (3,) in the world (the camera's z axis)."""
        return self.R[2].copy()


def angle_between(a: Camera, b: Camera) -> float:
    """Angle (radians) between two cameras' viewing directions."""
    return float(np.arccos(np.clip(a.axis() @ b.axis(), -1.0, 1.0)))


# --------------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------------
def _skew(w: np.ndarray) -> np.ndarray:
    """[w]× (N, 3, 3) of vectors (N, 3)."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return S


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3) (Rodrigues); (3,) → (3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    single = w.ndim == 1
    w = np.atleast_2d(w)
    t = np.linalg.norm(w, axis=1)
    small = t < 1e-8
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t * t / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t * t / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    S = _skew(w)
    R = np.eye(3) + a[:, None, None] * S + b[:, None, None] * (S @ S)
    return R[0] if single else R


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) of rotation matrices (N, 3, 3); (3, 3) → (3,)."""
    R = np.asarray(R, dtype=np.float64)
    single = R.ndim == 2
    R = R.reshape(-1, 3, 3)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    t = np.arccos(c)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    s = np.sin(t)
    out = np.where((s > 1e-6)[:, None], v * (t / np.where(s > 1e-6, 2 * s, 1.0))[:, None], v / 2.0)
    near_pi = t > np.pi - 1e-3
    for k in np.flatnonzero(near_pi):  # rare: the axis from the symmetric part
        M = (R[k] + np.eye(3)) / 2.0
        axis = M[np.argmax(np.diag(M))]
        axis = axis / np.linalg.norm(axis)
        if axis @ v[k] < 0:
            axis = -axis
        out[k] = axis * t[k]
    return out[0] if single else out


def left_jacobian(w: np.ndarray) -> np.ndarray:
    """Left Jacobian J (N, 3, 3) of SO(3) at rotation vectors w (N, 3):
    ``exp([w + δ]) ≈ exp([J δ]) exp([w])``."""
    w = np.atleast_2d(np.asarray(w, dtype=np.float64))
    t = np.linalg.norm(w, axis=1)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t * t / 24.0, (1.0 - np.cos(ts)) / (ts * ts))
    b = np.where(small, 1.0 / 6.0 - t * t / 120.0, (ts - np.sin(ts)) / (ts**3))
    S = _skew(w)
    return np.eye(3) + a[:, None, None] * S + b[:, None, None] * (S @ S)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to M (3, 3), or to each of a stack (..., 3, 3), in the Frobenius norm
    (the polar factor, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    flip = np.linalg.det(U @ Vt) < 0
    U[..., :, -1] *= np.where(flip, -1.0, 1.0)[..., None]
    return U @ Vt


def rotation_from_rays(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rotation R that best turns unit directions ``a`` (N, 3) onto ``b`` (N, 3), minimising
    ``Σ w |b − R a|²`` (Wahba's problem, solved by SVD of ``Σ w b aᵀ``)."""
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    return nearest_rotation((b * w[:, None]).T @ a)


def rays(K: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unit directions (N, 3) in camera coordinates of pixels (N, 2) of a pinhole with intrinsics K."""
    n = (np.asarray(points, dtype=np.float64) - K[:2, 2]) / K[0, 0]
    r = np.c_[n, np.ones(len(n))]
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def relative_rotation(H: np.ndarray, K_i: np.ndarray, K_j: np.ndarray) -> np.ndarray:
    """``R_j R_iᵀ`` from a homography H (image i → image j) under the rotation model, as the
    nearest rotation to ``K_j⁻¹ H K_i`` (scaled to unit determinant)."""
    M = np.linalg.inv(K_j) @ H @ K_i
    d = np.linalg.det(M)
    M = M / np.cbrt(d) if d != 0 else M
    return nearest_rotation(M)


# --------------------------------------------------------------------------------------------
# Focal lengths from homographies
# --------------------------------------------------------------------------------------------
def focals_from_homography(H: np.ndarray, shape_i: tuple[int, int], shape_j: tuple[int, int]) -> tuple[float, float]:
    """Focal lengths ``(f_i, f_j)`` implied by a homography from image i to image j under the
    rotation model (Szeliski & Shum 1997); NaN where the homography does not determine one.

    With principal points at the image centres, ``K_j⁻¹ H K_i`` must be a (scaled) rotation: its
    columns orthogonal and of equal length give ``f_j²``, its rows ``f_i²``; of each pair of
    equations the better conditioned one is used.
    """
    Ti = np.array([[1.0, 0, (shape_i[1] - 1) / 2], [0, 1.0, (shape_i[0] - 1) / 2], [0, 0, 1]])
    Tj = np.array([[1.0, 0, (shape_j[1] - 1) / 2], [0, 1.0, (shape_j[0] - 1) / 2], [0, 0, 1]])
    G = np.linalg.inv(Tj) @ H @ Ti  # centred pixels i → centred pixels j
    g = (G / np.cbrt(np.linalg.det(G))).ravel() if np.linalg.det(G) > 0 else (G / np.abs(G).max()).ravel()

    def pick(a_num, a_den, b_num, b_den) -> float:
        cands = []
        for num, den in ((a_num, a_den), (b_num, b_den)):
            if abs(den) > 1e-12 and num / den > 0:
                cands.append((abs(den), num / den))
        if not cands:
            return float("nan")
        return float(np.sqrt(max(cands)[1]))

    # columns 0 and 1 of diag(1/fj, 1/fj, 1) G diag(fi, fi, 1): orthogonal, equal norms → fj²
    f_j = pick(-(g[0] * g[1] + g[3] * g[4]), g[6] * g[7],
               g[0] ** 2 + g[3] ** 2 - g[1] ** 2 - g[4] ** 2, g[7] ** 2 - g[6] ** 2)
    # rows 0 and 1: orthogonal, equal norms → fi²
    f_i = pick(-g[2] * g[5], g[0] * g[3] + g[1] * g[4],
               g[5] ** 2 - g[2] ** 2, g[0] ** 2 + g[1] ** 2 - g[3] ** 2 - g[4] ** 2)
    return f_i, f_j


# --------------------------------------------------------------------------------------------
# Straightening
# --------------------------------------------------------------------------------------------
#: Spread (second eigenvalue of the mean outer product) below which a set of camera axes counts as
#: parallel: about 6° of spread.
_PARALLEL = 0.01


def straighten(rotations: Mapping[int, np.ndarray], reference: int) -> tuple[np.ndarray, str]:
    """The world frame that levels a panorama (Brown & Lowe's wave correction).

    A person turning a camera keeps its x axis (image right) horizontal: the cameras' x axes all
    lie in the horizontal plane, and the world's vertical is the direction orthogonal to all of
    them, the null direction of ``Σ x xᵀ`` (a horizontal panorama).  When the x axes are all
    alike but the y axes spread (the camera tilted up and down: a vertical panorama), the shared x
    axis is horizontal and the vertical is taken orthogonal to it, as near the reference camera's
    as possible.  A narrow set whose axes barely spread is levelled on its cameras' mean down
    direction.  The world's forward axis (z) points where the reference camera looks, levelled.

    Parameters
    ----------
    rotations : mapping int → (3, 3)
        World → camera rotations.

    Returns
    -------
    W : (3, 3) ndarray
        Rotation from the old world frame to the straightened one (new ``R = R_old Wᵀ``).
    kind : str
        ``"horizontal"``, ``"vertical"`` or ``"narrow"``.
    """
    Rs = np.stack(list(rotations.values()))
    xs, ys = Rs[:, 0, :], Rs[:, 1, :]  # camera axes in world coordinates (rows of R)
    ex, vx = np.linalg.eigh(xs.T @ xs / len(xs))
    ey, _ = np.linalg.eigh(ys.T @ ys / len(ys))
    mean_down = ys.sum(0)
    if ex[1] >= ey[1] and ex[1] > _PARALLEL:
        kind, down = "horizontal", vx[:, 0]
    elif ey[1] > _PARALLEL:
        kind = "vertical"
        right = xs.sum(0)
        right /= np.linalg.norm(right)
        ref_down = rotations[reference][1]
        down = ref_down - (ref_down @ right) * right
        mean_down = down
    else:
        kind = "narrow"
        right = xs.sum(0)
        right /= np.linalg.norm(right)
        down = mean_down - (mean_down @ right) * right
    down = down / np.linalg.norm(down)
    if down @ mean_down < 0:
        down = -down
    fwd = rotations[reference][2] - (rotations[reference][2] @ down) * down
    if np.linalg.norm(fwd) < 1e-6:  # the reference looks straight up or down
        fwd = rotations[reference][0] - (rotations[reference][0] @ down) * down
        fwd = np.cross(fwd, down)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(down, fwd)
    return np.stack([right, down, fwd]), kind


def mean_focal(cameras: Iterable[Camera]) -> float:
    """The median focal length of a set of cameras."""
    return float(np.median([c.focal for c in cameras]))


# --------------------------------------------------------------------------------------------
# The rotation between two cameras of known intrinsics, robustly
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RotationFit(HomographyFit):
    """Result of :func:`find_rotation`: a :class:`~stitcher.geometry.homography.HomographyFit`
    whose ``H`` is the pixel map ``K_dst R K_src⁻¹`` (``H[2, 2] == 1``) of ``R``, the rotation from
    the source camera's frame to the target's (``R_dst R_srcᵀ``); both None on failure.
    ``inlier_rms`` is in pixels of the target image."""

    R: np.ndarray | None = None


class RotationEstimator:
    """2-point rotations between unit rays ``a`` → ``b`` (N, 3); residuals in the target's pixels.

    A minimal sample's two rays must keep their angle under a rotation: samples whose angles
    differ by more than the threshold allows are rejected before scoring (most mismatched pairs).
    """

    sample_size = 2

    def __init__(self, a: np.ndarray, b: np.ndarray, K_dst: np.ndarray, threshold: float) -> None:
        self.a, self.b = a, b
        self.n = len(a)
        self.at = np.ascontiguousarray(a.T)
        self.f, self.c = float(K_dst[0, 0]), K_dst[:2, 2]
        q = b[:, :2] / b[:, 2:3]
        self.yt = np.ascontiguousarray((q * self.f + self.c).T)  # (2, N) target pixels
        self.angle_tol = 3.0 * threshold / self.f

    def minimal(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a1, a2 = self.a[samples[:, 0]], self.a[samples[:, 1]]
        b1, b2 = self.b[samples[:, 0]], self.b[samples[:, 1]]

        def frame(u, v):  # an orthonormal frame symmetric in the two rays (B, 3, 3), rows
            m = u + v
            m /= np.linalg.norm(m, axis=1, keepdims=True)
            n = np.cross(u, v)
            s = np.linalg.norm(n, axis=1, keepdims=True)
            n = n / np.where(s > 0, s, 1.0)
            return np.stack([m, n, np.cross(m, n)], axis=1), s[:, 0]

        A, sa = frame(a1, a2)
        B, sb = frame(b1, b2)
        ca, cb = np.einsum("ij,ij->i", a1, a2), np.einsum("ij,ij->i", b1, b2)
        valid = (sa > 1e-6) & (sb > 1e-6) & (np.abs(np.arctan2(sa, ca) - np.arctan2(sb, cb)) < self.angle_tol)
        return np.matmul(np.transpose(B, (0, 2, 1)), A), valid

    def errors(self, models: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        at = self.at if subset is None else self.at[:, subset]
        yt = self.yt if subset is None else self.yt[:, subset]
        B = models.shape[0]
        q = (models.reshape(3 * B, 3) @ at).reshape(B, 3, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(q[:, 2] > 0, self.f / q[:, 2], np.nan)
            ex = q[:, 0] * inv + self.c[0] - yt[0]
            ey = q[:, 1] * inv + self.c[1] - yt[1]
        return ex * ex + ey * ey

    def fit(self, indices: np.ndarray) -> np.ndarray:
        if len(indices) < 2:
            raise DegenerateError("a rotation needs two rays")
        return rotation_from_rays(self.a[indices], self.b[indices])


def find_rotation(
    src: np.ndarray,
    dst: np.ndarray,
    K_src: np.ndarray,
    K_dst: np.ndarray,
    *,
    sigma: float = 1.0,
    threshold: float | None = None,
    confidence: float = 0.999,
    max_iters: int = 10_000,
    scores: np.ndarray | None = None,
    seed: int | np.random.Generator | None = None,
    min_support: int | None = None,
) -> RotationFit:
    """Robustly fit the rotation between two cameras of known intrinsics from correspondences.

    The same RANSAC loop as :func:`~stitcher.geometry.homography.find_homography`
    (:class:`~stitcher.geometry.ransac.Ransac`) with a 2-point minimal
    solver: far fewer samples find an all-inlier one at a low inlier ratio (w² against w⁴: at
    w = 0.2, 170 samples against 4300 for 99.9 %).  Residuals are transfer errors in the target
    image's pixels, the threshold as :func:`find_homography`'s; the result is refit on all
    inliers (the rotation that best turns their rays, Wahba's problem) and the inliers recomputed.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Correspondences, pixels (x, y), of the source and target image.
    K_src, K_dst : (3, 3) ndarray
        Pinhole intrinsics (undistorted points).

    Returns
    -------
    RotationFit
    """
    opts = RansacOptions(sigma=sigma, threshold=threshold, confidence=confidence, max_iters=max_iters,
                         min_support=min_support)
    src, dst, order, rng = prepared_points(src, dst, scores, seed, RotationEstimator.sample_size, "rotation")
    n = len(src)
    thr = opts.inlier_threshold
    K_src, K_dst = np.asarray(K_src, float), np.asarray(K_dst, float)
    est = RotationEstimator(rays(K_src, src), rays(K_dst, dst), K_dst, thr)
    found = Ransac(est, thr * thr, opts, rng, prosac=order is not None).run()

    def failure(reason: str) -> RotationFit:
        return RotationFit(None, np.zeros(n, bool), False, reason, found.iterations, np.nan, thr, R=None)

    if found.model is None:
        return failure(f"no consensus: no rotation had at least 2 inliers within {thr:.3g} px")
    inl = found.err2 < thr * thr
    R = rotation_from_rays(est.a[inl], est.b[inl])
    err2 = est.errors(R[None])[0]
    final = err2 < thr * thr
    if final.sum() < 2:
        return failure("refitting left fewer than 2 inliers")
    H = K_dst @ R @ np.linalg.inv(K_src)
    rms = float(np.sqrt(err2[final].mean()))
    return RotationFit(H / H[2, 2], in_input_order(final, order), True, "ok", found.iterations, rms, thr, R=R)

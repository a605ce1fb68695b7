"""Local warps: a smooth displacement of an image's pixels on top of its global transform.

A :class:`Mesh` holds a displacement ``d`` of an image's own pixels on a regular grid of nodes;
the warped image's pixel ``x`` shows what the global transform puts at ``x + d(x)``
(:class:`Warped`).  Working in the image's pixels keeps the warp independent of the model
(homography or camera) and of the projection: the same mesh renders on the plane, a cylinder or
the sphere, and the inverse needed by remap tables is one more bilinear lookup per pixel.

Two estimators fit ``d`` to sparse samples (a pair's correspondences, moved half-way towards
their partners), both vectorised over the mesh nodes:

- :func:`fit_elastic`: a thin-plate spline of the offsets with smoothing, outliers removed in
  rounds (Li et al., "Parallax-tolerant image stitching based on robust elastic warping", 2018);
- :func:`fit_apap`: a moving DLT, one weighted homography per node with weights
  ``max(exp(-r²/σ²), γ)`` (Zaragoza et al., "As-projective-as-possible image stitching", 2013);
  all nodes' 9×9 normal matrices are one product and one batched ``eigh``.

Both fade the displacement to zero away from the samples (:func:`fade`), so an image keeps its
global shape where nothing was matched, and :func:`unfold` scales a displacement down until every
cell keeps a positive Jacobian determinant (no fold-over).  Coordinates are (x, y) float64
full-resolution pixels, pixel centres at integers.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import DegenerateError
from ..frozen import freeze
from .homography import hartley_normalize

__all__ = ["Mesh", "Warped", "mesh_for", "grid_nodes", "fit_on_mesh", "fit_elastic", "fit_apap", "fade", "unfold", "min_jacobian",
           "ESTIMATORS", "unwarped"]

#: Nodes along an image's longer side (the mesh has one fewer cells).
MESH_NODES = 65
#: Smallest Jacobian determinant a warp may leave in any cell (1 is no change of area).
MIN_JACOBIAN = 0.25


def _bilinear(grid: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Values of ``grid`` (R, C[, k]) at fractional node coordinates ``gx, gy`` (N,), clamped to
    the grid (the border value continues outside)."""
    R, C = grid.shape[:2]
    gx = np.clip(gx, 0.0, C - 1.0)
    gy = np.clip(gy, 0.0, R - 1.0)
    x0 = np.minimum(np.floor(gx).astype(np.intp), C - 2) if C > 1 else np.zeros(len(gx), np.intp)
    y0 = np.minimum(np.floor(gy).astype(np.intp), R - 2) if R > 1 else np.zeros(len(gy), np.intp)
    fx, fy = gx - x0, gy - y0
    if grid.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    x1, y1 = np.minimum(x0 + 1, C - 1), np.minimum(y0 + 1, R - 1)
    return ((grid[y0, x0] * (1 - fx) + grid[y0, x1] * fx) * (1 - fy)
            + (grid[y1, x0] * (1 - fx) + grid[y1, x1] * fx) * fy)


@dataclass(frozen=True)
class Mesh:
    """A displacement of an image's pixels sampled on a regular grid of nodes.

    Attributes
    ----------
    origin : (x0, y0)
        Image pixel of node (0, 0).
    step : float
        Pixels between neighbouring nodes.
    d : (R, C, 2) float64 ndarray
        Displacement (dx, dy) at node (r, c), i.e. at pixel ``origin + step · (c, r)``.
    """

    origin: tuple[float, float]
    step: float
    d: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "d", np.asarray(self.d, dtype=np.float64))
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))
        object.__setattr__(self, "step", float(self.step))
        object.__setattr__(self, "_inverse", None)  # computed when first needed (a held-out fit never does)
        freeze(self, "d")

    @property
    def nodes(self) -> np.ndarray:
        """Node positions (R, C, 2) in image pixels."""
        return grid_nodes(self.origin, self.step, *self.d.shape[:2])

    def _grid(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return (p[:, 0] - self.origin[0]) / self.step, (p[:, 1] - self.origin[1]) / self.step

    def at(self, points: np.ndarray) -> np.ndarray:
        """Displacement (N, 2) at image pixels ``points`` (N, 2) (bilinear; the border's value
        beyond the mesh; NaN stays NaN)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(p).all(1)
        out = np.full_like(p, np.nan)
        gx, gy = self._grid(p[ok])
        out[ok] = _bilinear(self.d, gx, gy)
        return out

    @property
    def _inv(self) -> np.ndarray:
        """The inverse displacement at the nodes (see :meth:`_invert`), computed once."""
        if self._inverse is None:
            object.__setattr__(self, "_inverse", self._invert())
        return self._inverse

    def _invert(self) -> np.ndarray:
        """The inverse displacement ``e`` at the nodes: ``y + e(y)`` is the pixel that ``x + d(x)``
        sends to ``y``.  Fixed-point iteration ``x ← y − d(x)`` converges because :func:`unfold`
        keeps ``d``'s gradient below one."""
        y = self.nodes.reshape(-1, 2)
        x = self._solve(y, y.copy(), tol=1e-4, most=200)
        return (x - y).reshape(self.d.shape).astype(np.float32)

    def _solve(self, y: np.ndarray, x: np.ndarray, tol: float, most: int) -> np.ndarray:
        """The fixed point of ``x ← y − d(x)`` from the start ``x`` (N, 2): the pixels that
        ``x + d(x)`` sends to ``y``, to ``tol`` pixels or after ``most`` steps."""
        for _ in range(most):
            nxt = y - self.at(x)
            done = np.abs(nxt - x).max(initial=0.0) < tol
            x = nxt
            if done:
                break
        return x

    def forward(self, points: np.ndarray) -> np.ndarray:
        """``x + d(x)`` for image pixels ``points`` (N, 2)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return p + self.at(p)

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """The pixels ``x`` (N, 2) with ``x + d(x) = y`` for ``y`` = ``points`` (N, 2)."""
        y = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(y).all(1)
        out = np.full_like(y, np.nan)
        gx, gy = self._grid(y[ok])
        start = y[ok] + _bilinear(self._inv.astype(np.float64), gx, gy)
        # polish the interpolated inverse (it is coarse beyond the mesh's border)
        out[ok] = self._solve(y[ok], start, tol=1e-6, most=100)
        return out

    def inverse_maps(self, mx: np.ndarray, my: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Remap tables (float32 grids of pixels ``y``, −1 where none) moved to the warped image's
        pixels ``x`` with ``x + d(x) = y``: one bilinear lookup of the inverse per pixel."""
        s = np.float32(1.0 / self.step)
        gx = (mx - np.float32(self.origin[0])) * s
        gy = (my - np.float32(self.origin[1])) * s
        inv = self._inv
        ex = cv2.remap(np.ascontiguousarray(inv[..., 0]), gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ey = cv2.remap(np.ascontiguousarray(inv[..., 1]), gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        none = mx < -0.999  # −1: no pixel (behind the camera); keep it so
        x = mx + ex
        y = my + ey
        x[none] = -1.0
        y[none] = -1.0
        return x, y

    def largest(self) -> float:
        """The largest displacement, pixels."""
        return float(np.hypot(self.d[..., 0], self.d[..., 1]).max(initial=0.0))

    def to_json(self) -> dict:
        """Plain JSON values (displacements to 1/1000 px)."""
        return {"origin": list(self.origin), "step": self.step,
                "dx": np.round(self.d[..., 0], 3).tolist(), "dy": np.round(self.d[..., 1], 3).tolist()}

    @classmethod
    def from_json(cls, d) -> Mesh:
        dx, dy = np.asarray(d["dx"], np.float64), np.asarray(d["dy"], np.float64)
        if dx.ndim != 2 or dx.shape != dy.shape or min(dx.shape) < 2:
            raise ValueError("a mesh's dx and dy must be equal 2-D grids of at least 2 x 2 nodes")
        return cls(tuple(d["origin"]), float(d["step"]), np.stack([dx, dy], axis=-1))


@dataclass(frozen=True)
class Warped:
    """A global transform (:class:`~stitcher.geometry.transforms.Transform`) with a local warp:
    pixel ``x`` maps to the world where ``base`` maps ``x + d(x)`` (``mesh``).  Not linear, so
    projections and remap tables go point by point, or through :meth:`Mesh.inverse_maps`."""

    base: object
    mesh: Mesh

    @property
    def linear(self) -> None:
        return None

    @property
    def pinhole(self) -> np.ndarray:
        """The global map's linear part (a plane's stretch and the native scale are judged by it)."""
        lin = self.base.linear
        return lin if lin is not None else self.base.pinhole

    @property
    def focal(self) -> float:
        return self.base.focal

    @property
    def K(self) -> np.ndarray:
        return self.base.K

    @property
    def R(self) -> np.ndarray:
        return self.base.R

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return self.base.to_world(self.mesh.forward(points))

    def from_world(self, X: np.ndarray) -> np.ndarray:
        return self.mesh.inverse(self.base.from_world(X))

    def from_world_grid(self, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
        return self.mesh.inverse_maps(*self.base.from_world_grid(X, Y, Z))


def unwarped(t):
    """The global transform under a (possibly) warped one."""
    return t.base if isinstance(t, Warped) else t


# --------------------------------------------------------------------------------------------
# Meshes, fading, fold-overs
# --------------------------------------------------------------------------------------------
def mesh_for(shape: tuple[int, int], nodes: int = MESH_NODES) -> tuple[tuple[float, float], float, tuple[int, int]]:
    """``(origin, step, (rows, cols))`` of a mesh covering an image of ``shape`` (h, w) with
    ``nodes`` nodes along its longer side, its border nodes on the image's outer pixel edges."""
    h, w = shape[:2]
    step = max(w, h) / (nodes - 1)
    cols = int(np.ceil(w / step)) + 1
    rows = int(np.ceil(h / step)) + 1
    return (-0.5, -0.5), float(step), (rows, cols)


def grid_nodes(origin: tuple[float, float], step: float, rows: int, cols: int) -> np.ndarray:
    """Node positions (rows, cols, 2) of a mesh."""
    xs = origin[0] + step * np.arange(cols)
    ys = origin[1] + step * np.arange(rows)
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def fit_on_mesh(estimator: str, points: np.ndarray, offsets: np.ndarray, shape: tuple[int, int],
                nodes: int = MESH_NODES, **params) -> tuple[tuple[float, float], float, np.ndarray]:
    """``(origin, step, d)``: the ``estimator``'s displacement (:data:`ESTIMATORS`) on the mesh of
    an image of ``shape`` (:func:`mesh_for`).  Both estimators' fields are smooth at the scale of
    their samples (binned at 1/48 of the image), so they are evaluated at every other node and
    interpolated between: a quarter of the kernel evaluations, well under 0.01 px apart."""
    origin, step, (rows, cols) = mesh_for(shape, nodes)
    coarse = grid_nodes(origin, 2 * step, rows // 2 + 1, cols // 2 + 1)
    size = float(max(shape[:2]))
    dc = ESTIMATORS[estimator](points, offsets, coarse, size, **params)
    r, c = np.mgrid[0:rows, 0:cols]
    d = _bilinear(dc, (c / 2.0).ravel(), (r / 2.0).ravel()).reshape(rows, cols, 2)
    return origin, step, d


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def fade(nodes: np.ndarray, samples: np.ndarray, reach: float) -> np.ndarray:
    """Weights (R, C) in [0, 1] of the points ``nodes`` (R, C, 2): 1 at the samples (N, 2), falling
    smoothly to 0 at ``reach`` pixels from the nearest one, so a warp keeps the global shape
    where no match supports it (and stretches the transition over ``reach``).

    The distances come from one distance transform of the samples rasterised at reach / 32 per
    cell (a cell's size is the error, far below what the fade's smoothness notices)."""
    q = nodes.reshape(-1, 2)
    cell = reach / 32.0
    lo = np.minimum(q.min(0), samples.min(0)) - cell
    size = np.ceil((np.maximum(q.max(0), samples.max(0)) - lo) / cell).astype(int) + 2
    free = np.full((size[1], size[0]), 255, np.uint8)
    ij = np.floor((samples - lo) / cell + 0.5).astype(int)
    free[ij[:, 1], ij[:, 0]] = 0
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    g = (q - lo) / cell
    d = _bilinear(dist.astype(np.float64), g[:, 0], g[:, 1]) * cell
    return _smoothstep(1.0 - d / reach).reshape(nodes.shape[:2])


def min_jacobian(d: np.ndarray, step: float) -> float:
    """Smallest determinant of the Jacobian of ``x + d(x)`` over the mesh's cells (finite
    differences along each cell's edges, both pairs of edges)."""
    if d.shape[0] < 2 or d.shape[1] < 2:
        return 1.0
    dxx = (d[:, 1:, 0] - d[:, :-1, 0]) / step  # ∂dx/∂x on horizontal edges
    dyx = (d[:, 1:, 1] - d[:, :-1, 1]) / step
    dxy = (d[1:, :, 0] - d[:-1, :, 0]) / step
    dyy = (d[1:, :, 1] - d[:-1, :, 1]) / step
    dets = []
    for a, b in ((slice(None, -1), slice(None, -1)), (slice(1, None), slice(1, None))):
        # each cell: its top (or bottom) edge for ∂/∂x, its left (or right) edge for ∂/∂y
        J11 = 1 + dxx[a, :]
        J21 = dyx[a, :]
        J12 = dxy[:, b]
        J22 = 1 + dyy[:, b]
        dets.append(J11 * J22 - J12 * J21)
    return float(min(x.min() for x in dets))


def unfold(d: np.ndarray, step: float, floor: float = MIN_JACOBIAN) -> tuple[np.ndarray, float]:
    """``d`` scaled down (by the largest factor in [0, 1] found by bisection) until every cell's
    Jacobian determinant is at least ``floor`` and no displacement gradient reaches one (the
    inverse's fixed point then exists); returns ``(d, factor)``."""
    gradient = max(np.abs(np.diff(d, axis=0)).max(initial=0), np.abs(np.diff(d, axis=1)).max(initial=0)) / step

    def ok(s: float) -> bool:
        return min_jacobian(s * d, step) >= floor and s * gradient < 0.9

    if ok(1.0):
        return d, 1.0
    lo, hi = 0.0, 1.0
    for _ in range(12):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo * d, lo


# --------------------------------------------------------------------------------------------
# Estimators: sparse offsets → a displacement on the mesh nodes
# --------------------------------------------------------------------------------------------
def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances (len(a), len(b)) between point sets (N, 2), as one matrix product."""
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    """The thin-plate kernel r² log r = ½ r² log r², in place (0 at r = 0)."""
    small = r2 < 1e-300
    r2[small] = 1.0  # log 1 = 0
    k = np.log(r2)
    k *= r2
    k *= 0.5
    k[small] = 0.0
    return k


def _tps_fit(p: np.ndarray, t: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Thin-plate spline weights (N, 2) and affine part (3, 2) of offsets ``t`` (N, 2) at the unit-
    scaled points ``p`` (N, 2), smoothing ``lam`` (the system's diagonal, per point)."""
    n = len(p)
    K = _tps_kernel(_sqdist(p, p))
    K[np.diag_indices(n)] += lam
    P = np.c_[np.ones(n), p]
    A = np.zeros((n + 3, n + 3))
    A[:n, :n] = K
    A[:n, n:] = P
    A[n:, :n] = P.T
    b = np.zeros((n + 3, 2))
    b[:n] = t
    try:
        sol = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(A, b, rcond=None)[0]
    return sol[:n], sol[n:]


def _tps_eval(p: np.ndarray, w: np.ndarray, a: np.ndarray, q: np.ndarray) -> np.ndarray:
    return _tps_kernel(_sqdist(q, p)) @ w + np.c_[np.ones(len(q)), q] @ a


def _thin(points: np.ndarray, offsets: np.ndarray, cell: float, most: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``most`` samples: the mean point and offset of each ``cell``-pixel bin (the spline's
    system grows with the square of its points; a bin's mean is also less noisy)."""
    key = np.floor(points / cell).astype(np.int64)
    _, inv, counts = np.unique(key[:, 0] * 1_000_003 + key[:, 1], return_inverse=True, return_counts=True)
    inv = inv.ravel()
    sums_p = np.zeros((len(counts), 2))
    sums_t = np.zeros((len(counts), 2))
    np.add.at(sums_p, inv, points)
    np.add.at(sums_t, inv, offsets)
    p, t = sums_p / counts[:, None], sums_t / counts[:, None]
    if len(p) > most:
        keep = np.argsort(-counts, kind="stable")[:most]
        p, t = p[keep], t[keep]
    return p, t


def fit_elastic(points: np.ndarray, offsets: np.ndarray, nodes: np.ndarray, scale: float,
                smoothing: float = 1.0, rounds: int = 2, most: int = 400) -> np.ndarray:
    """A smoothing thin-plate spline of ``offsets`` (N, 2) at ``points`` (N, 2), evaluated at the
    mesh ``nodes`` (R, C, 2) → (R, C, 2).

    Coordinates are divided by ``scale`` (the image's longer side), so ``smoothing`` is free of
    the image size: the spline's diagonal regulariser, proportional to the image area in pixels.
    After each fit, samples whose residual exceeds 3 robust standard deviations (and 2 px) are
    dropped and the spline fitted again (``rounds`` times).
    """
    p0, t0 = _thin(points, offsets, scale / 48, most)
    if len(p0) < 3:
        return np.zeros(nodes.shape[:2] + (2,))
    p = p0 / scale
    keep = np.ones(len(p), bool)
    for n in range(rounds + 1):
        w, a = _tps_fit(p[keep], t0[keep], smoothing * 1e-3)
        if n == rounds:
            break
        res = np.hypot(*(_tps_eval(p[keep], w, a, p) - t0).T)
        sd = 1.4826 * np.median(res[keep]) + 1e-9
        new = res <= max(3 * sd, 2.0)
        if new.sum() < 3 or (new == keep).all():
            break
        keep = new
    q = nodes.reshape(-1, 2) / scale
    return _tps_eval(p[keep], w, a, q).reshape(nodes.shape[:2] + (2,))


def fit_apap(points: np.ndarray, offsets: np.ndarray, nodes: np.ndarray, scale: float,
             sigma: float = 0.12, gamma: float = 0.05, most: int = 400) -> np.ndarray:
    """Moving DLT (APAP): at each mesh node a homography from ``points`` to ``points + offsets``
    weighted by ``max(exp(-r²/σ²), γ)`` (r the distance to the node, σ = ``sigma`` × ``scale``
    pixels); the node's displacement is where its homography sends it, minus the node.

    The normal matrix of node c is ``Σ_n w_cn a_nᵀa_n`` over the two DLT rows of each point: all
    nodes at once as (nodes × N) @ (N × 81), then one batched ``eigh``.
    """
    p, t = _thin(points, offsets, scale / 48, most)
    if len(p) < 8:
        return np.zeros(nodes.shape[:2] + (2,))
    try:
        src, Ts = hartley_normalize(p)
        dst, Td = hartley_normalize(p + t)
    except DegenerateError:  # coincident points: no local model to fit
        return np.zeros(nodes.shape[:2] + (2,))
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    z, o = np.zeros_like(x), np.ones_like(x)
    r1 = np.stack([z, z, z, -x, -y, -o, v * x, v * y, v], 1)
    r2 = np.stack([x, y, o, z, z, z, -u * x, -u * y, -u], 1)
    outer = (r1[:, :, None] * r1[:, None, :] + r2[:, :, None] * r2[:, None, :]).reshape(len(p), 81)
    q = nodes.reshape(-1, 2)
    d2 = _sqdist(q, p)
    W = np.maximum(np.exp(-d2 / (sigma * scale) ** 2), gamma)
    M = (W @ outer).reshape(-1, 9, 9)
    _, vecs = np.linalg.eigh(M)
    h = vecs[:, :, 0].reshape(-1, 3, 3)
    H = np.linalg.inv(Td) @ h @ Ts  # (nodes, 3, 3), pixels → pixels
    qh = np.einsum("nij,nj->ni", H, np.c_[q, np.ones(len(q))])
    with np.errstate(divide="ignore", invalid="ignore"):
        moved = qh[:, :2] / qh[:, 2:3]
    d = moved - q
    d[~np.isfinite(d).all(1)] = 0.0
    return d.reshape(nodes.shape[:2] + (2,))


#: The local-warp estimators by name (what ``bench parallax`` compares).
ESTIMATORS = {"elastic": fit_elastic, "apap": fit_apap}

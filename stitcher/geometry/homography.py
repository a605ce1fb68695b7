"""Homography estimation primitives, written here (no OpenCV / scikit-image estimators).

Conventions
-----------
* Points are ``(N, 2)`` float64 arrays of pixel coordinates ``(x, y)``; pixel centres at integers.
* A homography ``H`` is a ``(3, 3)`` float64 array mapping ``src -> dst``:
  ``dst ~ H @ [x, y, 1]``. Stacks of hypotheses are ``(B, 3, 3)``.
* Every residual function returns **squared** distances in the units of the input points
  (pixels² for pixel input), shape ``(N,)`` for one ``H`` or ``(B, N)`` for a stack.

Contents: Hartley normalisation, (weighted) normalised DLT, a batched 4-point minimal solver with
degeneracy flags, residuals (one-way transfer, symmetric transfer, Sampson), a
Levenberg–Marquardt maximum-likelihood refinement of the symmetric transfer error, and robust
estimation: the homography's estimator for the RANSAC loop (:mod:`.ransac`), and
:func:`find_homography` — samples in batches, local optimisation, then DLT on all inliers, LM on
the symmetric transfer error and the inliers recomputed once from the final ``H``, all in
Hartley-normalised coordinates (each point set normalised once; the inlier threshold scaled by
the destination's normalisation) — and :func:`refit_homography` for a known model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DegenerateError, InputError
from .optimize import Linearization, LMOptions, levenberg_marquardt
from .ransac import Ransac, RansacOptions, in_input_order, prepared_points

__all__ = [
    "hartley_normalize",
    "dlt",
    "solve_minimal",
    "transfer_error",
    "symmetric_transfer_error",
    "sampson_error",
    "refine_lm",
    "RefineResult",
    "apply_homography",
    "normalize_h",
    "HomographyEstimator",
    "HomographyFit",
    "find_homography",
    "refit_homography",
]

SAMPLE_SIZE = 4
#: LM stops when a step would lower the symmetric transfer cost by less than this fraction; at
#: 1e-6 the remaining change of H is far below 0.01 px, and each further step costs an evaluation.
_LM_REL_TOL = 1e-6

SQRT2 = np.sqrt(2.0)

#: Triangle determinants (twice the signed area, in Hartley-normalised units where the mean
#: distance to the centroid is √2) below this count as collinear.  Normalised units make the
#: tolerance independent of image size.
COLLINEAR_TOL = 1e-9


# --------------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------------
def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map ``(N, 2)`` points by one ``(3, 3)`` homography; returns ``(N, 2)`` float64.

    Points that map to infinity (third coordinate 0) come back as ``inf``/``nan``; callers that
    care check ``np.isfinite``.
    """
    H = np.asarray(H, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    w = H[2, 0] * p[:, 0] + H[2, 1] * p[:, 1] + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (H[0, 0] * p[:, 0] + H[0, 1] * p[:, 1] + H[0, 2]) / w
        y = (H[1, 0] * p[:, 0] + H[1, 1] * p[:, 1] + H[1, 2]) / w
    return np.stack([x, y], axis=1)


def normalize_h(H: np.ndarray) -> np.ndarray | None:
    """Scale ``H`` so that ``H[2, 2] == 1``; ``None`` when that is impossible or not finite."""
    H = np.asarray(H, dtype=np.float64)
    scale = np.abs(H).max()
    if not np.isfinite(scale) or scale == 0 or abs(H[2, 2]) <= 1e-12 * scale:
        return None
    Hn = H / H[2, 2]
    return Hn if np.all(np.isfinite(Hn)) else None


# --------------------------------------------------------------------------------------------
# Normalisation and DLT
# --------------------------------------------------------------------------------------------
def hartley_normalize(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation: centroid to the origin, mean distance to it √2.

    Parameters
    ----------
    points : (N, 2) array_like
        Pixel coordinates (x, y).

    Returns
    -------
    normalized : (N, 2) ndarray
        ``T`` applied to the points.
    T : (3, 3) ndarray
        The similarity with ``normalized ~ T @ [x, y, 1]``.

    Raises
    ------
    DegenerateError
        When all points coincide (the mean distance is zero), instead of dividing by zero.
    """
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    d = p - c
    mean_dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2).mean()
    # Relative test: points that differ only by rounding at the magnitude of the coordinates are
    # coincident for every practical purpose.
    if not np.isfinite(mean_dist) or mean_dist <= 1e-12 * (1.0 + np.abs(c).max()):
        raise DegenerateError(
            f"all {len(p)} points coincide at ({c[0]:.6g}, {c[1]:.6g}); "
            "a homography needs at least 4 distinct, non-collinear points"
        )
    s = SQRT2 / mean_dist
    T = np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])
    return d * s, T


def _dlt_normalized(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    """DLT on already normalised points; returns a (3, 3) H (arbitrary scale).

    Solves ``A h = 0`` through the eigenvector of ``AᵀA`` with the smallest eigenvalue; with
    normalised coordinates ``AᵀA`` is well conditioned and a 9×9 ``eigh`` is far cheaper than an
    SVD of the (2N, 9) matrix for thousands of points.
    """
    n = len(src)
    # Aᵀ stored (9, 2N): the first N columns are the x-equations, the last N the y-equations;
    # building it row by row keeps every operation on a contiguous length-N vector.
    At = np.zeros((9, 2 * n))
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    At[0, :n] = At[3, n:] = -x
    At[1, :n] = At[4, n:] = -y
    At[2, :n] = At[5, n:] = -1.0
    np.multiply(u, x, out=At[6, :n])
    np.multiply(u, y, out=At[7, :n])
    At[8, :n] = u
    np.multiply(v, x, out=At[6, n:])
    np.multiply(v, y, out=At[7, n:])
    At[8, n:] = v
    if w is not None:
        sw = np.sqrt(w)
        At[:, :n] *= sw
        At[:, n:] *= sw
    M = At @ At.T
    evals, evecs = np.linalg.eigh(M)
    # Rank test: a unique solution needs the second-smallest eigenvalue clearly above zero.
    if not np.isfinite(evals).all() or evals[1] <= 1e-12 * max(evals[-1], 1e-300):
        raise DegenerateError(
            f"the {n} correspondences do not determine a homography "
            "(points collinear or too few distinct points)"
        )
    return evecs[:, 0].reshape(3, 3)


def dlt(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Normalised (optionally weighted) direct linear transform for N ≥ 4 correspondences.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Corresponding pixel coordinates (x, y); ``dst ~ H src``.
    weights : (N,) array_like, optional
        Non-negative weight of each correspondence in the algebraic least squares.

    Returns
    -------
    H : (3, 3) ndarray
        float64, ``H[2, 2] == 1``.

    Raises
    ------
    DegenerateError
        Coincident or collinear points, or an ``H`` that maps the origin to infinity.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or len(src) < 4:
        raise DegenerateError(
            f"dlt needs two (N, 2) arrays with N >= 4, got {src.shape} and {dst.shape}"
        )
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    sn, Ts = hartley_normalize(src)
    dn, Td = hartley_normalize(dst)
    Hn = _dlt_normalized(sn, dn, w)
    H = normalize_h(np.linalg.solve(Td, Hn @ Ts))
    if H is None:
        raise DegenerateError("the fitted homography maps the image origin to infinity")
    return H


# --------------------------------------------------------------------------------------------
# Batched minimal solver
# --------------------------------------------------------------------------------------------
# Triangles of a 4-point sample whose determinants the solver needs, as (a, b, c) index triples:
# det(p2,p3,p4), det(p3,p1,p4), det(p1,p2,p4), det(p1,p2,p3) (1-based in the names).
_TRI_A, _TRI_B, _TRI_C = np.array([1, 2, 0, 0]), np.array([2, 0, 1, 1]), np.array([3, 3, 3, 2])
# Rows of adj([p1 p2 p3]) are p2×p3, p3×p1, p1×p2.
_ADJ_A, _ADJ_B = np.array([1, 2, 0]), np.array([2, 0, 1])


def _triangle_dets(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Determinants ``det(p_a, p_b, p_c)`` of (x, y, 1) points for the four triangles (B, 4).

    ``x``, ``y`` are (B, 4); for points with w = 1 the determinant is twice the signed area,
    ``(x_b − x_a)(y_c − y_a) − (x_c − x_a)(y_b − y_a)``.
    """
    xa, ya = x[:, _TRI_A], y[:, _TRI_A]
    return (x[:, _TRI_B] - xa) * (y[:, _TRI_C] - ya) - (x[:, _TRI_C] - xa) * (y[:, _TRI_B] - ya)


def solve_minimal(src4: np.ndarray, dst4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve B four-point homography problems at once.

    Uses the projective-basis construction ``H = M_dst M_src⁻¹`` (each ``M`` maps the canonical
    projective basis to the four points), which needs only cross and dot products: no SVD, no
    Python loop over samples.

    Parameters
    ----------
    src4, dst4 : (B, 4, 2) ndarray
        Sample points (x, y).  Best passed Hartley-normalised so that :data:`COLLINEAR_TOL`
        is meaningful.

    Returns
    -------
    H : (B, 3, 3) ndarray
        Homographies (arbitrary scale); rows of invalid samples are meaningless but finite.
    valid : (B,) bool ndarray
        False for degenerate samples: three collinear points in either image, or triangles whose
        orientation is not consistent between the images (the sign of ``det(src triangle) ·
        det(dst triangle)`` must agree for all four triangles, as it does for any homography with
        all points in front of the camera).
    """
    src4 = np.asarray(src4, dtype=np.float64)
    dst4 = np.asarray(dst4, dtype=np.float64)
    x, y = src4[..., 0], src4[..., 1]  # (B, 4) each: every operation runs over all samples
    u, v = dst4[..., 0], dst4[..., 1]
    Ds = _triangle_dets(x, y)
    Dd = _triangle_dets(u, v)
    prod = Ds * Dd
    valid = (np.abs(Ds) > COLLINEAR_TOL).all(1) & (np.abs(Dd) > COLLINEAR_TOL).all(1)
    valid &= (prod > 0).all(1) | (prod < 0).all(1)
    # M_src⁻¹ ∝ diag(1/Ds[:3]) adj([p1 p2 p3]) and M_dst = [Dd_k pd_k], so
    # H = Σ_k (Dd_k / Ds_k) pd_k ⊗ adj_k, where adj_k = p_a × p_b for (a, b) in _ADJ_A/_ADJ_B.
    ratio = Dd[:, :3] / np.where(valid[:, None], Ds[:, :3], 1.0)  # (B, 3)
    xa, ya, xb, yb = x[:, _ADJ_A], y[:, _ADJ_A], x[:, _ADJ_B], y[:, _ADJ_B]
    adj = np.empty((len(x), 3, 3))  # (B, k, j): row k of adj([p1 p2 p3])
    adj[:, :, 0] = ya - yb
    adj[:, :, 1] = xb - xa
    adj[:, :, 2] = xa * yb - xb * ya
    M = np.empty((len(x), 3, 3))  # (B, i, k): column k is ratio_k · (u_k, v_k, 1)
    M[:, 0] = u[:, :3] * ratio
    M[:, 1] = v[:, :3] * ratio
    M[:, 2] = ratio
    return M @ adj, valid


# --------------------------------------------------------------------------------------------
# Residuals
# --------------------------------------------------------------------------------------------
def homogeneous_t(points: np.ndarray) -> np.ndarray:
    """(N, 2) points → (3, N) homogeneous coordinates, transposed for :func:`transfer_error_t`."""
    out = np.empty((3, len(points)))
    out[:2] = points.T
    out[2] = 1.0
    return out


def transfer_error_t(H: np.ndarray, src_h: np.ndarray, dst_t: np.ndarray) -> np.ndarray:
    """Hot-path one-way transfer error on pre-transposed points.

    ``H`` (B, 3, 3), ``src_h`` (3, N) from :func:`homogeneous_t`, ``dst_t`` (2, N); returns the
    squared errors (B, N).  All B·3 projections are one (3B × 3) @ (3 × N) matrix product, and
    the rest is done in place.  Points mapped to infinity give ``inf`` or ``nan``; both fail
    every ``err < threshold`` test, which is all the RANSAC loop asks of them.
    """
    B = H.shape[0]
    P = (H.reshape(3 * B, 3) @ src_h).reshape(B, 3, -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = np.divide(1.0, P[:, 2])
        ex = P[:, 0] * inv_w
        ex -= dst_t[0]
        ex *= ex
        ey = np.multiply(P[:, 1], inv_w, out=inv_w)
        ey -= dst_t[1]
        ey *= ey
        ex += ey
    return ex


def transfer_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """One-way transfer error ``‖dst − π(H src)‖²`` (squared, in dst units).

    Parameters
    ----------
    H : (3, 3) or (B, 3, 3) ndarray
    src, dst : (N, 2) ndarray

    Returns
    -------
    (N,) or (B, N) ndarray
        Squared distances; ``inf`` where a point maps to infinity.
    """
    H = np.asarray(H, dtype=np.float64)
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    e = transfer_error_t(H.reshape(-1, 3, 3), homogeneous_t(src), dst.T)
    e = np.where(np.isfinite(e), e, np.inf)
    return e[0] if H.ndim == 2 else e


def symmetric_transfer_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Symmetric transfer error ``‖dst − π(H src)‖² + ‖src − π(H⁻¹ dst)‖²`` (squared).

    Shapes as in :func:`transfer_error`.  Singular hypotheses give ``inf``.
    """
    H = np.asarray(H, dtype=np.float64)
    fwd = transfer_error(H, src, dst)
    with np.errstate(all="ignore"):
        try:
            Hinv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            return np.full_like(fwd, np.inf)
    return fwd + transfer_error(Hinv, dst, src)


def sampson_error(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Sampson (first-order geometric) error of the homography constraint (squared).

    For the two algebraic residuals ``e = (x' c − a, y' c − b)`` with ``(a, b, c) = H x``, this is
    ``eᵀ (J Jᵀ)⁻¹ e`` where ``J`` is the 2×4 Jacobian of ``e`` with respect to ``(x, y, x', y')``
    (Hartley & Zisserman, §4.2.6).  It approximates the Gold Standard (reprojection) error, which
    distributes the error over both images.  Shapes as in :func:`transfer_error`.
    """
    H = np.asarray(H, dtype=np.float64)[..., None]
    x, y = src[:, 0], src[:, 1]
    xp, yp = dst[:, 0], dst[:, 1]
    a = H[..., 0, 0, :] * x + H[..., 0, 1, :] * y + H[..., 0, 2, :]
    b = H[..., 1, 0, :] * x + H[..., 1, 1, :] * y + H[..., 1, 2, :]
    c = H[..., 2, 0, :] * x + H[..., 2, 1, :] * y + H[..., 2, 2, :]
    e1 = xp * c - a
    e2 = yp * c - b
    j11 = xp * H[..., 2, 0, :] - H[..., 0, 0, :]
    j12 = xp * H[..., 2, 1, :] - H[..., 0, 1, :]
    j21 = yp * H[..., 2, 0, :] - H[..., 1, 0, :]
    j22 = yp * H[..., 2, 1, :] - H[..., 1, 1, :]
    c2 = c * c
    m11 = j11 * j11 + j12 * j12 + c2
    m22 = j21 * j21 + j22 * j22 + c2
    m12 = j11 * j21 + j12 * j22
    det = m11 * m22 - m12 * m12
    with np.errstate(divide="ignore", invalid="ignore"):
        err = (m22 * e1 * e1 - 2 * m12 * e1 * e2 + m11 * e2 * e2) / det
    return np.where(np.isfinite(err), err, np.inf)


# --------------------------------------------------------------------------------------------
# Maximum-likelihood refinement
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`refine_lm`.

    Attributes
    ----------
    H : (3, 3) ndarray
        Refined homography, ``H[2, 2] == 1``.
    cost_initial, cost_final : float
        Sum of symmetric transfer errors (pixels²) before and after.
    iterations : int
        Accepted + rejected LM steps taken.
    reason : str
        Why it stopped: ``"converged"``, ``"max_iterations"``, ``"no_progress"`` or ``"skipped"``.
    """

    H: np.ndarray
    cost_initial: float
    cost_final: float
    iterations: int
    reason: str


def _sym_residuals_and_jacobian(
    h8: np.ndarray,
    src_t: np.ndarray,
    dst_t: np.ndarray,
    J: np.ndarray,
    w_fwd: float = 1.0,
    w_bwd: float = 1.0,
) -> np.ndarray | None:
    """Weighted residuals (4, N) of the symmetric transfer error; the Jacobian goes into ``J``.

    Points come transposed, ``src_t``/``dst_t`` of shape (2, N), so that every array operation
    runs over the long point axis (numpy is slow on short trailing axes).  ``H = [h8, 1]``;
    residual rows are (forward x, forward y, backward x, backward y), the forward ones multiplied
    by ``w_fwd`` and the backward ones by ``w_bwd``.  ``J`` (9, 4, N) receives the derivatives:
    ``J[k]`` by entry k of ``H`` (row-major), only ``J[:8]`` meaningful.  It is a caller-owned
    buffer reused across LM iterations and must start zeroed: the structurally zero entries
    (e.g. ∂u/∂H_1l) are never written.  The inverse part uses ``d(H⁻¹) = −H⁻¹ dH H⁻¹``.
    Returns ``None`` when ``H`` is singular or a point maps to infinity.
    """
    H = np.append(h8, 1.0).reshape(3, 3)
    try:
        G = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return None
    x, y = src_t
    p = H[:, :2] @ src_t + H[:, 2:3]  # (3, N)
    q = G[:, :2] @ dst_t + G[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_c = 1.0 / p[2]
        inv_q = 1.0 / q[2]
    if not (np.isfinite(inv_c).all() and np.isfinite(inv_q).all()):
        return None
    u = p[:2] * inv_c  # (2, N) forward-projected src
    v = q[:2] * inv_q  # (2, N) backward-projected dst
    r = np.empty((4, len(x)))
    np.subtract(u, dst_t, out=r[:2])
    np.subtract(v, src_t, out=r[2:])
    r[:2] *= w_fwd
    r[2:] *= w_bwd
    Jk = J.reshape(3, 3, 4, -1)  # (row k of H, column l of H, residual, N)
    # forward: du/dH_0l = X_l/c, dv/dH_1l = X_l/c, d(u, v)/dH_2l = -(u, v) X_l/c
    wc = w_fwd * inv_c
    xc = (x * wc, y * wc, wc)
    for l in range(3):  # three columns of H, not a loop over points
        Jk[0, l, 0] = xc[l]
        Jk[1, l, 1] = xc[l]
        np.multiply(u, -xc[l], out=Jk[2, l, :2])
    # backward: d v_i / d H_kl = -(G[i,k] - v_i G[2,k]) q_l / q2
    qn = q * (w_bwd * inv_q)  # (3, N), weight folded in
    A = v[:, None, :] * G[2][None, :, None] - G[:2, :, None]  # (i, k, N), already negated
    np.multiply(A.transpose(1, 0, 2)[:, None, :, :], qn[None, :, None, :], out=Jk[:, :, 2:])
    return r


def _refine_normalized(
    Hn: np.ndarray,
    sn: np.ndarray,
    dn: np.ndarray,
    s_src: float,
    s_dst: float,
    max_iterations: int,
    rel_tol: float,
) -> tuple[np.ndarray, float, float, int, str]:
    """LM on Hartley-normalised points (see :func:`refine_lm`), by the shared
    :func:`stitcher.geometry.optimize.levenberg_marquardt`.

    ``s_src`` and ``s_dst`` are the normalisation scales; residuals are divided by them so that
    the objective is the symmetric transfer error in *pixels*.  This problem gets its Jacobian
    almost for free with its residuals, so each evaluation forms the 8 × 8 normal equations at
    once, from one Jacobian buffer reused by every evaluation.
    """
    n = len(sn)
    src_t = np.ascontiguousarray(sn.T)
    dst_t = np.ascontiguousarray(dn.T)
    J = np.zeros((9, 4, n))
    J8 = J.reshape(9, -1)[:8]  # (8, 4N) view: the free parameters
    w_fwd, w_bwd = 1.0 / s_dst, 1.0 / s_src

    def evaluate(h8: np.ndarray) -> Linearization | None:
        with np.errstate(all="ignore"):
            r = _sym_residuals_and_jacobian(h8, src_t, dst_t, J, w_fwd, w_bwd)
        if r is None:
            return None
        r = r.ravel()
        cost = float(r @ r)
        if not np.isfinite(cost):
            return None
        return Linearization(cost, (J8 @ J8.T, J8 @ r))

    h = Hn.ravel()[:8] / Hn[2, 2]
    res = levenberg_marquardt(h, evaluate, LMOptions(max_iterations=max_iterations, rel_tol=rel_tol))
    if res.reason == "skipped":
        return Hn, np.nan, np.nan, 0, "skipped"
    return np.append(res.x, 1.0).reshape(3, 3), res.cost_initial, res.cost, res.iterations, res.reason


def refine_lm(
    H: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    *,
    max_iterations: int = 10,
    rel_tol: float = 1e-9,
) -> RefineResult:
    """Maximum-likelihood refinement: Levenberg–Marquardt on the symmetric transfer error.

    Minimises ``Σ ‖dst − π(H src)‖² + ‖src − π(H⁻¹ dst)‖²`` (pixels²) over the 8 free entries
    of ``H`` (``H[2, 2] = 1``), in Hartley-normalised coordinates of the given points for
    conditioning, with an analytic Jacobian.

    Stopping rule: stop when an accepted step lowers the cost by less than ``rel_tol`` of it, or
    the Gauss–Newton model predicts less than that for the next step, when the cost is ~0, when the damping exceeds 1e10 without an improving step (a numerical
    minimum), or after ``max_iterations`` steps.  The result is never worse than the input: a
    rejected step leaves ``H`` unchanged.

    Parameters
    ----------
    H : (3, 3) ndarray
        Initial estimate mapping ``src -> dst``.
    src, dst : (N, 2) ndarray
        Inlier correspondences (x, y), N ≥ 4.

    Returns
    -------
    RefineResult
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    H0 = normalize_h(H)
    if H0 is None or len(src) < 4:
        return RefineResult(np.asarray(H, float), np.nan, np.nan, 0, "skipped")
    try:
        sn, Ts = hartley_normalize(src)
        dn, Td = hartley_normalize(dst)
    except DegenerateError:
        return RefineResult(H0, np.nan, np.nan, 0, "skipped")
    Hn = normalize_h(Td @ H0 @ np.linalg.inv(Ts))
    if Hn is None:
        return RefineResult(H0, np.nan, np.nan, 0, "skipped")
    Hr, c0, c1, it, reason = _refine_normalized(Hn, sn, dn, Ts[0, 0], Td[0, 0], max_iterations, rel_tol)
    if reason == "skipped":
        return RefineResult(H0, c0, c1, it, reason)
    Hpix = normalize_h(np.linalg.solve(Td, Hr @ Ts))
    if Hpix is None:
        return RefineResult(H0, c0, c0, it, "no_progress")
    return RefineResult(Hpix, c0, c1, it, reason)


# --------------------------------------------------------------------------------------------
# Robust estimation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HomographyFit:
    """Result of :func:`find_homography`.

    Attributes
    ----------
    H : (3, 3) ndarray or None
        float64, maps src (x, y) → dst (x, y), ``H[2, 2] == 1``; ``None`` when it failed.
    inliers : (N,) bool ndarray
        Correspondences whose one-way transfer error under the final ``H`` is below the threshold
        (all False on failure).
    success : bool
    reason : str
        ``"ok"`` or what went wrong, in words a user can act on.
    iterations : int
        Number of hypotheses (4-point samples) drawn.
    inlier_rms : float
        RMS one-way transfer error of the inliers, pixels (``nan`` on failure).
    threshold : float
        The inlier threshold that was used, pixels.
    """

    H: np.ndarray | None
    inliers: np.ndarray
    success: bool
    reason: str
    iterations: int
    inlier_rms: float
    threshold: float = field(default=np.nan)

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def _failure(n: int, reason: str, iterations: int, thr: float) -> HomographyFit:
    return HomographyFit(None, np.zeros(n, dtype=bool), False, reason, iterations, np.nan, thr)


class HomographyEstimator:
    """4-point homographies on Hartley-normalised points (``sn`` → ``dn``, both (N, 2)), for the
    RANSAC loop (:class:`~stitcher.geometry.ransac.Ransac`): the batched minimal solver, one-way
    transfer errors, and the DLT for local optimisation."""

    sample_size = SAMPLE_SIZE

    def __init__(self, sn: np.ndarray, dn: np.ndarray) -> None:
        self.sn, self.dn = sn, dn
        self.n = len(sn)
        self.sh = homogeneous_t(sn)  # (3, N): the layout the hot-path residual wants
        self.dt = np.ascontiguousarray(dn.T)

    def minimal(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return solve_minimal(self.sn[samples], self.dn[samples])

    def errors(self, models: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        if subset is None:
            return transfer_error_t(models, self.sh, self.dt)
        return transfer_error_t(models, self.sh[:, subset], self.dt[:, subset])

    def fit(self, indices: np.ndarray) -> np.ndarray:
        return _dlt_normalized(self.sn[indices], self.dn[indices], None)


def find_homography(
    src: np.ndarray,
    dst: np.ndarray,
    *,
    sigma: float = 1.0,
    threshold: float | None = None,
    confidence: float = 0.999,
    max_iters: int = 10_000,
    scores: np.ndarray | None = None,
    seed: int | np.random.Generator | None = None,
    options: RansacOptions | None = None,
    min_support: int | None = None,
) -> HomographyFit:
    """Robustly fit a homography mapping ``src`` → ``dst``.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Putative correspondences, pixel coordinates (x, y), N ≥ 4.
    sigma : float
        Expected noise of inlier coordinates, pixels.
    threshold : float, optional
        Inlier threshold on the one-way transfer error ``‖dst − π(H src)‖``, pixels.  Defaults
        to ``√5.99 · sigma``, the 95 % χ² bound for 2 degrees of freedom.
    confidence : float
        Probability of having drawn at least one all-inlier sample when the loop stops.
    max_iters : int
        Upper bound on the number of 4-point samples.
    scores : (N,) array_like, optional
        Match quality, lower is better (e.g. Lowe's ratio).  When given, samples are drawn
        progressively from the best matches first (PROSAC).
    seed : int or numpy.random.Generator, optional
        Same seed → same result.
    options : RansacOptions, optional
        Full settings, instead of ``sigma``, ``threshold``, ``confidence`` and ``max_iters``
        (giving both is refused, unless the keywords keep their defaults).
    min_support : int, optional
        The least support worth finding (e.g. what a verification test will ask of the result):
        while no model has that many inliers, sampling stops once such a model would have been
        found with ``confidence``, and the best model found so far is returned.  A pair that
        cannot pass then costs hundreds of samples instead of ``max_iters``.

    Returns
    -------
    HomographyFit
        On degenerate data (collinear, duplicated or identical points, no consensus) the result
        has ``success=False`` and a ``reason``; it never contains NaN.

    Raises
    ------
    InputError (a ValueError)
        Fewer than 4 points, mismatched shapes or non-finite coordinates.
    """
    given = {"sigma": (sigma, 1.0), "threshold": (threshold, None), "confidence": (confidence, 0.999),
             "max_iters": (max_iters, 10_000), "min_support": (min_support, None)}
    if options is not None:
        clash = [f"{k}={v!r}" for k, (v, default) in given.items() if v != default]
        if clash:
            raise InputError(f"find_homography got options= and {', '.join(clash)}: give the settings in one place "
                             "(options=RansacOptions(...) or the keywords)")
    opts = options or RansacOptions(sigma=sigma, threshold=threshold, confidence=confidence, max_iters=max_iters,
                                    min_support=min_support)
    src, dst, order, rng = prepared_points(src, dst, scores, seed, SAMPLE_SIZE, "homography")
    n = len(src)
    thr = opts.inlier_threshold

    try:
        sn, Ts = hartley_normalize(src)
        dn, Td = hartley_normalize(dst)
    except DegenerateError as exc:
        return _failure(n, f"degenerate input: {exc}", 0, thr)
    thr_n = thr * Td[0, 0]
    thr2 = thr_n * thr_n
    found = Ransac(HomographyEstimator(sn, dn), thr2, opts, rng, prosac=order is not None).run()
    if found.model is None:
        if found.valid_samples == 0:
            return _failure(
                n,
                "every sample was degenerate: the points are collinear, duplicated or "
                "otherwise cannot determine a homography",
                found.iterations,
                thr,
            )
        return _failure(
            n, f"no consensus: no hypothesis had at least {SAMPLE_SIZE} inliers within {thr:.3g} px",
            found.iterations, thr
        )

    return _finish(src, dst, sn, dn, Ts, Td, found.model, found.err2 < thr2, thr, found.iterations, order, opts)


def refit_homography(
    src: np.ndarray,
    dst: np.ndarray,
    H: np.ndarray,
    *,
    threshold: float,
    options: RansacOptions | None = None,
) -> HomographyFit:
    """Maximum-likelihood refit of a known good ``H`` on the correspondences it explains.

    The step after guided matching in Hartley & Zisserman's algorithm 4.6: the correspondences
    were searched near their positions predicted by ``H``, so no new consensus has to be found;
    the inliers of ``H`` at ``threshold`` are refit (DLT, then LM on the symmetric transfer error,
    as at the end of :func:`find_homography`) and the inliers are recomputed from the result.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Correspondences, pixel coordinates (x, y), N ≥ 4.
    H : (3, 3) ndarray
        Current model, maps ``src`` → ``dst``.
    threshold : float
        Inlier threshold on the one-way transfer error, pixels.

    Returns
    -------
    HomographyFit
        ``iterations`` is 0 (no sampling); ``success=False`` with a reason when ``H`` explains
        fewer than 4 correspondences or they do not determine a homography.
    """
    opts = options or RansacOptions(threshold=threshold)
    src, dst, _, _ = prepared_points(src, dst, None, None, SAMPLE_SIZE, "homography")
    n = len(src)
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise InputError(f"H must be a finite 3x3 matrix, got shape {H.shape}")
    try:
        sn, Ts = hartley_normalize(src)
        dn, Td = hartley_normalize(dst)
    except DegenerateError as exc:
        return _failure(n, f"degenerate input: {exc}", 0, threshold)
    H_n = Td @ H @ np.linalg.inv(Ts)
    inl = transfer_error(H_n, sn, dn) < (threshold * Td[0, 0]) ** 2
    if np.count_nonzero(inl) < SAMPLE_SIZE:
        return _failure(n, f"the model explains only {np.count_nonzero(inl)} of {n} correspondences", 0, threshold)
    return _finish(src, dst, sn, dn, Ts, Td, H_n, inl, threshold, 0, None, opts)


def _finish(src, dst, sn, dn, Ts, Td, H_n, inl, thr, iterations, order, opts) -> HomographyFit:
    """DLT on all inliers, LM on the symmetric transfer error, inliers recomputed once."""
    n = len(src)
    thr2_n = (thr * Td[0, 0]) ** 2
    try:
        Hn = _dlt_normalized(sn[inl], dn[inl], None) if inl.sum() > SAMPLE_SIZE else H_n
    except DegenerateError:
        return _failure(
            n, "the inliers are collinear or coincident; they do not determine a homography", iterations, thr
        )
    # Keep the consensus model if the global refit (rarely) loses support.
    if np.count_nonzero(transfer_error(Hn, sn, dn) < thr2_n) < inl.sum():
        Hn = H_n
    Hn = normalize_h(Hn)
    if Hn is None:
        return _failure(n, "the fitted homography maps the origin to infinity", iterations, thr)
    Hr, *_ = _refine_normalized(Hn, sn[inl], dn[inl], Ts[0, 0], Td[0, 0], opts.lm_iterations, _LM_REL_TOL)
    H = normalize_h(np.linalg.solve(Td, Hr @ Ts))
    if H is None:
        return _failure(n, "the fitted homography is singular or maps the origin to infinity", iterations, thr)
    err2 = transfer_error(H, src, dst)
    final = err2 < thr * thr
    if final.sum() < SAMPLE_SIZE:
        return _failure(n, "refinement left fewer than 4 inliers", iterations, thr)
    if abs(np.linalg.det(H)) < 1e-12 * np.abs(H).max() ** 3:
        return _failure(n, "the fitted homography is singular", iterations, thr)
    rms = float(np.sqrt(err2[final].mean()))
    return HomographyFit(H, in_input_order(final, order), True, "ok", int(iterations), rms, thr)

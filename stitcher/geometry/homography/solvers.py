"""Linear homography solvers: Hartley normalisation, the (weighted) normalised DLT and a batched
4-point minimal solver with degeneracy flags, and the small helpers they share.

Points are ``(N, 2)`` float64 (x, y) pixels; a homography is a ``(3, 3)`` float64 array mapping
``src -> dst`` (``dst ~ H @ [x, y, 1]``), stacks of hypotheses ``(B, 3, 3)``.
"""

from __future__ import annotations

import numpy as np

from ...errors import DegenerateError

__all__ = ["apply_homography", "normalize_h", "hartley_normalize", "dlt", "solve_minimal"]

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

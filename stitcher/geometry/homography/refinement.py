"""Maximum-likelihood refinement of a homography: Levenberg–Marquardt on the symmetric transfer
error (:func:`refine_lm`), in Hartley-normalised coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import DegenerateError
from ..optimize import Linearization, LMOptions, levenberg_marquardt
from .solvers import hartley_normalize, normalize_h

__all__ = ["RefineResult", "refine_lm"]

#: LM stops when a step would lower the symmetric transfer cost by less than this fraction; at
#: 1e-6 the remaining change of H is far below 0.01 px, and each further step costs an evaluation.
_LM_REL_TOL = 1e-6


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

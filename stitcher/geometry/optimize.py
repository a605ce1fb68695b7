"""Non-linear least squares: one Levenberg–Marquardt loop, block-sparse problems, robust weights.

Every refinement in stitcher goes through :func:`levenberg_marquardt`: the maximum-likelihood
refinement of one homography (:mod:`stitcher.geometry.homography`, an 8-parameter dense problem), the joint
refinement of a panorama's homographies and the bundle adjustment of its cameras
(:mod:`stitcher.registration.bundle`, block-sparse problems built with :class:`BlockSparseProblem`).

A problem hands the loop an ``evaluate(x)`` function that returns a :class:`Linearization` (the
cost at ``x`` and, on demand, the normal equations ``JᵀJ``, ``Jᵀr`` there) or ``None`` where the
model is undefined (a singular map, a point sent to infinity).  Asking for the normal equations
only when a step is accepted lets a problem whose Jacobian is costly pay for residuals alone on a
rejected step, while a problem that gets its Jacobian almost for free with its residuals (the
pair refinement) computes both at once.

Robust pieces: :func:`huber_weights` (IRLS weights of the Huber loss) and
:func:`location_sigma` (each correspondence's expected location error from its keypoint sizes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = [
    "LMOptions",
    "LMResult",
    "Linearization",
    "levenberg_marquardt",
    "BlockSparseProblem",
    "huber_weights",
    "location_sigma",
    "HUBER_K",
]

#: Huber threshold in robust standard deviations (1.345: 95 % efficiency on Gaussian errors).
HUBER_K = 1.345

#: Normal equations up to this many free parameters are solved densely (a Cholesky-sized solve of
#: 1500 unknowns is a few tens of ms); larger ones as sparse matrices.
DENSE_MAX = 1500


@dataclass(frozen=True)
class LMOptions:
    """Settings of :func:`levenberg_marquardt`.

    Attributes
    ----------
    max_iterations : int
        Steps tried (accepted or rejected) before giving up.
    damping : float
        Initial damping λ; the step solves ``(JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr`` (Marquardt's scaling).
    max_damping : float
        Stop (at a numerical minimum) when no step lowers the cost even with this much damping.
    rel_tol : float
        Converged when an accepted step lowers the cost by less than this fraction of it.
    model_stop : bool
        Also converged when the linearised model predicts less than ``rel_tol`` for the next step
        (near the undamped model), which saves an evaluation.
    """

    max_iterations: int = 20
    damping: float = 1e-3
    max_damping: float = 1e10
    rel_tol: float = 1e-8
    model_stop: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, (int, np.integer)) \
                or self.max_iterations < 0:
            raise InputError(f"LMOptions.max_iterations={self.max_iterations!r}: must be a whole number, 0 or more")
        for name in ("damping", "max_damping", "rel_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(v) or v <= 0:
                raise InputError(f"LMOptions.{name}={v!r}: must be a finite number above 0")
        if not isinstance(self.model_stop, bool):
            raise InputError(f"LMOptions.model_stop={self.model_stop!r}: must be True or False")
        if self.max_damping < self.damping:
            raise InputError(f"LMOptions: max_damping={self.max_damping!r} is below damping={self.damping!r}")


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : (P,) ndarray
        The parameters reached (never worse than the start: rejected steps are not taken).
    cost_initial, cost : float
        Cost (sum of squared weighted residuals) at the start and at ``x``.
    iterations : int
        Steps tried.
    reason : str
        ``"converged"``, ``"max_iterations"`` or ``"skipped"`` (the start could not be evaluated).
    """

    x: np.ndarray
    cost_initial: float
    cost: float
    iterations: int
    reason: str


class Linearization:
    """A problem evaluated at one point: its cost, and its normal equations when asked.

    Parameters
    ----------
    cost : float
        Sum of squared weighted residuals.
    normal_equations : callable () -> (JtJ, g), or a tuple (JtJ, g)
        ``JᵀJ`` (P, P) (dense ndarray or scipy sparse matrix) and ``Jᵀr`` (P,); a callable is
        called once, the first time they are needed.
    """

    __slots__ = ("cost", "_normal")

    def __init__(self, cost: float, normal_equations) -> None:
        self.cost = float(cost)
        self._normal = normal_equations

    def normal_equations(self):
        if callable(self._normal):
            self._normal = self._normal()
        return self._normal


def _solve(JtJ, g: np.ndarray, lam: float) -> np.ndarray:
    """The damped step ``−(JᵀJ + λ·diag(JᵀJ))⁻¹ Jᵀr``; raises LinAlgError when singular."""
    if isinstance(JtJ, np.ndarray):
        diag = np.maximum(np.diag(JtJ), 1e-12)
        return np.linalg.solve(JtJ + np.diag(lam * diag), -g)
    import warnings

    from scipy.sparse import diags
    from scipy.sparse.linalg import MatrixRankWarning, spsolve

    diag = np.maximum(JtJ.diagonal(), 1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MatrixRankWarning)
        try:
            step = spsolve((JtJ + diags(lam * diag)).tocsc(), -g)
        except MatrixRankWarning:
            raise np.linalg.LinAlgError("singular normal equations") from None
    if not np.all(np.isfinite(step)):
        raise np.linalg.LinAlgError("singular normal equations")
    return step


def levenberg_marquardt(
    x0: np.ndarray,
    evaluate: Callable[[np.ndarray], Linearization | None],
    options: LMOptions = LMOptions(),
) -> LMResult:
    """Minimise a sum of squares from ``x0`` by Levenberg–Marquardt.

    Parameters
    ----------
    x0 : (P,) ndarray
        Start.
    evaluate : callable (x) -> Linearization or None
        The problem at ``x``; ``None`` (or a non-finite cost) where it is undefined, which rejects
        a trial step.
    options : LMOptions

    Returns
    -------
    LMResult
        Stops when converged (see :class:`LMOptions`), when the cost is zero to rounding, when no
        step lowers the cost even at ``max_damping`` (a numerical minimum, also "converged"), or
        after ``max_iterations`` steps.
    """
    x = np.asarray(x0, dtype=np.float64)
    cur = evaluate(x)
    if cur is None or not np.isfinite(cur.cost):
        return LMResult(x, np.nan, np.nan, 0, "skipped")
    cost0 = cur.cost
    if len(x) == 0:
        return LMResult(x, cost0, cost0, 0, "converged")
    lam = options.damping
    tol = options.rel_tol
    reason = "max_iterations"
    it = 0
    while it < options.max_iterations:
        if cur.cost < 1e-24:
            reason = "converged"
            break
        it += 1
        JtJ, g = cur.normal_equations()
        try:
            step = _solve(JtJ, g, lam)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        # when even the linearised model promises less than rel_tol, another evaluation is not
        # worth its cost (only trusted near the undamped model)
        predicted = -(2.0 * g @ step + step @ JtJ @ step) if options.model_stop else np.inf
        if options.model_stop and predicted < tol * cur.cost and lam <= options.damping:
            reason = "converged"
            break
        with np.errstate(all="ignore"):
            cand = evaluate(x + step)
        if cand is not None and np.isfinite(cand.cost) and cand.cost < cur.cost:
            improvement = (cur.cost - cand.cost) / cur.cost
            x, cur = x + step, cand
            lam = max(lam * 0.1, 1e-12)
            if improvement < tol:
                reason = "converged"
                break
        else:
            lam *= 10
            if lam > options.max_damping:
                reason = "converged"  # no step lowers the cost: a (numerical) minimum
                break
    return LMResult(x, cost0, cur.cost, it, reason)


class BlockSparseProblem:
    """A least-squares problem over parameter blocks whose residuals come in edges.

    Each residual row belongs to one *edge* (rows ``bounds[e]:bounds[e + 1]``), and an edge
    depends on one parameter block per *slot* (e.g. slot 0: the source image's block, slot 1:
    the target image's; a camera model adds focal and distortion slots, which several images may
    share).  The normal equations are assembled block by block: per edge and pair of slots,
    ``Σ J_sᵀ J_t`` over its rows, scattered into ``JᵀJ`` — the full Jacobian, mostly zeros, is
    never formed, and the cost of an iteration grows with the number of rows and edges, not with
    the number of parameters squared (beyond the linear solve).

    Parameters
    ----------
    block_sizes : sequence of int
        Parameters per block.
    fixed : sequence of bool
        Blocks held constant (the gauge, e.g. the reference image).
    slots : (E, S) int array_like
        Block of each edge's slot (−1: none).
    bounds : (E + 1,) int array_like
        Row ranges of the edges; every edge must have at least one row.
    residuals : callable (params, jacobian) -> (r, jacobians)
        ``params`` is the list of blocks' current values (1-D arrays, fixed ones included);
        returns the unweighted residuals ``r`` (M, d) and, when ``jacobian`` is true, one
        Jacobian (M, d, size of the slot's block) per slot (``None`` for a slot whose rows have no
        block), else ``None``.
    weights : (M,) or (M, 1) or (M, d) array_like, optional
        Multiply the residuals (1/σ per row, robust weights, unit conversion).
    dense_max : int
        Normal equations of up to this many free parameters are solved densely, larger ones as
        sparse matrices.
    """

    def __init__(
        self,
        block_sizes: Sequence[int],
        fixed: Sequence[bool],
        slots,
        bounds,
        residuals: Callable,
        weights=None,
        dense_max: int = DENSE_MAX,
    ) -> None:
        self.dense_max = int(dense_max)
        self.sizes = np.asarray(block_sizes, dtype=np.int64)
        self.fixed = np.asarray(fixed, dtype=bool)
        self.slots = np.asarray(slots, dtype=np.int64).reshape(len(bounds) - 1, -1)
        self.bounds = np.asarray(bounds, dtype=np.int64)
        if np.any(np.diff(self.bounds) <= 0):
            raise ValueError("every edge needs at least one residual row")
        self.residuals = residuals
        self.weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        # column of each free block in the reduced parameter vector; -1 for fixed blocks
        free_sizes = np.where(self.fixed, 0, self.sizes)
        self.start = np.concatenate([[0], np.cumsum(self.sizes)])  # in the full vector
        self.col = np.where(self.fixed, -1, np.concatenate([[0], np.cumsum(free_sizes)])[:-1])
        self.n_free = int(free_sizes.sum())
        self.free_index = np.concatenate(
            [np.arange(self.start[b], self.start[b + 1]) for b in range(len(self.sizes)) if not self.fixed[b]]
            or [np.zeros(0, np.int64)])

    # -- parameter vectors --------------------------------------------------------------------
    def pack(self, blocks: Sequence[np.ndarray]) -> np.ndarray:
        """Full parameter vector (all blocks) from the blocks' values."""
        return np.concatenate([np.asarray(b, float).ravel() for b in blocks]) if len(blocks) else np.zeros(0)

    def unpack(self, full: np.ndarray) -> list[np.ndarray]:
        return [full[self.start[b] : self.start[b + 1]] for b in range(len(self.sizes))]

    def with_free(self, full: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``full`` with its free parameters replaced by ``x``."""
        out = full.copy()
        out[self.free_index] = x
        return out

    # -- evaluation ---------------------------------------------------------------------------
    def weighted(self, r: np.ndarray, weights=None) -> np.ndarray:
        w = self.weights if weights is None else weights
        if w is None:
            return r
        return r * (w if w.ndim == r.ndim else w[:, None])

    def evaluator(self, full: np.ndarray, weights=None) -> Callable[[np.ndarray], Linearization | None]:
        """``evaluate(x)`` for :func:`levenberg_marquardt` over the free parameters ``x``, the
        fixed ones taken from ``full``."""
        w = self.weights if weights is None else np.asarray(weights, dtype=np.float64)

        def evaluate(x: np.ndarray) -> Linearization | None:
            params = self.unpack(self.with_free(full, x))
            with np.errstate(all="ignore"):
                r, _ = self.residuals(params, False)
            if r is None:
                return None
            rw = self.weighted(r, w)
            cost = float(np.vdot(rw, rw))
            if not np.isfinite(cost):
                return None
            return Linearization(cost, lambda: self.normal_equations(params, w))

        return evaluate

    def normal_equations(self, params: list[np.ndarray], weights=None):
        """``JᵀJ`` (dense up to ``dense_max`` free parameters, else CSR) and ``Jᵀr`` at ``params``.

        Per edge, the slots' Jacobians side by side form a (rows·d, Σ slot sizes) matrix ``A``;
        one BLAS product ``AᵀA`` gives every slot pair's block at once, and ``Aᵀr`` the gradient;
        then all blocks are scattered to their parameters' columns in one sparse sum (a block
        shared by two slots, such as one focal for all images, simply adds up).
        """
        r, jac = self.residuals(params, True)
        E, S = self.slots.shape
        M, d = r.shape
        used = [s for s in range(S) if jac[s] is not None]
        widths = [jac[s].shape[2] for s in used]
        A = np.concatenate([jac[s] for s in used], axis=2) if used else np.zeros((M, d, 0))
        if weights is not None:
            wr = weights if weights.ndim == r.ndim else weights[:, None]
            r = r * wr
            A *= wr[:, :, None]
        W = A.shape[2]
        # global column of each edge's local parameter (-1: fixed block, or no block in that slot)
        loc2glob = np.full((E, W), -1, np.int64)
        off = 0
        for s, ps in zip(used, widths):
            b = self.slots[:, s]
            c = np.where(b >= 0, self.col[np.maximum(b, 0)], -1)
            loc2glob[:, off : off + ps] = np.where(c[:, None] >= 0, c[:, None] + np.arange(ps), -1)
            off += ps
        blocks = np.empty((E, W, W))
        grads = np.empty((E, W))
        b = self.bounds
        for e in range(E):  # one BLAS product per edge, not per row or per slot pair
            Ae = A[b[e] : b[e + 1]].reshape(-1, W)
            blocks[e] = Ae.T @ Ae
            grads[e] = Ae.T @ r[b[e] : b[e + 1]].ravel()
        P = self.n_free
        ok = loc2glob >= 0
        g = np.bincount(loc2glob[ok], weights=grads[ok], minlength=P)
        pair_ok = ok[:, :, None] & ok[:, None, :]
        ri = np.broadcast_to(loc2glob[:, :, None], blocks.shape)[pair_ok]
        ci = np.broadcast_to(loc2glob[:, None, :], blocks.shape)[pair_ok]
        if P <= self.dense_max:  # summed straight into the dense matrix: no SciPy import on small sets
            return np.bincount(ri * P + ci, weights=blocks[pair_ok], minlength=P * P).reshape(P, P), g
        from scipy.sparse import coo_matrix

        return coo_matrix((blocks[pair_ok], (ri, ci)), shape=(P, P)).tocsr(), g

    def errors(self, full: np.ndarray) -> np.ndarray:
        """Length of each row's unweighted residual (M,) at the full parameters ``full``; ``inf``
        for every row where the parameters are outside the model (the residuals return None)."""
        with np.errstate(all="ignore"):
            r, _ = self.residuals(self.unpack(full), False)
        if r is None:
            return np.full(int(self.bounds[-1]), np.inf)
        e = np.sqrt(np.sum(r * r, axis=1))
        return np.where(np.isfinite(e), e, np.inf)

    def solve(self, full: np.ndarray, options: LMOptions, weights=None) -> tuple[np.ndarray, LMResult]:
        """Run :func:`levenberg_marquardt` on the free parameters; returns the full vector reached."""
        res = levenberg_marquardt(full[self.free_index], self.evaluator(full, weights), options)
        return self.with_free(full, res.x), res


def huber_weights(z: np.ndarray, k: float) -> np.ndarray:
    """Square roots of the Huber loss's IRLS weights for normalised residual lengths ``z``:
    1 within ``k``, ``√(k / z)`` beyond (the weights multiply residuals, not squares)."""
    return np.sqrt(np.minimum(1.0, k / np.maximum(z, 1e-12)))


def location_sigma(e: np.ndarray, size2: np.ndarray) -> np.ndarray:
    """Per-correspondence error scale σ (M,) from residual lengths ``e`` (M,), pixels.

    A keypoint's location error grows with its scale (a synthetic set: RMS 0.2 px below 8 px
    keypoint size, 0.55 px at 15–40 px, 1.2 px beyond).  Least-squares fit of
    ``e² ≈ a + b · size2`` (``size2`` = the sum of the two keypoints' squared sizes) over the
    residuals below 5 × their median (the gross ones would only inflate it), with ``a > 0`` and
    ``b ≥ 0``; without size information (or without a trend) this is one σ for all.
    """
    med2 = max(float(np.median(e * e)), 1e-12)
    use = e * e < 25.0 * med2
    if not use.any():
        return np.full(len(e), np.sqrt(med2))
    a, b = float(np.mean(e[use] ** 2)), 0.0
    if np.ptp(size2[use]) > 0:
        A = np.c_[np.ones(int(use.sum())), size2[use]]
        coef, *_ = np.linalg.lstsq(A, e[use] ** 2, rcond=None)
        if coef[1] > 0:
            a, b = max(float(coef[0]), 0.05 * med2), float(coef[1])
    return np.sqrt(a + b * size2)

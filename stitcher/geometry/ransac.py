"""Robust homography estimation: a batched, vectorised RANSAC.

Structure (after COLMAP's split): :class:`RansacOptions` (validated settings) → the estimator
(:mod:`stitcher.homography`: minimal solver, DLT, residuals, LM) → the loop
(:func:`find_homography`) → the report (:class:`HomographyFit`).

The loop, per batch of B hypotheses (B grows 64 → 1024 while the run goes on):

1. draw B 4-point samples at once (PROSAC order when ``scores`` are given, else uniform);
2. solve all of them with the batched minimal solver, drop the degenerate ones;
3. pre-test every hypothesis on a small random subset of the points and keep the few best;
4. score those on all points (inlier count; ties → lower spread of inlier residuals);
5. on a new best model run local optimisation (DLT refit on the inliers, repeated while the
   support grows);
6. stop when the adaptive bound ``log(1 − confidence) / log(1 − w⁴)`` is met.

Finally the model is refit on all inliers by DLT, refined by Levenberg–Marquardt on the symmetric
transfer error, and the inliers are recomputed once from the final ``H``.

All work happens in Hartley-normalised coordinates (each point set normalised once); the inlier
threshold is scaled by the destination's normalisation scale.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..errors import DegenerateError, InputError
from .homography import (
    _dlt_normalized,
    _refine_normalized,
    hartley_normalize,
    homogeneous_t,
    normalize_h,
    solve_minimal,
    transfer_error,
    transfer_error_t,
)

__all__ = ["find_homography", "refit_homography", "HomographyFit", "RansacOptions", "required_iterations",
           "consensus", "Consensus", "Estimator", "find_rotation", "RotationFit"]

SAMPLE_SIZE = 4
#: Squared threshold multipliers of the local optimisation: (3θ, 1.5θ, θ, θ).
_LO_SCHEDULE = (9.0, 2.25, 1.0, 1.0)
#: LM stops when a step would lower the symmetric transfer cost by less than this fraction; at
#: 1e-6 the remaining change of H is far below 0.01 px, and each further step costs an evaluation.
_LM_REL_TOL = 1e-6
#: χ²(2 dof) 95 % quantile: the transfer error of an inlier with isotropic noise σ stays below
#: √5.99 σ with probability 0.95 (Hartley & Zisserman, Table 4.2).
CHI2_2DOF_95 = 5.99


@dataclass(frozen=True)
class RansacOptions:
    """Validated RANSAC settings (see :func:`find_homography` for their meaning)."""

    sigma: float = 1.0
    threshold: float | None = None
    confidence: float = 0.999
    max_iters: int = 10_000
    min_batch: int = 64
    max_batch: int = 1024
    pretest_size: int = 48
    full_scores_per_batch: int = 6
    lm_iterations: int = 10
    min_support: int | None = None

    def __post_init__(self) -> None:
        def number(name: str, ok, rule: str, whole: bool = False) -> None:
            v = getattr(self, name)
            kinds = (int, np.integer) if whole else (int, float, np.integer, np.floating)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, kinds) or not np.isfinite(v) or not ok(v):
                raise InputError(f"RansacOptions {name}={v!r}: must be {'a whole number' if whole else 'a number'} {rule}")

        number("sigma", lambda v: v > 0, "above 0 (pixels)")
        if self.threshold is not None:
            number("threshold", lambda v: v > 0, "above 0 (pixels), or None for √5.99·sigma")
        number("confidence", lambda v: 0 < v < 1, "strictly between 0 and 1")
        number("max_iters", lambda v: v >= 1, "of at least 1", whole=True)
        number("min_batch", lambda v: v >= 1, "of at least 1", whole=True)
        number("max_batch", lambda v: v >= self.min_batch, f"of at least min_batch={self.min_batch!r}", whole=True)
        number("pretest_size", lambda v: v >= 1, "of at least 1", whole=True)
        number("full_scores_per_batch", lambda v: v >= 1, "of at least 1", whole=True)
        number("lm_iterations", lambda v: v >= 0, "of 0 or more", whole=True)
        if self.min_support is not None:
            number("min_support", lambda v: v >= SAMPLE_SIZE, f"of at least {SAMPLE_SIZE}, or None", whole=True)

    @property
    def inlier_threshold(self) -> float:
        """Threshold on the one-way transfer error, pixels (not squared)."""
        return self.threshold if self.threshold is not None else math.sqrt(CHI2_2DOF_95) * self.sigma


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


def required_iterations(inlier_ratio: float, confidence: float, sample_size: int = SAMPLE_SIZE) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``.

    ``k = log(1 − confidence) / log(1 − w^s)``; ``0`` when ``w == 1`` and ``inf`` when ``w == 0``.
    """
    w = float(inlier_ratio)
    if w >= 1.0:
        return 0.0
    p = w**sample_size
    if p <= 0.0:
        return math.inf
    return math.log(1.0 - confidence) / math.log1p(-p)


def _validate_points(src: object, dst: object) -> tuple[np.ndarray, np.ndarray]:
    try:
        s = np.asarray(src, dtype=np.float64)
        d = np.asarray(dst, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"src and dst must be numeric (N, 2) arrays: {exc}") from None
    for name, a in (("src", s), ("dst", d)):
        if a.ndim != 2 or a.shape[1] != 2:
            raise InputError(f"{name} must have shape (N, 2) of (x, y) pixel coordinates, got {a.shape}")
    if s.shape != d.shape:
        raise InputError(f"src and dst must have the same shape, got {s.shape} and {d.shape}")
    if len(s) < SAMPLE_SIZE:
        raise InputError(f"a homography needs at least 4 correspondences, got {len(s)}")
    bad = ~(np.isfinite(s).all(1) & np.isfinite(d).all(1))
    if bad.any():
        idx = np.flatnonzero(bad)
        raise InputError(
            f"{len(idx)} of {len(s)} correspondences are not finite (first at index {idx[0]}); "
            "drop NaN/inf points before fitting"
        )
    return s, d


@functools.lru_cache(maxsize=64)
def _prosac_schedule(n: int, max_iters: int, sample_size: int = SAMPLE_SIZE) -> np.ndarray:
    """PROSAC's T'_n for n = m..N (read-only; cached, since it depends only on N and the budget).

    T_m = T_N · Π (m − i)/(N − i), T_{n+1} = T_n (n + 1)/(n + 1 − m), T'_{n+1} = T'_n + ⌈T_{n+1} − T_n⌉.
    """
    m = sample_size
    ns = np.arange(m, n + 1, dtype=np.float64)
    growth_max = float(min(200_000, max(64, max_iters // 2)))
    t_m = growth_max * np.prod((m - np.arange(m)) / (n - np.arange(m)))
    growth = np.ones_like(ns)
    growth[1:] = ns[1:] / (ns[1:] - m)
    t_n = t_m * np.cumprod(growth)
    increments = np.maximum(np.ceil(np.diff(t_n, prepend=0.0)), 1.0)
    increments[0] = max(1.0, np.ceil(t_n[0]))
    t_prime = np.cumsum(increments)
    t_prime.flags.writeable = False
    return t_prime


class _Sampler:
    """Draws batches of 4 distinct indices; PROSAC order when points are sorted by quality.

    PROSAC (Chum & Matas 2005): sample t draws 3 points from the best ``n_t − 1`` and always
    includes point ``n_t − 1``, where ``n_t`` grows along the schedule ``T'_n``; after ``T_N``
    samples it is plain uniform RANSAC, so uninformative scores only cost a little speed.
    ``T_N`` is half the iteration budget (the paper's 200 000 at most): with a budget of
    ``max_iters`` a fixed 200 000 would never reach the tail of the order, and scores that rank
    outliers first would then never sample the inliers at all.
    """

    def __init__(self, n: int, rng: np.random.Generator, prosac: bool, max_iters: int,
                 sample_size: int = SAMPLE_SIZE) -> None:
        self.n = n
        self.rng = rng
        self.prosac = prosac
        self.s = sample_size
        if prosac:
            self.t_prime = _prosac_schedule(n, max_iters, sample_size)  # T'_n: sample index at which n becomes n+1
            self.t_prosac_end = float(self.t_prime[-1])

    def subset_size(self, t: np.ndarray) -> np.ndarray:
        """n_t for sample indices ``t`` (PROSAC only)."""
        k = np.searchsorted(self.t_prime, t, side="right")
        return np.minimum(k + self.s, self.n)

    def draw(self, t0: int, count: int, uniform: bool = False) -> tuple[np.ndarray, int]:
        """Return ``(samples (B, s) int, drawn)`` with distinct indices per row; ``uniform``
        draws from all points whatever the PROSAC schedule.

        ``drawn`` ≥ B counts rejected rows (repeated indices) too, so iteration counts are honest.
        """
        rng = self.rng
        s = self.s
        out = []
        got = 0
        drawn = 0
        while got < count:
            want = count - got
            extra = want + 8 + want // 4
            t = t0 + drawn + np.arange(extra)
            if self.prosac and not uniform and t0 + drawn < self.t_prosac_end:
                nt = self.subset_size(t)
                first = (rng.random((extra, s - 1)) * (nt - 1)[:, None]).astype(np.int64)
                # Early PROSAC samples have n_t = s or s + 1, which can make the draws collide;
                # those rows are rejected below like any other repeated sample.
                idx = np.concatenate([first, (nt - 1)[:, None]], axis=1)
                use_uniform = nt >= self.n
                if use_uniform.any():
                    idx[use_uniform] = rng.integers(0, self.n, (int(use_uniform.sum()), s))
            else:
                idx = rng.integers(0, self.n, (extra, s))
            srt = np.sort(idx, axis=1)
            ok = (srt[:, 1:] != srt[:, :-1]).all(1)
            ok_idx = np.flatnonzero(ok)[:want]
            # every row up to the last one taken counts as drawn
            used = int(ok_idx[-1]) + 1 if len(ok_idx) == want else extra
            drawn += used
            out.append(idx[ok_idx])
            got += len(ok_idx)
        return np.concatenate(out, axis=0), drawn


def _spread(err2: np.ndarray, inl: np.ndarray) -> float:
    """Standard deviation of the inlier residuals (tie-breaker between equal supports)."""
    return float(np.std(np.sqrt(err2[inl]))) if inl.any() else np.inf


def _failure(n: int, reason: str, iterations: int, thr: float) -> HomographyFit:
    return HomographyFit(None, np.zeros(n, dtype=bool), False, reason, iterations, np.nan, thr)


def _prepared(src, dst, scores, seed):
    """Validated (N, 2) point arrays — in PROSAC order (ascending ``scores``) when scores are
    given, with that ``order`` (else None) — and the random generator."""
    src, dst = _validate_points(src, dst)
    n = len(src)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    order = None
    if scores is not None:
        sc = np.asarray(scores, dtype=np.float64).ravel()
        if sc.shape != (n,) or not np.isfinite(sc).all():
            raise InputError(f"scores must be {n} finite numbers (one per correspondence), got shape {sc.shape}")
        order = np.argsort(sc, kind="stable")
        src, dst = src[order], dst[order]
    return src, dst, order, rng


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
    src, dst, order, rng = _prepared(src, dst, scores, seed)
    n = len(src)
    thr = opts.inlier_threshold

    try:
        sn, Ts = hartley_normalize(src)
        dn, Td = hartley_normalize(dst)
    except DegenerateError as exc:
        return _failure(n, f"degenerate input: {exc}", 0, thr)
    thr_n = thr * Td[0, 0]
    thr2 = thr_n * thr_n
    sh = homogeneous_t(sn)  # (3, N): the layout the hot-path residual wants
    dt = np.ascontiguousarray(dn.T)

    found = consensus(_HomographyEstimator(sn, dn), thr2, opts, rng, prosac=order is not None)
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


# --------------------------------------------------------------------------------------------
# The loop, generic over the estimator (after COLMAP's RANSAC<Estimator>)
# --------------------------------------------------------------------------------------------
class Estimator(Protocol):
    """What :func:`consensus` needs of a model: minimal and non-minimal solvers and residuals.

    ``sample_size`` points make a minimal sample.  ``minimal(samples)`` solves B samples (B, s)
    of point indices at once, returning ``(models, valid)``; ``errors(models, subset)`` returns the
    squared residuals (B, N') of B models on all points or on the indices ``subset``, in the
    threshold's units; ``fit(indices)`` fits one model to many points (local optimisation) or
    raises :class:`~stitcher.errors.DegenerateError`.
    """

    sample_size: int
    n: int

    def minimal(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def errors(self, models: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray: ...

    def fit(self, indices: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Consensus:
    """What :func:`consensus` found: the best model (None when none had ``sample_size``
    inliers), its squared residuals on all points, the samples drawn and the valid ones."""

    model: np.ndarray | None
    err2: np.ndarray | None
    support: int
    iterations: int
    valid_samples: int


class _HomographyEstimator:
    """4-point homographies on Hartley-normalised points (``sn`` → ``dn``, both (N, 2))."""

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


def consensus(estimator: Estimator, thr2: float, opts: RansacOptions, rng: np.random.Generator,
              prosac: bool = False) -> Consensus:
    """The RANSAC loop: the best-supported model of ``estimator``'s points at the squared
    threshold ``thr2`` (see the module docstring), with PROSAC sampling when ``prosac`` (the
    points then sorted best first), local optimisation, and the adaptive stop (and the early one
    of ``opts.min_support``)."""
    n = estimator.n
    s = estimator.sample_size

    def err_of(H: np.ndarray) -> np.ndarray:
        """Squared errors (N,) of one model."""
        return estimator.errors(H[None])[0]

    sampler = _Sampler(n, rng, prosac=prosac, max_iters=int(opts.max_iters), sample_size=s)
    full_all = n <= 256  # scoring every hypothesis on every point is cheaper than a pre-test here
    best_H: np.ndarray | None = None
    best_n, best_spread = 0, np.inf
    best_err2: np.ndarray | None = None
    t = 0
    valid_seen = 0
    k_needed = float(opts.max_iters)
    # while no model reaches the least support worth finding, this many samples would have drawn
    # an all-inlier sample of such a model with the set confidence
    k_hopeless = (required_iterations(min(opts.min_support, n) / n, opts.confidence, s)
                  if opts.min_support is not None else math.inf)
    k_needed = min(k_needed, k_hopeless)
    batch = opts.min_batch

    lo_cap = 256  # LO refits on at most this many inliers: enough for a stable DLT, and cheap

    def consider(H: np.ndarray, err2: np.ndarray) -> bool:
        """Make ``H`` the best model if it beats the current one; then locally optimise it."""
        nonlocal best_H, best_err2, best_n, best_spread
        inl = err2 < thr2
        n_c = int(np.count_nonzero(inl))
        if n_c < s:
            return False
        # A noisy all-inlier sample often explains only part of its inlier set, less than an
        # already polished wrong model (a coherent outlier group); so a candidate with at least
        # a third of the best support also gets local optimisation, and wins only if that lifts it.
        challenger = n_c < best_n
        if challenger and 3 * n_c < best_n:
            return False
        s_c = _spread(err2, inl) if n_c == best_n else np.inf
        if n_c == best_n and not s_c < best_spread:
            return False
        # Local optimisation (iterative LO-RANSAC, Lebeda et al. 2012): refit on the inliers of
        # a widened threshold that shrinks to the real one, so that a model seeing only part of
        # its inlier set (a noisy sample) can reach all of it; keep the best support seen at θ.
        H_lo, e_lo = H, err2
        for mult2 in _LO_SCHEDULE:
            idx = np.flatnonzero(e_lo < thr2 * mult2)
            if len(idx) <= s:  # exactly a sample's points: the fit would reproduce the sample
                break
            if len(idx) > lo_cap:
                idx = rng.choice(idx, lo_cap, replace=False)
            try:
                H_lo = estimator.fit(idx)
            except DegenerateError:
                break
            e_lo = err_of(H_lo)
            inl_lo = e_lo < thr2
            n_lo = int(np.count_nonzero(inl_lo))
            if n_lo > n_c:
                H, err2, inl, n_c = H_lo, e_lo, inl_lo, n_lo
            elif mult2 == 1.0:
                break  # at the real threshold and no longer growing
        if challenger and n_c <= best_n:
            return False
        best_H, best_err2, best_n = H, err2, n_c
        best_spread = _spread(err2, inl)
        return True

    def run_batch(samples: np.ndarray) -> bool:
        """Score one batch of samples; True when the best model changed."""
        nonlocal valid_seen
        Hs, valid = estimator.minimal(samples)
        Hs = Hs[valid]
        if len(Hs) == 0:
            return False
        valid_seen += len(Hs)
        # Score: every hypothesis on every point when N is small, else a pre-test on a random
        # subset; either way only the few best go on, with their full residuals (K, N).
        if full_all:
            err_all = estimator.errors(Hs)
            top = np.argsort(-(err_all < thr2).sum(1), kind="stable")[: opts.full_scores_per_batch]
            err_top = err_all[top]
        else:
            # The subset must hold enough inliers to tell a good model from a lucky one:
            # about 24 expected at the current (pessimistic, ≥ 8 %) inlier ratio.
            m = min(n, max(opts.pretest_size, math.ceil(24.0 / max(best_n / n, 0.08))))
            sub = rng.choice(n, m, replace=False) if m < n else np.arange(n)
            pre = (estimator.errors(Hs, sub) < thr2).sum(1)
            top = np.argsort(-pre, kind="stable")[: opts.full_scores_per_batch]
            err_top = estimator.errors(Hs[top])
        n_top = (err_top < thr2).sum(1)
        improved = False
        for rank, c_i in enumerate(np.argsort(-n_top, kind="stable")):
            # the batch's strongest candidate may challenge the best (see consider); beyond it,
            # only outright improvements are refined
            if rank > 0 and n_top[c_i] <= best_n:
                break
            improved |= consider(Hs[top[c_i]], err_top[c_i])
        return improved

    while t < min(k_needed, opts.max_iters):
        count = int(min(batch, max(1, math.ceil(min(k_needed, opts.max_iters) - t))))
        samples, drawn = sampler.draw(t, count)
        t += drawn
        batch = min(batch * 2, opts.max_batch)
        if run_batch(samples):
            k_needed = required_iterations(best_n / n, opts.confidence, s)
            if prosac and k_needed > t:  # PROSAC's rule can only stop us earlier
                k_needed = min(k_needed, _prosac_bound(best_err2 < thr2, sampler, opts.confidence))
            if opts.min_support is None or best_n < opts.min_support:
                k_needed = min(k_needed, k_hopeless)

    # PROSAC's stops (its own rule, and the hopeless bound counted over its samples) vouch for
    # the best model of the top of the quality order only.  Scores can rank a coherent group of
    # wrong matches first: on a row of identical façades, the matches whose true partner is out of
    # view are unique, so they pass the ratio test best, and the copies' shifted model (150
    # inliers) hid the true one (492 of 716).  So a stop made before the sampler turned uniform
    # is checked by uniform samples: enough to find, with the set confidence, a model with twice
    # the best support (or the least support worth finding, if more).
    if prosac and t < sampler.t_prosac_end:
        def guard_size() -> float:
            target = max(2 * best_n, opts.min_support or 0, s)
            return required_iterations(min(target, n) / n, opts.confidence, s)

        g, g_needed = 0, guard_size()
        while g < g_needed and t < opts.max_iters:
            count = int(min(opts.max_batch, max(1, math.ceil(min(g_needed - g, opts.max_iters - t)))))
            samples, drawn = sampler.draw(t, count, uniform=True)
            t += drawn
            g += drawn
            if run_batch(samples):
                g_needed = guard_size()

    if best_H is None or best_n < s:
        return Consensus(None, None, best_n, t, valid_seen)
    return Consensus(best_H, best_err2, best_n, t, valid_seen)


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
    src, dst = _validate_points(src, dst)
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


def _prosac_bound(inl_sorted: np.ndarray, sampler: _Sampler, confidence: float) -> float:
    """PROSAC's stopping rule (simplified maximality + non-randomness).

    For every prefix ``n`` of the quality order with a clearly non-random share of inliers
    ``ε_n``, ``k_n = log(1 − confidence) / log(1 − ε_n⁴)`` samples drawn *inside* that prefix
    suffice.  Samples ``t < T'_{n}`` (where ``n_t ≤ n``) are guaranteed to lie inside it, so prefix
    ``n`` allows stopping at ``k_n`` total samples when ``k_n ≤ T'_n``.  Returns the smallest such
    count (``inf`` when no prefix qualifies); the plain RANSAC bound still applies besides it.
    """
    n = len(inl_sorted)
    sizes = np.arange(1, n + 1)
    in_prefix = np.cumsum(inl_sorted)
    # Non-randomness: a wrong model is supported by chance by few points; ask for clearly more
    # than a 10 % chance share plus a 3σ binomial margin, and at least 15 inliers.
    beta = 0.1
    min_in = np.maximum(15.0, beta * sizes + 3.0 * np.sqrt(sizes * beta * (1 - beta)))
    ok = (in_prefix >= min_in) & (sizes >= 20)
    if not ok.any():
        return math.inf
    eps = in_prefix / sizes
    m = sampler.s
    with np.errstate(divide="ignore"):
        k_n = np.log(1 - confidence) / np.log1p(-(eps**m))
    cap = np.full(n, math.inf)
    cap[m - 1 : n - 1] = sampler.t_prime[: n - m]
    usable = ok & (k_n <= cap)
    return float(k_n[usable].min()) if usable.any() else math.inf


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
    if order is not None:
        unsorted = np.empty(n, dtype=bool)
        unsorted[order] = final
        final = unsorted
    return HomographyFit(H, final, True, "ok", int(iterations), rms, thr)


# --------------------------------------------------------------------------------------------
# Rotations between two cameras of known focal length
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RotationFit:
    """Result of :func:`find_rotation`.

    Attributes
    ----------
    R : (3, 3) ndarray or None
        Rotation from the source camera's frame to the target's (``R_dst R_srcᵀ``).
    H : (3, 3) ndarray or None
        The pixel map it implies, ``K_dst R K_src⁻¹`` (``H[2, 2] == 1``).
    inliers : (N,) bool ndarray
    success : bool
    reason : str
    iterations : int
    inlier_rms : float
        RMS transfer error of the inliers, pixels of the target image.
    threshold : float
    """

    R: np.ndarray | None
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


def _unit_rays(K: np.ndarray, p: np.ndarray) -> np.ndarray:
    r = np.c_[(p - K[:2, 2]) / K[0, 0], np.ones(len(p))]
    return r / np.linalg.norm(r, axis=1, keepdims=True)


class _RotationEstimator:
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
        from .cameras import rotation_from_rays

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

    The same RANSAC loop as :func:`find_homography` (:func:`consensus`) with a 2-point minimal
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
    from .cameras import rotation_from_rays

    opts = RansacOptions(sigma=sigma, threshold=threshold, confidence=confidence, max_iters=max_iters,
                         min_support=min_support)
    src, dst, order, rng = _prepared(src, dst, scores, seed)
    n = len(src)
    thr = opts.inlier_threshold
    K_src, K_dst = np.asarray(K_src, float), np.asarray(K_dst, float)
    est = _RotationEstimator(_unit_rays(K_src, src), _unit_rays(K_dst, dst), K_dst, thr)
    found = consensus(est, thr * thr, opts, rng, prosac=order is not None)

    def failure(reason: str) -> RotationFit:
        return RotationFit(None, None, np.zeros(n, bool), False, reason, found.iterations, np.nan, thr)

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
    if order is not None:
        unsorted = np.empty(n, dtype=bool)
        unsorted[order] = final
        final = unsorted
    return RotationFit(R, H / H[2, 2], final, True, "ok", found.iterations, rms, thr)

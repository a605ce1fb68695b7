"""The RANSAC loop, generic over the model: a batched, vectorised consensus search.

In COLMAP's shape (``RANSAC<Estimator, SupportMeasurer, Sampler>``, ``LORANSAC``): the loop
(:class:`Ransac`) knows nothing of homographies or rotations.  Its parts:

- an :class:`Estimator` (beside its model: :class:`~stitcher.geometry.homography.HomographyEstimator`,
  :class:`~stitcher.geometry.cameras.RotationEstimator`): its minimal sample size, a batched
  minimal solver, residuals of many models at once, and a non-minimal fit;
- a sampler (:class:`UniformSampler`, or :class:`ProsacSampler` when the points are sorted by a
  quality score), drawing whole batches of samples at once;
- the support measure (:class:`InlierSupport`: inliers, ties broken by the spread of their
  residuals);
- local optimisation as its own layer (:class:`LocalOptimisation`, iterative LO-RANSAC);
- one result (:class:`Consensus`), which each model's front end (``find_homography``,
  ``find_rotation``) polishes into its own fit.

Per batch of B hypotheses (B grows 64 → 1024 while the run goes on): draw B samples, solve them
together and drop the degenerate ones, pre-test every hypothesis on a small random subset of the
points and score the few best on all of them, locally optimise a new best (or a close challenger),
and stop when the adaptive bound ``log(1 − confidence) / log(1 − wˢ)`` is met — or PROSAC's own
rule, checked by uniform samples — or, while no model reaches the least support worth finding,
once one would have been found.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import DegenerateError, InputError

__all__ = ["RansacOptions", "Estimator", "Consensus", "Ransac", "UniformSampler", "ProsacSampler", "InlierSupport",
           "LocalOptimisation", "required_iterations", "prepared_points", "in_input_order", "CHI2_2DOF_95"]

#: χ²(2 dof) 95 % quantile: the transfer error of an inlier with isotropic noise σ stays below
#: √5.99 σ with probability 0.95 (Hartley & Zisserman, Table 4.2).
CHI2_2DOF_95 = 5.99


@dataclass(frozen=True)
class RansacOptions:
    """Validated RANSAC settings (see :func:`~stitcher.geometry.homography.find_homography` for
    their meaning)."""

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
            number("min_support", lambda v: v >= 1, "of at least 1, or None", whole=True)

    @property
    def inlier_threshold(self) -> float:
        """Threshold on the one-way transfer error, pixels (not squared)."""
        return self.threshold if self.threshold is not None else math.sqrt(CHI2_2DOF_95) * self.sigma


def required_iterations(inlier_ratio: float, confidence: float, sample_size: int = 4) -> float:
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


def prepared_points(src: object, dst: object, scores, seed, minimum: int, model: str):
    """Validated (N, 2) point arrays — in PROSAC order (ascending ``scores``) when scores are
    given, with that ``order`` (else None) — and the random generator.  A ``model`` (its name in
    messages) needs at least ``minimum`` correspondences."""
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
    if len(s) < minimum:
        raise InputError(f"a {model} needs at least {minimum} correspondences, got {len(s)}")
    bad = ~(np.isfinite(s).all(1) & np.isfinite(d).all(1))
    if bad.any():
        idx = np.flatnonzero(bad)
        raise InputError(
            f"{len(idx)} of {len(s)} correspondences are not finite (first at index {idx[0]}); "
            "drop NaN/inf points before fitting"
        )
    n = len(s)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    order = None
    if scores is not None:
        sc = np.asarray(scores, dtype=np.float64).ravel()
        if sc.shape != (n,) or not np.isfinite(sc).all():
            raise InputError(f"scores must be {n} finite numbers (one per correspondence), got shape {sc.shape}")
        order = np.argsort(sc, kind="stable")
        s, d = s[order], d[order]
    return s, d, order, rng


def in_input_order(mask: np.ndarray, order: np.ndarray | None) -> np.ndarray:
    """A per-point mask of points sorted by ``order`` (PROSAC), back in the caller's order."""
    if order is None:
        return mask
    out = np.empty(len(mask), dtype=bool)
    out[order] = mask
    return out


class Estimator(Protocol):
    """What the loop needs of a model: minimal and non-minimal solvers and residuals.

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
    """What the loop found: the best model (None when none had ``sample_size`` inliers), its
    squared residuals on all points, its support, the samples drawn and the valid ones."""

    model: np.ndarray | None
    err2: np.ndarray | None
    support: int
    iterations: int
    valid_samples: int


# --------------------------------------------------------------------------------------------
# Samplers
# --------------------------------------------------------------------------------------------
def _distinct_rows(rng: np.random.Generator, want: int, make) -> tuple[np.ndarray, int]:
    """``want`` rows of distinct indices from ``make(extra, t_offset)`` (candidate rows), and how
    many rows were drawn to get them (rejected ones count: iteration counts are honest)."""
    out, got, drawn = [], 0, 0
    while got < want:
        need = want - got
        extra = need + 8 + need // 4
        idx = make(extra, drawn)
        srt = np.sort(idx, axis=1)
        ok = (srt[:, 1:] != srt[:, :-1]).all(1)
        ok_idx = np.flatnonzero(ok)[:need]
        # every row up to the last one taken counts as drawn
        drawn += int(ok_idx[-1]) + 1 if len(ok_idx) == need else extra
        out.append(idx[ok_idx])
        got += len(ok_idx)
    return np.concatenate(out, axis=0), drawn


class UniformSampler:
    """Samples of ``sample_size`` distinct indices of ``n`` points, uniformly."""

    def __init__(self, n: int, rng: np.random.Generator, sample_size: int) -> None:
        self.n, self.rng, self.s = n, rng, sample_size

    #: Samples drawn before the sampler is uniform (0: from the start).
    uniform_from = 0

    def draw(self, t0: int, count: int, uniform: bool = False) -> tuple[np.ndarray, int]:
        """``(samples (count, s) int, drawn)``: samples ``t0 …`` of the run."""
        return _distinct_rows(self.rng, count, lambda extra, _: self.rng.integers(0, self.n, (extra, self.s)))

    def stop_bound(self, inl_sorted: np.ndarray, confidence: float) -> float:
        """A sampler's own stopping rule (none: the plain RANSAC bound decides)."""
        return math.inf


@functools.lru_cache(maxsize=64)
def _prosac_schedule(n: int, max_iters: int, sample_size: int) -> np.ndarray:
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


class ProsacSampler(UniformSampler):
    """PROSAC (Chum & Matas 2005) on points sorted by quality, best first.

    Sample t draws ``s − 1`` points from the best ``n_t − 1`` and always includes point
    ``n_t − 1``, where ``n_t`` grows along the schedule ``T'_n``; after ``T_N`` samples it is
    plain uniform RANSAC, so uninformative scores only cost a little speed.  ``T_N`` is half the
    iteration budget (the paper's 200 000 at most): with a budget of ``max_iters`` a fixed
    200 000 would never reach the tail of the order, and scores that rank outliers first would
    then never sample the inliers at all.
    """

    def __init__(self, n: int, rng: np.random.Generator, sample_size: int, max_iters: int) -> None:
        super().__init__(n, rng, sample_size)
        self.t_prime = _prosac_schedule(n, max_iters, sample_size)  # T'_n: sample index at which n becomes n+1
        self.uniform_from = float(self.t_prime[-1])

    def subset_size(self, t: np.ndarray) -> np.ndarray:
        """n_t for sample indices ``t``."""
        k = np.searchsorted(self.t_prime, t, side="right")
        return np.minimum(k + self.s, self.n)

    def draw(self, t0: int, count: int, uniform: bool = False) -> tuple[np.ndarray, int]:
        """As :meth:`UniformSampler.draw`, in PROSAC's order until it turns uniform; ``uniform``
        draws from all points whatever the schedule."""
        if uniform:
            return super().draw(t0, count)
        rng, s = self.rng, self.s

        def make(extra: int, drawn: int) -> np.ndarray:
            if t0 + drawn >= self.uniform_from:
                return rng.integers(0, self.n, (extra, s))
            nt = self.subset_size(t0 + drawn + np.arange(extra))
            first = (rng.random((extra, s - 1)) * (nt - 1)[:, None]).astype(np.int64)
            # Early PROSAC samples have n_t = s or s + 1, which can make the draws collide;
            # those rows are rejected like any other repeated sample.
            idx = np.concatenate([first, (nt - 1)[:, None]], axis=1)
            whole = nt >= self.n
            if whole.any():
                idx[whole] = rng.integers(0, self.n, (int(whole.sum()), s))
            return idx

        return _distinct_rows(rng, count, make)

    def stop_bound(self, inl_sorted: np.ndarray, confidence: float) -> float:
        """PROSAC's stopping rule (simplified maximality + non-randomness).

        For every prefix ``n`` of the quality order with a clearly non-random share of inliers
        ``ε_n``, ``k_n = log(1 − confidence) / log(1 − ε_nˢ)`` samples drawn *inside* that prefix
        suffice.  Samples ``t < T'_{n}`` (where ``n_t ≤ n``) are guaranteed to lie inside it, so
        prefix ``n`` allows stopping at ``k_n`` total samples when ``k_n ≤ T'_n``.  Returns the
        smallest such count (``inf`` when no prefix qualifies); the plain RANSAC bound still
        applies besides it.
        """
        n = len(inl_sorted)
        sizes = np.arange(1, n + 1)
        in_prefix = np.cumsum(inl_sorted)
        # Non-randomness: a wrong model is supported by chance by few points; ask for clearly
        # more than a 10 % chance share plus a 3σ binomial margin, and at least 15 inliers.
        beta = 0.1
        min_in = np.maximum(15.0, beta * sizes + 3.0 * np.sqrt(sizes * beta * (1 - beta)))
        ok = (in_prefix >= min_in) & (sizes >= 20)
        if not ok.any():
            return math.inf
        eps = in_prefix / sizes
        m = self.s
        with np.errstate(divide="ignore"):
            k_n = np.log(1 - confidence) / np.log1p(-(eps**m))
        cap = np.full(n, math.inf)
        cap[m - 1 : n - 1] = self.t_prime[: n - m]
        usable = ok & (k_n <= cap)
        return float(k_n[usable].min()) if usable.any() else math.inf


# --------------------------------------------------------------------------------------------
# Support, local optimisation, the loop
# --------------------------------------------------------------------------------------------
class InlierSupport:
    """Support of a model at the squared threshold ``thr2``: its inliers; between equal counts the
    lower spread (standard deviation) of the inliers' residuals wins."""

    def __init__(self, thr2: float) -> None:
        self.thr2 = thr2

    def count(self, err2: np.ndarray) -> int:
        return int(np.count_nonzero(err2 < self.thr2))

    def spread(self, err2: np.ndarray) -> float:
        inl = err2 < self.thr2
        return float(np.std(np.sqrt(err2[inl]))) if inl.any() else np.inf


class LocalOptimisation:
    """Iterative LO-RANSAC (Lebeda et al. 2012): refit on the inliers of a widened threshold that
    shrinks to the real one (3θ, 1.5θ, θ, θ), so that a model seeing only part of its inlier set
    (a noisy sample) can reach all of it; the best support seen at θ is kept.  Each refit uses at
    most ``cap`` inliers: enough for a stable fit, and cheap."""

    schedule = (9.0, 2.25, 1.0, 1.0)  # squared threshold multipliers

    def __init__(self, estimator: Estimator, support: InlierSupport, rng: np.random.Generator, cap: int = 256) -> None:
        self.estimator, self.support, self.rng, self.cap = estimator, support, rng, cap

    def improve(self, model: np.ndarray, err2: np.ndarray, n_inliers: int) -> tuple[np.ndarray, np.ndarray, int]:
        """The model, its squared errors and support after local optimisation."""
        est, thr2, s = self.estimator, self.support.thr2, self.estimator.sample_size
        e, last = err2, None
        for mult2 in self.schedule:
            idx = np.flatnonzero(e < thr2 * mult2)
            if len(idx) <= s:  # exactly a sample's points: the fit would reproduce the sample
                break
            if last is not None and len(idx) == len(last) and np.array_equal(idx, last):
                break  # the refit's own inliers again (an easy pair): the same fit again
            last = idx
            if len(idx) > self.cap:
                idx = self.rng.choice(idx, self.cap, replace=False)
            try:
                refit = est.fit(idx)
            except DegenerateError:
                break
            e = est.errors(refit[None])[0]
            n_refit = self.support.count(e)
            if n_refit > n_inliers:
                model, err2, n_inliers = refit, e, n_refit
            elif mult2 == 1.0:
                break  # at the real threshold and no longer growing
        return model, err2, n_inliers


class Ransac:
    """The best-supported model of an estimator's points (see the module docstring).

    Parameters
    ----------
    estimator : Estimator
    thr2 : float
        Squared inlier threshold, in the estimator's residual units.
    opts : RansacOptions
    rng : numpy.random.Generator
    prosac : bool
        The points are sorted by quality, best first: sample in PROSAC's order.
    """

    def __init__(self, estimator: Estimator, thr2: float, opts: RansacOptions, rng: np.random.Generator,
                 prosac: bool = False) -> None:
        self.est, self.opts, self.rng = estimator, opts, rng
        n, s = estimator.n, estimator.sample_size
        self.sampler = (ProsacSampler(n, rng, s, int(opts.max_iters)) if prosac else UniformSampler(n, rng, s))
        self.support = InlierSupport(thr2)
        self.lo = LocalOptimisation(estimator, self.support, rng)
        self.best: np.ndarray | None = None
        self.best_err2: np.ndarray | None = None
        self.best_n, self.best_spread = 0, np.inf
        self.valid_seen = 0

    def _consider(self, model: np.ndarray, err2: np.ndarray) -> bool:
        """Make ``model`` the best if it beats the current one, after local optimisation."""
        n_c = self.support.count(err2)
        if n_c < self.est.sample_size:
            return False
        # A noisy all-inlier sample often explains only part of its inlier set, less than an
        # already polished wrong model (a coherent outlier group); so a candidate with at least
        # a third of the best support also gets local optimisation, and wins only if that lifts it.
        challenger = n_c < self.best_n
        if challenger and 3 * n_c < self.best_n:
            return False
        if n_c == self.best_n and not self.support.spread(err2) < self.best_spread:
            return False
        model, err2, n_c = self.lo.improve(model, err2, n_c)
        if challenger and n_c <= self.best_n:
            return False
        self.best, self.best_err2, self.best_n = model, err2, n_c
        self.best_spread = self.support.spread(err2)
        return True

    def _batch(self, samples: np.ndarray) -> bool:
        """Score one batch of samples; True when the best model changed."""
        est, opts, n, thr2 = self.est, self.opts, self.est.n, self.support.thr2
        models, valid = est.minimal(samples)
        models = models[valid]
        if len(models) == 0:
            return False
        self.valid_seen += len(models)
        # Score: every hypothesis on every point when N is small (cheaper than a pre-test), else
        # a pre-test on a random subset; either way only the few best go on, with their full
        # residuals (K, N).
        if n <= 256:
            err_all = est.errors(models)
            top = np.argsort(-(err_all < thr2).sum(1), kind="stable")[: opts.full_scores_per_batch]
            err_top = err_all[top]
        else:
            # The subset must hold enough inliers to tell a good model from a lucky one:
            # about 24 expected at the current (pessimistic, ≥ 8 %) inlier ratio.
            m = min(n, max(opts.pretest_size, math.ceil(24.0 / max(self.best_n / n, 0.08))))
            sub = self.rng.choice(n, m, replace=False) if m < n else np.arange(n)
            pre = (est.errors(models, sub) < thr2).sum(1)
            top = np.argsort(-pre, kind="stable")[: opts.full_scores_per_batch]
            err_top = est.errors(models[top])
        n_top = (err_top < thr2).sum(1)
        improved = False
        for rank, c_i in enumerate(np.argsort(-n_top, kind="stable")):
            # the batch's strongest candidate may challenge the best (see _consider); beyond
            # it, only outright improvements are refined
            if rank > 0 and n_top[c_i] <= self.best_n:
                break
            improved |= self._consider(models[top[c_i]], err_top[c_i])
        return improved

    def run(self) -> Consensus:
        """Sample until a stopping rule is met (see the module docstring)."""
        opts, n, s = self.opts, self.est.n, self.est.sample_size
        # while no model reaches the least support worth finding, this many samples would have
        # drawn an all-inlier sample of such a model with the set confidence
        hopeless = (required_iterations(min(opts.min_support, n) / n, opts.confidence, s)
                    if opts.min_support is not None else math.inf)
        needed = min(float(opts.max_iters), hopeless)
        t, batch = 0, opts.min_batch
        while t < min(needed, opts.max_iters):
            count = int(min(batch, max(1, math.ceil(min(needed, opts.max_iters) - t))))
            samples, drawn = self.sampler.draw(t, count)
            t += drawn
            batch = min(batch * 2, opts.max_batch)
            if self._batch(samples):
                needed = required_iterations(self.best_n / n, opts.confidence, s)
                if needed > t:  # a sampler's own rule can only stop us earlier
                    needed = min(needed, self.sampler.stop_bound(self.best_err2 < self.support.thr2,
                                                                 opts.confidence))
                if opts.min_support is None or self.best_n < opts.min_support:
                    needed = min(needed, hopeless)
        t = self._check_uniformly(t)
        if self.best is None or self.best_n < s:
            return Consensus(None, None, self.best_n, t, self.valid_seen)
        return Consensus(self.best, self.best_err2, self.best_n, t, self.valid_seen)

    def _check_uniformly(self, t: int) -> int:
        """PROSAC's stops (its own rule, and the hopeless bound counted over its samples) vouch
        for the best model of the top of the quality order only.  Scores can rank a coherent
        group of wrong matches first: on a row of identical façades, the matches whose true
        partner is out of view are unique, so they pass the ratio test best, and the copies'
        shifted model (150 inliers) hid the true one (492 of 716).  So a stop made before the
        sampler turned uniform is checked by uniform samples: enough to find, with the set
        confidence, a model with twice the best support (or the least support worth finding, if
        more).  Returns the samples drawn in all."""
        opts, n, s = self.opts, self.est.n, self.est.sample_size
        if t >= self.sampler.uniform_from:
            return t

        def size() -> float:
            target = max(2 * self.best_n, opts.min_support or 0, s)
            return required_iterations(min(target, n) / n, opts.confidence, s)

        g, needed = 0, size()
        while g < needed and t < opts.max_iters:
            count = int(min(opts.max_batch, max(1, math.ceil(min(needed - g, opts.max_iters - t)))))
            samples, drawn = self.sampler.draw(t, count, uniform=True)
            t += drawn
            g += drawn
            if self._batch(samples):
                needed = size()
        return t

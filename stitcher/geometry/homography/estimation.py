"""Robust homography estimation: the homography's estimator for the RANSAC loop
(:mod:`stitcher.geometry.ransac`), :func:`find_homography` — samples in batches, local
optimisation, then DLT on all inliers, LM on the symmetric transfer error and the inliers
recomputed once from the final ``H``, all in Hartley-normalised coordinates (each point set
normalised once; the inlier threshold scaled by the destination's normalisation) — and
:func:`refit_homography` for a known model."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import DegenerateError, InputError
from ..ransac import Ransac, RansacOptions, in_input_order, prepared_points
from .refinement import _LM_REL_TOL, _refine_normalized
from .residuals import homogeneous_t, transfer_error, transfer_error_t
from .solvers import _dlt_normalized, hartley_normalize, normalize_h, solve_minimal

__all__ = ["HomographyEstimator", "HomographyFit", "find_homography", "refit_homography"]

SAMPLE_SIZE = 4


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

"""Pair verification: one pair of images, RANSAC → ML refinement → guided matching until the
correspondences are stable → verification tests (Brown & Lowe; plausibility; the evidence of the
whole overlap, :mod:`stitcher.registration.evidence`).

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import OVERLAP_SUPPORT, StitchConfig
from ..geometry.deformation import Mesh, fade, fit_elastic, grid_nodes, mesh_for
from ..geometry.homography import apply_homography, find_homography, refit_homography
from ..types import Features, Matches, PairGeometry, Reason
from .evidence import (
    MOTION_TOLERANCE,
    PRIOR_LOG_ODDS,
    PairEvidence,
    PairPrior,
    coverage,
    motion_disagreement,
    photometric,
    score,
)
from .matching import guided, pair_distances

__all__ = ["pair_geometry", "overlap_features", "overlap_support", "matches_in_overlap", "orientation",
           "local_inliers"]

#: The local model's search radii, in multiples of the homography's inlier threshold, round by round.
TOLERANCES = (2.0, 1.5, 1.0)
#: Nodes along the longer side of the mesh a pair's local model is evaluated on.
LOCAL_NODES = 17
#: A pair short of support passes under its local model only with this many times H's inliers.
PARALLAX_GAIN = 1.15
#: At most this many (binned) samples in a pair's local model: a pair needs its trend, not detail.
LOCAL_SAMPLES = 200
#: A field of the inliers' residuals smaller than this (RMS, in thresholds) is noise, not parallax.
FLAT = 0.15
#: A local model's field fades out over this fraction of the image's longer side beyond the inliers.
FADE_REACH = 0.3


#: Brown & Lowe's test of a consensus: ``inliers > α + β · n_f``, from their model of a pair's
#: matches in its overlap (each an inlier with probability 0.6 for a true pair, 0.1 for a chance
#: one) and a posterior of 0.999 from prior odds of 10⁻⁶ for any two images: α = 8, β = 0.3.
BL_ALPHA, BL_BETA = 8.0, 0.3
_BL_NATS_PER_INLIER = math.log(0.6 * 0.9 / (0.1 * 0.4))  # log-odds that one inlier more adds


def brown_lowe_alpha(prior: str = "") -> float:
    """Brown & Lowe's α for a pair with ``prior`` (a kind of :class:`PairPrior`, ``""`` for none):
    a prior raises the odds of 10⁻⁶ their α assumes to its own (``PRIOR_LOG_ODDS``), so that many
    fewer inliers are needed for the same posterior — photos in sequence and video keyframes need
    about one more than 0.3 · n_f (the geometry still has to be there: ``min_inliers`` and β stay)."""
    if not prior:
        return BL_ALPHA
    gain = PRIOR_LOG_ODDS[prior] - math.log(1e-6)
    return max(0.0, BL_ALPHA - gain / _BL_NATS_PER_INLIER)


def orientation(H: np.ndarray, points_i: np.ndarray) -> float:
    """The sign (±1) that makes ``H``'s third coordinate positive at the pair's points ``points_i``
    (N, 2) of image i (most of them).

    A homography is defined up to scale, and ``H[2, 2] = 1`` can leave every point of the overlap
    with ``w < 0``: views 60° apart with an 83° lens send image i's corner (0, 0) behind camera j.
    Which points lie in front of camera j (``s·w > 0``) is then told by the inliers, not by the
    sign of ``H[2, 2]``.
    """
    w = H[2, 0] * points_i[:, 0] + H[2, 1] * points_i[:, 1] + H[2, 2]
    return 1.0 if float(np.median(w)) >= 0 else -1.0


def _sane(H: np.ndarray, points_i: np.ndarray) -> str:
    """Empty when ``H`` is a plausible image-to-image map over the overlap, else why not.

    A correct map between two photos of one scene keeps orientation (no mirror image) and does not
    change local area by more than a factor 20 anywhere in the overlap, judged at the pair's
    inliers in image i (``points_i`` (N, 2)) and the corners of their bounding box.  Only the
    overlap: a map between wide-angle views 45° apart changes area far more than that at the far
    edge of image i, which image j never sees (8 views of a 77° lens: no pair was verified when
    the whole of image i was judged).
    """
    lo, hi = points_i.min(0), points_i.max(0)
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [lo[0], hi[1]], [hi[0], hi[1]]])
    g = np.concatenate([points_i, corners])
    Hs = orientation(H, points_i) * np.asarray(H, np.float64)  # the same map, w > 0 in front
    wv = Hs[2, 0] * g[:, 0] + Hs[2, 1] * g[:, 1] + Hs[2, 2]
    if np.any(wv <= 0):
        return "the homography folds the image over the horizon"
    # local area scale: det of the Jacobian of the projective map = det(H) / w³
    area = np.linalg.det(Hs) / wv**3
    if np.any(area <= 0):
        return "the homography mirrors the image"
    if area.max() / area.min() > 20 or area.max() > 20 or area.min() < 1 / 20:
        return "the homography distorts the image implausibly (area change over 20x)"
    return ""


def _in_overlap(H: np.ndarray, sign: float, p: np.ndarray, shape) -> np.ndarray:
    """Which points ``p`` (N, 2) ``H`` sends in front of the other camera and inside an image of
    ``shape`` (N,) bool."""
    h, w = shape[:2]
    z = (H[2, 0] * p[:, 0] + H[2, 1] * p[:, 1] + H[2, 2]) * sign
    with np.errstate(all="ignore"):  # points sent to infinity fail the comparisons
        q = apply_homography(H, p)
        return (z > 0) & (q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5)


def overlap_features(H: np.ndarray, fi: Features, fj: Features, shape_i, shape_j,
                     points_i: np.ndarray | None = None) -> int:
    """Features in the area of overlap that ``H`` (i → j) implies: the fewer of image i's
    keypoints that land inside image j and image j's that ``H⁻¹`` lands inside image i.

    ``points_i`` (the pair's inliers in image i) tell which side of ``H``'s horizon faces
    camera j (see :func:`orientation`); without them, the side where ``H[2, 2]`` puts it.
    """
    return _overlap(H, fi, fj, shape_i, shape_j, points_i)[0]


def _overlap(H: np.ndarray, fi: Features, fj: Features, shape_i, shape_j, points_i: np.ndarray | None = None
             ) -> tuple[int, np.ndarray, float]:
    """:func:`overlap_features`, which of image i's keypoints lie in the overlap (N,) bool, and
    the sign of ``H`` that faces camera j."""
    sign = 1.0 if points_i is None or len(points_i) == 0 else orientation(H, points_i)
    inside_i = _in_overlap(H, sign, fi.keypoints, shape_j) if len(fi) else np.zeros(0, bool)
    n_j = int(np.count_nonzero(_in_overlap(np.linalg.inv(H), sign, fj.keypoints, shape_i))) if len(fj) else 0
    return min(int(inside_i.sum()), n_j), inside_i, sign


def matches_in_overlap(H: np.ndarray, src: np.ndarray, dst: np.ndarray, points_i: np.ndarray,
                       shape_i, shape_j) -> int:
    """Putative matches (``src`` in image i, ``dst`` in image j, (M, 2) each) both of whose points
    lie in the area of overlap that ``H`` (i → j) implies: Brown & Lowe's ``n_f``.

    Matches outside the overlap cannot be inliers of ``H`` whatever its quality, so they say
    nothing against it: on a row of identical façades a feature whose true partner lies outside
    image j is matched to its copy inside it, and those matches (often a third of all) would
    otherwise fail a correct pair.
    """
    sign = orientation(H, points_i)
    return int(np.count_nonzero(_in_overlap(H, sign, src, shape_j) & _in_overlap(np.linalg.inv(H), sign, dst, shape_i)))


def pair_geometry(
    fi: Features,
    fj: Features,
    matches: Matches,
    shape_i: tuple[int, int],
    config: StitchConfig,
    shape_j: tuple[int, int] | None = None,
    prior: PairPrior | None = None,
) -> PairGeometry:
    """Verified homography of one pair: RANSAC on the putative matches, then guided matching
    with the current H (radius from the threshold), refit, repeated until the number of
    correspondences is stable or ``config.guided_rounds`` is reached.

    Verification: the RANSAC inliers among the putative matches satisfy Brown & Lowe's
    ``inliers > 8 + 0.3 · n_f`` and ``inliers ≥ config.min_inliers``, where ``n_f`` counts the
    putative matches in the area of overlap that H implies (:func:`matches_in_overlap`; checked
    before guided matching, which only runs on pairs that pass); :func:`_sane` must accept the
    map; and either the final correspondences reach a fifth of the features in the overlap H
    implies (the detector's overlap-support bar, :func:`_single_ratio`: the chance pairs of large
    repeated parts that pass it are left to the match graph), or the pair's evidence — support,
    coverage, photometric agreement and parallax over the whole overlap, and ``prior`` (how the
    images were taken) — gives at least even odds that the two images show the same scene there
    (:mod:`stitcher.registration.evidence`; the pair's ``evidence`` holds every measure).  With
    ``config.min_overlap_support`` set, the ratio alone decides, at that share.

    The evidence catches a consensus on repeated content: two views that share one repeated
    pattern (a poster, a tile, a copied crop) but not the scene pass the first test, since their
    putative matches are mostly on the pattern; but H then lays much more of one image over the
    other than the pattern covers, and there the images differ.

    ``shape_j`` defaults to ``shape_i``.
    """
    i, j = fi.index, fj.index
    shape_j = shape_i if shape_j is None else shape_j
    n_put = len(matches)
    none = np.zeros((0, 2), np.int64)
    if n_put < 4:
        return PairGeometry(i, j, None, none, n_put, (), False, f"only {n_put} putative matches", Reason.FEW_MATCHES)
    src, dst = matches.points(fi, fj)
    # keypoints are located to ~sigma pixels of the *work* resolution, i.e. sigma / scale pixels
    # of the full-resolution coordinates the geometry is computed in
    sigma = config.sigma / min(fi.work_scale, fj.work_scale)
    # Brown & Lowe's need over all putative matches: a pair without such a consensus is given up
    # as soon as one would have been found (sampling stops there; the best model found is kept)
    alpha = brown_lowe_alpha(prior.kind if prior is not None else "")
    need_all = max(config.min_inliers, int(np.floor(alpha + BL_BETA * n_put)) + 1)
    fit = find_homography(src, dst, sigma=sigma, scores=matches.scores, seed=config.seed, min_support=need_all)
    if not fit.success:
        return PairGeometry(i, j, None, none, n_put, (0,), False, fit.reason, Reason.NO_CONSENSUS)
    H = fit.H
    pairs = matches.pairs[fit.inliers]
    rounds = [len(pairs)]
    if (prior is not None and prior.kind == "video" and prior.shift is not None
            and motion_disagreement(H, prior.shift, shape_i) > MOTION_TOLERANCE):
        alpha = brown_lowe_alpha("")  # a map the video's track contradicts gets no prior
    # Brown & Lowe's test weighs the inliers against the putative matches in the overlap that H
    # implies (their n_f), so it is made here, before guided matching: guided partners are
    # searched near the positions H predicts, so even a wrong H gathers some of them on
    # repetitive texture, and counting those would let a chance consensus pass (seen on a
    # synthetic set: 15 of 47 putative matches, grown to 32 by guided rounds, on a map 1500 px off).
    n_f = matches_in_overlap(H, src, dst, src[fit.inliers], shape_i, shape_j)
    need = max(config.min_inliers, int(np.floor(alpha + BL_BETA * n_f)) + 1)
    if len(pairs) < need:
        return PairGeometry(
            i, j, H, pairs, n_put, tuple(rounds), False,
            f"{len(pairs)} inliers < {need} needed ({alpha:.3g} + {BL_BETA:g} x {n_f} matches in the overlap, at "
            f"least {config.min_inliers})",
            Reason.FEW_INLIERS,
        )
    # a partner may sit up to the inlier threshold from its prediction, plus the error of H itself
    radius = 2.0 * fit.threshold
    # accept guided partners about as dissimilar as the verified matches, not more
    max_distance = 1.25 * float(np.quantile(pair_distances(fi, fj, pairs), 0.95))
    for _ in range(config.guided_rounds):
        g = guided(fi, fj, H, radius=radius, max_distance=max_distance)
        if len(g) < 4:
            break
        gs, gd = g.points(fi, fj)
        # the guided partners were searched near their predicted positions: a refit on the
        # ones H explains is the next estimate, there is no new consensus to find
        gfit = refit_homography(gs, gd, H, threshold=fit.threshold)
        if not gfit.success or gfit.num_inliers < len(pairs):
            break
        stable = abs(gfit.num_inliers - len(pairs)) <= max(1, 0.01 * len(pairs))
        H, pairs = gfit.H, g.pairs[gfit.inliers]
        rounds.append(len(pairs))
        if stable:
            break
    n_ov, inside_i, sign = _overlap(H, fi, fj, shape_i, shape_j, fi.keypoints[pairs[:, 0]])
    single = config.min_overlap_support is not None  # the single-ratio test the user asked for
    need_support = (config.overlap_support if single else OVERLAP_SUPPORT[config.detector]) * n_ov
    # under parallax one homography explains only part of the overlap: the local model's
    # correspondences feed local warps and the evidence of a pair short of support
    local = field = None
    if config.warp != "global" or len(pairs) < need_support:
        # a pair short of support always searches; a passing one stops when its residuals are flat
        local, field = local_inliers(fi, fj, H, pairs, fit.threshold, max_distance, shape_i,
                                     flat_exit=len(pairs) >= need_support)
    why = _sane(H, fi.keypoints[pairs[:, 0]])
    if why:
        return PairGeometry(i, j, H, pairs, n_put, tuple(rounds), False, why, Reason.IMPLAUSIBLE, local_pairs=local)
    grown = local is not None and len(local) > len(pairs)
    corr = local if grown else pairs
    ev = _evidence(H, sign, fi, fj, pairs, corr, field, grown, fit.threshold, inside_i, n_ov, shape_i, shape_j, prior,
                   config.detector)
    # a fifth of the overlap's features (the detector's bar) is enough: the chance pairs of large
    # repeated parts that pass it are the match graph's to take out; below it, the evidence decides
    by_support, said = _single_ratio(pairs, local, need_support, n_ov, config)
    verified = by_support or (not single and ev.score >= 0)
    note = why = ""
    if by_support:
        note = said  # how it passed, when the local model for parallax was needed
    elif verified:
        note = (("verified under parallax" if grown else "verified") + f" on the evidence of the whole overlap: "
                f"{len(pairs)} inliers" + (f" ({len(local)} under a local model for parallax)" if grown else "")
                + f", {ev.summary()}")
    elif single:
        why = said
    else:
        why = (f"its {len(pairs)} inliers" + (f" ({len(local)} with a local model for parallax)" if grown else "")
               + f" are {ev.summary()} < 0: the images probably share a repeated pattern, not the scene")
    if not verified:
        return PairGeometry(i, j, H, pairs, n_put, tuple(rounds), False, why, Reason.REPEATED_PATTERN,
                            local_pairs=local, evidence=ev)
    return PairGeometry(i, j, H, pairs, n_put, tuple(rounds), True, local_pairs=local, note=note, evidence=ev)


def _single_ratio(pairs: np.ndarray, local: np.ndarray | None, need_support: float, n_ov: int,
                  config: StitchConfig) -> tuple[bool, str]:
    """The single-ratio test (``config.min_overlap_support`` set): the inliers must reach that
    share of the overlap's features, or the local model must reach it with at least
    ``PARALLAX_GAIN`` times H's inliers (a chance pair on a repeated pattern gains a few
    correspondences at most: 314 -> 316 on identical facades; a true pair with depth a quarter or
    more).  Returns whether it passes and, when it does, how (or why not)."""
    if len(pairs) >= need_support:
        return True, ""
    if local is None or len(local) < need_support or len(local) < PARALLAX_GAIN * len(pairs):
        return False, (f"its {len(pairs)} inliers are only {100 * len(pairs) / max(n_ov, 1):.0f}% of the {n_ov} features "
                       f"in the overlap its map implies (at least {100 * config.overlap_support:.0f}% needed"
                       + (f"; {len(local)} with a local model for parallax" if local is not None else "")
                       + "): the images probably share a repeated pattern, not the scene")
    return True, (f"verified under parallax: {len(pairs)} inliers of one homography ({100 * len(pairs) / n_ov:.0f}% "
                  f"of the {n_ov} features in the overlap), {len(local)} ({100 * len(local) / n_ov:.0f}%) under a "
                  "local model")


def _evidence(H, sign, fi: Features, fj: Features, pairs, corr, field: Mesh | None, grown: bool, threshold: float,
              inside_i, n_ov: int, shape_i, shape_j, prior: PairPrior | None, detector: str) -> PairEvidence:
    """The pair's evidence (:class:`~stitcher.registration.evidence.PairEvidence`) and its score.

    The rule was fitted on SIFT's features; another detector's support is scaled by the ratio of
    the detectors' overlap-support thresholds (:data:`~stitcher.config.OVERLAP_SUPPORT`), which
    were measured between each detector's chance and true pairs."""
    support = len(corr) / max(n_ov, 1)
    cov = coverage(fi, inside_i, fi.keypoints[corr[:, 0]], shape_i)
    photo, agree = photometric(H, sign, fi.thumbnail, fj.thumbnail, shape_i, shape_j,
                               field.at if field is not None and grown else None)
    # how far the local model moves H's own inliers (RMS, in inlier thresholds): depth shows as a
    # smooth field of residuals, a copy of a flat picture as none
    shift = field.at(fi.keypoints[pairs[:, 0]]) if field is not None else np.zeros((1, 2))
    parallax = float(np.sqrt(np.mean(np.sum(shift ** 2, axis=1)))) / threshold
    kind = prior.kind if prior is not None else ""
    motion = (motion_disagreement(H, prior.shift, shape_i)
              if prior is not None and prior.kind == "video" and prior.shift is not None else None)
    total, terms = score(support * OVERLAP_SUPPORT["sift"] / OVERLAP_SUPPORT[detector], photo, agree, cov, parallax,
                         kind, motion)
    return PairEvidence(len(pairs), len(corr), n_ov, support, cov, photo, agree, parallax, kind, motion, total, terms)


def local_inliers(fi: Features, fj: Features, H: np.ndarray, pairs: np.ndarray, threshold: float,
                  max_distance: float, shape_i, rounds: int = 3, flat_exit: bool = True
                  ) -> tuple[np.ndarray, Mesh | None]:
    """The pair's correspondences under a local model: ``H`` plus a smooth field of its inliers'
    residuals (a thin-plate spline that fades out beyond them; :func:`fit_elastic`), grown by
    guided matching around the local predictions, the field refitted on what it found, up to
    ``rounds`` times.  Returns keypoint index pairs (L, 2), at least ``pairs``, and the last field
    (a :class:`Mesh` over image i of displacements in image j beyond ``H``; None when the search
    stopped at once).  With ``flat_exit`` it returns ``pairs`` at once when their residuals show
    no structure (a field under ``FLAT`` thresholds RMS): a rotating camera's pairs then cost one
    spline fit.

    A chance consensus on a repeated pattern is not helped: its inliers fit ``H`` on the pattern
    and nowhere else, so their field is flat and predicts what ``H`` predicts; a scene with depth
    shows residuals that vary smoothly with depth, and the field follows them into the parts of
    the overlap at other depths.
    """
    size = float(max(shape_i[:2]))
    # the spline is evaluated on a coarse mesh over image i and interpolated at its keypoints
    origin, step, (rows, cols) = mesh_for(shape_i, LOCAL_NODES)
    nodes = grid_nodes(origin, step, rows, cols)
    base = apply_homography(H, fi.keypoints)
    current = pairs = np.asarray(pairs)
    mesh = None
    # the search widens beyond H's threshold where the field says so, then tightens to it
    tolerances = TOLERANCES[-rounds:]
    for n, tol in enumerate(tolerances):
        xi = fi.keypoints[current[:, 0]]
        res = fj.keypoints[current[:, 1]] - base[current[:, 0]]
        d = fit_elastic(xi, res, nodes, size, rounds=1, most=LOCAL_SAMPLES) * fade(nodes, xi, FADE_REACH * size)[..., None]
        mesh = Mesh(origin, step, d)
        field = mesh.at(fi.keypoints)
        if flat_exit and n == 0 and np.sqrt(np.mean(np.sum(field[current[:, 0]] ** 2, 1))) < FLAT * threshold:
            return current, None  # the residuals have no structure: no parallax for a local model to follow
        predicted = base + field
        g = guided(fi, fj, None, radius=tol * threshold, max_distance=max_distance, predicted=predicted)
        if len(g) == 0:
            break
        err = np.hypot(*(fj.keypoints[g.pairs[:, 1]] - predicted[g.pairs[:, 0]]).T)
        found = g.pairs[err <= tol * threshold]
        # a wider round keeps what grows the set; the last, at H's threshold, what H alone found at least
        if len(found) >= (len(pairs) if n == len(tolerances) - 1 else len(current)):
            current = found
    return current, mesh


def overlap_support(e: PairGeometry, features, shapes) -> float:
    """A pair's inliers over the features in the overlap its map implies (see :func:`pair_geometry`)."""
    n_ov = overlap_features(e.H, features[e.i], features[e.j], shapes[e.i], shapes[e.j],
                            features[e.i].keypoints[e.pairs[:, 0]])
    return e.inliers / max(n_ov, 1)

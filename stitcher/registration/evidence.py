"""Pair verification's evidence: independent measures of whether two images show the same scene
where a pair's homography lays them over each other, and the rule that weighs them.

One ratio cannot tell a true pair on foliage, water, blur or a bare wall from a chance pair on a
repeated picture: both keep a small share of the features in the overlap as inliers.  What does
differ is measured here, each cheaply, each on the whole overlap the map implies:

- ``support``: the correspondences over the features in the overlap (Brown & Lowe's ``n_i/n_f``);
- ``coverage``: the share of the overlap's textured cells (a grid over image i) that hold a
  correspondence — a chance consensus on a poster clusters on the poster, a true pair on low
  texture is sparse but spread out;
- ``photometric``: how well the two images agree across the whole overlap once one is warped onto
  the other at low resolution (the correlation of their gradients; gains and blur do not change
  it) — a chance pair agrees on the repeated picture only;
- the ``prior`` of how the images were taken: keyframes next to each other in a video (and whether
  the pair's map moves the view as the video's own motion track says), photos taken one after the
  other (consecutive EXIF times or file numbers).  A prior raises or lowers the bar; it never
  stands in for the geometry, which must pass Brown & Lowe's test and the plausibility checks first.

:func:`score` combines them into one log-odds (natural log of the odds that the pair is true): a
logistic model of the local evidence fitted on a labelled corpus of true and chance pairs
(``python -m benchmarks verification`` prints the corpus, every measure's distribution for both
labels and the rule's errors, and fits the weights), plus the prior's log-odds; the report gives
every term.  Pair verification (:func:`stitcher.registration.pairs.pair_geometry`) takes a pair
whose correspondences reach a fifth of its overlap's features, as it always did (the chance pairs
of large repeated parts that do are the match graph's to take out), and below that a pair whose
log-odds are at least 0.  The match graph adds the last kind of evidence later: a verified pair
that contradicts the cameras or maps the other pairs agree on is taken out
(:mod:`stitcher.registration.consistency`, :mod:`stitcher.registration.graph`).

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry.homography import apply_homography
from ..types import Features

__all__ = ["PairPrior", "PairEvidence", "coverage", "photometric", "motion_disagreement", "features_of", "score",
           "WEIGHTS", "MISSING", "STRONG_SUPPORT", "PRIOR_LOG_ODDS", "MOTION_TOLERANCE", "CELLS"]

#: The grid of cells over image i that coverage is counted on.
CELLS = 8
#: A cell of the overlap is textured when it holds at least this many of image i's features.
TEXTURED = 3
#: The photometric measure needs at least this share of the smaller thumbnail in the overlap.
MIN_PHOTOMETRIC_AREA = 0.03
#: The agreement's grid of cells, and the shift (pixels at half the thumbnail's resolution, about
#: 2.5 % of the image's width each) each cell may take.
AGREEMENT_CELLS = 4
AGREEMENT_SHIFT = 3
#: Gaussian blur (thumbnail pixels) before the gradients: the agreement of two views a few pixels
#: apart (parallax, a homography's error) then stays high (6 px at 640 px wide: 0.85), while
#: unrelated content stays near 0 at any blur.
GRADIENT_SIGMA = 1.5


@dataclass(frozen=True)
class PairPrior:
    """What is known of a pair before matching, from how the images were taken.

    Attributes
    ----------
    kind : str
        ``""`` (nothing), ``"sequence"`` (photos taken one after the other: consecutive EXIF times
        or file numbers) or ``"video"`` (keyframes next to each other in a video).
    shift : (x, y) or None
        For video keyframes: where the video's motion track moves the content from image i to
        image j, full-resolution pixels (what image i shows at ``x``, image j shows near
        ``x + shift``).
    """

    kind: str = ""
    shift: tuple | None = None


@dataclass(frozen=True)
class PairEvidence:
    """Everything pair verification measured of a pair that passed Brown & Lowe's test.

    Attributes
    ----------
    inliers, local_inliers : int
        Correspondences under the pair's homography, and under the local model for parallax
        (equal to ``inliers`` when it was not sought or found no more).
    overlap_features : int
        Features in the overlap the homography implies (the fewer of the two images').
    support : float
        ``max(inliers, local_inliers) / overlap_features``.
    coverage : float
        Share of the overlap's textured cells holding a correspondence (nan without any).
    photometric : float
        Gradient correlation of the two images over the overlap at low resolution, -1 to 1 (nan
        when the overlap is too small to measure or a thumbnail is missing).
    agreement : float
        The same cell by cell, each cell at its best small shift (parallax), averaged over the
        overlap's textured cells (nan likewise); see :func:`photometric`.
    parallax : float
        How far the local model for parallax moves the homography's own inliers (RMS, in inlier
        thresholds): a scene with depth leaves a smooth field of residuals, a copy of a flat
        picture none (0 when the residuals were flat or no local model was sought).
    prior : str
        :attr:`PairPrior.kind`.
    motion : float or None
        For video keyframes: how far the homography moves the view from where the video's motion
        track says, in widths of the frame.
    score : float
        The rule's log-odds that the pair is true (:func:`score`); verified when at least 0.
    terms : dict
        Each term of ``score``.
    """

    inliers: int
    local_inliers: int
    overlap_features: int
    support: float
    coverage: float
    photometric: float
    agreement: float = float("nan")
    parallax: float = 0.0
    prior: str = ""
    motion: float | None = None
    score: float = 0.0
    terms: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        def num(v):
            return None if v is None or not math.isfinite(v) else round(float(v), 4)

        return {"support": num(self.support), "coverage": num(self.coverage), "photometric": num(self.photometric),
                "agreement": num(self.agreement), "parallax": num(self.parallax), "prior": self.prior or None,
                "motion": num(self.motion), "score": num(self.score), "terms": {k: num(v) for k, v in self.terms.items()}}

    def summary(self) -> str:
        """One line for messages: every measure and the verdict's log-odds."""
        parts = [f"{100 * self.support:.0f}% of the {self.overlap_features} features in the overlap its map implies"]
        if math.isfinite(self.coverage):
            parts.append(f"covering {100 * self.coverage:.0f}% of it")
        if math.isfinite(self.photometric):
            parts.append(f"the images agreeing there at {self.photometric:.2f} (gradient correlation"
                         + (f"; {self.agreement:.2f} allowing for parallax)" if math.isfinite(self.agreement) else ")"))
        if self.prior:
            parts.append({"video": "keyframes next to each other", "sequence": "photos taken one after the other"}
                         [self.prior] + ("" if self.motion is None else f", the map {self.motion:.2f} frame widths from "
                                                                         "the video's motion"))
        return ", ".join(parts) + f": evidence {self.score:+.1f}"


# --------------------------------------------------------------------------------------------
# The measures
# --------------------------------------------------------------------------------------------
def coverage(fi: Features, inside: np.ndarray, points_i: np.ndarray, shape_i) -> float:
    """Share of the overlap's textured cells that hold one of ``points_i`` (K, 2), the pair's
    correspondences in image i (of ``shape_i`` (h, w)).

    Image i is cut into ``CELLS`` × ``CELLS`` cells; a cell is textured when at least ``TEXTURED``
    of image i's keypoints in it lie in the overlap (``inside`` (N,) bool: which of them the
    pair's map sends inside image j).  nan when no cell is.
    """
    h, w = shape_i[:2]
    cell = lambda p: (np.clip(((p[:, 1] + 0.5) * CELLS / h).astype(np.int64), 0, CELLS - 1) * CELLS  # noqa: E731
                      + np.clip(((p[:, 0] + 0.5) * CELLS / w).astype(np.int64), 0, CELLS - 1))
    features = np.bincount(cell(fi.keypoints[inside]), minlength=CELLS * CELLS)
    held = np.bincount(cell(points_i), minlength=CELLS * CELLS) > 0
    textured = features >= TEXTURED
    n = int(textured.sum())
    return float((held & textured).sum() / n) if n else float("nan")


def photometric(H: np.ndarray, sign: float, thumb_i: np.ndarray | None, thumb_j: np.ndarray | None, shape_i, shape_j,
                field=None) -> tuple[float, float]:
    """How well the two images agree over their overlap at thumbnail resolution: ``(correlation,
    agreement)``.

    Each pixel of image i's thumbnail is sent by ``H`` (i → j; ``sign`` tells which side of its
    horizon faces camera j, see :func:`~stitcher.registration.pairs.orientation`) — plus ``field``,
    a callable giving the local model's displacement (N, 2) in image j at image i's pixels — into
    image j's thumbnail, which is sampled there.  Both are blurred and differentiated.

    - ``correlation``: ``Σ ∇a·∇b / √(Σ|∇a|² Σ|∇b|²)`` over the pixels that land inside image j:
      1 where the images show the same thing (whatever their gains), about 0 where they show
      different things;
    - ``agreement``: the same per cell of a ``AGREEMENT_CELLS`` grid at half the thumbnail's
      resolution, each cell at its best shift within ``AGREEMENT_SHIFT`` pixels there, averaged
      over the textured cells: parallax moves near things against far ones by more than the
      blur forgives, but a view of the same scene still agrees cell by cell, a little shifted,
      where a chance pair's other content agrees nowhere.

    Each is nan when the overlap covers under ``MIN_PHOTOMETRIC_AREA`` of image i's thumbnail
    or a thumbnail is missing.
    """
    nan = (float("nan"), float("nan"))
    if thumb_i is None or thumb_j is None:
        return nan
    th, tw = thumb_i.shape[:2]
    uh, uw = thumb_j.shape[:2]
    hi, wi = shape_i[:2]
    hj, wj = shape_j[:2]
    ys, xs = np.mgrid[0:th, 0:tw]
    # thumbnail pixel centres ↔ full-resolution pixels (centres at integers on both)
    x = np.c_[(xs.ravel() + 0.5) * (wi / tw) - 0.5, (ys.ravel() + 0.5) * (hi / th) - 0.5]
    z = (H[2, 0] * x[:, 0] + H[2, 1] * x[:, 1] + H[2, 2]) * sign
    with np.errstate(all="ignore"):
        y = apply_homography(H, x)
        if field is not None:
            y = y + field(x)
        mx = (y[:, 0] + 0.5) * (uw / wj) - 0.5
        my = (y[:, 1] + 0.5) * (uh / hj) - 0.5
        inside = (z > 0) & (mx >= 0) & (mx <= uw - 1) & (my >= 0) & (my <= uh - 1)
    inside = inside.reshape(th, tw)
    # one pixel in from the overlap's edge: the blur and the gradients reach across it
    inside = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    if inside.sum() < MIN_PHOTOMETRIC_AREA * th * tw or inside.sum() < 16:
        return nan
    mx = np.where(inside.ravel(), mx, -1).reshape(th, tw).astype(np.float32)
    my = np.where(inside.ravel(), my, -1).reshape(th, tw).astype(np.float32)
    a = thumb_i.astype(np.float32)
    b = cv2.remap(thumb_j.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    ax, ay = _gradients(a, GRADIENT_SIGMA)
    bx, by = _gradients(b, GRADIENT_SIGMA)
    m = inside.astype(np.float32)
    num = float(((ax * bx + ay * by) * m).sum())
    den = math.sqrt(float(((ax * ax + ay * ay) * m).sum()) * float(((bx * bx + by * by) * m).sum()))
    correlation = num / den if den > 1e-6 else float("nan")
    return correlation, _agreement(a, b, inside)


def _agreement(a: np.ndarray, b: np.ndarray, inside: np.ndarray) -> float:
    """The cell-by-cell agreement of :func:`photometric` (``a``, ``b`` the two thumbnails over
    image i's, ``inside`` where ``b`` holds image j)."""
    a2, b2 = cv2.pyrDown(a), cv2.pyrDown(b)
    h, w = a2.shape
    v = cv2.resize(inside.astype(np.uint8), (w, h), interpolation=cv2.INTER_AREA) > 0
    v = cv2.erode(v.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    ax, ay = _gradients(a2, 1.0)
    bx, by = _gradients(b2, 1.0)
    n, s = AGREEMENT_CELLS, AGREEMENT_SHIFT
    ch, cw = h // n, w // n
    if ch < 2 or cw < 2:
        return float("nan")

    def cells(x):  # sums over the n × n cells
        return x[:ch * n, :cw * n].reshape(n, ch, n, cw).sum(axis=(1, 3))

    pad = lambda x: np.pad(x, s)  # noqa: E731
    bxp, byp, vp = pad(bx), pad(by), pad(v.astype(np.float32))
    ea = ax * ax + ay * ay
    best = np.full((n, n), -1.0)
    for dy in range(-s, s + 1):
        for dx in range(-s, s + 1):
            sl = (slice(s + dy, s + dy + h), slice(s + dx, s + dx + w))
            sx, sy, m = bxp[sl], byp[sl], vp[sl] * v
            c = cells((ax * sx + ay * sy) * m) / np.sqrt(cells(ea * m) * cells((sx * sx + sy * sy) * m) + 1e-6)
            best = np.maximum(best, c)
    full = cells(v.astype(np.float32)) >= 0.6 * ch * cw
    energy = cells(ea * v)
    textured = full & (energy > 0.05 * np.median(energy[full])) if full.any() else full
    return float(best[textured].mean()) if textured.any() else float("nan")


def _gradients(a: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    a = cv2.GaussianBlur(a, (0, 0), sigma)
    return cv2.Sobel(a, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(a, cv2.CV_32F, 0, 1, ksize=3)


def motion_disagreement(H: np.ndarray, shift, shape_i) -> float:
    """How far (in widths of image i) ``H`` moves the view from where a video's motion track says:
    ``|H(c − shift/2) − (c + shift/2)| / width`` for the frame's centre ``c``.

    The track adds up small frame-to-frame shifts, which a turning camera makes about ``f·dθ``;
    over a wide step a homography moves the centre by ``f·tan θ`` instead (20 % more at 40°), but
    the point half a step before the centre by ``2f·tan(θ/2)``, within 4 % of ``f·θ`` at 40°."""
    h, w = shape_i[:2]
    half = np.asarray(shift, np.float64) / 2.0
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    with np.errstate(all="ignore"):
        q = apply_homography(H, (c - half)[None])[0]
    d = float(np.hypot(*(q - (c + half))))
    return d / w if math.isfinite(d) else float("inf")


# --------------------------------------------------------------------------------------------
# The rule
# --------------------------------------------------------------------------------------------
#: The logistic model of the local evidence (log-odds = bias + Σ weight × feature), fitted by
#: ``python -m benchmarks verification --fit`` on its labelled corpus, each kind of content
#: weighing the same within each label and the two labels the same, so that it gives the
#: likelihood ratio of the evidence (even prior odds).  Features:
#: ``log_support`` (natural log of the support, floored at 1 %), ``strong_support`` (how far
#: beyond ``STRONG_SUPPORT`` it is, in the same log: few chance pairs get there, so support says
#: more above it), ``photometric``, ``agreement``, ``coverage`` and ``parallax`` (at most 1: the
#: corpus's pairs reach 0.7).
WEIGHTS = {"bias": -7.420, "log_support": 0.444, "strong_support": 3.058, "photometric": 4.962, "agreement": 4.694,
           "coverage": 2.051, "parallax": 2.066}
#: The support above which the rule weighs support more: the chance pairs' 90th percentile on the
#: corpus is 0.23 (the true pairs' median 0.51).
STRONG_SUPPORT = 0.25
#: A measure that could not be taken (an overlap too small to compare, no textured cell) counts as
#: the midpoint of the true and the chance pairs' medians on the corpus: evidence neither way.
MISSING = {"photometric": 0.60, "agreement": 0.73, "coverage": 0.65}

#: Log-odds added by a prior: photos taken one after the other, and keyframes whose homography moves
#: the view as the video's motion track says (within ``MOTION_TOLERANCE``), each the log of the odds
#: ``(true + 1) / (chance + 1)`` of such pairs on the corpus.  Keyframes whose homography moves the
#: view otherwise get no prior (the track can slip where frames are badly blurred, so it only ever
#: speaks for a pair).
PRIOR_LOG_ODDS = {"sequence": 4.23, "video": 3.83}

#: A keyframe pair's homography agrees with the video's motion track within this share of the width.
MOTION_TOLERANCE = 0.15


def features_of(support: float, photometric_: float, agreement: float, coverage_: float, parallax: float = 0.0
                ) -> dict:
    """The logistic model's features (see :data:`WEIGHTS`)."""
    def given(name, v):
        return v if v is not None and math.isfinite(v) else MISSING[name]

    log_support = math.log(max(support, 0.01))
    return {"log_support": log_support, "strong_support": max(0.0, log_support - math.log(STRONG_SUPPORT)),
            "photometric": given("photometric", photometric_),
            "agreement": given("agreement", agreement), "coverage": given("coverage", coverage_),
            "parallax": min(max(parallax, 0.0), 1.0)}


def score(support: float, photometric_: float, agreement: float, coverage_: float, parallax: float = 0.0,
          prior: str = "", motion: float | None = None) -> tuple[float, dict]:
    """The log-odds that a pair is true and its terms: the fitted model of the local evidence
    (``local``) and the prior's (``prior``)."""
    x = features_of(support, photometric_, agreement, coverage_, parallax)
    local = WEIGHTS["bias"] + sum(WEIGHTS[k] * v for k, v in x.items())
    terms = {"local": local}
    if prior and (prior != "video" or motion is None or motion <= MOTION_TOLERANCE):
        terms["prior"] = PRIOR_LOG_ODDS[prior]
    return sum(terms.values()), terms

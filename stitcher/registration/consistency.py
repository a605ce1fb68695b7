"""Which verified pairs one set of cameras can explain: a robust start for the rotating-camera
model, found before any bundle adjustment.

Pair verification looks at one pair at a time, and a scene that repeats its content (the same
poster on two walls, a row of identical façades, a tiled floor) gives pairs of views that do not
overlap a consensus that passes it: the copies are related by a homography like any real
overlap, often with hundreds of inliers.  A verified pair's own evidence still differs: its
inliers cover only the repeated part of the overlap its map implies, so its *overlap support*
(inliers over the features there) is low.  Brown & Lowe's probabilistic model of a pair turns
that into a log-likelihood ratio (:func:`pair_evidence`): positive for a pair whose overlap
matches, negative for one whose overlap mostly does not.

:func:`rotation_consensus` then looks for the cameras that the most evidence agrees with: each
hypothesis is a spanning tree of the verified pairs (the tree of strongest evidence, the tree of
most inliers, and randomised ones) chained at one of a few focal lengths, and it is scored by
the evidence of the pairs whose rotation it reproduces, minus the evidence against it: a pair it
contradicts although it puts the two views over each other (their features would have to match
there, and they match some other way).  The pairs the best hypothesis contradicts are the chance
matches; the focal lengths it implies are the bundle adjustment's start.  A hypothesis built on
a wrong pair puts views 150° apart over each other and contradicts the true neighbours around
them, so it loses even where the wrong pairs outnumber the true ones.

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..geometry.cameras import intrinsics, nearest_rotation
from ..types import Features, PairGeometry
from .pairs import overlap_features

__all__ = ["pair_evidence", "evidence_rates", "RotationConsensus", "rotation_consensus", "focal_candidates"]

#: Random spanning trees tried besides the two deterministic ones.
RANDOM_TREES = 24
#: Inliers per pair used to estimate its rotation at each focal length (evenly spread).
ROTATION_POINTS = 40
#: A pair agrees with a hypothesis when their rotations differ by less than this share of the
#: views' horizontal field of view (at least MIN_TOLERANCE_DEG): chance pairs on repeated
#: content claim views near each other that are tens of degrees apart, while a correct pair
#: differs only by the drift of a chain at a focal length a few percent off.
TOLERANCE_FOV = 0.1
MIN_TOLERANCE_DEG = 3.0
#: The focal lengths EXIF gives are kept unless a hypothesis with EXIF's ratios at another scale
#: explains the verified pairs better by this much evidence (log-likelihood ratio, nats: odds of
#: about 10⁴ to 1; one true pair of 30 inliers weighs about 30).
EXIF_REFUTED = 9.2


def evidence_rates(overlap_support: float) -> tuple[float, float]:
    """Brown & Lowe's rates for a pair's features in its overlap: a correct pair's share of
    inliers ``p1`` and a chance pair's ``p0``, from the detector's overlap-support threshold
    (SIFT's 0.2 gives their 0.6 and 0.1; a detector whose features repeat less gets lower rates)."""
    return min(0.9, 3.0 * overlap_support), max(1e-3, overlap_support / 2.0)


def pair_evidence(inliers: np.ndarray, in_overlap: np.ndarray, rates: tuple[float, float]) -> np.ndarray:
    """Log-likelihood ratio (E,) that pairs are correct rather than chance matches, from their
    ``inliers`` and the features ``in_overlap`` of the area their maps imply (Brown & Lowe 2007:
    each feature there is an inlier with probability ``p1`` for a correct pair, ``p0`` for a
    chance one).  Zero at an inlier share of about 0.31 for SIFT's rates."""
    p1, p0 = rates
    n_i = np.asarray(inliers, np.float64)
    n_f = np.maximum(np.asarray(in_overlap, np.float64), n_i)
    return n_i * math.log(p1 / p0) - (n_f - n_i) * math.log((1 - p0) / (1 - p1))


def focal_candidates(edges: Sequence[PairGeometry], shapes: Mapping[int, tuple[int, int]]) -> list[float]:
    """Focal lengths (pixels) worth trying for a set: the median and deciles of the estimates
    that the pair homographies imply (Szeliski & Shum; noisy for pairs related by a pure yaw or
    pitch, so several are tried); empty when they imply none."""
    from ..geometry.cameras import focals_from_homography

    per_pair = []
    for e in edges:
        fi, fj = focals_from_homography(np.asarray(e.H), shapes[e.i], shapes[e.j])
        got = [f for f in (fi, fj) if np.isfinite(f) and f > 0]
        if got:
            per_pair.append(float(np.sqrt(np.prod(got))) if len(got) == 2 else got[0])
    if not per_pair:
        return []
    qs = np.quantile(per_pair, np.linspace(0.1, 0.9, 9))
    return sorted({float(np.median(per_pair))} | {float(q) for q in qs})


@dataclass(frozen=True)
class RotationConsensus:
    """What :func:`rotation_consensus` found.

    Attributes
    ----------
    root : int
        The image whose camera is the identity.
    focals : dict int → float
        Each image's focal length under the best hypothesis.
    rotations : dict int → (3, 3) ndarray
        World → camera rotations chained along the best hypothesis's tree.
    consistent : list of PairGeometry
        The verified pairs whose rotation the hypothesis reproduces.
    rejected : list of (PairGeometry, str)
        The others, with the reason.
    refuted : str
        Why the focal lengths ``known`` (EXIF) were not taken (empty when they were, or none were
        known): the pairs' evidence puts the cameras at a focal length the EXIF's is far from.
    """

    root: int
    focals: dict
    rotations: dict
    consistent: list
    rejected: list
    refuted: str = ""


class _PairPoints:
    """The pixels the consensus needs of every pair, gathered once: up to ROTATION_POINTS inliers
    of each pair (evenly spread), rows grouped by pair, and a 7 × 7 grid over each pair's image i;
    a focal length turns them into rays (:meth:`at`) without a loop over pairs."""

    def __init__(self, edges: Sequence[PairGeometry], features: Mapping[int, Features], shapes) -> None:
        xi, xj, own, gi = [], [], [], []
        for k, e in enumerate(edges):
            take = np.unique(np.linspace(0, e.inliers - 1, min(e.inliers, ROTATION_POINTS)).round().astype(int))
            p = np.asarray(e.pairs)[take]
            xi.append(features[e.i].keypoints[p[:, 0]])
            xj.append(features[e.j].keypoints[p[:, 1]])
            own.append(np.full(len(take), k))
            h, w = shapes[e.i][:2]
            gx, gy = np.meshgrid(np.linspace(0, w - 1, 7), np.linspace(0, h - 1, 7))
            gi.append(np.c_[gx.ravel(), gy.ravel()])
        self.xi, self.xj, self.own = np.concatenate(xi), np.concatenate(xj), np.concatenate(own)
        self.starts = np.flatnonzero(np.r_[True, self.own[1:] != self.own[:-1]])
        self.counts = np.diff(np.r_[self.starts, len(self.own)])
        self.grid = np.stack(gi)  # (E, 49, 2) pixels of image i
        self.i = np.array([e.i for e in edges])
        self.j = np.array([e.j for e in edges])
        self.size_j = np.array([shapes[e.j][:2][::-1] for e in edges], np.float64)  # (E, 2): width, height

    def at(self, focal: Mapping[int, float], centre: Mapping[int, np.ndarray]) -> "_AtFocal":
        return _AtFocal(self, focal, centre)


def _unit_rays(x: np.ndarray, f: np.ndarray, c: np.ndarray) -> np.ndarray:
    r = np.c_[(x - c) / f[:, None], np.ones(len(x))]
    return r / np.linalg.norm(r, axis=1, keepdims=True)


class _AtFocal:
    """The pairs at one set of focal lengths: each pair's rotation ``R_j R_iᵀ`` (E, 3, 3) that best
    turns its inliers' rays of image i onto those of image j (Wahba's problem, all pairs in one
    batched SVD), the median distance ``fit`` (E,) in pixels of image j between its inliers and
    their partners turned so, and the grids' rays for :meth:`share`."""

    def __init__(self, pts: _PairPoints, focal: Mapping[int, float], centre: Mapping[int, np.ndarray]) -> None:
        f_i = np.array([focal[m] for m in pts.i])
        f_j = np.array([focal[m] for m in pts.j])
        c_i = np.stack([centre[m] for m in pts.i])
        c_j = np.stack([centre[m] for m in pts.j])
        own = pts.own
        a = _unit_rays(pts.xi, f_i[own], c_i[own])
        b = _unit_rays(pts.xj, f_j[own], c_j[own])
        C = np.add.reduceat(b[:, :, None] * a[:, None, :], pts.starts, axis=0)  # Σ b aᵀ per pair
        self.R = nearest_rotation(C)
        q = np.einsum("nij,nj->ni", self.R[own], a)
        with np.errstate(divide="ignore", invalid="ignore"):
            err = np.linalg.norm(f_j[own, None] * q[:, :2] / q[:, 2:] + c_j[own] - pts.xj, axis=1)
        err = np.where(np.isfinite(err) & (q[:, 2] > 0), err, np.inf)
        # per-pair medians: rows sorted by pair, then by error; the middle row of each pair's run
        order = np.lexsort((err, own))
        self.fit = err[order][pts.starts + (pts.counts - 1) // 2]
        g = pts.grid
        self.grid_rays = np.concatenate([(g - c_i[:, None, :]) / f_i[:, None, None], np.ones(g.shape[:2] + (1,))],
                                        axis=2)  # (E, 49, 3)
        self.f_j, self.c_j, self.size_j = f_j, c_j, pts.size_j

    def share(self, idx: np.ndarray, Rij: np.ndarray) -> np.ndarray:
        """Share of image i's grid that ``Rij`` (K, 3, 3) puts in front of camera j and inside
        image j, for the pairs ``idx`` (K,)."""
        q = np.einsum("kab,knb->kna", Rij, self.grid_rays[idx])  # (K, 49, 3)
        z = q[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self.f_j[idx, None] * q[..., 0] / z + self.c_j[idx, 0, None]
            y = self.f_j[idx, None] * q[..., 1] / z + self.c_j[idx, 1, None]
        w, h = self.size_j[idx, 0, None], self.size_j[idx, 1, None]
        inside = (z > 0) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
        return inside.mean(axis=1)


def _trees(members: Sequence[int], edges: Sequence[PairGeometry], weights: list[np.ndarray]) -> list[list[int]]:
    """Distinct spanning trees (lists of edge positions), one maximum-weight tree per weighting
    (Kruskal); weightings that give a tree already found add nothing."""
    out, seen = [], set()
    for w in weights:
        parent = {m: m for m in members}

        def find(x):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        tree = []
        for k in np.argsort(-w, kind="stable"):
            ra, rb = find(edges[k].i), find(edges[k].j)
            if ra != rb:
                parent[ra] = rb
                tree.append(int(k))
        key = frozenset(tree)
        if key not in seen:
            seen.add(key)
            out.append(tree)
    return out


class _Tree:
    """A spanning tree as levels of a breadth-first walk from its root: at each level, the
    members reached, their parents, the pairs between them and which way each pair points, so
    that chaining rotations is one batched product per level."""

    def __init__(self, members: Sequence[int], edges: Sequence[PairGeometry], tree: list[int]) -> None:
        pos = {m: k for k, m in enumerate(members)}
        adj: dict[int, list[tuple[int, int]]] = {m: [] for m in members}
        for k in tree:
            adj[edges[k].i].append((edges[k].j, k))
            adj[edges[k].j].append((edges[k].i, k))
        self.root = edges[tree[0]].i if tree else members[0]
        self.size = len(members)
        seen, frontier, self.levels = {self.root}, [self.root], []
        while frontier:
            child, parent, pair, forward = [], [], [], []
            for a in frontier:
                for b, k in adj[a]:
                    if b not in seen:
                        seen.add(b)
                        child.append(pos[b]), parent.append(pos[a]), pair.append(k), forward.append(edges[k].i == a)
            if child:
                self.levels.append((np.array(child), np.array(parent), np.array(pair), np.array(forward)))
            frontier = [members[c] for c in child]
        self.root_pos = pos[self.root]

    def chain(self, R_edge: np.ndarray) -> np.ndarray:
        """Rotations (members, 3, 3) chained from the root (identity): ``R_j = R_ij R_i`` along a
        pair i → j, ``R_i = R_ijᵀ R_j`` against it."""
        R = np.empty((self.size, 3, 3))
        R[self.root_pos] = np.eye(3)
        for child, parent, pair, forward in self.levels:
            E = np.where(forward[:, None, None], R_edge[pair], np.transpose(R_edge[pair], (0, 2, 1)))
            R[child] = E @ R[parent]
        return R


def _angles_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) of a stack of rotations (E, 3, 3)."""
    c = (np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _minimise_log(fun, lo: float, hi: float, steps: int = 25, refine: int = 16) -> float:
    """The argument in [lo, hi] that minimises ``fun``: the best of a geometric grid, then
    golden-section search between its neighbours."""
    grid = np.geomspace(lo, hi, steps)
    vals = [fun(float(x)) for x in grid]
    k = int(np.argmin(vals))
    a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, steps - 1)])
    phi = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - phi * (b - a), a + phi * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(refine):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - phi * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + phi * (b - a)
            fd = fun(d)
    x, fx = (c, fc) if fc < fd else (d, fd)
    return x if fx <= vals[k] else float(grid[k])


def rotation_consensus(
    members: Sequence[int],
    edges: Sequence[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    focals: Sequence[float],
    known: Mapping[int, float] | None = None,
    *,
    overlap_support: float = 0.2,
    seed: int = 0,
) -> RotationConsensus:
    """The cameras that the verified pairs ``edges`` of ``members`` most agree on (see the module
    docstring), and the pairs they contradict.

    Parameters
    ----------
    focals : sequence of float
        Focal lengths (pixels) to try for the images whose focal is not ``known``.
    known : mapping int → float, optional
        Focal lengths known per image (EXIF).
    overlap_support : float
        The detector's default overlap-support threshold (sets the evidence rates,
        :func:`evidence_rates`), above 0.
    """
    members = sorted(members)
    known = dict(known or {})
    n_feat = {m: len(features[m]) for m in members}
    inl = np.array([e.inliers for e in edges], np.float64)
    in_ov = np.array([overlap_features(e.H, features[e.i], features[e.j], shapes[e.i], shapes[e.j],
                                       features[e.i].keypoints[np.asarray(e.pairs)[:, 0]]) for e in edges], np.float64)
    rates = evidence_rates(overlap_support)
    llr = pair_evidence(inl, in_ov, rates)
    against = math.log((1 - rates[1]) / (1 - rates[0]))  # per feature the hypothesis lays over another
    gain = np.maximum(llr, 0.0) + 1e-3 * inl  # what an explained pair adds (a weak one still a little)
    steer = np.maximum(llr, 0.0)  # a pair no likelier than chance does not steer the focal length
    rng = np.random.default_rng(seed)
    # Perturbed evidence explores trees near the strongest; uniformly random trees also reach
    # those that leave out a chance pair stronger than any true one (a whole view repeated).
    weightings = ([gain, inl] + [gain * np.exp(rng.normal(0.0, 1.0, len(edges))) for _ in range(RANDOM_TREES // 2)]
                  + [rng.random(len(edges)) for _ in range(RANDOM_TREES - RANDOM_TREES // 2)])
    trees = [_Tree(members, edges, t) for t in _trees(members, edges, weightings)]
    pair_feat = np.array([min(n_feat[e.i], n_feat[e.j]) for e in edges], np.float64)
    pos = {m: k for k, m in enumerate(members)}
    ii = np.array([pos[e.i] for e in edges])
    jj = np.array([pos[e.j] for e in edges])
    width = float(np.median([shapes[m][1] for m in members]))
    # keypoint noise in full-resolution pixels (about a pixel where the features were found)
    noise = 1.0 / min(features[m].work_scale for m in members)
    focals = list(focals) or [float(np.median([max(shapes[m][:2]) for m in members]))]
    # A hypothesis is a focal length f for the images EXIF says nothing of: ("exif", f) keeps
    # the known ones as EXIF gives them; ("scaled", f) takes EXIF's ratios between images but
    # not its scale (a resized photo whose sensor tags were not rewritten is off by a common
    # factor), the known images' median at f.  Without known focals, every hypothesis is f.
    partly = any(m not in known for m in members)
    if not known:
        candidates = [("scaled", f) for f in focals]
    else:
        candidates = ([("exif", f) for f in focals] if partly else [("exif", None)]) + [("scaled", f) for f in focals]
    known_median = float(np.median(list(known.values()))) if known else 1.0

    per_focal: dict = {}
    points = _PairPoints(edges, features, shapes)
    centre = {m: intrinsics(1.0, shapes[m])[:2, 2] for m in members}

    def focal_of(hyp) -> dict:
        kind, f = hyp
        if kind == "exif":
            return {m: known.get(m, f) for m in members}
        return {m: known[m] * f / known_median if m in known else f for m in members}

    def at_focal(f):
        """Everything that depends on the hypothesis tried: each image's focal, the pairs at
        it (:class:`_AtFocal`), the tolerance."""
        if f not in per_focal:
            f_of = focal_of(f)
            fov = 2.0 * math.degrees(math.atan(width / 2.0 / float(np.median(list(f_of.values())))))
            at = points.at(f_of, centre)
            per_focal[f] = (f_of, at.R, at.fit, max(MIN_TOLERANCE_DEG, TOLERANCE_FOV * fov), at)
        return per_focal[f]

    def offsets(tree: _Tree, R_edge):
        """The tree's chained rotations, and each pair's disagreement with them (degrees)."""
        Rs = tree.chain(R_edge)
        implied = Rs[jj] @ np.transpose(Rs[ii], (0, 2, 1))  # R_j R_iᵀ of the hypothesis
        return tree.root, dict(zip(members, Rs)), implied, _angles_deg(np.transpose(R_edge, (0, 2, 1)) @ implied)

    def spread(f, tree) -> float:
        """A smooth measure of how badly the hypothesis explains the pairs: each pair's evidence
        (when positive) times log(1 + (offset / tolerance)²) for its disagreement with the chain
        (a closing pair lowers it steeply as its loop closes, while chance pairs' large offsets
        hardly change it); with a small weight, the same of each pair's own rotation's transfer
        error over its keypoint noise, which tells the focal length of a pair that turns about
        more than one axis where no loop tells it (it must not outvote a loop: lens distortion
        biases it)."""
        _, R_edge, fit, tol, _ = at_focal(f)
        off = offsets(tree, R_edge)[3]
        return float((steer * (np.log1p((off / tol) ** 2) + 1e-3 * np.log1p((fit / noise) ** 2))).sum())

    def evaluate(f, tree):
        f_of, R_edge, _, tol, grids = at_focal(f)
        root, R, implied, off = offsets(tree, R_edge)
        ok = off < tol
        bad = np.flatnonzero(~ok)
        share = np.zeros(len(edges))
        if len(bad):
            share[bad] = grids.share(bad, implied[bad])
        score = float(gain[ok].sum() - (against * share[bad] * pair_feat[bad]).sum())
        return score, (f_of, root, R, ok, off, share)

    best: dict = {}  # per kind of hypothesis: (key, hypothesis, tree, found)
    for hyp in candidates:
        for tree in trees:
            score, found = evaluate(hyp, tree)
            key = (round(score, 6), -spread(hyp, tree))  # equal scores (no loop to tell): the better fit
            if hyp[0] not in best or key > best[hyp[0]][0]:
                best[hyp[0]] = (key, hyp, tree, found)
    for kind, ((score, _), hyp, tree, found) in list(best.items()):
        if hyp[1] is None:
            continue
        # The candidates are a coarse grid, and a loop closes only within about a percent of the
        # right focal length (a full turn of 18 views at 20°: 3° of tolerance is 0.8 % of 360°):
        # the best tree's focal is refined on the smooth measure.
        f = hyp[1]
        g = _minimise_log(lambda x: spread((kind, x), tree), f / 1.6, f * 1.6)
        score_g, found_g = evaluate((kind, g), tree)
        if round(score_g, 6) >= score:
            best[kind] = ((round(score_g, 6), 0.0), (kind, g), tree, found_g)
    refuted = ""
    if "exif" in best:
        exif_score, scaled_score = best["exif"][0][0], best["scaled"][0][0]
        # EXIF is a strong prior, not a given: it loses only to a hypothesis that the pairs'
        # evidence favours by more than EXIF_REFUTED log-likelihood units
        if scaled_score - exif_score > EXIF_REFUTED:
            f_exif = float(np.median([focal_of(best["exif"][1])[m] for m in known]))
            f_data = float(np.median([focal_of(best["scaled"][1])[m] for m in known]))
            n_lost = int((~best["exif"][3][3]).sum()) - int((~best["scaled"][3][3]).sum())
            refuted = (f"the EXIF focal length ({f_exif:.0f} px) is contradicted by the matches, which put the "
                       f"cameras at {f_data:.0f} px (EXIF's would break {max(n_lost, 0)} more verified pairs; "
                       "a resized photo whose sensor tags were not rewritten?)")
            del best["exif"]
        else:
            del best["scaled"]
    _, _, tree, found = next(iter(best.values()))
    f_of, root, R, ok, off, share = found
    consistent = [e for e, good in zip(edges, ok) if good]
    rejected = []
    for k in np.flatnonzero(~ok):
        e = edges[k]
        apart = math.degrees(math.acos(np.clip((R[e.i][2] @ R[e.j][2]), -1.0, 1.0)))
        where = ("so far apart that they cannot overlap" if share[k] == 0 else
                 f"overlapping by about {100 * share[k]:.0f}% of an image")
        rejected.append((e, (
            f"contradicts the cameras that the other pairs agree on: they put the two views {apart:.0f}° apart "
            f"({where}), its map turns one onto the other {off[k]:.0f}° differently; its {e.inliers} inliers are "
            f"{100 * e.inliers / max(in_ov[k], 1):.0f}% of the features in the overlap it implies: a chance match, "
            "e.g. on a repeated pattern")))
    return RotationConsensus(root, f_of, R, consistent, rejected, refuted)

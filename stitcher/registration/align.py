"""Global registration: the verified pairs of each connected component become one panorama's
geometry, under one of two models.

- The **rotation** model (:class:`RotationModel`): a camera turning about its centre; each image
  a camera (focal length, rotation, optionally lens distortion).  What most panoramas are.
- The **homography** model (:class:`HomographyModel`): each image's homography to the reference
  image's plane; for documents, maps and murals shot from different places.

Per component and model: chain the pair relations along the maximum-weight spanning tree from the
reference, take out pairs that contradict that chain (:func:`stitcher.graph.tree_contradictions`),
refine every image's transform jointly over all verified inliers (:mod:`stitcher.bundle`), and
take out, one at a time, pairs that contradict the refined transforms
(:func:`stitcher.graph.inconsistent_pair`).  With ``model="auto"`` each component takes the
rotation model when it explains the verified inliers nearly as well as the pairs' own free
homographies do, else the homography model (:func:`choose_model`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from ..geometry.bundle import adjust_cameras, refine_homographies
from ..geometry.cameras import Camera, focals_from_homography, intrinsics, rays, rotation_from_rays, straighten
from ..config import OVERLAP_SUPPORT
from .consistency import focal_candidates, rotation_consensus
from .graph import (agreeing, chain_on_reference, choose_reference, inconsistent_pair, median_transfer_error,
                    spanning_tree, tree_contradictions, verified_among)
from ..geometry.projections import PlaneProjection
from ..types import Alignment, Features, PairGeometry, Reason
from ..geometry.transforms import Homography

__all__ = ["HomographyModel", "RotationModel", "CameraPriors", "align_component", "align", "choose_model",
           "register"]

#: Rounds of "align, then drop the pair that most contradicts the result" (see inconsistent_pair).
MAX_REJECTIONS = 3

#: The rotation model is chosen when its median transfer error over the verified pairs is at most
#: this factor times (plus the margin below) the pairs' own homographies' median error, in pixels
#: of the feature resolution (real rotating sets: 0.3-1.15 against 0.2-0.5).
ROTATION_FACTOR = 1.5
ROTATION_MARGIN_PX = 0.5


class HomographyModel:
    """Each image's homography to the reference image's plane (8 free entries each).

    The plane's limits (``projection``, a :class:`~stitcher.projections.PlaneProjection`) decide
    which images the joint refinement holds: a plane cannot close a loop around the camera, and
    forcing it to would bend the images it can hold.
    """

    name = "homography"

    def __init__(self, projection: PlaneProjection) -> None:
        self.projection = projection

    def chain(self, members, edges, shapes):
        return chain_on_reference(members, edges, shapes, self.projection)

    def contradictions(self, members, pairs, features, shapes) -> list[tuple[PairGeometry, str]]:
        """Verified pairs that contradict the others around a loop (see :func:`tree_contradictions`)."""
        return tree_contradictions(members, pairs, features, shapes, self)

    def held(self, transforms, shapes) -> dict:
        return self.projection.fit(transforms, shapes)[0]

    def refine(self, reference, transforms, near, edges, features, shapes):
        near_edges = verified_among(edges, near)
        out = dict(transforms)
        rms, note = float("nan"), ""
        if len(near) > 1 and near_edges:
            refined, rms = refine_homographies(reference, {k: t.linear for k, t in near.items()}, near_edges,
                                               features, shapes)
            out.update({k: Homography(H) for k, H in refined.items()})
            if not np.isfinite(rms):
                note = "the joint refinement could not be evaluated; the maps chained along the spanning tree are kept"
        return out, rms, note


@dataclass(frozen=True)
class CameraPriors:
    """What is known of the cameras before registration.

    Attributes
    ----------
    focals : mapping int → float
        Focal lengths in pixels (from EXIF), per image; a start and a weak prior.
    shared_focal : bool
        One camera at one focal length for all images (EXIF says so): one focal is estimated.
    distortion : (k1, k2, k3) or None
        Known lens distortion (``--lens``).
    estimate_k1 : bool
        Estimate k1 in the bundle adjustment.
    """

    focals: Mapping = None
    shared_focal: bool = False
    distortion: tuple | None = None
    estimate_k1: bool = False


def _inlier_points(e: PairGeometry, features: Mapping[int, Features]) -> tuple[np.ndarray, np.ndarray]:
    return features[e.i].keypoints[e.pairs[:, 0]], features[e.j].keypoints[e.pairs[:, 1]]


class RotationModel:
    """A camera turning about its centre: per image a :class:`~stitcher.cameras.Camera`.

    Focal lengths and rotations start from the cameras that most of the verified pairs agree on
    (:func:`~stitcher.consistency.rotation_consensus`, with focal lengths from EXIF where known,
    else tried among those the pair homographies imply), refined by a quick bundle adjustment;
    the pairs those cameras contradict are chance matches and are taken out.  The bundle
    adjustment of :meth:`refine` (:func:`~stitcher.bundle.adjust_cameras`) then refines rotations
    and focal lengths (and k1 when asked) over every verified inlier, and the result is
    straightened (:func:`~stitcher.cameras.straighten`).  Every image takes part: cylindrical and
    spherical projections have no limit.
    """

    name = "rotation"

    def __init__(self, priors: CameraPriors = CameraPriors(), features: Mapping[int, Features] | None = None,
                 overlap_support: float = 0.2) -> None:
        self.priors = priors
        self.features = features
        self.overlap_support = overlap_support
        self._focal: dict[tuple, dict[int, float]] = {}
        self._rejected: dict[tuple, list[tuple[PairGeometry, str]]] = {}

    def _start(self, members, edges, shapes) -> tuple:
        """Find (once per component) the starting focal lengths and the pairs they contradict.

        The consensus cameras (:func:`~stitcher.consistency.rotation_consensus`) are refined by a
        quick bundle adjustment over the pairs they explain (at most 50 inliers each): a chain of
        views turning about one axis hardly constrains the focal length, a loop does (a full turn
        must add up to 360°: parrington's 828 px from the pair homographies become 705-708 px;
        autostitch found 705-707).  A pair the consensus contradicted but the adjusted cameras
        explain (a loop-closing pair of a turn whose focal was a few percent off) is kept after
        all.  One focal per image unless the priors say one camera at one focal length: photos
        of one set can differ in zoom (weir's do: one shared focal fits them to 23 px).
        """
        key = tuple(sorted(members))
        if key in self._focal:
            return key
        known = {m: f for m, f in (self.priors.focals or {}).items() if m in key}
        cons = rotation_consensus(key, edges, self.features, shapes, focal_candidates(edges, shapes), known,
                                  overlap_support=self.overlap_support)
        focals, rejected = cons.focals, cons.rejected
        if len(key) > 2 and cons.consistent:
            cams = {m: Camera(intrinsics(focals[m], shapes[m]), cons.rotations[m], self.priors.distortion)
                    for m in key}
            fit = adjust_cameras(cons.root, cams, cons.consistent, self.features,
                                 shared_focal=self.priors.shared_focal, focal_priors=known, max_rows_per_pair=50)
            if fit.converged and np.isfinite(fit.rms):
                focals = {m: c.focal for m, c in fit.cameras.items()}
                keep = agreeing([e for e, _ in rejected], cons.consistent, fit.cameras, self.features)
                rejected = [r for r, ok in zip(rejected, keep) if not ok]
        self._focal[key], self._rejected[key] = focals, rejected
        return key

    def focals(self, members, edges, shapes) -> dict[int, float]:
        """Focal lengths to start a component's cameras from (see :meth:`_start`)."""
        return self._focal[self._start(members, edges, shapes)]

    def contradictions(self, members, pairs, features, shapes) -> list[tuple[PairGeometry, str]]:
        """The verified pairs the consensus cameras contradict, then any that still break a loop
        of the rest (:func:`~stitcher.graph.tree_contradictions`)."""
        edges = verified_among(pairs, members)
        out = list(self._rejected[self._start(members, edges, shapes)])
        gone = {(e.i, e.j) for e, _ in out}
        rest = [p for p in pairs if (p.i, p.j) not in gone]
        return out + tree_contradictions(members, rest, features, shapes, self)

    def _chained(self, members, edges, shapes, focals):
        """Cameras with ``focals``, rotations chained along the spanning tree from its root."""
        tree = spanning_tree(members, edges)
        root = choose_reference(members, edges)
        K = {m: intrinsics(focals[m], shapes[m]) for m in members}
        by_pair = {(e.i, e.j): e for e in edges}
        R = {root: np.eye(3)}
        q = deque([root])
        while q:
            a = q.popleft()
            for b in tree[a]:
                if b in R:
                    continue
                # R_ab = R_b R_aᵀ turns image a's rays onto image b's, fitted to the pair's inliers:
                # from the homography (K_b⁻¹ H K_a made orthonormal) it was ~3° off on parrington
                e = by_pair[(a, b)] if (a, b) in by_pair else by_pair[(b, a)]
                pa, pb = _inlier_points(e, self.features)
                if e.i != a:
                    pa, pb = pb, pa
                R[b] = rotation_from_rays(rays(K[a], pa), rays(K[b], pb)) @ R[a]
                q.append(b)
        return root, {m: Camera(K[m], R[m], self.priors.distortion) for m in members}, tree

    def chain(self, members, edges, shapes):
        root, cams, tree = self._chained(members, edges, shapes, self.focals(members, edges, shapes))
        return root, cams, tree, cams

    def held(self, transforms, shapes) -> dict:
        return dict(transforms)

    def refine(self, reference, transforms, near, edges, features, shapes):
        # EXIF focal lengths are priors; so, without them, are the starting ones: where the data
        # hardly tell the focal (two narrow views) it otherwise wanders along a flat valley, and
        # where they do, a weak prior does not pull (parrington's loop moved 828 px to 706)
        known = self.priors.focals or {}
        fit = adjust_cameras(reference, dict(transforms), edges, features, shared_focal=self.priors.shared_focal,
                             focal_priors={m: known.get(m, t.focal) for m, t in transforms.items()},
                             estimate_k1=self.priors.estimate_k1,
                             max_rows_per_pair=None if len(transforms) <= 30 else 300)
        note = "" if fit.converged else ("the bundle adjustment did not converge; the cameras chained along the "
                                         "spanning tree are kept")
        W, kind = straighten({m: c.R for m, c in fit.cameras.items()}, reference)
        cams = {m: replace(c, R=np.asarray(c.R) @ W.T) for m, c in fit.cameras.items()}
        return cams, fit.rms, note + ("" if not note else "; ") + f"straightened as a {kind} panorama"


def align_component(members: tuple[int, ...], pairs: list[PairGeometry], features: Mapping[int, Features],
                    shapes: Mapping[int, tuple[int, int]], model) -> Alignment:
    """Reference, chaining and joint refinement of one connected component under ``model``."""
    edges = verified_among(pairs, members)
    if len(members) == 1:
        return Alignment(members[0], members, {members[0]: Homography(np.eye(3))}, "plane", 0.0)
    ref, transforms, _, near = model.chain(members, edges, shapes)
    out, rms, note = model.refine(ref, transforms, near, edges, features, shapes)
    return Alignment(ref, tuple(sorted(members)), out, "plane", rms, model.name, note)


def _pair_homography_error(e: PairGeometry, features: Mapping[int, Features]) -> float:
    """Median transfer error (pixels of image j) of a pair's inliers under its own homography."""
    from ..geometry.homography import apply_homography

    pa = features[e.i].keypoints[e.pairs[:, 0]]
    pb = features[e.j].keypoints[e.pairs[:, 1]]
    return float(np.median(np.linalg.norm(apply_homography(np.asarray(e.H), pa) - pb, axis=1)))


#: The focal lengths that a group's pair homographies imply for one image disagree "wildly" beyond
#: this spread (interquartile range of the estimates over each image's median; the real rotating
#: sets: 0.01-0.10, ledge (3 hand-held views) 0.27; budapest, scans of a map, 0.37), given at
#: least this many estimates.
FOCAL_SPREAD = 0.3
FOCAL_ESTIMATES = 3


def _work_scale(e: PairGeometry, features: Mapping[int, Features]) -> float:
    return min(features[e.i].work_scale, features[e.j].work_scale)


def focal_disagreement(edges: list[PairGeometry], shapes: Mapping[int, tuple[int, int]]) -> str:
    """Why the verified pair homographies imply no one focal length per image (empty when they
    do): photos of a flat document taken from different places imply none, or any.

    Each image's estimates (Szeliski & Shum, from every pair it is in) are taken relative to its
    own median, since images may differ in zoom or resolution; their interquartile range must
    stay within ``FOCAL_SPREAD``.
    """
    per_image: dict[int, list[float]] = {}
    for e in edges:
        for k, f in zip((e.i, e.j), focals_from_homography(np.asarray(e.H), shapes[e.i], shapes[e.j])):
            if np.isfinite(f) and f > 0:
                per_image.setdefault(k, []).append(float(f))
    rel = [f / np.median(v) for v in per_image.values() if len(v) >= 2 for f in v]
    if len(rel) < FOCAL_ESTIMATES:
        return ""
    q1, q3 = np.quantile(rel, [0.25, 0.75])
    if q3 - q1 <= FOCAL_SPREAD:
        return ""
    return (f"the focal lengths the pairs imply for one image disagree (the middle half spans "
            f"{100 * (q3 - q1):.0f}% of its median): not one camera turning about its centre")


def choose_model(alignment: Alignment, pairs: list[PairGeometry], features: Mapping[int, Features],
                 shapes: Mapping[int, tuple[int, int]]) -> tuple[bool, str]:
    """Whether a group is a camera turning about its centre, from the evidence, with the reason.

    Two tests, the second in pixels of the resolution the features were found at (where keypoint
    noise is about one pixel whatever the photos' size):

    - the focal lengths the verified pair homographies imply agree (:func:`focal_disagreement`);
    - the rotation-model alignment explains the verified inliers nearly as well as the pairs' own
      free homographies: median over pairs of the median transfer error at most
      ``ROTATION_FACTOR`` × theirs + ``ROTATION_MARGIN_PX``.
    """
    edges = verified_among(pairs, alignment.members)
    if not edges:
        return False, "no verified pairs"
    why = focal_disagreement(edges, shapes)
    if why:
        return False, why
    rot = float(np.median([median_transfer_error(e, alignment.transforms, features) * _work_scale(e, features)
                           for e in edges]))
    hom = float(np.median([_pair_homography_error(e, features) * _work_scale(e, features) for e in edges]))
    ok = rot <= ROTATION_FACTOR * hom + ROTATION_MARGIN_PX
    return ok, (f"a camera turning about its centre explains the verified matches to {rot:.2f} px (median, in "
                f"pixels of the feature resolution), the pairs' own homographies to {hom:.2f} px"
                + ("" if ok else "; the rotation model fits too poorly"))


def align(
    groups: list[tuple[int, ...]],
    pairs: list[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    models,
) -> tuple[list[Alignment], list[PairGeometry]]:
    """Global alignment of every group (connected component).

    ``models`` is one model for all groups, or a callable ``models(group, pairs) -> model`` that
    chooses per group (see :func:`choose_model`).

    Verified pairs that the spanning tree's chain contradicts are marked unverified first (code
    :attr:`~stitcher.types.Reason.BREAKS_LOOP`): the joint refinement would bend the maps to fit
    them and hide them from the loop check.  Then a pair that contradicts its panorama's refined
    transforms is marked unverified (:attr:`~stitcher.types.Reason.INCONSISTENT`) and the group
    aligned again without it, one pair a round: a wrong pair drags the transforms of its
    neighbours, so after removing the worst the others are judged afresh.

    Returns the alignments (in the order of ``groups``) and the pairs with those verdicts.
    """
    def unverify(pairs, why: dict, code: Reason) -> list[PairGeometry]:
        return [replace(p, verified=False, reason=why[(p.i, p.j)], code=code) if (p.i, p.j) in why else p
                for p in pairs]

    pick = models if callable(models) and not hasattr(models, "chain") else (lambda g, p: models)
    chosen = [pick(g, pairs) for g in groups]
    pairs = unverify(pairs, {(p.i, p.j): reason for g, m in zip(groups, chosen)
                             for p, reason in m.contradictions(g, pairs, features, shapes)},
                     Reason.BREAKS_LOOP)
    alignments = [align_component(g, pairs, features, shapes, m) for g, m in zip(groups, chosen)]
    todo = range(len(groups))  # the groups whose alignment may still hold a contradicting pair
    for _ in range(MAX_REJECTIONS):
        bad = {k: b for k in todo if (b := inconsistent_pair(alignments[k], pairs, features, shapes, chosen[k]))}
        if not bad:
            break
        pairs = unverify(pairs, {(p.i, p.j): reason for p, reason in bad.values()}, Reason.INCONSISTENT)
        for k in bad:  # only these changed; the others were judged consistent as they stand
            alignments[k] = align_component(groups[k], pairs, features, shapes, chosen[k])
        todo = list(bad)
    return alignments, pairs


#: An estimated k1 beyond this magnitude is not a lens (ordinary lenses: about -0.3 to 0.1 of
#: focal-normalised points): the fit bought with it is not taken as evidence for the model.
PLAUSIBLE_K1 = 0.5


def register(groups: list[tuple[int, ...]], pairs: list[PairGeometry], features: Mapping[int, Features],
             shapes: Mapping[int, tuple[int, int]], config, priors: CameraPriors = CameraPriors()
             ) -> tuple[list[Alignment], list[PairGeometry]]:
    """Align every group under the model ``config`` asks for (``config.registration_model``).

    With ``"auto"`` every group is aligned under the rotation model first.  A group whose
    alignment fits its verified matches clearly worse than the pairs' own homographies
    (:func:`choose_model`) is aligned again with the lens's radial distortion k1 estimated (when
    no lens was given), since a distorting lens is what most often leaves a turning camera's
    matches a pixel or two off; if that fits, it is taken.  Otherwise the group is aligned under
    the homography model, unless the plane that model renders on would leave out images that the
    rotation model keeps: a model that cannot show the whole set does not win on fit alone (a
    hand-held turn has parallax that no rotation explains, but a plane cannot hold a turn
    either).  Each alignment's note says which model it has and why.
    """
    homography = HomographyModel(PlaneProjection(config.max_stretch))
    # the evidence rates describe the detector (how many of its features repeat), whatever
    # threshold the user set for pair verification
    rotation = RotationModel(priors, features, OVERLAP_SUPPORT[config.detector])
    mode = config.registration_model
    if mode == "homography":
        return align(groups, pairs, features, shapes, homography)
    if mode == "rotation":
        return align(groups, pairs, features, shapes, rotation)

    def note(a: Alignment, why: str) -> Alignment:
        return replace(a, note="; ".join(x for x in (why, a.note) if x))

    out: list[Alignment | None] = [None] * len(groups)
    source: dict[int, list[PairGeometry]] = {}  # the verdicts each group's pairs are taken from
    # groups whose pair homographies already rule out one camera go straight to the homography
    # model; the others are aligned as rotations and judged by the result
    flat = {k: why for k, g in enumerate(groups) if (why := focal_disagreement(verified_among(pairs, g), shapes))}
    turning = [k for k in range(len(groups)) if k not in flat]
    rotated: dict[int, tuple[Alignment, list[PairGeometry]]] = {}  # rotation alignments that fit too poorly
    if turning:
        alignments, r_verdicts = align([groups[k] for k in turning], pairs, features, shapes, rotation)
        for k, a in zip(turning, alignments):
            ok, why = choose_model(a, r_verdicts, features, shapes)
            if ok:
                out[k], source[k] = note(a, f"rotation model: {why}"), r_verdicts
            else:
                flat[k], rotated[k] = why, (a, r_verdicts)
    lens_free = priors.distortion is None and not priors.estimate_k1
    retry = [k for k in rotated if lens_free]
    if retry:
        lens = RotationModel(replace(priors, estimate_k1=True), features, OVERLAP_SUPPORT[config.detector])
        alignments, l_verdicts = align([groups[k] for k in retry], pairs, features, shapes, lens)
        for k, a in zip(retry, alignments):
            ok, why = choose_model(a, l_verdicts, features, shapes)
            k1 = a.transforms[a.reference].distortion[0] if a.transforms[a.reference].distortion else 0.0
            if ok and abs(k1) <= PLAUSIBLE_K1:
                out[k], source[k] = note(a, f"rotation model with the lens's distortion estimated (k1 = {k1:.3f}): "
                                            f"with it, {why}; without it, {flat.pop(k)}"), l_verdicts
                del rotated[k]
            elif abs(k1) <= PLAUSIBLE_K1 and a.rms < rotated[k][0].rms:
                rotated[k] = (a, l_verdicts)
    if flat:
        redo = sorted(flat)
        again, h_verdicts = align([groups[k] for k in redo], pairs, features, shapes, homography)
        for k, a in zip(redo, again):
            _, dropped = homography.projection.fit(a.transforms, shapes)
            if dropped and k in rotated:
                r, r_verdicts = rotated[k]
                out[k], source[k] = note(r, (
                    f"rotation model: {flat[k]}, but a flat panorama of homographies would leave out {len(dropped)} "
                    f"of the {len(a.members)} images, which the rotation model keeps (the parallax or lens "
                    "distortion it does not explain remains)")), r_verdicts
            else:
                out[k], source[k] = note(a, f"homography model: {flat[k]}"), h_verdicts
    group_of = {m: k for k, g in enumerate(groups) for m in g}
    chosen = {k: {(p.i, p.j): p for p in v} for k, v in source.items()}
    verdicts = [chosen[group_of[p.i]][(p.i, p.j)] if group_of.get(p.i) == group_of.get(p.j) and group_of.get(p.i) in chosen
                else p for p in pairs]
    return out, verdicts

"""Global registration: the verified pairs of each connected component become one panorama's
geometry, under one of two models (:mod:`.models`).

Per component and model: take out the pairs that contradict the others
(:meth:`~.models.RegistrationModel.contradictions`: the rotation consensus and the chain check),
chain the rest along the maximum-weight spanning tree from the reference, refine every image's
transform jointly over all verified inliers (:mod:`stitcher.registration.bundle`), and take out,
one at a time, pairs that contradict the refined transforms
(:func:`~stitcher.registration.graph.inconsistent_pair`).  With ``model="auto"`` each component
takes the model the evidence supports (:func:`register`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from ..config import OVERLAP_SUPPORT
from ..geometry.cameras import focals_from_homography
from ..geometry.projections import PlaneProjection
from ..geometry.transforms import Homography
from ..types import Alignment, Features, PairGeometry, Reason
from .graph import inconsistent_pair, median_transfer_error, verified_among
from .models import CameraPriors, HomographyModel, RegistrationModel, RotationModel
from .planar import PLANAR_MODELS, PlanarModel, planar_choice, planar_fits

__all__ = ["HomographyModel", "RotationModel", "CameraPriors", "RegistrationModel", "align_component", "align",
           "choose_model", "register"]

#: Rounds of "align, then drop the pair that most contradicts the result" (see inconsistent_pair).
MAX_REJECTIONS = 3

#: The rotation model is chosen when its median transfer error over the verified pairs is at most
#: this factor times (plus the margin below) the pairs' own homographies' median error, in pixels
#: of the feature resolution (real rotating sets: 0.3-1.15 against 0.2-0.5).
ROTATION_FACTOR = 1.5
ROTATION_MARGIN_PX = 0.5


def align_component(members: tuple[int, ...], pairs: list[PairGeometry], features: Mapping[int, Features],
                    shapes: Mapping[int, tuple[int, int]], model: RegistrationModel) -> Alignment:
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
    model: RegistrationModel,
) -> tuple[list[Alignment], list[PairGeometry]]:
    """Global alignment of every group (connected component) under ``model``.

    Verified pairs that contradict the others (:meth:`~.models.RegistrationModel.contradictions`)
    are marked unverified first (code :attr:`~stitcher.types.Reason.BREAKS_LOOP`): the joint
    refinement would bend the maps to fit them and hide them from the loop check.  Then a pair
    that contradicts its panorama's refined transforms is marked unverified
    (:attr:`~stitcher.types.Reason.INCONSISTENT`) and the group aligned again without it, one
    pair a round: a wrong pair drags the transforms of its neighbours, so after removing the
    worst the others are judged afresh.

    Returns the alignments (in the order of ``groups``) and the pairs with those verdicts.
    """
    def unverify(pairs, why: dict, code: Reason) -> list[PairGeometry]:
        return [replace(p, verified=False, reason=why[(p.i, p.j)], code=code) if (p.i, p.j) in why else p
                for p in pairs]

    pairs = unverify(pairs, {(p.i, p.j): reason for g in groups
                             for p, reason in model.contradictions(g, pairs, features, shapes)},
                     Reason.BREAKS_LOOP)
    alignments = [align_component(g, pairs, features, shapes, model) for g in groups]
    todo = range(len(groups))  # the groups whose alignment may still hold a contradicting pair
    for _ in range(MAX_REJECTIONS):
        bad = {k: b for k in todo if (b := inconsistent_pair(alignments[k], pairs, features, shapes, model))}
        if not bad:
            break
        pairs = unverify(pairs, {(p.i, p.j): reason for p, reason in bad.values()}, Reason.INCONSISTENT)
        for k in bad:  # only these changed; the others were judged consistent as they stand
            alignments[k] = align_component(groups[k], pairs, features, shapes, model)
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
    matches a pixel or two off; if that fits, it is taken.  Otherwise the group is flat work or
    photos of a flat thing from different places, and is aligned under the homography model;
    then, where a planar model (translation, similarity, affine) solved over all its verified
    pairs at once explains them nearly as well as the pairs' own homographies
    (:func:`~.planar.planar_choice`: a slide under a stage, scans, a document shot from straight
    above), under the fewest-parameter such model instead, which cannot drift across a grid as
    chained homographies do.  A plane of homographies does not win when it would leave out
    images that the rotation model keeps: a model that cannot show the whole set does not win on
    fit alone (a hand-held turn has parallax that no rotation explains, but a plane cannot hold a
    turn either).  Each alignment's note says which model it has and why, and its ``fits`` how
    well each model explained the matches.
    """
    homography = HomographyModel(PlaneProjection(config.max_stretch))
    # the evidence rates describe the detector (how many of its features repeat), whatever
    # threshold the user set for pair verification
    rotation = RotationModel(priors, features, OVERLAP_SUPPORT[config.detector])
    mode = config.registration_model
    if mode == "homography":
        return align(groups, pairs, features, shapes, homography)
    if mode in PLANAR_MODELS:
        return align(groups, pairs, features, shapes, PlanarModel(mode, PlaneProjection(config.max_stretch), features))
    if mode == "rotation":
        return align(groups, pairs, features, shapes, rotation)

    def note(a: Alignment, why: str) -> Alignment:
        return replace(a, note="; ".join(x for x in (why, a.note) if x))

    out: list[Alignment | None] = [None] * len(groups)
    source: dict[int, list[PairGeometry]] = {}  # the verdicts each group's pairs are taken from
    fits: dict[int, dict] = {}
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
        # a flat group that a planar map explains as well as its pairs' homographies is a flat
        # mosaic; judged on the pairs the loop check kept (a chance pair would drag every map)
        planar: dict[str, list[int]] = {}
        for k, a in zip(redo, again):
            fits[k] = planar_fits(a.reference, a.members, verified_among(h_verdicts, a.members), features)
            kind, why = planar_choice(fits[k])
            if kind:
                planar.setdefault(kind, []).append(k)
                flat[k] = f"{kind} model: {why}; {flat[k]}"
        for kind, ks in planar.items():
            alignments, p_verdicts = align([groups[k] for k in ks], h_verdicts, features, shapes,
                                           PlanarModel(kind, PlaneProjection(config.max_stretch), features))
            for k, a in zip(ks, alignments):
                out[k], source[k] = note(a, flat[k]), p_verdicts
        for k, a in zip(redo, again):
            if out[k] is not None:
                continue
            _, dropped = homography.projection.fit(a.transforms, shapes)
            if dropped and k in rotated:
                r, r_verdicts = rotated[k]
                out[k], source[k] = note(r, (
                    f"rotation model: {flat[k]}, but a flat panorama of homographies would leave out {len(dropped)} "
                    f"of the {len(a.members)} images, which the rotation model keeps (the parallax or lens "
                    "distortion it does not explain remains)")), r_verdicts
            else:
                out[k], source[k] = note(a, f"homography model: {flat[k]}"), h_verdicts
    out = [a if a is None or k not in fits else replace(a, fits=fits[k]) for k, a in enumerate(out)]
    group_of = {m: k for k, g in enumerate(groups) for m in g}
    chosen = {k: {(p.i, p.j): p for p in v} for k, v in source.items()}
    verdicts = [chosen[group_of[p.i]][(p.i, p.j)] if group_of.get(p.i) == group_of.get(p.j) and group_of.get(p.i) in chosen
                else p for p in pairs]
    return out, verdicts

"""Global registration: the verified pairs of each connected component become one panorama's
geometry.

Per component: chain the pair maps along the maximum-weight spanning tree from the chosen
reference, take out pairs that contradict that chain (:func:`stitcher.graph.tree_contradictions`),
refine every map jointly over all verified inliers (:mod:`stitcher.bundle`), and take out, one at
a time, pairs that contradict the refined maps (:func:`stitcher.graph.inconsistent_pair`).  A
projection's limits (:meth:`~stitcher.projections.Projection.fit`) decide which images the joint
refinement holds: a plane cannot close a loop around the camera, and forcing it to would bend the
images it can hold.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from .bundle import refine_homographies
from .graph import chain_on_reference, inconsistent_pair, tree_contradictions, verified_among
from .projections import Projection
from .types import Alignment, Features, Homography, PairGeometry, Reason

__all__ = ["align_component", "align"]

#: Rounds of "align, then drop the pair that most contradicts the result" (see inconsistent_pair).
MAX_REJECTIONS = 3


def align_component(
    members: tuple[int, ...],
    pairs: list[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    projection: Projection,
) -> Alignment:
    """Reference, spanning-tree chaining and joint refinement for one connected component.

    Only images that ``projection`` can hold (judged from the chained maps) take part in the
    joint refinement; the others keep their chained maps.
    """
    edges = verified_among(pairs, members)
    if len(members) == 1:
        return Alignment(members[0], members, {members[0]: Homography(np.eye(3))}, "plane", 0.0)
    ref, transforms, _, near = chain_on_reference(members, edges, shapes, projection)
    near_edges = verified_among(edges, near)
    out = dict(transforms)
    rms = float("nan")
    if len(near) > 1 and near_edges:
        refined, rms = refine_homographies(ref, {k: t.linear for k, t in near.items()}, near_edges, features, shapes)
        out.update({k: Homography(H) for k, H in refined.items()})
    return Alignment(ref, tuple(sorted(members)), out, "plane", rms)


def align(
    groups: list[tuple[int, ...]],
    pairs: list[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    projection: Projection,
) -> tuple[list[Alignment], list[PairGeometry]]:
    """Global alignment of every group (connected component).

    Verified pairs that the spanning tree's chain contradicts are marked unverified first (code
    :attr:`~stitcher.types.Reason.BREAKS_LOOP`): the joint refinement would bend the maps to fit
    them and hide them from the loop check.  Then a pair that contradicts its panorama's refined
    maps is marked unverified (:attr:`~stitcher.types.Reason.INCONSISTENT`) and the group aligned
    again without it, one pair a round: a wrong pair drags the maps of its neighbours, so after
    removing the worst the others are judged afresh.

    Returns the alignments (in the order of ``groups``) and the pairs with those verdicts.
    """
    def unverify(pairs, why: dict, code: Reason) -> list[PairGeometry]:
        return [replace(p, verified=False, reason=why[(p.i, p.j)], code=code) if (p.i, p.j) in why else p
                for p in pairs]

    def aligned(g):
        return align_component(g, pairs, features, shapes, projection)

    pairs = unverify(pairs, {(p.i, p.j): reason for g in groups
                             for p, reason in tree_contradictions(g, pairs, features, shapes, projection)},
                     Reason.BREAKS_LOOP)
    alignments = [aligned(g) for g in groups]
    todo = range(len(groups))  # the groups whose alignment may still hold a contradicting pair
    for _ in range(MAX_REJECTIONS):
        bad = {k: b for k in todo if (b := inconsistent_pair(alignments[k], pairs, features, shapes, projection))}
        if not bad:
            break
        pairs = unverify(pairs, {(p.i, p.j): reason for p, reason in bad.values()}, Reason.INCONSISTENT)
        for k in bad:  # only these changed; the others were judged consistent as they stand
            alignments[k] = aligned(groups[k])
        todo = list(bad)
    return alignments, pairs

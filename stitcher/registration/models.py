"""The two models of a panorama's geometry, with one interface (:class:`RegistrationModel`).

- The **rotation** model (:class:`RotationModel`): a camera turning about its centre; each image
  a camera (focal length, rotation, optionally lens distortion).  What most panoramas are.
- The **homography** model (:class:`HomographyModel`): each image's homography to the reference
  image's plane; for documents, maps and murals shot from different places.

:mod:`.align` runs either through the same steps (chain, contradictions, refinement).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from ..geometry.cameras import Camera, intrinsics, rays, rotation_from_rays, straighten
from ..geometry.projections import PlaneProjection
from ..geometry.transforms import Homography, Transform
from ..types import Features, PairGeometry
from .bundle import adjust_cameras, refine_homographies
from .consistency import focal_candidates, rotation_consensus
from .graph import (agreeing, chain_on_reference, choose_reference, spanning_tree,
                    tree_contradictions, verified_among)

__all__ = ["RegistrationModel", "HomographyModel", "RotationModel", "CameraPriors"]


class RegistrationModel(Protocol):
    """How a component's images relate, and how its geometry is found (see :mod:`.align`)."""

    #: ``"rotation"`` or ``"homography"``: the model's name in alignments and reports.
    name: str

    def chain(self, members, edges, shapes) -> tuple[int, dict[int, Transform], dict, Mapping[int, Transform]]:
        """Transforms chained along the spanning tree: ``(reference, transforms, tree, near)``,
        ``near`` the images whose pairs the checks judge and the refinement holds."""

    def contradictions(self, members, pairs, features, shapes) -> list[tuple[PairGeometry, str]]:
        """Verified pairs that contradict the others (chance matches), with the reasons."""

    def held(self, transforms, shapes) -> dict[int, Transform]:
        """The images the refined transforms hold (whose pairs the loop check judges)."""

    def refine(self, reference, transforms, near, edges, features, shapes) -> tuple[dict, float, str]:
        """The jointly refined transforms, their RMS residual (pixels) and a note."""


class HomographyModel:
    """Each image's homography to the reference image's plane (8 free entries each).

    The plane's limits (``projection``, a :class:`~stitcher.geometry.projections.PlaneProjection`) decide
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


#: Per-image focal lengths whose largest is this many times the smallest, ...
FOCAL_SPLIT = 1.5
#: ... where EXIF's known focal lengths differ by less than this ratio (no zoom), are suspect.
EXIF_ZOOM = 1.2


def focal_split(focals: Mapping[int, float], known: Mapping[int, float],
                shapes: Mapping[int, tuple[int, ...]] | None = None) -> bool:
    """Whether ``focals`` (per image, pixels) span more than FOCAL_SPLIT with no zoom in EXIF's
    ``known`` ones (none known, or those within EXIF_ZOOM of each other).  With ``shapes``
    (h, w, ...) each focal is taken per pixel of its image's diagonal: a photo of twice the
    resolution has twice the focal length in pixels and the same field of view."""
    if shapes is not None:
        focals = {m: f / float(np.hypot(*shapes[m][:2])) for m, f in focals.items()}
    f = np.array(list(focals.values()), float)
    if len(f) < 3 or f.min() <= 0 or f.max() < FOCAL_SPLIT * f.min():
        return False
    k = np.array(list(known.values()), float)
    return len(k) < 2 or k.max() < EXIF_ZOOM * k.min()


def explained(edges, fitted, cameras, features) -> float:
    """The inliers of the verified ``edges`` that ``cameras`` (fitted to the pairs ``fitted``)
    explain, each pair within the limit :func:`~stitcher.registration.graph.agreeing` applies."""
    ok = agreeing(list(edges), list(fitted), cameras, features)
    return float(sum(e.inliers for e, good in zip(edges, ok) if good))


def _inlier_points(e: PairGeometry, features: Mapping[int, Features]) -> tuple[np.ndarray, np.ndarray]:
    return features[e.i].keypoints[e.pairs[:, 0]], features[e.j].keypoints[e.pairs[:, 1]]


class RotationModel:
    """A camera turning about its centre: per image a :class:`~stitcher.geometry.cameras.Camera`.

    Focal lengths and rotations start from the cameras that most of the verified pairs agree on
    (:func:`~stitcher.registration.consistency.rotation_consensus`, with focal lengths from EXIF where known,
    else tried among those the pair homographies imply), refined by a quick bundle adjustment;
    the pairs those cameras contradict are chance matches and are taken out.  The bundle
    adjustment of :meth:`refine` (:func:`~stitcher.registration.bundle.adjust_cameras`) then refines rotations
    and focal lengths (and k1 when asked) over every verified inlier, and the result is
    straightened (:func:`~stitcher.geometry.cameras.straighten`).  Every image takes part: cylindrical and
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
        self._refuted: dict[tuple, str] = {}  # why a component's EXIF focal lengths were not taken
        self._split: dict[tuple, str] = {}  # why a component's cameras share one focal length

    def _start(self, members, edges, shapes) -> tuple:
        """Find (once per component) the starting focal lengths and the pairs they contradict.

        The consensus cameras (:func:`~stitcher.registration.consistency.rotation_consensus`) are refined by a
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
        if cons.refuted:  # the consensus's focal lengths stand in for EXIF's as the priors
            known = {m: focals[m] for m in known}
        self._refuted[key] = cons.refuted
        if len(key) > 2 and cons.consistent:
            cams = {m: Camera(intrinsics(focals[m], shapes[m]), cons.rotations[m], self.priors.distortion)
                    for m in key}
            fit = adjust_cameras(cons.root, cams, cons.consistent, self.features,
                                 shared_focal=self.priors.shared_focal, focal_priors=known, max_rows_per_pair=50)
            if fit.converged and np.isfinite(fit.rms) and not self.priors.shared_focal \
                    and focal_split({m: c.focal for m, c in fit.cameras.items()}, known, shapes):
                # focal lengths in groups far apart with no zoom in EXIF: a wrong start as likely as
                # a zoom; one shared focal is tried, and the cameras explaining more of the
                # verified pairs' inliers win (the two rows of a waterfront came out at 1,134-1,213
                # and 2,976-3,792 px, and their 17 true links were then taken for loop breakers)
                one = adjust_cameras(cons.root, cams, cons.consistent, self.features, shared_focal=True,
                                     focal_priors=known, max_rows_per_pair=50)
                if one.converged and np.isfinite(one.rms) and \
                        explained(edges, cons.consistent, one.cameras, self.features) >= \
                        explained(edges, cons.consistent, fit.cameras, self.features):
                    lo, hi = min(c.focal for c in fit.cameras.values()), max(c.focal for c in fit.cameras.values())
                    self._split[key] = (f"one focal length for all ({one.cameras[cons.root].focal:.0f} px): the "
                                        f"per-image ones split into groups {lo:.0f}-{hi:.0f} px apart with no zoom in "
                                        "EXIF, and explained fewer of the verified pairs")
                    fit = one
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
        of the rest (:func:`~stitcher.registration.graph.tree_contradictions`)."""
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
                # R_ab = R_b R_aᵀ turns image a's rays onto image b's, fitted to the pair's inliers
                # rather than read off K_b⁻¹ H K_a: a homography absorbs lens error and parallax that a
                # rotation cannot, so orthonormalising it can be degrees off the rays' best rotation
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
        key = tuple(sorted(transforms))
        known = {} if self._refuted.get(key) else (self.priors.focals or {})
        fit = adjust_cameras(reference, dict(transforms), edges, features,
                             shared_focal=self.priors.shared_focal or bool(self._split.get(key)),
                             focal_priors={m: known.get(m, t.focal) for m, t in transforms.items()},
                             estimate_k1=self.priors.estimate_k1,
                             max_rows_per_pair=None if len(transforms) <= 30 else 300)
        note = "" if fit.converged else ("the bundle adjustment did not converge; the cameras chained along the "
                                         "spanning tree are kept")
        W, kind = straighten({m: c.R for m, c in fit.cameras.items()}, reference)
        cams = {m: replace(c, R=np.asarray(c.R) @ W.T) for m, c in fit.cameras.items()}
        notes = [x for x in (self._refuted.get(key, ""), self._split.get(key, ""), note,
                             f"straightened as a {kind} panorama") if x]
        return cams, fit.rms, "; ".join(notes)

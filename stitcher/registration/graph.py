"""The match graph: verified pairs as edges between images.

Each connected component is one panorama.  Per component: a maximum-weight spanning tree (weight =
inliers) along which the pair maps are chained, the reference image, and two checks for pairs that
passed verification alone but contradict the rest of the graph — against the tree's chain before
the joint refinement (:func:`tree_contradictions`) and against the refined maps after it
(:func:`inconsistent_pair`).  The checks compare each pair's inliers with the maps that the
images' transforms imply (:func:`stitcher.types.transfer`), whatever the model; which images the checks
judge comes from the model (under the homography model, what the reference's plane can hold).

All coordinates are full-resolution pixels (x, y), pixel centres at integers.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

import numpy as np

from ..geometry.projections import Projection
from ..geometry.transforms import Homography, Transform, transfer
from ..types import Alignment, Features, PairGeometry
from .pairs import overlap_support

__all__ = ["components", "spanning_tree", "choose_reference", "verified_among", "chain", "chain_on_reference",
           "tree_contradictions", "inconsistent_pair", "median_transfer_error", "agreeing"]


class _DisjointSets:
    """Union–find over image indices (path halving)."""

    def __init__(self, items) -> None:
        self.parent = {a: a for a in items}

    def find(self, a: int) -> int:
        parent = self.parent
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(self, a: int, b: int) -> bool:
        """Join the sets of a and b; False when they were one set already."""
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        self.parent[ra] = rb
        return True


def components(n: int, pairs: list[PairGeometry]) -> list[tuple[int, ...]]:
    """Connected components of the verified-pair graph, largest first (ties: lowest index)."""
    sets = _DisjointSets(range(n))
    for p in pairs:
        if p.verified:
            sets.union(p.i, p.j)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(sets.find(a), []).append(a)
    return sorted((tuple(g) for g in groups.values()), key=lambda g: (-len(g), g[0]))


def spanning_tree(members: tuple[int, ...], edges: list[PairGeometry]) -> dict[int, list[int]]:
    """Maximum-weight spanning tree (weight = inliers), Kruskal; adjacency lists."""
    sets = _DisjointSets(members)
    adj: dict[int, list[int]] = {m: [] for m in members}
    for e in sorted(edges, key=lambda e: (-e.inliers, e.i, e.j)):
        if sets.union(e.i, e.j):
            adj[e.i].append(e.j)
            adj[e.j].append(e.i)
    return adj


def _hops(adj: dict[int, list[int]], start: int) -> dict[int, int]:
    dist = {start: 0}
    q = deque([start])
    while q:
        a = q.popleft()
        for b in adj[a]:
            if b not in dist:
                dist[b] = dist[a] + 1
                q.append(b)
    return dist


def choose_reference(
    members: tuple[int, ...],
    edges: list[PairGeometry],
    chained: Mapping[int, np.ndarray] | None = None,
    shapes: Mapping[int, tuple[int, int]] | None = None,
    projection: Projection | None = None,
) -> int:
    """The reference image: the graph centre among the images whose plane holds the most views.

    Without ``chained`` maps: the graph centre, i.e. the smallest eccentricity in the
    verified-pair graph (ties → most inliers, then lowest index).

    With ``chained`` (homographies of every member to any one member's plane), ``shapes`` and a
    ``projection`` that limits what it holds (:meth:`~stitcher.geometry.projections.Projection.fit`):
    first the number of images that each candidate's plane would hold counts, since on a wide set
    the graph centre can lie off the geometric middle (a dense graph has many images of equal
    eccentricity) and an end image's plane cannot hold the far end of the set; then
    eccentricity, inliers, and the smallest worst stretch over the images held.
    """
    adj: dict[int, list[int]] = {m: [] for m in members}
    weight = {m: 0 for m in members}
    for e in edges:
        adj[e.i].append(e.j)
        adj[e.j].append(e.i)
        weight[e.i] += e.inliers
        weight[e.j] += e.inliers

    def on_plane_of(c: int) -> tuple[int, float]:
        if chained is None or shapes is None or projection is None:
            return 0, 0.0
        to_c = np.linalg.inv(chained[c])
        held, worst = projection.hold({k: Homography(to_c @ chained[k]) for k in members}, shapes)
        return -held, worst

    held = {m: on_plane_of(m) for m in members}
    return min(members, key=lambda m: (held[m][0], max(_hops(adj, m).values()), -weight[m], held[m][1], m))



#: A verified pair contradicts its panorama when, under the jointly refined maps, its inliers lie
#: more than this far (median, pixels of image j) from their partners and more than
#: _INCONSISTENT_RATIO times the typical pair's median.  Correct pairs on the real sets stay
#: below 4.1 px (lens distortion, boat); a chance consensus on repeated texture was 980 px off.
_INCONSISTENT_PX = 10.0
_INCONSISTENT_RATIO = 5.0


def inconsistent_pair(
    alignment: Alignment,
    pairs: list[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    model,
) -> tuple[PairGeometry, str] | None:
    """The verified pair that most clearly contradicts the panorama's maps, with the reason; None
    when every pair agrees.

    Pair verification looks at one pair alone, and repeated texture can give two images that do
    not overlap a consensus that passes it.  Loops in the match graph expose such a pair: the maps
    fitted to all pairs put its inliers far from their partners.  Only pairs among the images the
    joint refinement held (``model.held``: under the homography model, those the reference's plane
    holds) are judged (the others keep chained maps), and a pair whose removal would split the
    panorama is never named (a bridge always agrees with the maps anyway).
    """
    a = alignment
    near = model.held(a.transforms, shapes)
    edges = verified_among(pairs, near)
    if len(edges) < 3:  # no loop, nothing can contradict
        return None
    med = np.array([median_transfer_error(e, a.transforms, features) for e in edges])
    typical = float(np.median(med))
    limit = _agreement_limit(typical)
    members = tuple(sorted(near))
    for k in np.argsort(-med, kind="stable"):
        if not med[k] > limit:
            return None
        rest = [e for n, e in enumerate(edges) if n != k]
        if not any(set(members) <= set(g) for g in components(max(members) + 1, rest)):
            continue  # a bridge: without it the panorama would fall apart
        e = edges[k]
        return e, (
            f"inconsistent with the panorama: under the maps fitted to all pairs its {e.inliers} inliers lie "
            f"{med[k]:.0f} px (median) from their partners, against {typical:.1f} px for a typical pair "
            "(a chance match, e.g. on repeated texture)"
        )
    return None


def _agreement_limit(typical: float) -> float:
    """The median transfer error (px) beyond which a pair contradicts maps under which a typical
    pair's is ``typical``."""
    return max(_INCONSISTENT_PX, _INCONSISTENT_RATIO * typical)


def agreeing(candidates: list[PairGeometry], edges: list[PairGeometry], transforms: Mapping[int, Transform],
             features: Mapping[int, Features]) -> list[bool]:
    """Which ``candidates`` the ``transforms`` (fitted to ``edges``) explain: their inliers within
    the limit :func:`inconsistent_pair` applies of their partners (median)."""
    if not candidates:
        return []
    typical = float(np.median([median_transfer_error(e, transforms, features) for e in edges])) if edges else 0.0
    limit = _agreement_limit(typical)
    return [median_transfer_error(e, transforms, features) <= limit for e in candidates]


def verified_among(pairs: list[PairGeometry], images) -> list[PairGeometry]:
    """The verified pairs whose two images are both in ``images``."""
    keep = set(images)
    return [p for p in pairs if p.verified and p.i in keep and p.j in keep]


def chain(members: tuple[int, ...], edges: list[PairGeometry]) -> tuple[int, dict[int, np.ndarray], dict]:
    """Homographies of every member to one root's plane, chained along the maximum-weight
    spanning tree.

    Returns ``(root, maps, tree)``; the root is the graph centre (see :func:`choose_reference`).
    """
    tree = spanning_tree(members, edges)
    by_pair = {(e.i, e.j): e.H for e in edges}
    root = choose_reference(members, edges)
    Hs = {root: np.eye(3)}
    q = deque([root])
    while q:
        a = q.popleft()
        for b in tree[a]:
            if b in Hs:
                continue
            # H_{root←b} = H_{root←a} · H_{a←b}
            H_ab = np.linalg.inv(by_pair[(a, b)]) if (a, b) in by_pair else by_pair[(b, a)]
            Hb = Hs[a] @ H_ab
            Hs[b] = Hb / Hb[2, 2]
            q.append(b)
    return root, Hs, tree


def chain_on_reference(members, edges, shapes, projection: Projection | None):
    """The chained maps on the chosen reference's plane: ``(reference, transforms, tree, near)``,
    where ``near`` holds the images that ``projection`` can hold (its ``fit``); with no
    ``projection`` (a flat mosaic, which holds every tile) the reference is the graph centre and
    ``near`` every image."""
    root, Hs, tree = chain(members, edges)
    # the same tree chained from another root is this chain re-expressed on that root's plane
    ref = choose_reference(members, edges, Hs, shapes, projection)
    if ref != root:
        to_ref = np.linalg.inv(Hs[ref])
        Hs = {k: (to_ref @ H) / (to_ref @ H)[2, 2] for k, H in Hs.items()}
        Hs[ref] = np.eye(3)
    transforms = {k: Homography(H) for k, H in Hs.items()}
    near = transforms if projection is None else projection.fit(transforms, shapes)[0]
    return ref, transforms, tree, near


#: A verified pair outside the spanning tree contradicts the chain when, under the chained maps,
#: its inliers lie this far from their partners (median, as a fraction of image j's diagonal).
#: A correct loop-closing pair sees only the chain's drift (at most 0.052, halfdome, on the real
#: sets); a chance pair between views that do not overlap is off by about a view (4.2 on a
#: synthetic strip).
_TREE_CONTRADICTION = 0.25


def tree_path(tree: dict[int, list[int]], a: int, b: int) -> list[tuple[int, int]]:
    """The image pairs along the spanning tree's path from ``a`` to ``b``."""
    parent = {a: a}
    q = deque([a])
    while q and b not in parent:
        x = q.popleft()
        for y in tree[x]:
            if y not in parent:
                parent[y] = x
                q.append(y)
    path = []
    while b != a:
        path.append((min(b, parent[b]), max(b, parent[b])))
        b = parent[b]
    return path


def median_transfer_error(e: PairGeometry, transforms: Mapping[int, Transform],
                          features: Mapping[int, Features]) -> float:
    """Median distance (pixels of image j) of a pair's inliers from their partners under the
    images' ``transforms``; ``inf`` for points sent to infinity."""
    pa = features[e.i].keypoints[e.pairs[:, 0]]
    pb = features[e.j].keypoints[e.pairs[:, 1]]
    with np.errstate(all="ignore"):
        r = np.linalg.norm(transfer(transforms, e.i, e.j, pa) - pb, axis=1)
    return float(np.median(np.where(np.isfinite(r), r, np.inf)))


def tree_contradictions(
    members: tuple[int, ...],
    pairs: list[PairGeometry],
    features: Mapping[int, Features],
    shapes: Mapping[int, tuple[int, int]],
    model,
) -> list[tuple[PairGeometry, str]]:
    """Verified pairs that break a loop of the match graph, found before the joint refinement.

    The joint refinement cannot expose a wrong pair that closes a loop: with 8 free entries per
    map it bends the images around the loop until the pair fits (on a synthetic strip, a chance
    pair between the 2nd and the 10th view ended 2 px from its partners while correct pairs were
    pushed 50 px off, and three views beyond the reference plane's horizon).  So each verified
    pair outside the maximum-weight spanning tree is checked against the tree's chained maps; when
    they contradict it (see ``_TREE_CONTRADICTION``), the loop it closes with the tree's path
    holds a wrong pair, and the one with the weakest evidence (pair verification's log-odds, see
    :mod:`stitcher.registration.evidence`; the overlap support for pairs given without it) is
    taken out: usually the pair itself, but it can be a tree pair that a chance match outweighed.  Then the tree is built again and the check repeated.  Returns ``(pair, reason)``
    in the order they were taken out.

    ``model`` chains the maps (``model.chain(members, edges, shapes)`` → reference, transforms,
    tree, and the images whose pairs are judged): see :mod:`stitcher.registration`.
    """
    edges = verified_among(pairs, members)
    out: list[tuple[PairGeometry, str]] = []
    support: dict[tuple[int, int], float] = {}
    while len(members) >= 3:
        # Under the homography model only pairs among the images the reference's plane holds are
        # judged: far around a wide set the chain passes near the plane's horizon and drifts
        # without bound (a correct 360° loop-closing pair of parrington lies 2 image diagonals off
        # its chain of homographies).
        _, Hs, tree, near = model.chain(members, edges, shapes)
        worst = None
        for e in edges:
            if e.j in tree[e.i] or e.i not in near or e.j not in near:
                continue
            med = median_transfer_error(e, Hs, features)
            if med > _TREE_CONTRADICTION * float(np.hypot(*shapes[e.j][:2])) and (worst is None or med > worst[0]):
                worst = (med, e)
        if worst is None:
            break
        med, e = worst
        by_pair = {(x.i, x.j): x for x in edges}
        loop = [e] + [by_pair[ij] for ij in tree_path(tree, e.i, e.j)]
        for x in loop:
            if (x.i, x.j) not in support:
                support[(x.i, x.j)] = overlap_support(x, features, shapes)
        # the pair the least evidence speaks for (pair verification's log-odds), or, for pairs
        # given without it, the one with the least overlap support
        scored = all(x.evidence is not None for x in loop)
        strength = (lambda x: x.evidence.score) if scored else (lambda x: support[(x.i, x.j)])
        bad = min(loop, key=lambda x: (strength(x), x.inliers, x.i, x.j))
        weakest = (f"the loop's weakest evidence ({bad.evidence.score:+.1f}; {100 * support[(bad.i, bad.j)]:.0f}% "
                   f"support for {bad.inliers} inliers)" if scored else
                   f"the loop's weakest overlap support ({100 * support[(bad.i, bad.j)]:.0f}% for {bad.inliers} inliers)")
        out.append((bad, (
            f"breaks a loop of {len(loop)} pairs (chained around the loop, the maps put the closing pair's "
            f"inliers {med:.0f} px from their partners), and it has {weakest}: a chance match, e.g. on a "
            "repeated pattern")))
        edges = [x for x in edges if x is not bad]
    return out

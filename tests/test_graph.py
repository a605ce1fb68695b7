"""The match graph: components, reference choice, and the checks for pairs that contradict the
graph (against the spanning tree's chain, and against the refined maps)."""

from __future__ import annotations

import numpy as np

from datasets_synth.metrics import apply
from stitcher.geometry.projections import PlaneProjection
from stitcher.registration.align import HomographyModel
from stitcher.registration.graph import choose_reference, components
from stitcher.types import Features, PairGeometry


def _edge(i, j, n, verified=True):
    return PairGeometry(i, j, np.eye(3), np.zeros((n, 2), np.int64), n, (n,), verified)


def test_components_and_reference():
    pairs = [_edge(0, 1, 50), _edge(1, 2, 40), _edge(2, 3, 60), _edge(4, 5, 30), _edge(3, 6, 10, verified=False)]
    comps = components(7, pairs)
    assert comps == [(0, 1, 2, 3), (4, 5), (6,)]
    # the centre of the chain 0-1-2-3 is 1 or 2 (eccentricity 2); 2 has more inliers
    inside = [p for p in pairs if p.verified and p.i in comps[0] and p.j in comps[0]]
    assert choose_reference(comps[0], inside) == 2


def _rotation_h(yaw_deg: float, f: float = 2000.0, shape=(480, 640)) -> np.ndarray:
    """Image → reference-view pixels for a camera turned by ``yaw`` about its centre: K R K⁻¹."""
    h, w = shape
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return K @ R @ np.linalg.inv(K)


def test_reference_is_chosen_among_the_images_whose_plane_holds_the_set():
    """A strip of 5 views 25° apart whose graph is dense (every image matched with every
    other): all have eccentricity 1 and the end image 0 has the most inliers, but its plane
    cannot hold view 4 (100° away, beyond its horizon); the middle view's plane holds all."""
    members = tuple(range(5))
    edges = [_edge(i, j, 500 if i == 0 else 100) for i in range(5) for j in range(i + 1, 5)]
    assert choose_reference(members, edges) == 0  # graph alone: the most inliers
    chained = {k: _rotation_h(25.0 * k) for k in members}  # maps to view 0's plane
    shapes = {k: (480, 640) for k in members}
    assert choose_reference(members, edges, chained, shapes, PlaneProjection(max_stretch=30.0)) == 2


def _loop_scene(rng, bad_offset=300.0, extra_bridge=False):
    """Four images around a loop 0-1-2-3-0 plus the chord 0-2, with exact inliers; the chord's
    partners in image 2 are moved by ``bad_offset`` px (a chance consensus)."""
    from stitcher.types import Alignment

    shape = (480, 640)
    H = {k: _shift_h(60.0 * k, 10.0 * k) for k in range(4)}  # image k → reference
    feats, edges = {}, []
    pts = {k: [] for k in H}

    def add(i, j, n, offset=0.0):
        X = rng.uniform(0, 1, (n, 2)) * [639, 479]  # in image i
        Y = apply(np.linalg.inv(H[j]) @ H[i], X) + [offset, 0.0]
        a0, b0 = len(pts[i]), len(pts[j])
        pts[i].extend(X)
        pts[j].extend(Y)
        idx = np.arange(n)
        edges.append(PairGeometry(i, j, np.linalg.inv(H[j]) @ H[i], np.stack([a0 + idx, b0 + idx], 1), n, (n,), True))

    for i, j in ((0, 1), (1, 2), (2, 3), (0, 3)):
        add(i, j, 200)
    add(0, 2, 40, bad_offset)
    if extra_bridge:
        H[4] = _shift_h(300.0, 0.0)
        pts[4] = []
        add(3, 4, 60)
    for k in pts:
        feats[k] = Features(k, np.array(pts[k]).reshape(-1, 2), np.zeros((len(pts[k]), 1), np.float32))
    shapes = {k: shape for k in H}
    return Alignment(0, tuple(sorted(H)), dict(H)), edges, feats, shapes


def _shift_h(dx, dy):
    return np.array([[1.0, 0, dx], [0, 1.0, dy], [0, 0, 1]])


def test_inconsistent_pair_names_the_pair_that_contradicts_the_loop():
    from stitcher.registration.graph import inconsistent_pair

    rng = np.random.default_rng(8)
    al, edges, feats, shapes = _loop_scene(rng)
    bad = inconsistent_pair(al, edges, feats, shapes, HomographyModel(PlaneProjection()))
    assert bad is not None and (bad[0].i, bad[0].j) == (0, 2)
    assert "300 px (median)" in bad[1] and "inconsistent with the panorama" in bad[1]
    # consistent data: nothing to name
    al, edges, feats, shapes = _loop_scene(rng, bad_offset=0.0)
    assert inconsistent_pair(al, edges, feats, shapes, HomographyModel(PlaneProjection())) is None


def test_inconsistent_pair_never_names_a_bridge():
    """The only link of image 4 is never dropped, however bad: the panorama would fall apart."""
    from stitcher.registration.graph import inconsistent_pair

    rng = np.random.default_rng(9)
    al, edges, feats, shapes = _loop_scene(rng, bad_offset=0.0, extra_bridge=True)
    e34 = edges[-1]
    # pretend image 4's map disagrees with its only pair by 200 px
    H = dict(al.homographies)
    H[4] = H[4] @ _shift_h(200.0, 0.0)
    from dataclasses import replace
    assert inconsistent_pair(replace(al, transforms=H), edges, feats, shapes, HomographyModel(PlaneProjection())) is None
    assert e34.j == 4


def test_a_chance_pair_inside_the_spanning_tree_is_the_one_taken_out():
    """Four views in a row (400 px apart).  A chance pair 0-2 (200 inliers, claiming a 100 px
    shift) outweighs the correct but weak pair 1-2 (150 inliers), so the spanning tree holds the
    chance pair and the correct pair is the one that contradicts the chain.  The loop they close
    holds the wrong pair; the weakest overlap support (16 %, the correct pairs 29 % and more) names it."""
    from stitcher.registration.graph import tree_contradictions

    rng = np.random.default_rng(5)
    shape = (480, 640)
    kps = [list(rng.uniform([0, 0], [639, 479], (1000, 2))) for _ in range(4)]
    pairs = []

    def link(i, j, n, shift):
        a = rng.uniform([max(0, -shift), 0], [min(639, 639 - shift), 479], (n, 2))
        ia = np.arange(len(kps[i]), len(kps[i]) + n)
        ib = np.arange(len(kps[j]), len(kps[j]) + n)
        kps[i].extend(a)
        kps[j].extend(a + [shift, 0] + rng.normal(0, 0.3, (n, 2)))
        H = np.array([[1.0, 0, shift], [0, 1, 0], [0, 0, 1]])
        pairs.append(PairGeometry(i, j, H, np.stack([ia, ib], 1), n, (n,), True))

    link(0, 1, 400, -400.0)  # image 0's x = 400 + x in image 1
    link(1, 2, 150, -400.0)
    link(2, 3, 400, -400.0)
    link(0, 2, 200, 100.0)   # chance: image 0 claimed 100 px left of image 2's content
    feats = {k: Features(k, np.array(p), np.zeros((len(p), 128), np.float32)) for k, p in enumerate(kps)}
    shapes = {k: shape for k in range(4)}
    out = tree_contradictions((0, 1, 2, 3), pairs, feats, shapes, HomographyModel(PlaneProjection()))
    assert [(p.i, p.j) for p, _ in out] == [(0, 2)], out
    assert "breaks a loop of 3 pairs" in out[0][1] and "weakest overlap support (16%" in out[0][1], out[0][1]
    # without the chance pair nothing is taken out
    assert tree_contradictions((0, 1, 2, 3), pairs[:3], feats, shapes, HomographyModel(PlaneProjection())) == []

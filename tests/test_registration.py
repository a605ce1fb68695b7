"""Match-graph building blocks: candidate pairs, components, reference choice, joint refinement."""

from __future__ import annotations

import numpy as np
import pytest

from datasets_synth.correspondences import random_homography
from stitcher.registration import candidate_pairs, choose_reference, components, refine_jointly
from stitcher.types import Features, PairGeometry


def test_candidate_pairs_find_the_images_that_share_features():
    rng = np.random.default_rng(0)
    feats = []
    # 16 images in 8 couples; the two images of a couple share noisy copies of the same descriptors
    for c in range(8):
        base = rng.random((400, 128)).astype(np.float32)
        for _ in range(2):
            d = base + rng.normal(0, 0.01, base.shape).astype(np.float32)
            feats.append(Features(len(feats), rng.random((400, 2)) * 500, d))
    pairs = candidate_pairs(feats, k=1, seed=0)
    assert set(pairs) >= {(2 * c, 2 * c + 1) for c in range(8)}
    assert len(pairs) < 16 * 15 // 2 // 3, "far fewer than all pairs"
    small = candidate_pairs(feats[:5], k=3)
    assert small == [(i, j) for i in range(5) for j in range(i + 1, 5)], "small sets: all pairs"


def _edge(i, j, n, verified=True):
    return PairGeometry(i, j, np.eye(3), np.zeros((n, 2), np.int64), n, (n,), verified)


def test_components_and_reference():
    pairs = [_edge(0, 1, 50), _edge(1, 2, 40), _edge(2, 3, 60), _edge(4, 5, 30), _edge(3, 6, 10, verified=False)]
    comps = components(7, pairs)
    assert comps == [(0, 1, 2, 3), (4, 5), (6,)]
    # the centre of the chain 0-1-2-3 is 1 or 2 (eccentricity 2); 2 has more inliers
    inside = [p for p in pairs if p.verified and p.i in comps[0] and p.j in comps[0]]
    assert choose_reference(comps[0], inside) == 2


def test_joint_refinement_closes_a_loop():
    """Three images with exact correspondences; a perturbed start is pulled back to the truth."""
    rng = np.random.default_rng(1)
    shape = (480, 640)
    H = {0: np.eye(3), 1: random_homography(rng, (640, 480), 0.05), 2: random_homography(rng, (640, 480), 0.05)}
    # a common set of reference points, seen by every image
    X = rng.uniform(0, 1, (300, 2)) * [639, 479]
    kp = {}
    for m, Hm in H.items():
        q = np.c_[X, np.ones(len(X))] @ np.linalg.inv(Hm).T
        kp[m] = q[:, :2] / q[:, 2:]
    feats = {m: Features(m, kp[m], np.zeros((len(X), 128), np.float32)) for m in H}
    idx = np.arange(len(X))
    edges = [PairGeometry(i, j, None, np.stack([idx, idx], 1), len(X), (), True) for i, j in ((0, 1), (1, 2), (0, 2))]
    start = {0: np.eye(3), 1: H[1] @ np.array([[1, 0, 3.0], [0, 1, -2.0], [0, 0, 1]]), 2: H[2] @ np.diag([1.01, 0.99, 1])}
    out, rms = refine_jointly(0, start, edges, feats, {m: shape for m in H})
    assert rms < 1e-6
    g = np.stack(np.meshgrid(np.linspace(0, 639, 8), np.linspace(0, 479, 8)), -1).reshape(-1, 2)
    for m in (1, 2):
        a = np.c_[g, np.ones(len(g))] @ out[m].T
        b = np.c_[g, np.ones(len(g))] @ H[m].T
        assert np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max() < 1e-6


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
    assert choose_reference(members, edges, chained, shapes, max_stretch=30.0) == 2


def test_verification_weighs_ransac_inliers_against_putative_matches_before_guided_growth():
    """15 consistent matches among 47 putative ones fail Brown & Lowe (need > 8 + 0.3·47);
    guided matching could add 40 more partners near H's predictions, but they must not count."""
    from stitcher.config import StitchConfig
    from stitcher.registration import pair_geometry
    from stitcher.types import Matches

    rng = np.random.default_rng(7)
    shift = np.array([40.0, -25.0])
    good = rng.uniform(50, 450, (15, 2))
    extra = rng.uniform(50, 450, (40, 2))  # unmatched so far, with exact partners in image j
    wrong_i, wrong_j = rng.uniform(0, 500, (32, 2)), rng.uniform(0, 500, (32, 2))
    pi = np.concatenate([good, wrong_i, extra])
    pj = np.concatenate([good + shift + rng.normal(0, 0.2, good.shape), wrong_j, extra + shift])
    desc = rng.uniform(0, 100, (len(pi), 128)).astype(np.float32)
    fi = Features(0, pi, desc)
    fj = Features(1, pj, desc + rng.normal(0, 0.5, desc.shape).astype(np.float32))
    put = np.stack([np.arange(47), np.arange(47)], 1)
    m = Matches(0, 1, put, np.linspace(0.3, 0.7, 47))
    pg = pair_geometry(fi, fj, m, (500, 500), StitchConfig())
    assert not pg.verified
    assert pg.rounds == (15,), "no guided rounds for a pair that failed verification"
    assert "15 inliers < 23 needed (8 + 0.3 x 47 matches" in pg.reason


def test_joint_refinement_weights_correspondences_by_keypoint_size():
    """Correspondences whose location error grows with keypoint size (as SIFT's does): with the
    sizes known, the refinement down-weights the large, imprecise ones and lands closer to the
    truth than plain least squares."""
    rng = np.random.default_rng(2)
    shape = (480, 640)
    H1 = random_homography(rng, (640, 480), 0.05)
    X = rng.uniform(0, 1, (600, 2)) * [639, 479]
    q = np.c_[X, np.ones(len(X))] @ np.linalg.inv(H1).T
    kp1 = q[:, :2] / q[:, 2:]
    size = np.where(rng.random(len(X)) < 0.3, 40.0, 3.0)  # 30 % large keypoints
    noise = rng.normal(size=X.shape) * (0.05 * size)[:, None]  # 2 px error on the large ones
    idx = np.arange(len(X))
    edges = [PairGeometry(0, 1, None, np.stack([idx, idx], 1), len(X), (), True)]
    g = np.stack(np.meshgrid(np.linspace(0, 639, 8), np.linspace(0, 479, 8)), -1).reshape(-1, 2)

    def error(sizes):
        feats = {0: Features(0, X + noise, np.zeros((len(X), 1), np.float32), sizes=sizes),
                 1: Features(1, kp1, np.zeros((len(X), 1), np.float32), sizes=sizes)}
        out, _ = refine_jointly(0, {0: np.eye(3), 1: H1}, edges, feats, {0: shape, 1: shape})
        a = np.c_[g, np.ones(len(g))] @ out[1].T
        b = np.c_[g, np.ones(len(g))] @ H1.T
        return np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1).mean()

    with_sizes, without = error(size), error(None)
    assert with_sizes < 0.7 * without, (with_sizes, without)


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
        Y = _apply(np.linalg.inv(H[j]) @ H[i], X) + [offset, 0.0]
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


def _apply(H, X):
    q = np.c_[X, np.ones(len(X))] @ H.T
    return q[:, :2] / q[:, 2:]


def test_inconsistent_pair_names_the_pair_that_contradicts_the_loop():
    from stitcher.registration import inconsistent_pair

    rng = np.random.default_rng(8)
    al, edges, feats, shapes = _loop_scene(rng)
    bad = inconsistent_pair(al, edges, feats, shapes)
    assert bad is not None and (bad[0].i, bad[0].j) == (0, 2)
    assert "300 px (median)" in bad[1] and "inconsistent with the panorama" in bad[1]
    # consistent data: nothing to name
    al, edges, feats, shapes = _loop_scene(rng, bad_offset=0.0)
    assert inconsistent_pair(al, edges, feats, shapes) is None


def test_inconsistent_pair_never_names_a_bridge():
    """The only link of image 4 is never dropped, however bad: the panorama would fall apart."""
    from stitcher.registration import inconsistent_pair

    rng = np.random.default_rng(9)
    al, edges, feats, shapes = _loop_scene(rng, bad_offset=0.0, extra_bridge=True)
    e34 = edges[-1]
    # pretend image 4's map disagrees with its only pair by 200 px
    H = dict(al.homographies)
    H[4] = H[4] @ _shift_h(200.0, 0.0)
    from dataclasses import replace
    assert inconsistent_pair(replace(al, homographies=H), edges, feats, shapes) is None
    assert e34.j == 4


def _repeated_pattern_pair(share_scene: bool, n_other: int = 1000, seed: int = 3):
    """Two 640x480 views whose 60 matching keypoints form one pattern, 200 px apart.

    With ``share_scene`` the other keypoints in the overlap that the shift implies match too (a
    real overlap); without, they differ (the views only share a repeated pattern, e.g. a poster
    seen twice).  Returns the features, the putative matches and the shape.
    """
    from stitcher.types import Matches

    rng = np.random.default_rng(seed)
    shift = np.array([200.0, 0.0])
    pattern = rng.uniform([20, 150], [200, 330], (60, 2))
    other_i = rng.uniform([0, 0], [639, 479], (n_other, 2))
    other_j = other_i + shift if share_scene else rng.uniform([0, 0], [639, 479], (n_other, 2))
    pi = np.concatenate([pattern, other_i])
    pj = np.concatenate([pattern + shift + rng.normal(0, 0.3, pattern.shape), other_j])
    desc_i = rng.uniform(0, 100, (len(pi), 128)).astype(np.float32)
    desc_j = desc_i + rng.normal(0, 0.5, desc_i.shape).astype(np.float32)
    if not share_scene:
        desc_j[60:] = rng.uniform(0, 100, (n_other, 128))
    fi, fj = Features(0, pi, desc_i), Features(1, pj, desc_j)
    # the putative matches hold the pattern only: the scene's other matches, when there are any,
    # are left for guided matching to find
    m = Matches(0, 1, np.stack([np.arange(60), np.arange(60)], 1), np.linspace(0.3, 0.7, 60))
    return fi, fj, m, (480, 640)


def test_a_pair_sharing_only_a_repeated_pattern_is_not_verified():
    """Brown & Lowe's test passes (60 of 60 putative matches agree), but the shift lays about 70 %
    of each view over the other and there only the pattern's 60 of about 760 features match.
    Every detector's default threshold rejects it."""
    from stitcher.config import StitchConfig
    from stitcher.registration import pair_geometry

    fi, fj, m, shape = _repeated_pattern_pair(share_scene=False)
    pg = pair_geometry(fi, fj, m, shape, StitchConfig(), shape)
    assert not pg.verified
    assert "inliers are only" in pg.reason and "repeated pattern" in pg.reason, pg.reason
    assert np.allclose(pg.H[:2, 2], [200, 0], atol=1.0), "the map itself was found"
    for detector in ("sift", "akaze", "orb"):  # the features are given: only the threshold differs
        assert not pair_geometry(fi, fj, m, shape, StitchConfig(detector=detector), shape).verified
    # the test can be turned off
    assert pair_geometry(fi, fj, m, shape, StitchConfig(min_overlap_support=0.0), shape).verified
    from stitcher.config import OVERLAP_SUPPORT
    from stitcher.features import DETECTORS

    assert set(OVERLAP_SUPPORT) == set(DETECTORS), "every detector has a default"
    with pytest.raises(ValueError, match="min_overlap_support"):
        StitchConfig(min_overlap_support=1.5)
    # the same pattern in views that really overlap: guided matching finds the scene's other
    # features in the overlap, and the pair is verified
    fi, fj, m, shape = _repeated_pattern_pair(share_scene=True)
    pg = pair_geometry(fi, fj, m, shape, StitchConfig(), shape)
    assert pg.verified, pg.reason
    assert pg.inliers > 500


def test_a_chance_pair_inside_the_spanning_tree_is_the_one_taken_out():
    """Four views in a row (400 px apart).  A chance pair 0-2 (200 inliers, claiming a 100 px
    shift) outweighs the correct but weak pair 1-2 (150 inliers), so the spanning tree holds the
    chance pair and the correct pair is the one that contradicts the chain.  The loop they close
    holds the wrong pair; the weakest overlap support (16 %, the correct pairs 29 % and more) names it."""
    from stitcher.registration import tree_contradictions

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
    out = tree_contradictions((0, 1, 2, 3), pairs, feats, shapes)
    assert [(p.i, p.j) for p, _ in out] == [(0, 2)], out
    assert "breaks a loop of 3 pairs" in out[0][1] and "weakest overlap support (16%" in out[0][1], out[0][1]
    # without the chance pair nothing is taken out
    assert tree_contradictions((0, 1, 2, 3), pairs[:3], feats, shapes) == []

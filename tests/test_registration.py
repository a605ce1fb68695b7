"""Match-graph building blocks: candidate pairs, components, reference choice, joint refinement."""

from __future__ import annotations

import numpy as np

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

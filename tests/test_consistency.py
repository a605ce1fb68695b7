"""The rotation consensus against exact cameras: the chance pairs that a scene with repeated
content lets through pair verification are exactly the ones rejected, whatever their inliers."""

from __future__ import annotations

import numpy as np
import pytest

from datasets_synth.render import rotation
from stitcher.geometry.cameras import intrinsics
from stitcher.registration.consistency import evidence_rates, focal_candidates, pair_evidence, rotation_consensus
from stitcher.types import Features, PairGeometry

SHAPE = (480, 640)
F = 400.0


def _turn(wrong: list[tuple[int, int, int]], seed: int = 0):
    """12 cameras 30° apart with exact correspondences between neighbours (one and two steps
    apart), and chance pairs (a, b, n): n of view a's points seen again in view b as a copy
    turned by 3° (a picture on another wall), with that copy's homography."""
    rng = np.random.default_rng(seed)
    K = intrinsics(F, SHAPE)
    R = {m: rotation(30.0 * m, rng.uniform(-1, 1), rng.uniform(-1, 1)) for m in range(12)}
    dirs = rng.normal(size=(30000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    kp, vis = {}, {}
    for m in range(12):
        q = dirs @ R[m].T @ K.T
        with np.errstate(all="ignore"):
            p = q[:, :2] / q[:, 2:]
        vis[m] = (q[:, 2] > 0) & (p[:, 0] >= 0) & (p[:, 0] <= 639) & (p[:, 1] >= 0) & (p[:, 1] <= 479)
        kp[m] = np.where(vis[m][:, None], p, -1000.0)
    extra = {m: [] for m in range(12)}
    edges = []
    for i in range(12):
        for j in (i + 1, i + 2):
            j %= 12
            a, b = sorted((i, j))
            both = np.flatnonzero(vis[a] & vis[b])
            H = K @ R[b] @ R[a].T @ np.linalg.inv(K)
            edges.append(PairGeometry(a, b, H / H[2, 2], np.stack([both, both], 1), len(both), (), True))
    for a, b, n in wrong:
        src = np.flatnonzero(vis[a])[:n]
        Hc = K @ rotation(3.0, 0.5, 0) @ np.linalg.inv(K)
        q = np.c_[kp[a][src], np.ones(n)] @ Hc.T
        extra[b].append(q[:, :2] / q[:, 2:])
        start = len(kp[b]) + sum(len(x) for x in extra[b][:-1])
        edges.append(PairGeometry(a, b, Hc / Hc[2, 2], np.stack([src, start + np.arange(n)], 1), n, (), True))
    feats = {}
    for m in range(12):
        pts = np.concatenate([kp[m]] + extra[m]) if extra[m] else kp[m]
        feats[m] = Features(m, pts, np.zeros((len(pts), 1), np.float32))
    return edges, feats, {m: SHAPE for m in range(12)}, R


def test_chance_pairs_with_many_inliers_are_the_ones_rejected():
    """Three chance pairs 120–180° apart with 400–600 inliers each, as many as a true pair's:
    their evidence is negative (their inliers are a small share of the features their maps lay
    over each other), the cameras of the true pairs contradict them, and exactly they are
    rejected; the focal length and every rotation come out right."""
    wrong = [(0, 4, 600), (1, 7, 500), (2, 8, 400)]
    edges, feats, shapes, R = _turn(wrong)
    cons = rotation_consensus(range(12), edges, feats, shapes, focal_candidates(edges, shapes))
    assert sorted((e.i, e.j) for e, _ in cons.rejected) == [(a, b) for a, b, _ in wrong]
    assert all("cannot overlap" in why or "apart" in why for _, why in cons.rejected)
    assert all(abs(f / F - 1) < 0.01 for f in cons.focals.values()), cons.focals
    for m in range(12):
        rel = cons.rotations[m] @ cons.rotations[0].T
        true = R[m] @ R[0].T
        assert np.degrees(np.arccos(np.clip((np.trace(rel @ true.T) - 1) / 2, -1, 1))) < 0.1


def test_a_wrong_tree_loses_to_the_one_that_explains_the_set():
    """Chance pairs stronger than any true pair (2200-2400 inliers, 80 % of their overlap, each
    as convincing alone as a true pair): the tree of most inliers runs through them, but the
    cameras it gives contradict the true neighbours of the views they move, and the consensus
    keeps the true cameras and rejects exactly them."""
    from stitcher.registration.graph import spanning_tree

    wrong = [(0, 6, 2400), (3, 9, 2300), (1, 8, 2200)]
    edges, feats, shapes, R = _turn(wrong, seed=1)
    assert min(n for *_, n in wrong) > max(e.inliers for e in edges[:-3])
    tree = spanning_tree(tuple(range(12)), edges)
    assert all(b in tree[a] for a, b, _ in wrong), "the tree of most inliers uses every chance pair"
    cons = rotation_consensus(range(12), edges, feats, shapes, focal_candidates(edges, shapes))
    assert sorted((e.i, e.j) for e, _ in cons.rejected) == sorted((a, b) for a, b, _ in wrong)


@pytest.mark.parametrize("support, sign", [(0.6, 1), (0.31, 0), (0.2, -1)])
def test_pair_evidence_follows_the_overlap_support(support, sign):
    """Brown & Lowe's log-likelihood ratio at SIFT's rates (0.6 and 0.1): positive for a pair
    whose overlap matches, about zero at a 31 % share, negative below."""
    llr = pair_evidence(np.array([support * 1000]), np.array([1000.0]), evidence_rates(0.2))[0]
    assert np.sign(round(llr / 100)) == sign, llr

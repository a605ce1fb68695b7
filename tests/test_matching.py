"""Putative and guided matching against brute-force references written the obvious way."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher.registration.matching import candidate_pairs, guided, nearest_rows, putative
from stitcher.types import Features


def _features(index, desc, pts=None, binary=False):
    n = len(desc)
    pts = np.zeros((n, 2)) if pts is None else pts
    return Features(index, pts, desc, 1.0, binary)


def _reference_putative(a, b, ratio):
    """Full distance matrix, Lowe ratio, mutual nearest neighbours: no tricks."""
    D = np.sqrt(((a[:, None, :].astype(np.float64) - b[None, :, :]) ** 2).sum(-1))
    order = np.argsort(D, axis=1)
    d1 = D[np.arange(len(a)), order[:, 0]]
    d2 = D[np.arange(len(a)), order[:, 1]]
    back = D.argmin(0)
    keep = (d1 / d2 < ratio) & (back[order[:, 0]] == np.arange(len(a)))
    idx = np.flatnonzero(keep)
    return np.stack([idx, order[idx, 0]], 1), (d1 / d2)[idx]


@pytest.mark.parametrize("block", [16_000_000, 1000])  # one block, and many small ones
def test_putative_equals_brute_force(block):
    rng = np.random.default_rng(3)
    b = rng.uniform(0, 100, (300, 128)).astype(np.float32)
    # 150 true partners with small perturbations, 100 unrelated features
    a = np.concatenate([b[:150] + rng.normal(0, 3, (150, 128)), rng.uniform(0, 100, (100, 128))]).astype(np.float32)
    got = putative(_features(0, a), _features(1, b), ratio=0.8, block=block)
    want_pairs, want_ratio = _reference_putative(a, b, 0.8)
    np.testing.assert_array_equal(got.pairs, want_pairs)
    np.testing.assert_allclose(got.scores, want_ratio, rtol=1e-4)
    assert len(got) >= 140  # the planted partners are found


def test_putative_binary_descriptors_use_hamming():
    rng = np.random.default_rng(4)
    b = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    a = b.copy()
    flips = rng.integers(0, 256, a.shape, dtype=np.uint8) & rng.integers(0, 256, a.shape, dtype=np.uint8) & 0x11
    a ^= flips  # a few bits flipped per byte: partners stay far nearer than strangers
    got = putative(_features(0, a, binary=True), _features(1, b, binary=True), ratio=0.8)
    ua, ub = np.unpackbits(a, axis=1), np.unpackbits(b, axis=1)
    want_pairs, _ = _reference_putative(ua.astype(np.float32), ub.astype(np.float32), 0.8)
    np.testing.assert_array_equal(got.pairs, want_pairs)
    assert len(got) == 200


def test_nearest_rows_exclusion_and_second():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 8)).astype(np.float32)

    def no_self(start, stop, E):
        E[np.arange(stop - start), np.arange(start, stop)] = np.inf

    best, d1, _, d2 = nearest_rows(q, q, second=True, exclude=no_self)
    D = ((q[:, None].astype(np.float64) - q[None]) ** 2).sum(-1)
    np.fill_diagonal(D, np.inf)
    np.testing.assert_array_equal(best, D.argmin(1))
    np.testing.assert_allclose(d1, D.min(1), rtol=1e-4)
    np.testing.assert_allclose(d2, np.sort(D, 1)[:, 1], rtol=1e-4)


def test_guided_finds_partners_near_their_prediction_only():
    rng = np.random.default_rng(6)
    pts_b = rng.uniform(0, 500, (400, 2))
    desc_b = rng.uniform(0, 100, (400, 16)).astype(np.float32)
    H = np.array([[1.0, 0.0, 30.0], [0.0, 1.0, -20.0], [0.0, 0.0, 1.0]])
    pts_a = pts_b - [30.0, -20.0] + rng.normal(0, 0.5, pts_b.shape)
    desc_a = desc_b + rng.normal(0, 1, desc_b.shape).astype(np.float32)
    # the last 50 of image a are moved far from their partners: guided matching must not find them
    pts_a[350:] += 200.0
    g = guided(_features(0, desc_a, pts_a), _features(1, desc_b, pts_b), H, radius=4.0, ratio=0.9)
    found = dict(map(tuple, g.pairs))
    assert all(found.get(k) == k for k in range(350) if k in found)
    assert sum(found.get(k) == k for k in range(350)) >= 330
    assert not any(found.get(k) == k for k in range(350, 400))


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

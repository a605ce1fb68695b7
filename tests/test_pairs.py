"""Pair verification: Brown & Lowe's test before guided growth, overlap support against repeated patterns."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher.types import Features


def test_verification_weighs_ransac_inliers_against_putative_matches_before_guided_growth():
    """15 consistent matches among 47 putative ones fail Brown & Lowe (need > 8 + 0.3·n_f, n_f the
    putative matches inside the overlap the map implies); guided matching could add 40 more
    partners near H's predictions, but they must not count."""
    from stitcher.config import StitchConfig
    from stitcher.registration.pairs import pair_geometry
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
    # the putative matches both of whose points the shift keeps inside the other image
    inside = lambda p: np.all((p >= -0.5) & (p <= 499.5), axis=1)
    n_f = int(np.count_nonzero(inside(pi[:47] + shift) & inside(pj[:47] - shift)))
    assert 30 < n_f < 47
    assert f"15 inliers < {int(8 + 0.3 * n_f) + 1} needed (8 + 0.3 x {n_f} matches in the overlap" in pg.reason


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
    from stitcher.registration.pairs import pair_geometry

    fi, fj, m, shape = _repeated_pattern_pair(share_scene=False)
    pg = pair_geometry(fi, fj, m, shape, StitchConfig(), shape)
    assert not pg.verified
    assert "inliers are 8% of the" in pg.reason and "repeated pattern" in pg.reason, pg.reason
    assert pg.evidence.support == pytest.approx(0.08, abs=0.01) and pg.evidence.score < 0
    assert np.allclose(pg.H[:2, 2], [200, 0], atol=1.0), "the map itself was found"
    for detector in ("sift", "akaze", "orb"):  # the features are given: only the threshold differs
        assert not pair_geometry(fi, fj, m, shape, StitchConfig(detector=detector), shape).verified
    # the test can be turned off
    assert pair_geometry(fi, fj, m, shape, StitchConfig(min_overlap_support=0.0), shape).verified
    from stitcher.config import DETECTORS, OVERLAP_SUPPORT

    assert set(OVERLAP_SUPPORT) == set(DETECTORS), "every detector has a default"
    with pytest.raises(ValueError, match="min_overlap_support"):
        StitchConfig(min_overlap_support=1.5)
    # the same pattern in views that really overlap: guided matching finds the scene's other
    # features in the overlap, and the pair is verified
    fi, fj, m, shape = _repeated_pattern_pair(share_scene=True)
    pg = pair_geometry(fi, fj, m, shape, StitchConfig(), shape)
    assert pg.verified, pg.reason
    assert pg.inliers > 500


def test_a_wide_pair_whose_map_sends_the_corner_behind_the_camera_is_plausible():
    """Views 60° apart through an 83° lens: scaled to H[2, 2] = 1, the map has w < 0 at every
    point of the overlap (the image's corner (0, 0) lies behind camera j).  Which side of the
    horizon faces camera j is told by the inliers: the pair is not 'folded', and the overlap
    holds the points that really land in image j in front of camera j."""
    from datasets_synth.render import rotation
    from stitcher.registration.pairs import _sane, orientation, overlap_features

    K = np.array([[361.7, 0, 319.5], [0, 361.7, 239.5], [0, 0, 1.0]])
    H = K @ rotation(-60, 1, 0) @ np.linalg.inv(K)  # w > 0 in front of camera j
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [639, 479], (3000, 2))
    in_front = pts @ H[2, :2] + H[2, 2] > 0
    H = H / H[2, 2]  # H[2, 2] < 0: the scaling flips w
    w = pts @ H[2, :2] + H[2, 2]
    q = (np.c_[pts, np.ones(len(pts))] @ H.T)[:, :2] / w[:, None]
    lands = (q[:, 0] >= -0.5) & (q[:, 0] <= 639.5) & (q[:, 1] >= -0.5) & (q[:, 1] <= 479.5)  # pixel edges
    inside = lands & in_front
    assert inside.sum() > 100 and np.all(w[inside] < 0), "the overlap's w is negative under H[2, 2] = 1"
    inl = pts[inside]
    assert orientation(H, inl) == -1.0
    assert _sane(H, inl) == ""
    # points behind camera j also "land" in image j when divided by w; they are not counted
    fi = Features(0, pts, np.zeros((len(pts), 1), np.float32))
    fj = Features(1, q[inside], np.zeros((int(inside.sum()), 1), np.float32))
    assert overlap_features(H, fi, fj, (480, 640), (480, 640), inl) == int(inside.sum())
    # taken from the sign of H[2, 2], the overlap would face away from camera j
    assert overlap_features(H, fi, fj, (480, 640), (480, 640)) == 0


def test_matches_outside_the_overlap_do_not_count_against_a_pair():
    """Brown & Lowe's n_f is the putative matches in the overlap the map implies: matches whose
    point in image i lands outside image j (copies of a façade whose true partner is out of
    view) cannot be inliers of any correct map, and a correct pair with many of them passes."""
    from stitcher.config import StitchConfig
    from stitcher.registration.pairs import matches_in_overlap, pair_geometry
    from stitcher.types import Matches

    rng = np.random.default_rng(4)
    shift = np.array([300.0, 0.0])  # image i's left 300 px lie beyond image j's left edge
    true_i = rng.uniform([300, 0], [640, 480], (150, 2))  # in the overlap
    copy_i = rng.uniform([0, 0], [300, 480], (500, 2))  # outside it, matched to copies in j
    pi = np.concatenate([true_i, copy_i])
    pj = np.concatenate([true_i - shift + rng.normal(0, 0.3, true_i.shape), rng.uniform(0, 640, (500, 2)) * [1, 0.75]])
    desc = rng.uniform(0, 100, (len(pi), 128)).astype(np.float32)
    fi, fj = Features(0, pi, desc), Features(1, pj, desc + 0.1)
    m = Matches(0, 1, np.stack([np.arange(len(pi))] * 2, 1), np.linspace(0.3, 0.7, len(pi)))
    H = np.array([[1.0, 0, -300.0], [0, 1, 0], [0, 0, 1]])
    n_f = matches_in_overlap(H, pi, pj, true_i, (480, 640), (480, 640))
    assert 150 <= n_f < 160, n_f  # the true ones, and copies whose partner happens to lie right
    # over all 650 matches the pair would need 8 + 0.3 x 650 = 203 inliers; in the overlap, 56
    pg = pair_geometry(fi, fj, m, (480, 640), StitchConfig(min_overlap_support=0.0), (480, 640))
    assert pg.verified and pg.inliers >= 145, pg.reason

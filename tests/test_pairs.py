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
    from stitcher.pairs import pair_geometry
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
    from stitcher.pairs import pair_geometry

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

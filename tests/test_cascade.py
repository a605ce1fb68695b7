"""The detection cascade (stitcher.registration.cascade): a first pass at a lower resolution, the
work resolution only where the first pass leaves a pair in doubt; the cameras as accurate either
way, against the renders' true rotations."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher import StitchConfig, stitch
from stitcher.registration.cascade import STRONG_INLIERS, doubtful_images
from stitcher.registration.features import work_scale_for
from stitcher.types import PairGeometry, Reason

#: Four views of 1200 × 800 (0.96 MP): the first pass (0.3 MP) and the work resolution (0.6 MP) differ.
LARGE = dict(views=4, step_deg=18.0, seed=3, size=(1200, 800), focal=1000.0)


def _pair(i, j, inliers, verified=True, code=None):
    return PairGeometry(i, j, np.eye(3) if inliers else None, np.zeros((inliers, 2), np.int64), inliers + 5, (inliers,),
                        verified, code=code)


def test_doubtful_images_are_the_weak_the_rejected_consensus_and_their_partners():
    strong = STRONG_INLIERS
    # a chain 0-1-2 held strongly, 3 matched only weakly to 2: 3 and its partner 2 are redone
    pairs = [_pair(0, 1, strong + 10), _pair(1, 2, strong), _pair(2, 3, 20), _pair(0, 3, 0, False, Reason.FEW_MATCHES)]
    assert doubtful_images(4, pairs, 15) == [0, 2, 3]  # 0 was matched with 3
    # every image held strongly, but a consensus of 40 inliers rejected as a repeated pattern: a hard pair
    pairs = [_pair(0, 1, 200), _pair(1, 2, 200), _pair(0, 2, 40, False, Reason.REPEATED_PATTERN)]
    assert doubtful_images(3, pairs, 15) == [0, 1, 2]
    # a handful of chance inliers rejected by Brown & Lowe's test is no doubt; nor is no consensus
    pairs = [_pair(0, 1, 200), _pair(1, 2, 200), _pair(0, 2, 6, False, Reason.FEW_INLIERS),
             _pair(0, 2, 0, False, Reason.NO_CONSENSUS)]
    assert doubtful_images(3, pairs, 15) == []


def _rotation_errors(pano, truth, files) -> list[float]:
    al = pano.alignment
    T = truth["images"]
    out = []
    for a in al.members:
        for b in al.members:
            if a < b:
                Rab = np.asarray(al.transforms[b].R) @ np.asarray(al.transforms[a].R).T
                Tab = np.array(T[files[b].name]["R"]) @ np.array(T[files[a].name]["R"]).T
                c = (np.trace(Rab @ Tab.T) - 1) / 2
                out.append(float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
    return out


def test_a_clear_set_is_registered_on_the_first_pass_alone_as_accurately(rendered):
    _, files, truth = rendered(**LARGE)
    cascade = stitch(files, StitchConfig(scale=0.25))
    one_pass = stitch(files, StitchConfig(scale=0.25, first_megapix=0))
    first, work = work_scale_for((800, 1200), 0.3), work_scale_for((800, 1200), 0.6)
    assert all(f.work_scale == pytest.approx(first, abs=0.002) for f in cascade.features)
    assert all(f.work_scale == pytest.approx(work, abs=0.002) for f in one_pass.features)
    e_cascade, e_one = _rotation_errors(cascade, truth, files), _rotation_errors(one_pass, truth, files)
    assert len(cascade.alignment.members) == len(one_pass.alignment.members) == 4
    assert max(e_cascade) < 0.05 and max(e_one) < 0.05, (e_cascade, e_one)


def test_images_left_in_doubt_are_detected_again_and_placed_as_truly(rendered, monkeypatch):
    """With a bar no first pass can clear (a million inliers), every image is in doubt: each is
    detected again at the work resolution, its pairs verified again, and the cameras are as
    accurate as one pass makes them."""
    import functools

    import stitcher.run.parallel as parallel

    _, files, truth = rendered(**LARGE)
    monkeypatch.setattr(parallel, "doubtful_images", functools.partial(doubtful_images, strong=10**6))
    pano = stitch(files, StitchConfig(scale=0.25))
    work = work_scale_for((800, 1200), 0.6)
    assert all(f.work_scale == pytest.approx(work, abs=0.002) for f in pano.features), \
        [f.work_scale for f in pano.features]
    assert len(pano.alignment.members) == 4, pano.exclusions
    for p in pano.pairs:  # each verified pair's inliers index the features detected again
        if p.verified:
            xi = pano.features[p.i].keypoints[p.pairs[:, 0]]
            xj = pano.features[p.j].keypoints[p.pairs[:, 1]]
            h = np.c_[xi, np.ones(len(xi))] @ np.asarray(p.H).T
            assert np.median(np.hypot(*(h[:, :2] / h[:, 2:] - xj).T)) < 1.5, (p.i, p.j)
    assert max(_rotation_errors(pano, truth, files)) < 0.05

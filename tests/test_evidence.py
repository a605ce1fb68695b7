"""Pair verification's evidence, each measure against what it must tell apart: the photometric
agreement of an overlap (same scene under another gain, or different content), the coverage of
an overlap by correspondences, a video's motion track against a turning camera's homography, and
the priors of how images were taken."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from datasets_synth.render import rotation, world_texture
from stitcher.registration.evidence import (
    MISSING,
    MOTION_TOLERANCE,
    PRIOR_LOG_ODDS,
    WEIGHTS,
    coverage,
    motion_disagreement,
    photometric,
    score,
)
from stitcher.registration.features import THUMBNAIL_PIXELS, thumbnail
from stitcher.registration.priors import SEQUENCE_SECONDS, pair_priors
from stitcher.types import Features


def _gray(a):
    return cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)


def _shifted_views(dx=200, size=(480, 640), seed=0):
    """Two views of one textured scene, the second ``dx`` px further right: image i's pixel x is
    image j's x - dx (H = a translation)."""
    h, w = size
    world = _gray(world_texture(w + dx + 40, h + 40, seed=seed))
    a = world[20:20 + h, 20 + dx:20 + dx + w]
    b = world[20:20 + h, 20:20 + w]
    H = np.array([[1.0, 0, dx], [0, 1, 0], [0, 0, 1]])
    return a, b, H


def test_photometric_agreement_tells_the_same_scene_from_other_content():
    a, b, H = _shifted_views()
    ta, tb = thumbnail(a), thumbnail(b)
    assert abs(ta.size - THUMBNAIL_PIXELS) < 0.05 * THUMBNAIL_PIXELS
    same = photometric(H, 1.0, ta, tb, a.shape, b.shape)
    # another exposure and some blur change nothing: gradients are compared by their correlation
    darker = np.clip(0.6 * cv2.GaussianBlur(b, (0, 0), 1.2) + 10, 0, 255).astype(np.uint8)
    exposed = photometric(H, 1.0, ta, thumbnail(darker), a.shape, b.shape)
    other = _gray(world_texture(640, 480, seed=9))
    unrelated = photometric(H, 1.0, ta, thumbnail(other), a.shape, b.shape)
    assert min(same) > 0.95 and min(exposed) > 0.85, (same, exposed)
    assert abs(unrelated[0]) < 0.15 and unrelated[1] < 0.4, unrelated
    # a map a few pixels off (a homography's error) still correlates at this resolution; one
    # 20 px off does not, but agrees cell by cell a little shifted
    off = photometric(H + np.array([[0, 0, 6.0], [0, 0, 0], [0, 0, 0]]), 1.0, ta, tb, a.shape, b.shape)
    far = photometric(H + np.array([[0, 0, 20.0], [0, 0, 0], [0, 0, 0]]), 1.0, ta, tb, a.shape, b.shape)
    assert off[0] > 0.75 and far[0] < 0.4 and far[1] > 0.9, (off, far)
    # parallax: the lower half of the view (the near ground) moved 20 px further than the rest
    near = b.copy()
    near[240:, 20:] = b[240:, :-20]
    corr, agree = photometric(H, 1.0, ta, thumbnail(near), a.shape, b.shape)
    assert corr < 0.75 and agree > 0.9, (corr, agree)
    # an overlap too small to compare is no evidence either way
    assert all(map(math.isnan, photometric(np.array([[1.0, 0, 635], [0, 1, 0], [0, 0, 1]]), 1.0, ta, tb, a.shape,
                                           b.shape)))
    assert all(map(math.isnan, photometric(H, 1.0, None, tb, a.shape, b.shape)))


def test_coverage_is_the_share_of_textured_cells_that_hold_a_correspondence():
    rng = np.random.default_rng(1)
    kp = rng.uniform([0, 0], [639, 479], (3000, 2))
    f = Features(0, kp, np.zeros((len(kp), 128), np.float32))
    inside = kp[:, 0] >= 320  # the right half lies in the overlap
    spread = np.flatnonzero(inside)[::16]  # a sixteenth of the features, all over the overlap
    cluster = np.flatnonzero(inside & (kp[:, 0] > 520) & (kp[:, 1] < 160))  # more, in one corner
    assert len(cluster) > len(spread)
    assert coverage(f, inside, kp[spread], (480, 640)) > 0.9
    assert coverage(f, inside, kp[cluster], (480, 640)) == pytest.approx(6 / 32)  # 2 x 3 of the 4 x 8 cells
    assert math.isnan(coverage(f, np.zeros(len(kp), bool), kp[spread], (480, 640)))


@pytest.mark.parametrize("yaw", [8.0, 25.0, 40.0])
def test_a_turning_cameras_homography_agrees_with_its_motion_track(yaw):
    """A video's track adds up small shifts of about f·dθ each; a homography of a turn by θ moves
    the frame's centre by f·tan θ, but the view as the track says (within the tolerance) at every
    angle of a pan's keyframe step, and a map a frame-width off does not agree."""
    f, w, h = 600.0, 960, 540
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    H = K @ rotation(yaw) @ np.linalg.inv(K)
    c = np.array([(w - 1) / 2, (h - 1) / 2, 1.0])
    q = H @ c
    track = (q[0] / q[2] - c[0]) * np.radians(yaw) / np.tan(np.radians(yaw))  # f·θ, in the direction H moves
    assert motion_disagreement(H, (track, 0.0), (h, w)) < 0.2 * MOTION_TOLERANCE
    assert motion_disagreement(H, (track + w, 0.0), (h, w)) > 0.5
    assert motion_disagreement(H, (-track, 0.0), (h, w)) > MOTION_TOLERANCE


def test_the_score_adds_the_priors_log_odds_and_a_contradicted_track_adds_nothing():
    base, terms = score(0.1, 0.5, 0.5, 0.5)
    assert terms == {"local": pytest.approx(base)}
    assert score(0.3, 0.9, 0.9, 0.9)[0] > base  # more support, agreement and coverage: more evidence
    assert score(0.1, 0.5, 0.5, 0.5, 0.4)[0] > base  # depth the local model follows: more evidence
    assert score(0.1, 0.5, 0.5, 0.5, 0.0, "sequence")[0] == pytest.approx(base + PRIOR_LOG_ODDS["sequence"])
    assert score(0.1, 0.5, 0.5, 0.5, 0.0, "video", 0.02)[0] == pytest.approx(base + PRIOR_LOG_ODDS["video"])
    assert score(0.1, 0.5, 0.5, 0.5, 0.0, "video", MOTION_TOLERANCE + 0.2)[0] == pytest.approx(base)
    # missing measures count as neither: between the two labels
    nan = float("nan")
    assert score(0.1, nan, nan, nan)[0] == pytest.approx(score(0.1, *(MISSING[k] for k in (
        "photometric", "agreement", "coverage")))[0])
    assert set(WEIGHTS) == {"bias", "log_support", "strong_support", "photometric", "agreement", "coverage", "parallax"}
    # support beyond what chance pairs reach weighs more
    assert score(0.4, 0.3, 0.5, 0.5)[0] - score(0.3, 0.3, 0.5, 0.5)[0] > score(0.2, 0.3, 0.5, 0.5)[0] - score(
        0.15, 0.3, 0.5, 0.5)[0]


def _im(name=None, frame=None, track=None, taken=None, path=None, shape=(480, 640)):
    return SimpleNamespace(name=name, frame=frame, track=track, taken=taken, shape=shape,
                           path=Path(path) if path else None)


def test_priors_of_video_keyframes_follow_their_motion_track():
    v = "/videos/pan.mp4"
    ims = [_im(frame=0, track=(0.0, 0.0), path=v), _im(frame=30, track=(-250.0, 3.0), path=v),
           _im(frame=60, track=(-500.0, 5.0), path=v), _im(frame=90, track=(-620.0, 6.0), path=v)]
    # given out of order: priors are about frames, not positions
    order = [2, 0, 3, 1]
    pr = pair_priors([ims[k] for k in order])
    pos = {k: n for n, k in enumerate(order)}
    key = lambda a, b: (min(pos[a], pos[b]), max(pos[a], pos[b]))  # noqa: E731
    # frames 0 and 60 still overlap by 22 % of the frame, 0 and 90 by 3 %: no prior
    assert set(pr) == {key(0, 1), key(0, 2), key(1, 2), key(1, 3), key(2, 3)}
    p01 = pr[key(0, 1)]
    assert p01.kind == "video"
    # the shift runs from the pair's first image to its second
    i, j = key(0, 1)
    expect = np.subtract(ims[order[j]].track, ims[order[i]].track)
    assert np.allclose(p01.shift, expect)


def test_priors_of_photos_taken_one_after_the_other():
    ims = [_im(path="/p/IMG_0041.JPG", taken=100.0), _im(path="/p/IMG_0042.JPG", taken=104.0),
           _im(path="/p/IMG_0044.JPG", taken=100.0 + 3 * SEQUENCE_SECONDS),  # a gap in numbers and time
           _im(path="/p/DSC_0043.JPG"), _im(path="/q/IMG_0043.JPG")]  # another name, another folder
    pr = pair_priors(ims)
    assert set(pr) == {(0, 1)} and pr[0, 1].kind == "sequence" and pr[0, 1].shift is None
    # consecutive EXIF times alone make a prior too (renamed files)
    timed = [_im(path="/p/a.jpg", taken=10.0), _im(path="/p/b.jpg", taken=50.0), _im(path="/p/c.jpg", taken=30.0)]
    assert set(pair_priors(timed)) == {(0, 2), (1, 2)}

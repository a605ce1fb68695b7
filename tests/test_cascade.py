"""The detection cascade (stitcher.registration.cascade): a first pass at a lower resolution, the
work resolution only where the first pass leaves a pair in doubt; the cameras as accurate either
way, against the renders' true rotations."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher import StitchConfig, stitch
from stitcher.registration.cascade import STRONG_INLIERS, detection_megapix, doubtful_images, second_pass
from stitcher.registration.features import work_scale_for
from stitcher.types import PairGeometry, Reason

#: The cascade (a first pass at 0.3 MP), the panorama at a quarter scale (these tests check geometry).
CASCADE = StitchConfig(first_megapix=0.3, scale=0.25)
#: Four views of 1200 × 800 (0.96 MP): the first pass (0.3 MP) and the work resolution (0.6 MP) differ.
LARGE = dict(views=4, step_deg=18.0, seed=3, size=(1200, 800), focal=1000.0)


def _pair(i, j, inliers, verified=True, code=None):
    return PairGeometry(i, j, np.eye(3) if inliers else None, np.zeros((inliers, 2), np.int64), inliers + 5, (inliers,),
                        verified, code=code)


def test_doubtful_images_are_the_weak_and_the_rejected_consensus():
    strong = STRONG_INLIERS
    # a chain 0-1-2 held strongly, 3 matched only weakly to 2: 3 is in doubt
    pairs = [_pair(0, 1, strong + 10), _pair(1, 2, strong), _pair(2, 3, 20), _pair(0, 3, 0, False, Reason.FEW_MATCHES)]
    assert doubtful_images(pairs, 15) == [3]
    # every image held strongly, but a consensus of 40 inliers rejected as a repeated pattern: a hard pair
    pairs = [_pair(0, 1, 200), _pair(1, 2, 200), _pair(0, 2, 40, False, Reason.REPEATED_PATTERN)]
    assert doubtful_images(pairs, 15) == [0, 2]
    # a handful of chance inliers rejected by Brown & Lowe's test is no doubt; nor is no consensus
    pairs = [_pair(0, 1, 200), _pair(1, 2, 200), _pair(0, 2, 6, False, Reason.FEW_INLIERS),
             _pair(0, 2, 0, False, Reason.NO_CONSENSUS)]
    assert doubtful_images(pairs, 15) == []


def test_a_doubtful_image_and_every_image_it_was_matched_with_are_detected_again():
    """Image 3 is weak at the first pass (its best pair, with 2, has 30 inliers).  It is detected
    again, and its pairs verified again link it to the others: so the images it was matched with
    (0, 1, 2) are detected again too, and every pair touching one of them verified again (0-1
    was held strongly, but both its images have new features).  5-6 is untouched."""
    first = [_pair(0, 1, 300), _pair(1, 2, 300), _pair(2, 3, 30), _pair(1, 3, 10, False, Reason.FEW_INLIERS),
             _pair(0, 3, 0, False, Reason.FEW_MATCHES), _pair(5, 6, 300)]
    assert doubtful_images(first, 15) == [3]
    detected, verified = [], []

    def reverify(todo):
        verified.append(list(todo))
        return [_pair(i, j, 77) for i, j in todo]

    pairs, redone = second_pass(first, 15, lambda images: detected.append(list(images)), reverify)
    assert detected == [[3], [0, 1, 2]] and redone == [0, 1, 2, 3]
    assert verified == [[(2, 3), (1, 3), (0, 3)], [(0, 1), (1, 2), (2, 3), (1, 3), (0, 3)]]
    assert [(p.i, p.j, p.inliers) for p in pairs] == [(0, 1, 77), (1, 2, 77), (2, 3, 77), (1, 3, 77), (0, 3, 77),
                                                      (5, 6, 300)]  # in their order
    # held strongly at the first pass: nothing to redo
    assert second_pass([_pair(0, 1, 300), _pair(1, 2, 300)], 15, detected.append, reverify)[1] == []


def test_a_doubtful_image_that_links_to_nothing_costs_its_own_detection():
    """A photo of something else: weak at the first pass, and detected again it still finds no
    consensus with any image; the others keep their first pass."""
    first = [_pair(0, 1, 300), _pair(1, 2, 300), _pair(0, 3, 0, False, Reason.FEW_MATCHES),
             _pair(1, 3, 6, False, Reason.FEW_INLIERS), _pair(2, 3, 0, False, Reason.NO_CONSENSUS)]
    detected = []
    same = {(p.i, p.j): p for p in first}
    pairs, redone = second_pass(first, 15, lambda images: detected.append(list(images)),
                                lambda todo: [same[q] for q in todo])
    assert detected == [[3]] and redone == [3]


def test_an_image_the_first_pass_would_save_little_is_detected_at_the_work_resolution_at_once():
    assert detection_megapix((480, 640), 0.3, 0.6) == 0.6  # 0.31 MP: the first pass would be 0.99 of its scale
    assert detection_megapix((800, 1200), 0.3, 0.6) == 0.3  # 0.96 MP: 0.56 against 0.79
    assert detection_megapix((4000, 6000), 0.3, 0) == 0.3  # full resolution asked: a first pass at 0.3 MP
    # a doubtful image detected at the work resolution already is not detected again; the images
    # it was matched with are, so its pairs are decided with both at the work resolution
    first = [_pair(0, 1, 300), _pair(1, 2, 20)]
    detected = []
    same = {(p.i, p.j): p for p in first}
    pairs, redone = second_pass(first, 15, detected.append, lambda todo: [same[q] for q in todo], full={2})
    assert detected == [[1]] and redone == [1]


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
    cascade = stitch(files, CASCADE)
    one_pass = stitch(files, StitchConfig(scale=0.25))  # the default: one pass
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
    from stitcher.registration import cascade

    _, files, truth = rendered(**LARGE)
    monkeypatch.setattr(cascade, "doubtful_images", lambda pairs, min_inliers, strong: doubtful_images(pairs, min_inliers, 10**6))
    pano = stitch(files, CASCADE)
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


@pytest.mark.slow
def test_a_planar_choice_is_made_again_at_the_work_resolution(real_data):
    """budapest, labelled homography (``benchmarks models``): on the first pass's features auto's
    planar rule, chosen at 0.6 MP, takes affine maps; the cascade then detects every photo at the
    work resolution and chooses again, as one pass does."""
    from stitcher.io import list_images

    files = list_images(real_data / "budapest")
    pano = stitch(files, CASCADE)
    assert pano.alignment.model == "homography", pano.alignment.note
    assert all(f.work_scale == pytest.approx(0.807, abs=0.002) for f in pano.features)

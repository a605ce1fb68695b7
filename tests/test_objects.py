"""Whole objects (stitcher.compositing.objects): where overlapping photos disagree, one photo
shows the place — on overviews built by hand, where the truth is exact, and as properties over
random scenes (Hypothesis)."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stitcher.compositing.objects import find_disagreement, whole_objects
from stitcher.compositing.overview import Overview, View
from stitcher.compositing.warping import Canvas

H, W = 120, 300


def _scene(seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32: a smooth textured scene (what every photo shows where no one stands)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    base = 0.5 + 0.2 * np.sin(x / 17.0)[..., None] * np.array([1.0, 0.6, 0.3], np.float32)
    return (base + 0.01 * rng.standard_normal((H, W, 3))).astype(np.float32) * (0.8 + 0.2 * np.cos(y / 23.0))[..., None]


def _overview(spans, figures) -> Overview:
    """Views over column spans ``spans`` [(c0, c1)], each showing the scene plus its figures
    ``figures[k]`` [(x, y, w, h)] painted in a colour the scene never has."""
    scene = _scene()
    views = {}
    for k, (c0, c1) in enumerate(spans):
        px = scene[:, c0:c1].copy()
        for x, y, w, h in figures.get(k, ()):
            px[y:y + h, x - c0:x - c0 + w] = (0.05, 0.9, 0.05)
        weight = np.ones((H, c1 - c0), np.float32)
        mx = np.zeros((H, c1 - c0), np.float32)
        views[k] = [View(px, weight, mx, mx, (c0, 0, c1, H))]
    return Overview(Canvas((0.0, 0.0), W, H), 1.0, views, 3)


def _seam(spans, cut: int) -> np.ndarray:
    labels = np.zeros((H, W), np.int32)
    labels[:, cut:] = 1
    return labels


def test_a_person_on_both_sides_of_a_seam_is_shown_once():
    """Two photos overlap over columns 100–200; the person stood at column 120 in the first and
    at 170 in the second, and the seam at 145 runs between them: the colour seam shows the
    person twice.  Whole objects give both places to one photo: the person once, whole, and
    every other pixel keeps its seam label."""
    spans = [(0, 200), (100, 300)]
    figs = {0: [(120, 40, 12, 40)], 1: [(170, 40, 12, 40)]}
    ov = _overview(spans, figs)
    labels = _seam(spans, 145)
    found = find_disagreement(ov)
    assert found.count == 2
    out = whole_objects(labels, ov, None, grow=4)
    at_first, at_second = out[40:80, 120:132], out[40:80, 170:182]
    assert len(np.unique(at_first)) == 1 and len(np.unique(at_second)) == 1
    shows = int(at_first[0, 0] == 0) + int(at_second[0, 0] == 1)
    assert shows <= 1
    # the colour seam itself showed both
    assert labels[50, 125] == 0 and labels[50, 175] == 1
    # away from the two places (and their growth) nothing changed
    far = np.ones((H, W), bool)
    far[30:90, 110:142] = far[30:90, 160:192] = False
    assert np.array_equal(out[far], labels[far])


def test_with_three_photos_the_odd_one_out_is_outvoted():
    """Three photos cover the middle; only the second shows someone there: the place goes to a
    photo that shows the empty scene, whatever the seam said."""
    spans = [(0, 220), (60, 280), (80, 300)]
    figs = {1: [(140, 30, 14, 50)]}
    ov = _overview(spans, figs)
    labels = np.ones((H, W), np.int32)  # the seam gave the middle to the photo with the person
    out = whole_objects(labels, ov, None, grow=3)
    place = out[30:80, 140:154]
    assert len(np.unique(place)) == 1 and place[0, 0] in (0, 2)


def test_a_person_at_the_edge_of_a_photo_goes_to_the_photo_that_shows_all_of_him():
    """The first photo shows someone across the second photo's left edge (columns 92–108; the
    second begins at 100): only the first can show him whole, so the place goes to it even where
    the seam gave it to the second."""
    spans = [(0, 200), (100, 300)]
    ov = _overview(spans, {0: [(92, 30, 16, 50)]})
    out = whole_objects(_seam(spans, 101), ov, None, grow=8)
    assert (out[30:80, 92:108] == 0).all()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x0=st.integers(100, 150), x1=st.integers(100, 150), cut=st.integers(101, 199),
       h=st.integers(20, 60), y0=st.integers(0, 50), y1=st.integers(0, 50))
def test_property_every_person_is_shown_at_most_once_and_never_cut(x0, x1, cut, h, y0, y1):
    """For any places of the person in two overlapping photos (moved at least a few pixels) and
    any seam: every place goes whole to one photo, and the person is shown at most once (never
    at both places)."""
    # a person who moved by a pixel or two along either axis leaves slivers that thin, which are
    # partly forgiven as misregistration (SHIFT)
    assume(all(d == 0 or d >= 3 for d in (abs(x0 - (x1 + 38)), abs(y0 - y1))))
    spans = [(0, 200), (100, 300)]
    w = 12
    figs = {0: [(x0, y0, w, h)], 1: [(x1 + 38, y1, w, h)]}
    ov = _overview(spans, figs)
    out = whole_objects(_seam(spans, cut), ov, None, grow=8)  # the blend's reach on a 0.1 MP overview: 10-19
    a = out[y0:y0 + h, x0:x0 + w]
    b = out[y1:y1 + h, x1 + 38:x1 + 38 + w]
    overlapping = not (x0 + w <= x1 + 38 or x1 + 38 + w <= x0 or y0 + h <= y1 or y1 + h <= y0)
    assert len(np.unique(a)) == 1 and len(np.unique(b)) == 1
    if not overlapping:
        assert int(a[0, 0] == 0) + int(b[0, 0] == 1) <= 1


def test_a_person_at_each_photos_edge_in_turn_is_shown_once():
    """The person stood just inside the second photo's left edge in the first shot (columns
    100–112) and just inside the first photo's right edge in the second (187–199): each place
    is at a frame's edge, but the scene runs on across both edges, so neither place forces its
    photo, and the two go to one photo (the person once, whole)."""
    spans = [(0, 200), (100, 300)]
    ov = _overview(spans, {0: [(100, 0, 12, 20)], 1: [(187, 0, 12, 20)]})
    out = whole_objects(_seam(spans, 150), ov, None, grow=8)
    a, b = out[0:20, 100:112], out[0:20, 187:199]
    assert len(np.unique(a)) == 1 and len(np.unique(b)) == 1
    assert int(a[0, 0] == 0) + int(b[0, 0] == 1) <= 1


def test_glare_that_one_photo_has_is_no_object_but_the_person_in_it_is():
    """The second photo has a soft glare over the overlap (up to 35 % brighter, fading over 40
    columns), which its one gain cannot take out, and someone stands in the first photo inside
    it: the person is found, the glare is not."""
    spans = [(0, 200), (100, 300)]
    ov = _overview(spans, {0: [(150, 40, 12, 40)]})
    x = np.arange(100, 300, dtype=np.float32)
    ov.views[1][0].pixels[:] *= (1.0 + 0.35 * np.exp(-((x - 140.0) ** 2) / (2 * 40.0**2)))[None, :, None]
    plain = find_disagreement(ov, block=0.0)
    found = find_disagreement(ov)
    person = np.zeros((H, W), bool)
    person[40:80, 150:162] = True
    assert plain.mask[~person].sum() > 1000  # compared in place, the glare disagrees
    assert found.count == 1 and found.mask[person].mean() > 0.95
    assert not found.mask[~cv2.dilate(person.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)].any()


def test_an_edge_a_pixel_off_is_no_object():
    """The second photo sees the scene one pixel to the right of where the first does (a
    misregistration of one overview pixel): every sharp edge differs along a line, which is no
    object."""
    spans = [(0, 200), (100, 300)]
    ov = _overview(spans, {})
    p = ov.views[1][0].pixels
    p[:, :, :] = np.where((np.arange(200) // 9 % 2 == 0)[None, :, None], np.float32(0.8), np.float32(0.3))
    q = ov.views[0][0].pixels
    q[:, 100:, :] = np.where((np.arange(1, 101) // 9 % 2 == 0)[None, :, None], np.float32(0.8), np.float32(0.3))
    assert find_disagreement(ov, opening=1, shift=0).count > 0  # compared in place, stripes of difference
    assert find_disagreement(ov).count == 0


def test_grey_photos_are_compared_too():
    """One channel (grey photos' overview): the person is found, misregistration forgiven as in
    colour."""
    spans = [(0, 200), (100, 300)]
    ov = _overview(spans, {0: [(150, 40, 12, 40)]})
    views = {k: [View(v.pixels[..., 1:2].copy(), v.weight, v.mx, v.my, v.box) for v in vs] for k, vs in ov.views.items()}
    grey = Overview(ov.canvas, ov.factor, views, 1)
    found = find_disagreement(grey)
    assert found.count == 1 and found.mask[40:80, 150:162].mean() > 0.95
    assert whole_objects(_seam(spans, 156), grey, None, grow=4)[40:80, 150:162].std() == 0

"""The fidelity measure (stitcher.fidelity) on panoramas whose faults are known: a faithful one, a
crop, a doubled band, a panorama at another scale, and a photo that is not in it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stitcher.fidelity import PanoramaIndex, fidelity, photo_fidelity, summary


def _scene(seed: int, h: int = 600, w: int = 1400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    layers = [cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), s) * (s ** 0.8) for s in (1.5, 4, 12)]
    g = sum(layers)
    g = (g - g.min()) / np.ptp(g) * 220 + 15
    return np.dstack([g, g * 0.9 + 10, g * 0.8 + 20]).clip(0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene():
    s = _scene(3)
    return s, [s[:, :800].copy(), s[:, 600:].copy()]


def test_faithful_panorama_scores_high_and_covers_every_photo(scene):
    pano, photos = scene
    scores = fidelity(photos, pano)
    assert all(s.found for s in scores)
    assert min(s.ssim for s in scores) > 0.95
    assert min(s.covered for s in scores) > 0.97
    assert summary(scores)["missing"] == []


def test_an_evened_out_exposure_costs_ssim_but_not_structure(scene):
    pano, photos = scene
    darker = (pano.astype(np.float32) * 0.6).astype(np.uint8)  # the set's exposure evened out downwards
    s = fidelity(photos, darker)
    assert all(x.found for x in s)
    assert max(x.ssim for x in s) < 0.97  # plain SSIM counts the change of brightness and contrast
    assert min(x.structure for x in s) > 0.98  # the photo's exposure matched, its structure is all there


def test_a_crop_lowers_coverage_not_ssim(scene):
    pano, photos = scene
    cropped = pano[:, 100:1300]
    s = fidelity(photos, cropped)
    assert s[0].found and s[0].covered == pytest.approx(700 / 800, abs=0.03)
    assert s[0].ssim > 0.95


def test_a_doubled_band_lowers_that_photos_ssim_only(scene):
    pano, photos = scene
    bad = pano.copy()
    bad[:, 1000:1300] = pano[:, 975:1275]  # the content 25 px to the left shown again: a doubled band
    good, hurt = fidelity(photos, pano), fidelity(photos, bad)
    assert hurt[0].ssim == pytest.approx(good[0].ssim, abs=0.01)
    assert hurt[1].found and hurt[1].ssim < good[1].ssim - 0.1
    assert hurt[1].structure < good[1].structure - 0.1  # a doubled band is no exposure change


def test_a_panorama_at_another_scale_is_compared_at_the_photos_scale(scene):
    pano, photos = scene
    small = cv2.resize(pano, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
    s = fidelity(photos, small)
    assert all(x.found for x in s)
    assert min(x.ssim for x in s) > 0.8  # the panorama holds less detail than the photo: not 1


def test_a_photo_not_in_the_panorama_is_not_found(scene):
    pano, _ = scene
    other = _scene(11)[:, :800]
    s = photo_fidelity(other, PanoramaIndex(pano))
    assert not s.found and np.isnan(s.ssim) and s.covered == 0.0
    assert s.note


def test_the_report_gives_every_rendered_photos_fidelity_and_the_worst(stitched):
    """The stitch's own fidelity (its geometry places each photo): high on a clean render,
    the worst photo named, and a photo damaged after the stitch scores lower there."""
    from conftest import FOUR_VIEWS

    from stitcher import report
    from stitcher.io import read_image

    files, _, pano = stitched(**FOUR_VIEWS)
    rep = report(pano)
    entries = [im["fidelity"] for im in rep["images"]]
    assert all(e is not None and e["ssim"] > 0.9 and e["covered"] > 0.8 for e in entries), entries
    worst = rep["fidelity"]["worst"]
    assert entries[worst]["ssim"] == rep["fidelity"]["worst_ssim"] == min(e["ssim"] for e in entries)
    # the same measure on a photo whose content the panorama does not show: scored far lower
    from stitcher.fidelity import PanoramaIndex, placed_fidelity

    k = sorted(pano.alignment.members)[1]
    photo = np.asarray(read_image(files[k]).pixels).copy()
    photo[:, : photo.shape[1] // 2] = photo[:, : photo.shape[1] // 2][::-1]  # half the photo upside down
    hurt = placed_fidelity(photo, lambda p: pano.project(k, p), PanoramaIndex(pano.image, pano.mask))
    assert hurt.ssim < entries[k]["ssim"] - 0.2


def _sky_at(pano, k, points):
    """The panorama's mean colour (3,) over 5 × 5 pixels at each of image k's ``points`` (N, 2)."""
    out = []
    for c, r in np.round(pano.project(k, np.asarray(points, float))).astype(int):
        out.append(pano.image[r - 2:r + 3, c - 2:c + 3].reshape(-1, 3).mean(axis=0))
    return np.array(out)


def test_a_sky_that_clips_in_every_other_view_shows_what_the_photos_show(tmp_path):
    """Views alternately exposed 1.0× and 1.35× under a smooth pink-grey sky (the brighter ones'
    sky clips to white): where a clipped view alone shows the sky it stays white, its photo's
    colour (a gain below 1 made it a grey no photo shows; the neighbours' pink spread over it was
    a colour no photo shows there either), and the panorama shows no colour its photos do not
    (0.3 % measured)."""
    import imageio.v3 as iio

    from datasets_synth.render import render_clipped_sky
    from stitcher import StitchConfig, stitch
    from stitcher.colour import colour_consistency

    render_clipped_sky(tmp_path)
    files = sorted(tmp_path.glob("v*.png"))
    pano = stitch(files, StitchConfig(model="homography", crop=False))
    # view 1's middle and view 3's right end: sky only that (clipped) view shows
    for k, x in ((1, 400), (3, 700)):
        assert _sky_at(pano, k, [[x, 60], [x, 200]]).min() >= 250, k
    c = colour_consistency([iio.imread(f) for f in files], pano.image, pano.mask)
    assert c.found == 4 and c.invented <= 0.02


def test_a_white_balance_that_differs_between_shots_is_kept_unless_asked(tmp_path):
    """The same sky shot with a warmer and a cooler white balance on every other view: the
    default gain (one per image) keeps each photo's colours, so the panorama invents none (1.2 %
    measured, at the blends); ``exposure="channels"`` evens the white balance out (its sky 0.4
    grey levels from smooth, against 30 for no compensation) at the price of colours no photo
    shows where one photo alone shows the place (33 %)."""
    import imageio.v3 as iio

    from benchmarks.fidelity import sky_unevenness
    from datasets_synth.render import render_clipped_sky
    from stitcher import StitchConfig, stitch
    from stitcher.colour import colour_consistency

    wb = ((1, 1, 1), (1.12, 1.0, 0.85), (1, 1, 1), (0.88, 1.0, 1.12))
    render_clipped_sky(tmp_path, gains=(1.0, 1.0, 1.0, 1.0), white_balance=wb)
    files = sorted(tmp_path.glob("v*.png"))
    photos = [iio.imread(f) for f in files]
    kept = stitch(files, StitchConfig(model="homography", crop=False))
    assert colour_consistency(photos, kept.image, kept.mask).invented <= 0.04
    even = stitch(files, StitchConfig(model="homography", crop=False, exposure="channels"))
    assert sky_unevenness(even.image, even.mask) <= 4.0
    assert colour_consistency(photos, even.image, even.mask).invented > 0.15  # the measure sees what it costs


def test_a_blue_sky_gained_up_keeps_its_hue(tmp_path):
    """A blue sky shot at exposures 1.8× apart (the brighter views clip it): the darker views'
    gains above 1 push green and blue past white first; clipped channel by channel the sky came
    out a cyan no photo shows (46 % of the smooth area), scaled as a whole it keeps its hue (4 %,
    at the blends)."""
    import imageio.v3 as iio

    from datasets_synth.render import render_clipped_sky
    from stitcher import StitchConfig, stitch
    from stitcher.colour import colour_consistency

    render_clipped_sky(tmp_path, gains=(1.0, 1.8, 1.0, 1.8), sky_colour=(140, 185, 232))
    files = sorted(tmp_path.glob("v*.png"))
    pano = stitch(files, StitchConfig(model="homography", crop=False))
    c = colour_consistency([iio.imread(f) for f in files], pano.image, pano.mask)
    assert c.found == 4 and c.invented <= 0.08
    # view 0 alone shows its left end: the sky's blue there, brighter, not cyan
    sky = _sky_at(pano, 0, [[100, 60]])[0]
    assert sky[2] >= 250 and sky[0] / sky[2] == pytest.approx(152 / 242, abs=0.04)


def test_the_highlight_weight_is_per_channel():
    """How near white each channel of a pixel is: red clipped, green nearly, blue not at all."""
    from stitcher.compositing.exposure import highlight_weight

    t = highlight_weight(np.array([[[255, 250, 200]]], np.uint8), 255.0)
    assert t[0, 0, 0] == pytest.approx(1.0) and t[0, 0, 1] > 0.9 and t[0, 0, 2] == 0.0


def _view(pixels, c0, w):
    from stitcher.compositing.overview import View

    h = pixels.shape[0]
    mx, my = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return View(pixels.astype(np.float32), np.full((h, w), 2.0, np.float32), mx, my, (c0, 0, c0 + w, h))


def test_a_clipped_highlight_takes_its_neighbours_colour_only_where_that_is_brighter():
    """Image 1 clips white; image 0 shows the place pale pink, brighter than the clip level in
    image 1's gained units in every channel: image 1's correction there is image 0's colour. Where
    the neighbour shows a clipped channel darker (a reflection, an edge, parallax), the pixel is
    no evidence: no colour is taken, and the photo's white stands (the last plane: no evidence),
    fading in over a cell or two where evidence ends (a step at a cell's edge made the palace's
    sunlit pavement a white block)."""
    from stitcher.compositing.exposure import _highlights
    from stitcher.compositing.overview import Overview
    from stitcher.compositing.warping import Canvas

    h, w = 40, 60
    pink = np.broadcast_to(np.array([0.95, 0.88, 0.90], np.float32), (h, w, 3))
    white = np.ones((h, w, 3), np.float32)
    ov = Overview(Canvas((0.0, 0.0), w, h), 1.0, {0: [_view(pink, 0, w)], 1: [_view(white, 0, w)]}, 3)
    grid = _highlights(ov, {0: np.ones(3), 1: np.full(3, 0.85)}, {0: (h, w), 1: (h, w)})[1]
    assert grid[..., :3].mean(axis=(0, 1)) == pytest.approx(np.array([0.95, 0.88, 0.90]) / 0.85, abs=0.01)
    assert np.allclose(grid[..., 3], 0.0)  # evidence everywhere
    darker = np.broadcast_to(np.array([0.95, 0.80, 0.85], np.float32), (h, w, 3))  # green below the clip
    ov = Overview(Canvas((0.0, 0.0), w, h), 1.0, {0: [_view(darker, 0, w)], 1: [_view(white, 0, w)]}, 3)
    grid = _highlights(ov, {0: np.ones(3), 1: np.full(3, 0.85)}, {0: (h, w), 1: (h, w)})[1]
    assert np.allclose(grid[..., :3], 1.0) and np.allclose(grid[..., 3], 1.0)
    # the neighbour shows only the left half of image 1 (which is twice as wide)
    white = np.ones((h, 2 * w, 3), np.float32)
    ov = Overview(Canvas((0.0, 0.0), 2 * w, h), 1.0, {0: [_view(pink, 0, w)], 1: [_view(white, 0, 2 * w)]}, 3)
    grid = _highlights(ov, {0: np.ones(3), 1: np.full(3, 0.85)}, {0: (h, w), 1: (h, 2 * w)})[1]
    gw = grid.shape[1]
    assert grid[:, : gw // 2 - 3, 3].max() < 0.05 and grid[:, gw // 2 + 3:, 3].min() > 0.95, grid[0, :, 3]
    assert 0.2 < grid[0, gw // 2, 3] < 0.8  # a fade, not a step


def test_a_clipped_white_without_evidence_stays_white_and_a_gain_above_one_keeps_its_hue():
    """Gains.lift: a pixel white in every channel, gained by 0.8, with no neighbour's evidence, is
    brought back to white; within_white scales a pixel that a gain pushes past white as a whole."""
    from stitcher.compositing.exposure import Gains, within_white

    grid = np.ones((4, 4, 4), np.float32)  # no colour from a neighbour, no evidence anywhere
    gains = Gains({0: np.full(3, 0.8)}, {}, None, {0: grid})
    px = np.array([[[255, 255, 255], [200, 210, 220]]], np.uint8)
    mx, my = np.array([[1.0, 2.0]], np.float32), np.array([[1.0, 1.0]], np.float32)
    f = gains.lift(0, px, mx, my, (4, 4), 255.0)
    assert f[0, 0] == pytest.approx(np.full(3, 1 / 0.8), abs=1e-4) and f[0, 1] == pytest.approx(np.ones(3))
    field = within_white(np.array([[[140, 190, 240]]], np.uint8), None, np.full(3, 1.34), 255.0)
    out = np.array([140, 190, 240]) * 1.34 * field[0, 0]
    assert out.max() == pytest.approx(255.0) and out[0] / out[2] == pytest.approx(140 / 240)


# --------------------------------------------------------------------------------------------
# The true panorama of renders with depth (the scene seen from the views' mean centre)
# --------------------------------------------------------------------------------------------
def _rgb(path):
    import cv2

    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def test_true_views_are_the_photos_when_the_camera_does_not_move(tmp_path):
    """With every view taken from one point (no walk, no wobble) at gain 1 without noise, each
    true view is its photo exactly; when the camera walks they differ (parallax)."""
    from datasets_synth.render import HandheldSpec, render_handheld

    still = render_handheld(tmp_path / "still", HandheldSpec(views=3, walk=0.0, wobble=0.0, noise=0.0,
                                                             gain_range=(1.0, 1.0), true_views=True))
    assert np.allclose(still["true_centre"], 0.0)
    for name, v in still["images"].items():
        assert np.array_equal(_rgb(tmp_path / "still" / name), _rgb(tmp_path / "still" / v["true_view"]))
    walked = render_handheld(tmp_path / "walk", HandheldSpec(views=3, walk=0.25, noise=0.0, gain_range=(1.0, 1.0),
                                                             true_views=True))
    first = sorted(walked["images"])[0]
    photo, true = _rgb(tmp_path / "walk" / first), _rgb(tmp_path / "walk" / walked["images"][first]["true_view"])
    assert np.abs(photo.astype(float) - true.astype(float)).mean() > 5.0


def test_a_hand_held_turn_shows_the_true_panorama_as_well_as_the_global_model(tmp_path):
    """A hand-held walk-and-turn with depth (0.25 m between shots): the default stitch keeps every
    view, every true view is found in it, and it shows the true panorama at least as faithfully
    as the global model; the true panorama scores below the photos (each photo is seen from its
    own centre, the truth from the mean one), which is the parallax the measure sees."""
    from datasets_synth.render import HandheldSpec, render_handheld
    from stitcher import StitchConfig, stitch
    from stitcher.fidelity import fidelity, summary

    truth = render_handheld(tmp_path, HandheldSpec(walk=0.25, seed=0, true_views=True))
    files = sorted(tmp_path.glob("*.png"))
    photos = [_rgb(f) for f in files]
    true = [_rgb(tmp_path / truth["images"][f.name]["true_view"]) for f in files]
    default, flat = stitch(files), stitch(files, StitchConfig(warp="global"))
    assert sorted(default.alignment.members) == list(range(len(files)))
    t_default = summary(fidelity(true, default.image, default.mask))
    t_global = summary(fidelity(true, flat.image, flat.mask))
    assert not t_default["missing"]
    assert t_default["mean_structure"] >= t_global["mean_structure"] - 1e-9
    p_default = summary(fidelity(photos, default.image, default.mask))
    assert t_default["mean_structure"] < p_default["mean_structure"] - 0.02


def test_colour_consistency_sees_a_tint_no_photo_shows_and_not_a_gain(tmp_path):
    """The measure itself: a panorama that is one photo darkened by a gain invents no colour;
    the same with a teal tint over half of its smooth quarter is found there and not beside it,
    and the tint's edge is a step."""
    import cv2

    from stitcher.colour import colour_consistency
    from datasets_synth.render import world_texture

    rng = np.random.default_rng(0)
    photo = world_texture(480, 360, seed=4)[..., :3].astype(np.float32)
    photo[:180, 240:] = cv2.GaussianBlur(rng.uniform(120, 200, (180, 240, 3)).astype(np.float32), (0, 0), 40)
    photo = np.clip(photo, 0, 255).astype(np.uint8)
    bright = (photo.astype(np.float32) * 0.8).astype(np.uint8)  # a gain (below 1: nothing clips)
    c = colour_consistency([photo], bright)
    assert c.found == 1 and c.invented <= 0.01 and c.steps <= 0.01
    tinted = bright.copy()
    tinted[:180, 360:] = (tinted[:180, 360:] * np.array([0.7, 1.0, 1.0], np.float32)).astype(np.uint8)
    t = colour_consistency([photo], tinted, maps=True)
    assert t.invented >= 0.1 and t.invented_map[:170, 370:].mean() > 0.9 and t.invented_map[:170, 250:350].mean() < 0.05
    assert t.steps_map[20:160, 357:363].mean() > 0.5 and t.steps < 0.05  # the tint's edge, and only there

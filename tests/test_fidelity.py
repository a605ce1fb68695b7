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

"""Rendering (warp + feather blend, streamed by strips) against a whole-canvas reference written the
obvious way; strips and threads change no pixel; alpha and colour handling."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest

from stitcher.compositing.render import render
from stitcher.compositing.warping import Canvas
from stitcher.geometry.projections import PlaneProjection
from stitcher.geometry.transforms import Homography


def _shift(dx, dy):
    return np.array([[1.0, 0, dx], [0, 1.0, dy], [0, 0, 1.0]])


def _reference(images, Hs, canvas, white):
    """Whole-canvas float accumulators, feather weight images remapped like the pixels."""
    c = 3
    acc = np.zeros((canvas.height, canvas.width, c), np.float64)
    wsum = np.zeros((canvas.height, canvas.width), np.float64)
    for img, H in zip(images, Hs):
        h, w = img.shape[:2]
        f = img.astype(np.float32) * np.float32(white / (65535.0 if img.dtype == np.uint16 else 255.0))
        if f.ndim == 2:
            f = np.repeat(f[..., None], 3, axis=2)
        wx = np.minimum(np.arange(1, w + 1), np.arange(w, 0, -1)).astype(np.float32)
        wy = np.minimum(np.arange(1, h + 1), np.arange(h, 0, -1)).astype(np.float32)
        wt = np.minimum(wy[:, None], wx[None, :])
        size = (canvas.width, canvas.height)
        warped = cv2.warpPerspective(f, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        ww = cv2.warpPerspective(wt, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        acc += warped * ww[..., None]
        wsum += ww
    cov = wsum > 0
    out = np.zeros_like(acc)
    out[cov] = acc[cov] / wsum[cov][:, None]
    return out, cov


def _scene(rng):
    a = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (100, 140), dtype=np.uint8)  # grey in a colour panorama
    c = (rng.integers(0, 65536, (90, 150, 3))).astype(np.uint16)  # 16-bit among 8-bit
    rot = cv2.getRotationMatrix2D((70, 50), 12, 1.0)
    Hs = [_shift(5, 4), np.vstack([rot, [0, 0, 1]]) @ _shift(0, 0) + np.array([[0, 0, 90], [0, 0, 30], [0, 0, 0]]),
          np.array([[1.0, 0.05, 40], [0.02, 0.95, 80], [1e-4, 0, 1]])]
    return [a, b, c], Hs


def _render(images, Hs, canvas, alpha=False, run=None, strip_pixels=1_000_000):
    """Render images (pixels) with their maps to the canvas plane."""
    return render(dict(enumerate(images)), {k: Homography(H) for k, H in enumerate(Hs)}, PlaneProjection(), canvas,
                  alpha, run, strip_pixels)


@pytest.mark.parametrize("strip_pixels", [4_000_000, 2_000])  # one strip, and many thin ones
def test_blend_matches_the_whole_canvas_reference(strip_pixels):
    rng = np.random.default_rng(0)
    images, Hs = _scene(rng)
    canvas = Canvas((0.0, 0.0), 260, 200)
    out, mask = _render(images, Hs, canvas, strip_pixels=strip_pixels)
    ref, cov = _reference(images, Hs, canvas, 65535.0)
    assert out.dtype == np.uint16 and out.shape == (200, 260, 3)
    # the two may disagree only where a pixel is within half a pixel of some image border
    # (sub-pixel coverage is rounded differently); elsewhere to within remap's interpolation
    # rounding of 8-bit sources (1/2 DN at 8 bits = 128 at 16 bits)
    inner = cv2.erode(cov.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert (mask == cov)[inner].all()
    diff = np.abs(out.astype(float) - ref)[inner]
    assert np.median(diff) < 5 and np.percentile(diff, 99) < 300, (np.median(diff), np.percentile(diff, 99))


def test_threads_and_strips_do_not_change_a_single_pixel():
    rng = np.random.default_rng(1)
    images, Hs = _scene(rng)
    images = [(im >> 8).astype(np.uint8) if im.dtype == np.uint16 else im for im in images]  # an 8-bit panorama
    canvas = Canvas((0.0, 0.0), 260, 200)
    one, m1 = _render(images, Hs, canvas, alpha=True)
    with ThreadPoolExecutor(2) as pool:
        many, m2 = _render(images, Hs, canvas, alpha=True, run=lambda f, strips: list(pool.map(lambda s: f(*s), strips)),
                           strip_pixels=1_000)
    assert np.array_equal(one, many) and np.array_equal(m1, m2)
    assert one.shape[2] == 4 and set(np.unique(one[..., 3])) <= {0, 255}
    assert np.array_equal(one[..., 3] == 255, m1)


def test_alpha_zero_pixels_contribute_nothing():
    img = np.zeros((50, 60, 4), np.uint8)
    img[..., 0] = 200
    img[:, 30:, 3] = 255  # only the right half is content
    other = np.full((50, 60), 40, np.uint8)
    canvas = Canvas((0.0, 0.0), 60, 50)
    out, mask = _render([img, other], [np.eye(3), _shift(0, 0)], canvas)
    assert mask.all()
    assert (out[:, :28] == 40).all(), "the transparent half of the first image must not show"
    assert (out[:, 35:, 0] > 40).all()


def test_gains_of_an_image_without_a_usable_overlap_stay_one():
    """An image whose overlaps all fell out (clipped, disagreeing) keeps its exposure: the dense
    least squares' minimum-norm answer had made it black."""
    from stitcher.compositing import exposure

    pi = np.full((50, 3), 0.5)
    pair = exposure._Overlap(0, 1, pi, pi * 0.8, exposure._EMPTY, exposure._EMPTY, exposure._EMPTY, exposure._EMPTY)
    gains = exposure._channel_gains([0, 1, 2], [pair], 3)
    assert np.allclose(gains[2], 1.0)
    assert gains[0][0] < 1.0 < gains[1][0] and np.isclose(gains[0][0] * 0.5, gains[1][0] * 0.4, rtol=0.02)

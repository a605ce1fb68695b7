"""Canvas planning, image boxes, remap tables and warped pixels, against maps computed by hand."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from datasets_synth.metrics import apply
from stitcher.compositing.warping import Canvas, image_box, plan_canvas, remap_tables, warp
from stitcher.errors import CanvasTooLargeError
from stitcher.geometry.projections import PlaneProjection, outline
from stitcher.geometry.transforms import Homography


class _PointByPoint:
    """A homography that hides its matrix, so every map goes the generic way (through the world)."""

    def __init__(self, H):
        self.h = Homography(H)

    linear = None

    def to_world(self, p):
        return self.h.to_world(p)

    def from_world(self, X):
        return self.h.from_world(X)

    def from_world_grid(self, X, Y, Z):
        p = self.from_world(np.c_[np.ravel(X), np.ravel(Y), np.ravel(Z)]).astype(np.float32)
        return p[:, 0].reshape(np.shape(X)), p[:, 1].reshape(np.shape(X))


def _similarity(s, angle_deg, tx, ty):
    a = np.radians(angle_deg)
    return np.array([[s * np.cos(a), -s * np.sin(a), tx], [s * np.sin(a), s * np.cos(a), ty], [0, 0, 1.0]])


def test_canvas_of_one_image_is_its_size():
    H = np.eye(3)
    H[0, 2] = 1e-9  # rounding noise of a near-identity map must not add a column
    c = plan_canvas({0: Homography(np.eye(3)), 1: Homography(H)}, {0: (750, 1333), 1: (750, 1333)},
                    {0: "a", 1: "b"}, 100.0, 1.0, PlaneProjection())
    assert (c.width, c.height) == (1333, 750) and c.offset == (0.0, 0.0)


@pytest.mark.parametrize("scale", [1.0, 2.0, 0.5])
def test_canvas_is_the_bounding_box_of_the_warped_outlines(scale):
    shapes = {0: (100, 200), 1: (100, 200)}
    t = {0: Homography(np.eye(3)), 1: Homography(_similarity(1.0, 0, 150.5, -40.25))}
    c = plan_canvas(t, shapes, {0: "a", 1: "b"}, 100.0, scale, PlaneProjection())
    # x from 0 to 150.5 + 199, y from -40.25 to 99, in reference pixels
    assert c.offset[0] == 0.0 and c.offset[1] == pytest.approx(np.floor(-40.25 * scale) / scale)
    assert c.width == int(np.ceil(349.5 * scale)) + 1
    assert c.height == int(np.ceil(99 * scale) - np.floor(-40.25 * scale)) + 1


def test_canvas_limits_are_clean_errors():
    shapes = {0: (100, 200), 1: (100, 200)}
    labels = {0: "image 0 (a.png)", 1: "image 1 (b.png)"}
    big = {0: Homography(np.eye(3)), 1: Homography(_similarity(1.0, 0, 5000, 0))}
    with pytest.raises(CanvasTooLargeError, match=r"10399x199 pixels \(2 MP\), more than the limit of 0.1 MP.*"
                                                  r"lower --scale to about 0.43; it is 2\)") as e:
        plan_canvas(big, shapes, labels, 0.1, 2.0, PlaneProjection())
    # on the cylinder or sphere the canvas scale is pixels per radian: the message names --scale
    with pytest.raises(CanvasTooLargeError, match=r"it is 8\)"):
        plan_canvas(big, shapes, labels, 0.1, 2.0, PlaneProjection(), setting=8.0)
    fits = float(str(e.value).split("about ")[1].split(";")[0])
    c = plan_canvas(big, shapes, labels, 0.1, fits, PlaneProjection())
    assert c.width * c.height <= 0.1e6, "the suggested scale fits"
    behind = np.array([[1.0, 0, 0], [0, 1, 0], [-0.01, 0, 1]])  # x > 100 lies beyond the horizon
    with pytest.raises(CanvasTooLargeError, match=r"image 1 \(b.png\) lies beyond the horizon"):
        plan_canvas({0: Homography(np.eye(3)), 1: Homography(behind)}, shapes, labels, 100.0, 1.0, PlaneProjection())


def test_image_box_holds_the_warped_outline_and_is_clipped_to_the_canvas():
    canvas = Canvas((-10.0, -20.0), 300, 200, 1.0)
    H = _similarity(0.8, 20, 30, 10)
    box = image_box(Homography(H), (100, 150), PlaneProjection(), canvas)
    pts = apply(canvas.to_canvas() @ H, outline((100, 150)))
    c0, r0, c1, r1 = box
    assert c0 <= pts[:, 0].min() and pts[:, 0].max() < c1 and r0 <= pts[:, 1].min() and pts[:, 1].max() < r1
    assert c1 - c0 <= np.ptp(pts[:, 0]) + 3
    assert image_box(Homography(_similarity(1, 0, 1000, 0)), (100, 150), PlaneProjection(), canvas) is None
    generic = image_box(_PointByPoint(H), (100, 150), PlaneProjection(), canvas)
    assert generic == box


def test_remap_tables_send_canvas_pixels_back_to_their_source_points():
    canvas = Canvas((5.0, -3.0), 120, 90, 2.0)
    H = _similarity(1.1, 10, 20, 5) @ np.array([[1, 0.02, 0], [0.01, 1, 0], [1e-4, 2e-4, 1]])
    box = (10, 7, 70, 40)
    mx, my = remap_tables(Homography(H), PlaneProjection(), canvas, box)
    assert mx.shape == (33, 60) and mx.dtype == np.float32
    cs, rs = np.meshgrid(np.arange(10, 70), np.arange(7, 40))
    uv = np.c_[cs.ravel(), rs.ravel()] / 2.0 + [5.0, -3.0]  # canvas pixel -> reference point
    src = apply(np.linalg.inv(H), uv)
    assert np.abs(mx.ravel() - src[:, 0]).max() < 1e-3 and np.abs(my.ravel() - src[:, 1]).max() < 1e-3
    gx, gy = remap_tables(_PointByPoint(H), PlaneProjection(), canvas, box)  # the generic way agrees
    assert np.abs(gx - mx).max() < 1e-3 and np.abs(gy - my).max() < 1e-3


def test_warp_shifts_pixels_and_weights_by_distance_to_the_edge():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    canvas = Canvas((0.0, 0.0), 100, 80)
    T = np.array([[1.0, 0, 12], [0, 1, 7], [0, 0, 1]])
    box = image_box(Homography(T), img.shape[:2], PlaneProjection(), canvas)
    warped, weight = warp(img, None, Homography(T), PlaneProjection(), canvas, box)
    c0, r0, c1, r1 = box
    inner = warped[7 - r0 : 47 - r0, 12 - c0 : 72 - c0]
    assert np.array_equal(inner, img), "an integer shift copies the pixels"
    w = weight[7 - r0 : 47 - r0, 12 - c0 : 72 - c0]
    assert w[0, 0] == 1 and w[20, 30] == 20 and w[20, 59] == 1  # min(x + 1, w - x, y + 1, h - y)
    assert (weight[: 7 - r0] == 0).all() and (weight[:, 72 - c0 + 1 :] == 0).all(), "0 outside"
    valid = np.full(img.shape[:2], 255, np.uint8)
    valid[:, :30] = 0  # the left half has no content (alpha 0)
    _, wv = warp(img, valid, Homography(T), PlaneProjection(), canvas, box)
    assert (wv[10 - r0, 14 - c0 : 40 - c0] == 0).all() and (wv[10 - r0, 45 - c0 :60 - c0] > 0).all()


def test_wide_regions_are_remapped_in_pieces():
    img = cv2.GaussianBlur(np.random.default_rng(1).integers(0, 256, (30, 200), dtype=np.uint8), (0, 0), 2)
    canvas = Canvas((0.0, 0.0), 220, 40)
    t = Homography(_similarity(1.0, 3, 5.5, 2.25))
    box = image_box(t, img.shape, PlaneProjection(), canvas)
    whole = warp(img, None, t, PlaneProjection(), canvas, box)
    pieces = warp(img, None, t, PlaneProjection(), canvas, box, piece_cols=17)
    assert np.array_equal(whole[0], pieces[0]) and np.array_equal(whole[1], pieces[1])

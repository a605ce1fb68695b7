"""Projections: forward and inverse maps agree, and the plane's limits leave out what it cannot hold."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher.geometry.projections import PlaneProjection, plane_stretch
from stitcher.geometry.transforms import Homography


def _turn(yaw_deg, f=500.0, shape=(400, 600)):
    """Image → reference-view pixels of a camera turned by ``yaw`` about its centre: K R K⁻¹."""
    h, w = shape
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return K @ R @ np.linalg.inv(K)


@pytest.mark.parametrize("to_plane", [None, np.array([[2.0, 0.1, 5], [0, 1.5, -3], [1e-3, 0, 1]])])
def test_plane_forward_and_inverse_agree(to_plane):
    proj = PlaneProjection(to_plane=to_plane)
    uv = np.random.default_rng(0).uniform(-500, 500, (50, 2))
    assert np.allclose(proj.forward(proj.inverse(uv)), uv)
    assert np.isnan(proj.forward(np.array([[1.0, 2.0, -1.0]]))).all(), "behind the plane: not shown"
    H = np.array([[1.0, 0.02, 10], [0.01, 0.9, 5], [1e-4, 0, 1]])
    pts = np.array([[0.0, 0.0], [100.0, 50.0]])
    direct = proj.image_points(Homography(H), pts)
    via_world = proj.forward(Homography(H).to_world(pts))
    assert np.allclose(direct, via_world)


def test_the_plane_holds_views_up_to_its_stretch_limit():
    shapes = {k: (400, 600) for k in range(4)}
    t = {k: Homography(_turn(yaw)) for k, yaw in enumerate((0, 20, 40, 95))}
    st = [plane_stretch(_turn(y), (400, 600)) for y in (0, 20, 40, 95)]
    assert st[0] == pytest.approx(1.0, rel=1e-6) and st[1] < st[2] < 30 and st[3] == np.inf
    kept, dropped = PlaneProjection(max_stretch=30).fit(t, shapes)
    assert sorted(kept) == [0, 1, 2] and list(dropped) == [3]
    kept, dropped = PlaneProjection(max_stretch=st[1] * 1.01).fit(t, shapes)
    assert sorted(kept) == [0, 1] and dropped[2] == pytest.approx(st[2])
    assert PlaneProjection(max_stretch=30).hold(t, shapes) == (3, pytest.approx(st[2]))


def test_native_scales_on_the_plane():
    from stitcher.geometry.projections import native_scales
    from stitcher.types import Alignment

    shapes = {0: (100, 200), 1: (200, 400)}
    # image 1 has twice the reference's resolution: it maps to the plane at half size
    al = Alignment(0, (0, 1), {0: np.eye(3), 1: np.diag([0.5, 0.5, 1.0])})
    s = native_scales(al, PlaneProjection(), shapes)
    assert s[0] == pytest.approx(1.0) and s[1] == pytest.approx(2.0)

"""The rotating-camera model against ground truth: camera maths (distortion, rotations, focal
lengths from homographies, straightening) and whole synthetic sets rendered with known K, R —
full turns, several rows, zoom, lens distortion, wide lenses."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datasets_synth.render import RotatingSpec, render_rotating, rotation
from stitcher import StitchConfig, stitch
from stitcher.geometry.cameras import (
    Camera,
    distort,
    focals_from_homography,
    intrinsics,
    left_jacobian,
    matrix_to_rotvec,
    rotvec_to_matrix,
    straighten,
    undistort,
)


# --------------------------------------------------------------------------------------------
# Camera maths
# --------------------------------------------------------------------------------------------
def test_distortion_round_trip_and_camera_maps():
    rng = np.random.default_rng(0)
    n = rng.uniform(-0.6, 0.6, (200, 2))
    k = (-0.12, 0.03, 0.0)
    assert np.abs(undistort(distort(n, k), k) - n).max() < 1e-10
    cam = Camera(intrinsics(500.0, (480, 640)), rotation(20, -5, 3), k)
    px = rng.uniform([0, 0], [639, 479], (100, 2))
    assert np.abs(cam.from_world(cam.to_world(px)) - px).max() < 1e-8
    assert cam.linear is None and Camera(cam.K, cam.R).linear is not None
    X, Y, Z = (cam.to_world(px)[:, i].astype(np.float32) for i in range(3))
    gx, gy = cam.from_world_grid(X, Y, Z)
    assert np.abs(np.c_[gx, gy] - px).max() < 1e-2, "the float32 grid path agrees"
    behind = cam.from_world(-cam.to_world(px[:3]))
    assert np.isnan(behind).all()


def test_rotation_vectors_and_left_jacobian():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(20, 3))
    R = rotvec_to_matrix(w)
    assert np.allclose(R @ np.transpose(R, (0, 2, 1)), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1)
    assert np.allclose(rotvec_to_matrix(matrix_to_rotvec(R)), R, atol=1e-9)
    d = rng.normal(size=(20, 3)) * 1e-6
    lhs = rotvec_to_matrix(w + d)
    rhs = rotvec_to_matrix(np.einsum("nij,nj->ni", left_jacobian(w), d)) @ R
    assert np.abs(lhs - rhs).max() < 1e-11, "exp([w + δ]) = exp([J δ]) exp([w]) to first order"


@pytest.mark.parametrize("fi, fj, yaw, pitch", [(800.0, 800.0, 25.0, 5.0), (600.0, 900.0, 15.0, -10.0)])
def test_focals_from_a_rotation_homography(fi, fj, yaw, pitch):
    shape = (480, 640)
    Ki, Kj = intrinsics(fi, shape), intrinsics(fj, shape)
    H = Kj @ rotation(yaw, pitch, 2.0) @ np.linalg.inv(Ki)
    got = focals_from_homography(H, shape, shape)
    assert got == pytest.approx((fi, fj), rel=1e-6)


@pytest.mark.parametrize("kind", ["horizontal", "vertical"])
def test_straightening_levels_a_tilted_set(kind):
    """Cameras turning about a tilted axis (the photographer's tripod was not level): the
    straightened world's vertical is that axis again, so every camera's x axis is horizontal."""
    tilt = rotation(0, 12, -7)  # the tripod's frame in the true world
    if kind == "horizontal":
        Rs = {k: rotation(15 * k, 4, 0) @ tilt for k in range(8)}
    else:
        Rs = {k: rotation(5, 15 * k - 40, 0) @ tilt for k in range(6)}
    W, got = straighten(Rs, 0)
    assert got == kind
    for R in Rs.values():
        x_axis = (R @ W.T)[0]  # the camera's x axis in the straightened world
        assert abs(x_axis[1]) < 1e-9, "level: no vertical component"


# --------------------------------------------------------------------------------------------
# Whole sets against the truth
# --------------------------------------------------------------------------------------------
def _angle(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _check(pano, truth, names, rot_median=0.1, rot_worst=0.5, focal=0.01):
    """Every view included; relative rotations R_b R_aᵀ and focal lengths against the truth."""
    al = pano.alignment
    T = truth["images"]
    idx = [k for k, n in enumerate(names) if n in T]
    assert sorted(al.members) == idx, pano.excluded
    assert al.model == "rotation", al.note
    errs = [_angle((np.asarray(al.transforms[b].R) @ np.asarray(al.transforms[a].R).T)
                   @ (np.array(T[names[b]]["R"]) @ np.array(T[names[a]]["R"]).T).T)
            for a in idx for b in idx if a < b]
    assert np.median(errs) < rot_median and max(errs) < rot_worst, (np.median(errs), max(errs))
    ferr = [abs(al.transforms[k].focal / T[names[k]]["focal"] - 1) for k in idx]
    assert max(ferr) < focal, ferr
    return errs


def _render(tmp_path, **kw):
    truth = render_rotating(tmp_path, RotatingSpec(**kw))
    files = sorted(tmp_path.glob("*.png"))
    return files, [f.name for f in files], truth


def test_a_full_turn_closes_its_loop(tmp_path):
    """12 views make a full turn: one 360° panorama exactly one turn wide whose first and last
    columns continue each other (the same scene on both sides of the seam)."""
    files, names, truth = _render(tmp_path, views=12, full_turn=True, size=(480, 360), focal=400.0, seed=1)
    pano = stitch(files)
    _check(pano, truth, names)
    assert pano.wrap and pano.projection.name == "spherical"
    W = pano.image.shape[1]
    assert W == round(2 * np.pi * pano.scale)
    # the seam: column W-1 and column 0 are neighbours; they differ about as much as any two
    # neighbouring columns do, not like unrelated ones
    img = pano.image.astype(float)
    rows = pano.mask[:, 0] & pano.mask[:, -1]
    seam = np.abs(img[rows, -1] - img[rows, 0]).mean()
    inner = np.abs(img[rows, W // 2] - img[rows, W // 2 + 1]).mean()
    far = np.abs(img[rows, 0] - img[rows, W // 2]).mean()
    assert seam < 2 * inner + 2 and seam < far / 3, (seam, inner, far)
    # a point seen by the first and the last view lands at one panorama pixel from both
    al = pano.alignment
    order = sorted(range(12), key=lambda k: truth["images"][names[k]]["yaw_deg"])
    a, b = order[0], order[-1]
    pts = np.array([[20.0, 180.0], [60.0, 100.0], [40.0, 300.0]])  # left edge of a: seen by b too
    pb = al.transfer(a, b, pts)
    pa_pano, pb_pano = pano.project(a, pts), pano.project(b, pb)
    d = np.abs(pa_pano - pb_pano)
    d[:, 0] = np.minimum(d[:, 0], W - d[:, 0])
    assert d.max() < 1.0, d


def test_three_rows_with_jitter_noise_and_gains(tmp_path):
    files, names, truth = _render(tmp_path, views=10, rows=3, row_pitch_deg=30.0, full_turn=True, size=(400, 300),
                                  focal=330.0, jitter_deg=3.0, noise=3.0, gain_range=(0.7, 1.3), seed=2)
    pano = stitch(files)
    _check(pano, truth, names)
    assert pano.projection.name == "spherical" and pano.wrap


def test_horizon_is_level_after_straightening(tmp_path):
    """A strip shot with the camera pitched 10° down (and ±1° of pitch and roll jitter): the
    straightened world's vertical is the true one to within the jitter, whichever view is the
    reference, so the horizon is level and a strip does not wave."""
    files, names, truth = _render(tmp_path, views=6, step_deg=20.0, jitter_deg=1.0, tilt_deg=10.0, seed=3)
    pano = stitch(files, StitchConfig(projection="cylindrical"))
    al = pano.alignment
    down = []
    for k in al.members:
        R_true = np.array(truth["images"][names[k]]["R"])
        # the true world's down direction (0, 1, 0) seen in the straightened world
        down.append(np.asarray(al.transforms[k].R).T @ R_true @ np.array([0.0, 1.0, 0.0]))
    tilt = [np.degrees(np.arccos(np.clip(d[1], -1, 1))) for d in down]
    assert max(tilt) < 1.0, tilt
    # and the reference camera really looks 10° down in it
    ref_axis = np.asarray(al.transforms[al.reference].R)[2]
    assert np.degrees(np.arcsin(ref_axis[1])) == pytest.approx(10.0, abs=1.0)


def test_views_with_different_zoom(tmp_path):
    """Each view's focal length within ±25 %: every view and its own focal recovered."""
    files, names, truth = _render(tmp_path, views=6, step_deg=18.0, zoom=0.25, seed=4)
    pano = stitch(files)
    _check(pano, truth, names)
    focals = [truth["images"][n]["focal"] for n in names]
    assert max(focals) / min(focals) > 1.2, "the set really mixes focal lengths"


def test_a_wide_lens_full_turn(tmp_path):
    """8 views 45° apart with a 77° lens (f = 400 px at 640 × 480): every pair of neighbours is
    verified (its map is judged over the overlap) and the turn closes."""
    files, names, truth = _render(tmp_path, views=8, full_turn=True, focal=400.0, seed=5)
    pano = stitch(files)
    _check(pano, truth, names)
    assert pano.wrap
    assert sum(p.verified for p in pano.pairs) >= 8


def test_lens_distortion_known_and_estimated(tmp_path):
    """Views rendered through barrel distortion (k1 = -0.08, k2 = 0.01 of focal-normalised points):
    with the coefficients given (--lens) the cameras come out as without distortion; with k1
    estimated, k1 is recovered and the rotations as well."""
    files, names, truth = _render(tmp_path, views=5, step_deg=22.0, focal=450.0, k1=-0.08, k2=0.01, seed=6)
    known = stitch(files, StitchConfig(lens=(-0.08, 0.01), scale=0.25))
    _check(known, truth, names, rot_median=0.05, rot_worst=0.2)
    assert all(known.alignment.transforms[k].distortion == (-0.08, 0.01, 0.0) for k in known.alignment.members)
    est = stitch(files, StitchConfig(lens=(0.0, 0.01), estimate_distortion=True, scale=0.25))
    _check(est, truth, names, rot_median=0.05, rot_worst=0.2)
    k1 = est.alignment.transforms[est.alignment.reference].distortion[0]
    assert k1 == pytest.approx(-0.08, abs=0.005)
    # without the model, the pinhole fit is worse
    plain = stitch(files, StitchConfig(scale=0.25))
    assert plain.alignment.rms > 2 * known.alignment.rms


def test_exif_like_focal_priors_start_the_cameras(tmp_path):
    """A wrong-by-20 % focal prior for every view (one camera, one focal length, as EXIF would
    say) is a start and a weak prior: the data win, and one focal is estimated for all."""
    from stitcher.io import as_image

    files, names, truth = _render(tmp_path, views=5, step_deg=20.0, seed=7)
    images = [dataclasses.replace(as_image(f, k), focal=480.0, camera="Camera X at 25 mm") for k, f in enumerate(files)]
    pano = stitch(images)
    focals = {round(pano.alignment.transforms[k].focal, 6) for k in pano.alignment.members}
    assert len(focals) == 1 and abs(focals.pop() / 600 - 1) < 0.01

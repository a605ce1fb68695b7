"""Bracketed exposures: stacks found from EXIF and confirmed by the images, the camera's response,
exposure fusion and radiance, checked against rendered truth (datasets_synth.brackets)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from datasets_synth.brackets import (BracketSpec, inverse_response, recordable, render_brackets, true_radiance,
                                     view_rays)
from datasets_synth.metrics import panorama_rays
from stitcher import StitchConfig, stitch
from stitcher.compositing.hdr import merge_radiance
from stitcher.io import as_image
from stitcher.registration.brackets import align_stack, exif_groups
from stitcher.run.brackets import plan_brackets

#: Geometry and pictures at a reduced size: the tests judge stacks, exposures and radiance.
SMALL = dict(size=(480, 360), focal=390.0)


@pytest.fixture(scope="module")
def tripod(tmp_path_factory):
    from conftest import shared_render

    spec = BracketSpec(positions=4, **SMALL, seed=1)
    folder = shared_render(tmp_path_factory, "brackets-tripod", lambda d: render_brackets(d, spec))
    return folder, json.loads((folder / "truth.json").read_text())


@pytest.fixture(scope="module")
def tripod_plan(tripod):
    folder, truth = tripod
    return _files(folder), plan_brackets(_files(folder), StitchConfig())


def _files(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.jpg"))


def _unit(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def test_stacks_are_the_shots_of_each_position_found_from_exif_and_confirmed(tripod, tripod_plan):
    folder, truth = tripod
    files, plan = tripod_plan
    assert plan is not None
    found = sorted(sorted(files[k].name for k in s.members) for s in plan.stacks)
    assert found == sorted(sorted(s) for s in truth["stacks"])
    assert plan.singles == ()
    for s in plan.stacks:  # the best-exposed shot is the reference; a tripod's maps are the identity
        assert truth["images"][files[s.reference].name]["ev"] == 0.0
        assert all(np.array_equal(H, np.eye(3)) for H in s.maps)
        assert s.span_ev == pytest.approx(4.0, abs=0.01)
    assert "4 bracketed stacks of 3 exposures (4 EV)" in plan.note


def test_shots_that_only_look_like_brackets_in_exif_are_photos(tripod):
    """EXIF alone proposes a stack of shots taken a second apart at different exposures; when
    they show different places (an auto-exposed turn), the images reject it."""
    folder, truth = tripod
    # one shot from each position, in capture order: EXIF times and exposures say nothing of place
    by_pos = {}
    for name, v in truth["images"].items():
        by_pos.setdefault(v["position"], {})[v["ev"]] = name
    turn = [folder / by_pos[p][ev] for p, ev in zip(range(4), (-2.0, 0.0, 2.0, -2.0))]
    imgs = [replace(as_image(p, k), taken=100.0 + k) for k, p in enumerate(turn)]  # a second apart
    groups = exif_groups(imgs)
    assert groups == [[0, 1, 2]]  # the fourth repeats the first's exposure: a new stack
    stack, left = align_stack(imgs, groups[0])
    assert stack is None and sorted(left) == [0, 1, 2]


def test_hand_held_brackets_are_mapped_onto_their_reference(tmp_path):
    spec = BracketSpec(positions=2, handheld_deg=0.6, **SMALL, seed=2)
    truth = render_brackets(tmp_path, spec)
    files = _files(tmp_path)
    plan = plan_brackets(files, StitchConfig())
    assert plan is not None and len(plan.stacks) == 2
    for s in plan.stacks:
        ref = truth["images"][files[s.reference].name]
        K, R_ref = np.asarray(ref["K"]), np.asarray(ref["R"])
        w, h = spec.size
        corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float)
        for k, H in zip(s.members, s.maps):
            R = np.asarray(truth["images"][files[k].name]["R"])
            true = K @ R_ref @ R.T @ np.linalg.inv(K)
            p, q = corners @ H.T, corners @ true.T
            err = np.linalg.norm(p[:, :2] / p[:, 2:] - q[:, :2] / q[:, 2:], axis=1).max()
            assert err < 1.5, (files[k].name, err)


def test_the_response_is_the_cameras_own_curve(tripod, tripod_plan):
    folder, truth = tripod
    files, plan = tripod_plan
    g = plan.response.log_inverse
    z = np.arange(30, 236)
    true = np.log(inverse_response(z / 255.0, truth["curve"]))
    want = (true - np.log(inverse_response(128 / 255.0, truth["curve"]))) / math.log(2)
    for c in range(3):  # stops of exposure relative to mid-grey, within a fifth of a stop (30-235)
        got = (g[c, z] - g[c, 128]) / math.log(2)
        assert np.abs(got - want).max() < 0.2 and np.median(np.abs(got - want)) < 0.1, (c, np.abs(got - want).max())


def test_a_stacks_radiance_is_the_truth_within_a_fifth_of_a_stop(tripod, tripod_plan):
    folder, truth = tripod
    files, plan = tripod_plan
    s = plan.stacks[0]
    shots = [_unit(files[k]) for k in s.members]
    rad = merge_radiance(shots, s.log_exposures, plan.response)
    name = files[s.reference].name
    true = true_radiance(truth, view_rays(truth, name), name)
    lum, tl = rad.mean(2), true.mean(2)
    # recordable: not clipped in the darkest shot, not black in the brightest
    darkest = shots[0].max(2) < 0.97
    ok = darkest & (shots[-1].min(2) > 0.03)
    d = np.log2(lum[ok]) - np.log2(tl[ok])
    d -= np.median(d)  # radiance is known up to one global scale
    assert np.sqrt(np.mean(d**2)) < 0.2, np.sqrt(np.mean(d**2))


def _truth_of(pano, truth) -> np.ndarray:
    return true_radiance(truth, panorama_rays(pano), pano.names[pano.alignment.reference])


def test_a_bracketed_turn_stitches_every_bracket_into_one_fused_panorama(tripod):
    """Every bracket is in (one image per stack), and of what the brackets can record, the fused
    panorama clips almost nothing, where the middle exposure stitched alone clips the windows."""
    folder, truth = tripod
    files = _files(folder)
    pano = stitch(files, StitchConfig(scale=0.5))
    assert sorted(sorted(s) for s in pano.stacks) == sorted(sorted(s) for s in truth["stacks"])
    assert len(pano.alignment.members) == 4 and not pano.excluded, pano.excluded
    assert "4 bracketed stacks of 3 exposures (4 EV), fused" in pano.alignment.note
    rec = recordable(_truth_of(pano, truth), truth) & pano.mask
    fused_clipped = float((pano.image[rec].max(1) >= 254).mean())
    middle = [folder / s[1] for s in truth["stacks"]]  # the middle exposure alone, stitched as photos
    plain = stitch(middle, StitchConfig(scale=0.5, hdr="none"))
    rec_plain = recordable(_truth_of(plain, truth), truth) & plain.mask
    plain_clipped = float((plain.image[rec_plain].max(1) >= 254).mean())
    assert fused_clipped < 0.002 and plain_clipped > 0.02, (fused_clipped, plain_clipped)


def test_a_radiance_panorama_is_the_true_radiance_within_a_fifth_of_a_stop(tripod, tmp_path):
    """``-o pano.exr``: the stacks merged to radiance and composed with the geometry of their
    fused pictures.  Where the brackets can record it, log2 luminance is within 0.2 stops (RMS,
    after one global scale) of the true radiance per pixel, and within 0.15 over 2 × 2 pixels
    (the panorama's pixels are resampled from the photos', the truth's are not); a tone-mapped
    preview is written beside it."""
    folder, truth = tripod
    out = tmp_path / "pano.exr"
    pano = stitch(_files(folder), output=out)
    assert pano.image.dtype == np.float32 and out.exists() and (tmp_path / "pano_preview.jpg").exists()
    true = _truth_of(pano, truth)
    ok = recordable(true, truth) & pano.mask
    for side, limit in ((1, 0.2), (2, 0.15)):
        k = np.ones((side, side), np.float32) / side**2
        got, want = cv2.filter2D(pano.image.mean(2), -1, k), cv2.filter2D(true.mean(2), -1, k)
        inside = cv2.erode(ok.astype(np.uint8), np.ones((side, side), np.uint8)) > 0
        d = np.log2(got[inside]) - np.log2(want[inside])
        d -= np.median(d)
        assert np.sqrt(np.mean(d**2)) < limit, (side, np.sqrt(np.mean(d**2)))
    import OpenEXR

    with OpenEXR.File(str(out)) as f:  # the file holds the panorama's radiance (half floats)
        rgb = f.channels()["RGB"].pixels
    assert rgb.shape == pano.image.shape and np.allclose(rgb, pano.image, rtol=2e-3, atol=1e-4)


def test_a_person_in_one_bracket_is_left_out_of_the_fused_stack(tmp_path):
    """Someone walks into the darkest shot of one stack: where that shot disagrees with the
    reference beyond noise, it is left out, so the fused stack shows the place as the others do
    (as the same render without the person), not a ghost of the person."""
    from stitcher.compositing import hdr
    from stitcher.run.brackets import stack_images

    spec = dict(positions=3, **SMALL, seed=4)
    with_ghost = render_brackets(tmp_path / "ghost", BracketSpec(ghost=True, **spec))
    render_brackets(tmp_path / "clean", BracketSpec(**spec))
    x, y, w, h = with_ghost["ghost"]["box"]
    fused = {}
    for kind in ("ghost", "clean"):
        files = _files(tmp_path / kind)
        plan = plan_brackets(files, StitchConfig())
        images, _ = stack_images(files, plan, StitchConfig(), radiance=False)
        middle = next(im for im in images if with_ghost["images"][im.name]["position"] == 1)
        fused[kind] = middle.pixels[y:y + h, x:x + w].astype(float)
    assert np.abs(fused["ghost"] - fused["clean"]).mean() < 4.0, np.abs(fused["ghost"] - fused["clean"]).mean()
    # without the ghost masks the person shows through (the check above can fail)
    files = _files(tmp_path / "ghost")
    plan = plan_brackets(files, StitchConfig())
    stack = next(s for s in plan.stacks if with_ghost["images"][files[s.reference].name]["position"] == 1)
    shots = [_unit(files[k]) for k in stack.members]
    naive = hdr.fuse(shots)[y:y + h, x:x + w] * 255
    assert np.abs(naive - fused["clean"]).mean() > 2 * np.abs(fused["ghost"] - fused["clean"]).mean() + 4.0


def test_a_clean_stack_has_no_ghosts_and_its_windows_keep_their_radiance(tmp_path):
    """No one moved in this stack (the truth has no ghost): the ghost rule marks under 2 % of a bracket,
    and the merged radiance, windows and lamps included, is the truth within 0.15 stop.  Marking
    JPEG ringing as ghosts and carrying the clipped reference into the dark shots there
    darkened windows by a stop in blocks (0.2 stop RMS on this scene)."""
    from stitcher.compositing import hdr
    from stitcher.run.brackets import _warped, stack_images

    spec = BracketSpec(positions=1, scene="interior", evs=(-4.0, -2.0, 0.0, 2.0, 4.0), curve="filmic", seed=12,
                       **SMALL)
    truth = render_brackets(tmp_path, spec)
    files = _files(tmp_path)
    plan = plan_brackets(files, StitchConfig())
    assert plan is not None and len(plan.stacks) == 1
    stack = plan.stacks[0]
    imgs = {k: as_image(files[k], k) for k in stack.members}
    shots, _ = _warped(imgs, stack)
    ref = stack.members.index(stack.reference)
    agree = hdr.ghost_masks(shots, stack.log_exposures, plan.response, ref)
    marked = [float(1 - a.mean()) for k, a in enumerate(agree) if k != ref]
    assert max(marked) < 0.02, marked  # without the size test: 3.5-10.6 %
    _, rads = stack_images(files, plan, StitchConfig(), radiance=True)
    name = files[stack.reference].name
    true = true_radiance(truth, view_rays(truth, name), name)
    ok = recordable(true, truth)
    d = np.log2(np.exp(rads[0].pixels).mean(2)[ok]) - np.log2(true.mean(2)[ok])
    d -= np.median(d)
    bright = true.mean(2)[ok] > np.quantile(true.mean(2)[ok], 0.9)  # the windows and lamps
    assert np.sqrt(np.mean(d**2)) < 0.15 and np.sqrt(np.mean(d[bright] ** 2)) < 0.3, (
        np.sqrt(np.mean(d**2)), np.sqrt(np.mean(d[bright] ** 2)))


def test_a_fused_set_writes_a_deep_zoom_pyramid_and_a_360_page_of_the_fused_panorama(tripod, tmp_path):
    """``-o pano.dzi`` of a bracketed set on the sphere: the pyramid's full level is the fused
    panorama pixel for pixel (the one ``stitch`` returns in memory), and its 360° page spans the
    sphere that panorama covers."""
    from test_pyramid import _level, _sphere_config

    from stitcher.io.read.xmp import photo_sphere
    from stitcher.io.sinks.pyramid import dzi_levels
    from stitcher.io.sinks.viewer_page import sphere_view

    folder, truth = tripod
    cfg = StitchConfig(scale=0.5, projection="spherical", tile_format="png", tile_size=254)
    fused = stitch(_files(folder), cfg)
    pano = stitch(_files(folder), cfg, output=tmp_path / "pano.dzi")
    assert sorted(sorted(s) for s in pano.stacks) == sorted(sorted(s) for s in truth["stacks"])
    h, w = fused.image.shape[:2]
    assert pano.size == (w, h) and f'<Size Width="{w}" Height="{h}"/>' in (tmp_path / "pano.dzi").read_text()
    top = _level(tmp_path / "pano_files", len(dzi_levels(w, h)) - 1, (w, h))
    assert np.array_equal(top[..., :3], fused.image)
    x, y = pano.crop[:2] if pano.crop is not None else (0, 0)
    sphere = photo_sphere("spherical", (pano.offset[0] + x / pano.scale, pano.offset[1] + y / pano.scale),
                          pano.scale, pano.size)
    config = _sphere_config(tmp_path / "pano.html")
    assert config["type"] == "equirectangular"
    for k, v in sphere_view(sphere).items():
        assert config[k] == pytest.approx(v, abs=1e-3), k


def test_stacks_asked_for_with_feature_masks_are_refused_with_the_reason(tripod):
    """Stacks are not looked for with feature masks; asking for fused stacks then says so."""
    from stitcher.errors import InputError

    folder, _ = tripod
    files = _files(folder)
    masks = [(str(f), None) for f in files]
    with pytest.raises(InputError, match="cannot be stitched with feature masks"):
        stitch(files, StitchConfig(hdr="fused"), masks=masks)

"""datasets_synth.people: figures that move between shots, with the empty views and labels as truth."""

from __future__ import annotations

import json

import cv2
import numpy as np

from datasets_synth.people import PeopleSpec, render_people
from datasets_synth.render import RotatingSpec


def test_people_stand_where_their_world_path_says_and_nowhere_else(tmp_path):
    """Each figure is drawn at its world position in each shot (its labels' centre carried back
    through the view's true camera is its path's direction, within half a degree); outside the
    labels a view is its empty view exactly; a figure shows in several views, somewhere else in
    each (its world position moves by the walk between shots)."""
    spec = PeopleSpec(rotating=RotatingSpec(views=5, step_deg=20.0, size=(480, 360), focal=450.0, seed=2), people=3,
                      step_deg=8.0, seed=1)
    truth = render_people(tmp_path, spec)
    assert truth == json.loads((tmp_path / "truth.json").read_text())
    seen = {}
    for k, name in enumerate(truth["order"]):
        img = cv2.imread(str(tmp_path / name))
        empty = cv2.imread(str(tmp_path / "empty" / name))
        labels = cv2.imread(str(tmp_path / "people" / name), cv2.IMREAD_UNCHANGED)
        assert labels.shape == img.shape[:2] and labels.dtype == np.uint8
        assert np.array_equal(img[labels == 0], empty[labels == 0])
        t = truth["images"][name]
        K, R = np.asarray(t["K"]), np.asarray(t["R"])
        for entry in truth["people"]["views"][name]:
            j = entry["person"]
            ys, xs = np.nonzero(labels == j + 1)
            assert len(xs) > 500
            x, y, w, h = entry["box"]
            assert xs.min() >= x and xs.max() < x + w and ys.min() >= y and ys.max() < y + h
            # the figure differs from the scene behind it (it is really there)
            assert np.abs(img[ys, xs].astype(int) - empty[ys, xs].astype(int)).mean() > 20
            if x > 0 and y > 0 and x + w < img.shape[1] and y + h < img.shape[0]:  # whole in the view
                cx, cy = x + (w - 1) / 2, y + (h - 1) / 2
                d = R.T @ np.linalg.inv(K) @ [cx, cy, 1.0]
                lon, lat = np.degrees(np.arctan2(d[0], d[2])), np.degrees(np.arctan2(d[1], np.hypot(d[0], d[2])))
                want = truth["people"]["objects"][j]["path_deg"][k]
                assert abs(lon - want[0]) < 0.5 and abs(lat - want[1]) < 0.5, (lon, lat, want)
            seen.setdefault(j, []).append(k)
    assert len(seen) == 3 and max(len(v) for v in seen.values()) >= 2
    for obj in truth["people"]["objects"]:  # somewhere else in every shot
        lons = [p[0] for p in obj["path_deg"]]
        assert min(abs(a - b) for a, b in zip(lons, lons[1:])) >= 8.0 - 1e-9


def _composites(folder, truth):
    """Three panoramas of the set on a cylinder-like grid of rays (the reference's frame), built
    from the truth alone: the empty scene, each pixel from the view whose centre is nearest (a
    seam with no blending), and every view averaged (blended everywhere)."""
    from datasets_synth.render import true_view

    ref = truth["reference"]
    yaws = [truth["images"][n]["yaw_deg"] for n in truth["order"]]
    lon = np.radians(np.linspace(min(yaws) - 10, max(yaws) + 10, 900))
    lat = np.radians(np.linspace(-12, 12, 220))
    LON, LAT = np.meshgrid(lon, lat)
    world = np.dstack([np.sin(LON) * np.cos(LAT), np.sin(LAT), np.cos(LON) * np.cos(LAT)])
    R_ref = np.asarray(truth["images"][ref]["R"])
    rays = world @ R_ref.T  # in the reference camera's frame
    empty = true_view(truth, rays, ref)
    h, w = LON.shape
    total, count = np.zeros((h, w, 3)), np.zeros((h, w))
    nearest, best = np.zeros((h, w, 3)), np.full((h, w), np.inf)
    W, H = truth["size"]
    for name in truth["order"]:
        t = truth["images"][name]
        c = world.reshape(-1, 3) @ np.asarray(t["R"]).T
        p = (c @ np.asarray(t["K"]).T)[:, :2] / np.maximum(c[:, 2:3], 1e-9)
        ok = ((c[:, 2] > 0) & (p[:, 0] >= 0) & (p[:, 0] <= W - 1) & (p[:, 1] >= 0) & (p[:, 1] <= H - 1)).reshape(h, w)
        shot = cv2.imread(str(folder / name))[..., ::-1].astype(np.float32) / t["gain"]
        mx, my = p[:, 0].reshape(h, w).astype(np.float32), p[:, 1].reshape(h, w).astype(np.float32)
        val = cv2.remap(shot, mx, my, cv2.INTER_LINEAR)
        total[ok] += val[ok]
        count[ok] += 1
        dist = np.hypot(mx - W / 2, my - H / 2)
        take = ok & (dist < best)
        nearest[take], best[take] = val[take], dist[take]
    mask = count > 0
    mean = total / np.maximum(count, 1)[..., None]
    return rays, mask, {k: np.clip(np.rint(v), 0, 255).astype(np.uint8) for k, v in
                        (("empty", empty), ("nearest", nearest), ("mean", mean))}


def test_the_people_measures_tell_a_seam_from_a_blend_and_an_empty_scene(tmp_path):
    """people_measures on panoramas made from the truth: the empty scene shows no one and no
    ghost; a seam without blending (each pixel from one view) shows people whole or cut, almost
    never half-blended; every view averaged half-blends most of them."""
    from datasets_synth.people import people_measures

    spec = PeopleSpec(rotating=RotatingSpec(views=5, step_deg=20.0, size=(480, 360), focal=450.0, seed=2), people=3,
                      step_deg=8.0, seed=1)
    truth = render_people(tmp_path, spec)
    rays, mask, panos = _composites(tmp_path, truth)
    got = {k: people_measures(tmp_path, truth, rays, truth["reference"], v, mask) for k, v in panos.items()}
    assert got["empty"]["instances"] >= 5 and got["empty"]["shown"] == 0, got["empty"]
    assert got["empty"]["ghost_ratio"] < 0.01, got["empty"]
    assert got["nearest"]["ghost_ratio"] < 0.03 and got["nearest"]["shown"] + got["nearest"]["cut"] >= 1, got["nearest"]
    assert got["mean"]["ghost_ratio"] > 0.5, got["mean"]


def test_default_seams_show_moving_people_whole_once_and_unblended(tmp_path, monkeypatch):
    """A turn where four figures walk between shots (a set on which seams from colour alone
    half-blend 4.7 % of the figures' pixels): stitched with the defaults, no figure is cut, none
    is shown twice, and under 1 % of the figures' pixels are half-blended — the residue of a
    registration a fraction of a pixel off at the figures' edges."""
    import stitcher.compositing.seams as seams
    from datasets_synth.metrics import panorama_rays
    from datasets_synth.people import people_measures
    from stitcher import stitch

    spec = PeopleSpec(rotating=RotatingSpec(views=5, step_deg=20.0, size=(480, 360), focal=450.0, seed=5), people=4,
                      step_deg=8.0, seed=3)
    truth = render_people(tmp_path, spec)
    files = [tmp_path / n for n in truth["order"]]

    def measured():
        pano = stitch(files)
        assert len(pano.alignment.members) == len(files)
        return people_measures(tmp_path, truth, panorama_rays(pano), pano.names[pano.alignment.reference],
                               pano.image, pano.mask)

    got = measured()
    assert got["instances"] >= 6 and got["cut"] == 0 and got["doubled"] == 0, got
    assert got["ghost_ratio"] < 0.01, got
    monkeypatch.setattr(seams, "whole_objects", lambda labels, *a, **k: labels)
    before = measured()
    assert before["ghost_ratio"] > 0.02, before


def test_remove_moving_shows_the_empty_scene_where_three_photos_cover(tmp_path):
    """Seven views 5° apart (three or more cover most places), four figures walking through:
    with remove_moving the panorama matches the empty scene there (the photos' median): at most
    half as many figures still shown as with the seams alone (those where fewer than three
    photos cover them), under 2 % of the figures' pixels half-blended, and the error against the
    empty scene there well under the seams'."""
    from datasets_synth.metrics import panorama_rays
    from datasets_synth.people import people_measures, views_covering
    from datasets_synth.render import true_view
    from stitcher import StitchConfig, stitch

    spec = PeopleSpec(rotating=RotatingSpec(views=7, step_deg=5.0, size=(360, 270), focal=340.0, seed=7), people=4,
                      step_deg=8.0, seed=0)
    truth = render_people(tmp_path, spec)
    files = [tmp_path / n for n in truth["order"]]
    got = {}
    for rm in (False, True):
        pano = stitch(files, StitchConfig(remove_moving=rm))
        rays = panorama_rays(pano)
        ref = pano.names[pano.alignment.reference]
        m = people_measures(tmp_path, truth, rays, ref, pano.image, pano.mask)
        empty = true_view(truth, rays, ref)
        # the error where three or more views cover (through the true cameras)
        judged = pano.mask & (views_covering(truth, rays, ref) >= 3)
        err = np.abs(pano.image[judged].astype(float) - empty[judged]).mean()
        got[rm] = (m, err)
    (seams, seams_err), (removed, removed_err) = got[False], got[True]
    assert seams["shown"] >= 3, seams
    # (a figure standing where fewer than three photos cover it stays: the seams decide there)
    assert removed["shown"] <= seams["shown"] // 2 and removed["ghost_ratio"] < 0.02, (removed, seams)
    assert removed_err < 0.6 * seams_err, (removed_err, seams_err)

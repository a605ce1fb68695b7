"""Gigapan grids (rows × columns of a long lens, files in capture order): the synthetic grid's
truth, the candidate search finding every neighbour pair at any size, and a 100-frame grid
registered to its ground truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from datasets_synth.gigapan import GigapanSpec, TiledWorld, grid_neighbours, render_gigapan
from stitcher import StitchConfig, stitch
from stitcher.registration import matching
from stitcher.registration.features import detect


def _h(truth, a, b):
    A, B = truth["images"][a], truth["images"][b]
    return np.array(B["K"]) @ np.array(B["R"]) @ np.array(A["R"]).T @ np.linalg.inv(np.array(A["K"]))


def test_the_grid_is_in_serpentine_order_and_its_truth_maps_neighbours_onto_each_other(tmp_path):
    truth = render_gigapan(tmp_path, GigapanSpec(rows=3, cols=4, seed=2))
    cells = {name: (im["row"], im["col"]) for name, im in truth["images"].items()}
    assert [cells[f"frame_{n:02d}.jpg"] for n in (1, 4, 5, 8, 9)] == [(0, 0), (0, 3), (1, 3), (1, 0), (2, 0)]
    assert json.loads((tmp_path / "truth.json").read_text())["reference"] == truth["reference"]
    w, h = truth["size"]
    for pair in grid_neighbours(truth):
        a, b = sorted(pair)
        ia, ib = (cv2.imread(str(tmp_path / n)).astype(np.float32) / truth["images"][n]["gain"] for n in (a, b))
        H = _h(truth, a, b)
        cover = cv2.warpPerspective(np.ones((h, w), np.float32), H, (w, h)) > 0.99
        assert cover.mean() > 0.05, (a, b)
        right = np.abs(cv2.warpPerspective(ia, H, (w, h)) - ib)[cover].mean()
        shifted = np.abs(cv2.warpPerspective(ia, np.array([[1, 0, 2.0], [0, 1, 0], [0, 0, 1]]) @ H, (w, h)) - ib)[cover].mean()
        assert right < 0.6 * shifted, (a, b, right, shifted)  # the truth, not 2 px beside it


def test_the_world_is_the_same_wherever_it_is_sampled():
    """Tiles are made on demand: sampling a region in pieces or whole, early or late, gives the
    same pixels, continuous across the tiles' edges."""
    world = TiledWorld(3000.0, seed=4, cache_tiles=2)
    lon, lat = np.meshgrid(np.linspace(-0.2, 0.1, 300), np.linspace(-0.05, 0.08, 120))
    whole = world.sample(lon, lat)
    parts = np.concatenate([world.sample(lon[:, :150], lat[:, :150]), world.sample(lon[:, 150:], lat[:, 150:])], 1)
    # the same world: OpenCV's bilinear remap places a sample to 1/32 pixel, so pieces cut at
    # other origins differ by that rounding only
    d = np.abs(whole - parts)
    assert d.mean() < 0.3 and d.max() < 8, (d.mean(), d.max())
    step = np.abs(np.diff(whole, axis=1)).mean(axis=(0, 2))
    edges = [int(c) for c in np.flatnonzero(np.diff(np.floor(lon[0] * 3000 / TiledWorld.TILE)))]
    assert step[edges].mean() < 3 * step.mean() + 5  # no seam at the tiles' edges


@pytest.fixture(scope="module")
def grid100(tmp_path_factory):
    from conftest import shared_render

    folder = shared_render(tmp_path_factory, "grid100", lambda d: render_gigapan(d, GigapanSpec(rows=10, cols=10, seed=0)))
    return folder, json.loads((folder / "truth.json").read_text())


@pytest.mark.slow
def test_the_candidate_search_finds_every_neighbour_pair_exact_or_approximate(grid100, monkeypatch):
    """Every pair of frames next to each other in a row or a column is among the candidates, from
    the exact search and from the approximate one (k-d trees) that larger sets use."""
    folder, truth = grid100
    names = sorted(truth["images"])
    feats = [detect(cv2.imread(str(folder / n), cv2.IMREAD_GRAYSCALE), k) for k, n in enumerate(names)]
    at = {n: k for k, n in enumerate(names)}
    side = {frozenset((at[a], at[b])) for a, b in map(sorted, grid_neighbours(truth))
            if truth["images"][a]["row"] == truth["images"][b]["row"] or truth["images"][a]["col"] == truth["images"][b]["col"]}
    k = StitchConfig().candidate_pairs
    exact = {frozenset(p) for p in matching.candidate_pairs(feats, k)}
    monkeypatch.setattr(matching, "EXACT_POOL", 0)
    approx = {frozenset(p) for p in matching.candidate_pairs(feats, k)}
    assert side <= exact, sorted(tuple(sorted(p)) for p in side - exact)
    assert side <= approx, sorted(tuple(sorted(p)) for p in side - approx)
    assert len(approx) <= k * len(names)  # pairs grow with the images, not their square


def _angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


@pytest.mark.slow
def test_a_100_frame_grid_registers_to_its_ground_truth(grid100):
    folder, truth = grid100
    files = sorted(folder.glob("*.jpg"))
    pano = stitch(files, StitchConfig(scale=0.25))  # geometry only
    al = pano.alignment
    assert len(al.members) == len(files), "every frame included"
    T = truth["images"]
    ref = al.reference
    errs = [_angle((np.asarray(al.transforms[b].R) @ np.asarray(al.transforms[ref].R).T)
                   @ (np.array(T[files[b].name]["R"]) @ np.array(T[files[ref].name]["R"]).T).T)
            for b in al.members if b != ref]
    assert np.median(errs) <= 0.02 and max(errs) < 0.1, (np.median(errs), max(errs))

"""Flat work against its truth: tile grids and hand-laid scans (datasets_synth.grids), in pixels
of where each tile truly lies relative to the reference tile (drift and scale count, one global
offset does not)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datasets_synth.grids import GridSpec, render_grid, tile_errors
from stitcher import StitchConfig, compose, from_report, report, stitch
from stitcher.registration.planar import matrix_of, parameters_of, solve_planar
from stitcher.types import Features, PairGeometry


def _errors(tmp_path, spec: GridSpec, model: str):
    truth = render_grid(tmp_path, spec)
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files, StitchConfig(model=model))
    rep = report(pano, None, files)
    maps = {Path(i["path"]).name: i["homography_to_reference"] for i in rep["images"] if i["included"]}
    return pano, rep, files, np.array(list(tile_errors(truth, list(maps), maps).values())), truth


def test_a_translation_grid_is_placed_to_a_fraction_of_a_pixel(tmp_path):
    """3 × 4 tiles, 15 % overlap, the stage up to 4 px off its grid, no grid given: model="auto"
    finds a flat mosaic that translations explain (the pairs' homographies imply no one focal
    length), and solves it over all 17 neighbour pairs at once."""
    pano, rep, files, e, _ = _errors(tmp_path, GridSpec(rows=3, cols=4, seed=1), "auto")
    assert len(e) == len(files) == 12
    assert np.median(e) <= 0.5 and e.max() <= 2.0, e
    assert pano.alignment.model == "translation" and "solved over all" in pano.alignment.note
    fits = rep["panoramas"][0]["model_fits_px"]  # the evidence the choice was made on, in the report
    assert fits["translation"] <= 1.25 * fits["homography"] + 0.1, fits
    # the report gives each tile's map in the model's own terms as well
    tile = next(i for i in rep["images"] if i["included"] and i["panorama"] == 0)
    assert set(tile["parameters"]) == {"x", "y"}


def test_low_range_16_bit_tiles_with_vignetting_register(tmp_path):
    """A 12-bit camera's data in a 16-bit container (peak 3000 of 65535), 25 % darker at the
    corners: detection works on a copy stretched to the data's own range (its top byte alone held
    11 grey levels and no features: "no two images share a verified overlap")."""
    spec = GridSpec(rows=3, cols=4, bits=16, peak=3000, vignetting=0.25, seed=2)
    pano, _, files, e, _ = _errors(tmp_path, spec, "translation")
    assert len(e) == 12 and np.median(e) <= 0.5 and e.max() <= 2.0, e
    assert pano.image.dtype == np.uint16 and pano.image.max() < 4096  # the output keeps the data's own values


def test_scans_laid_by_hand_do_not_drift_under_the_similarity_model(tmp_path):
    """4 × 5 scans, each turned up to 1° and scaled up to 1 %: model="auto" finds that
    translations do not explain them (1.5 px against 0.16) and similarities do; similarity maps
    solved together place every scan within the bounds, where homographies chained and refined
    across the grid drift (here several pixels, on a real poster 15 % in one corner)."""
    spec = GridSpec(rows=4, cols=5, tile=(320, 240), overlap=0.2, rotation_deg=1.0, scale=0.01, seed=3)
    pano, rep, files, e, _ = _errors(tmp_path, spec, "auto")
    assert len(e) == 20 and np.median(e) <= 0.5 and e.max() <= 2.0, e
    alignment, paths, config = from_report(rep)
    assert alignment.model == "similarity" and config.model == "auto"
    again = compose(paths, alignment, config)
    assert again.image.shape == pano.image.shape


def test_documents_from_above_are_translations_and_at_a_slant_homographies(tmp_path):
    """A 3 × 3 document from a copy stand moved parallel to the page: translations, each view
    within a fraction of a pixel of its truth; the same page photographed at a slant: no planar
    model explains it (affine maps miss the matches by pixels), so homographies."""
    from datasets_synth.documents import PlanarSpec, render_planar
    from datasets_synth.metrics import grid_distance

    for sub, spec, model in (("above", PlanarSpec(rows=3, views=3, slant=0.0, overlap=0.3, seed=12), "translation"),
                             ("slant", PlanarSpec(rows=3, views=3, overlap=0.35, seed=16), "homography")):
        truth = render_planar(tmp_path / sub, spec)
        assert truth["model"] == model
        files = sorted((tmp_path / sub).glob("*.png"))
        pano = stitch(files)
        a = pano.alignment
        assert a.model == model and len(a.members) == 9, a.note
        to_ref = np.linalg.inv(np.array(truth["images"][files[a.reference].name]["homography_to_reference"]))
        errs = [grid_distance(np.asarray(H), to_ref @ np.array(truth["images"][files[k].name]["homography_to_reference"]),
                              tuple(truth["size"])) for k, H in a.homographies.items()]
        assert np.median(errs) <= 0.5 and max(errs) <= 1.5, (model, errs)
        if model == "homography":
            assert a.fits["affine"] > 1.25 * a.fits["homography"] + 0.1, a.fits


def test_the_planar_rule_takes_the_fewest_parameters_that_explain_the_matches():
    from stitcher.registration.planar import planar_choice

    assert planar_choice({"homography": 0.2, "translation": 0.22, "similarity": 0.2, "affine": 0.2})[0] == "translation"
    assert planar_choice({"homography": 0.2, "translation": 1.5, "similarity": 0.21, "affine": 0.2})[0] == "similarity"
    assert planar_choice({"homography": 0.2, "translation": 3.0, "similarity": 2.0, "affine": 0.6})[0] is None
    assert planar_choice({"homography": 0.2})[0] is None  # the pairs' own affine maps missed: no global solve
    assert planar_choice({})[0] is None


def test_the_global_solve_recovers_exact_maps():
    """Correspondences generated by known affine maps (no noise, one gross outlier per pair):
    the solve recovers each map to 1e-3 (the outliers, down-weighted by Huber's loss, still pull a
    little), with the reference fixed, for each planar model."""
    rng = np.random.default_rng(0)
    for kind, P in (("translation", 2), ("similarity", 4), ("affine", 6)):
        truth = {0: np.eye(3)}
        for k in (1, 2, 3):
            theta = {"translation": rng.uniform(-50, 50, 2),
                     "similarity": np.r_[1 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(-50, 50, 2)],
                     "affine": np.r_[1 + rng.uniform(-0.02, 0.02, 4) * [1, 0.5, 0.5, 1], rng.uniform(-50, 50, 2)]}[kind]
            if kind == "affine":
                theta[[1, 2]] -= 1  # off-diagonal entries near 0
            truth[k] = matrix_of(kind, theta)
        feats, edges = {}, []
        pts = rng.uniform(0, 200, (60, 2))
        for k in truth:
            feats[k] = Features(k, np.zeros((0, 2)), np.zeros((0, 128), np.uint8), 1.0)
        kp = {k: [] for k in truth}
        for i, j in ((0, 1), (1, 2), (2, 3), (0, 3), (0, 2)):
            x = pts
            world = (truth[i] @ np.c_[x, np.ones(len(x))].T).T
            y = (np.linalg.inv(truth[j]) @ world.T).T[:, :2]
            y[0] += 40  # a gross outlier
            a0, b0 = sum(len(v) for v in kp[i]), sum(len(v) for v in kp[j])
            kp[i].append(x)
            kp[j].append(y)
            pairs = np.c_[a0 + np.arange(len(x)), b0 + np.arange(len(x))]
            edges.append(PairGeometry(i, j, np.eye(3), pairs, len(x), (len(x),), True))
        feats = {k: Features(k, np.concatenate(kp[k]), np.zeros((sum(map(len, kp[k])), 128), np.uint8), 1.0)
                 for k in truth}
        maps, rms = solve_planar(kind, 0, list(truth), edges, feats)
        for k in truth:
            assert np.abs(maps[k] - truth[k]).max() < 1e-3, (kind, k)
        assert set(parameters_of(kind, maps[1])) >= {"x", "y"}
    with pytest.raises(ValueError):
        solve_planar("perspective", 0, [0, 1], [], {})


def _grid_errors(tmp_path, spec: GridSpec, **settings):
    truth = render_grid(tmp_path, spec)
    files = sorted(tmp_path.glob("*.png"))  # tile_rRR_cCC: row by row, the acquisition order
    pano = stitch(files, StitchConfig(grid=(spec.rows, spec.cols), grid_overlap=spec.overlap, **settings))
    rep = report(pano, None, files)
    maps = {Path(i["path"]).name: i["homography_to_reference"] for i in rep["images"] if i["included"]}
    return pano, tile_errors(truth, list(maps), maps), files


def test_a_shift_is_found_by_phase_correlation_to_a_hundredth_of_a_pixel():
    """Two tiles of one blurred noise field, j's origin at (218.5, 2.25) in i; the expectation
    off by (−2.5, −2.25): the shift comes back within 0.05 px, its overlap correlating above 0.95."""
    import cv2

    from stitcher.registration.stage import correlate

    rng = np.random.default_rng(0)
    field = cv2.GaussianBlur(rng.random((400, 600)).astype(np.float32), (0, 0), 2)
    gi = field[:256, :256]
    gj = cv2.warpAffine(field, np.float32([[1, 0, 218.5], [0, 1, 2.25]]), (256, 256),
                        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    c = correlate(gi, gj, (216, 0), 8)
    assert abs(c.shift[0] - 218.5) < 0.05 and abs(c.shift[1] - 2.25) < 0.05 and c.ncc > 0.95, c


def test_a_16_bit_tissue_grid_registers_by_phase_correlation(tmp_path):
    """4 × 8 tiles of a nuclear stain (peak 4000 of 65535, 20 % vignetting, 12 % overlap): too
    few features to verify most neighbours (3 of 52 here), so phase correlation registers the
    rest; every tile in one mosaic (before: 5 in the main mosaic, 3 pieces)."""
    spec = GridSpec(rows=4, cols=8, content="tissue", bits=16, peak=4000, vignetting=0.2, overlap=0.12, seed=4)
    pano, err, files = _grid_errors(tmp_path, spec)
    e = np.array(list(err.values()))
    assert len(e) == 32 and np.median(e) <= 0.5 and e.max() <= 2.0, e
    assert pano.alignment.model == "translation"
    assert sum(1 for p in pano.pairs if p.verified and "phase correlation" in p.note) >= 30


def test_sparse_points_and_a_blank_tile_are_placed(tmp_path):
    """6 × 6 tiles of sparse point sources on a dark background, one tile blank (nothing to
    match): the others register by phase correlation, the blank one is placed at its stage
    position (the stage is up to 4 px off, so that is where its error comes from) and the note
    says so.  A few points per overlap strip hold a shift to a tenth of a pixel once the overlap's
    correlation is climbed to its own peak (from the phase surface's, it was half a pixel;
    ASHLAR 1.20 on an 8 × 8 set of this kind: 0.67 px median, 0.95 px worst)."""
    spec = GridSpec(rows=6, cols=6, content="points", bits=16, peak=4000, overlap=0.12, blank=((2, 3),), seed=5)
    pano, err, files = _grid_errors(tmp_path, spec)
    blank = "tile_r02_c03.png"
    placed = {k: v for k, v in err.items() if k != blank}
    e = np.array(list(placed.values()))
    assert len(err) == 36 and np.median(e) <= 0.2 and e.max() <= 0.5, e
    assert err[blank] <= 12.0, err[blank]
    assert "placed at their stage position" in pano.alignment.note and blank in pano.alignment.note


def test_ashlars_own_recipe(tmp_path):
    """ASHLAR's test recipe: 5 × 5 tiles of 100 px, 10 px overlap, blurred. Every tile placed;
    ASHLAR 1.20 places them to 0.64 px median, 1.79 px worst.  On strips 10 px thick the phase
    surface's best peak was a pixel off across the strip on a few pairs (0.88 / 1.65 px); the
    overlap's correlation, climbed to its own peak, is not."""
    spec = GridSpec(rows=5, cols=5, tile=(100, 100), overlap=0.1, blur=1.5, jitter=2.0, seed=6)
    _, err, _ = _grid_errors(tmp_path, spec)
    e = np.array(list(err.values()))
    assert len(e) == 25 and np.median(e) <= 0.5 and e.max() <= 1.2, e


def test_positions_files_are_read_fiji_and_csv(tmp_path):
    from stitcher.errors import InputError
    from stitcher.io.projects.positions import format_tile_configuration, read_positions

    fiji = tmp_path / "TileConfiguration.txt"
    fiji.write_text("# Define the number of dimensions we are working on\ndim = 2\n\n"
                    "# Define the image coordinates\nraw/a.tif; ; (0.0, 0.0)\nb.tif; ; (921.6, -3.5)\n")
    assert read_positions(fiji) == {"a.tif": (0.0, 0.0), "b.tif": (921.6, -3.5)}
    table = tmp_path / "stage.csv"
    table.write_text("file,x,y\na.tif,0,0\nb.tif,921.6,-3.5\n")
    assert read_positions(table) == read_positions(fiji)
    again = tmp_path / "again.txt"
    again.write_text(format_tile_configuration(read_positions(fiji)))
    assert read_positions(again) == read_positions(fiji)
    bad = tmp_path / "bad.txt"
    bad.write_text("dim = 2\na.tif; ; 0, 0\n")
    with pytest.raises(InputError, match="expected 'name; ; \\(x, y\\)'"):
        read_positions(bad)


def test_stage_positions_from_fiji_place_a_grid_and_are_written_back(tmp_path):
    """A stage's own positions (the nominal grid, as its log gives them) in a TileConfiguration
    for a 3 × 5 tissue grid with a blank tile: `stitcher stitch --positions` places every tile,
    and --positions-out writes where they were registered, in Fiji's format, within half a pixel
    of the truth."""
    from stitcher.cli import main
    from stitcher.io.projects.positions import format_tile_configuration, read_positions

    spec = GridSpec(rows=3, cols=5, content="tissue", bits=16, peak=4000, overlap=0.12, blank=((1, 2),), seed=7)
    tiles = tmp_path / "tiles"
    truth = render_grid(tiles, spec)
    w, h = spec.tile
    stage = {n: (c * w * (1 - spec.overlap), r * h * (1 - spec.overlap))
             for n, (r, c) in ((n, v["cell"]) for n, v in truth["images"].items())}
    (tmp_path / "TileConfiguration.txt").write_text(format_tile_configuration(stage))
    out = tmp_path / "registered.txt"
    assert main(["stitch", str(tiles), "-o", str(tmp_path / "m.tif"), "--positions",
                 str(tmp_path / "TileConfiguration.txt"), "--positions-out", str(out), "-q"]) == 0
    got = read_positions(out)
    assert len(got) == 15
    maps = {n: [[1, 0, x], [0, 1, y], [0, 0, 1]] for n, (x, y) in got.items()}
    err = tile_errors(truth, list(maps), maps)
    placed = [v for n, v in err.items() if n != "tile_r01_c02.png"]
    assert max(placed) <= 0.5 and err["tile_r01_c02.png"] <= 12.0, err


def test_positions_must_name_every_tile(tmp_path):
    from stitcher.errors import InputError

    render_grid(tmp_path, GridSpec(rows=1, cols=3, seed=8))
    files = sorted(tmp_path.glob("*.png"))
    with pytest.raises(InputError, match="no entry for .*tile_r00_c02.png"):
        stitch(files, positions={files[0].name: (0, 0), files[1].name: (218, 0)})


def test_the_flat_field_is_estimated_from_the_tiles(tmp_path):
    """32 tissue tiles darkened by 30 % towards their corners: the median over the tiles, fitted
    by a smooth surface, gives the profile within 8 % everywhere (relative; the background's own
    ±50 % swells, in 32 tiles, leave a few percent in the median), and the tiles divided by it
    lose their dark corners."""
    import cv2

    from stitcher.compositing.flatfield import apply_flatfield, estimate_flatfield

    spec = GridSpec(rows=4, cols=8, content="tissue", bits=16, peak=4000, vignetting=0.3, overlap=0.12, seed=9)
    render_grid(tmp_path, spec)
    tiles = [cv2.imread(str(f), cv2.IMREAD_UNCHANGED) for f in sorted(tmp_path.glob("*.png"))]
    profile = estimate_flatfield(tiles)
    w, h = spec.tile
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    true = 1 - spec.vignetting * r2
    true /= true.mean()
    assert np.abs(profile / true - 1).max() < 0.08, np.abs(profile / true - 1).max()
    flat = np.stack([apply_flatfield(t, profile).astype(np.float64) for t in tiles]).mean(axis=0)
    corner, centre = flat[:32, :32].mean(), flat[h // 2 - 16:h // 2 + 16, w // 2 - 16:w // 2 + 16].mean()
    assert abs(corner / centre - 1) < 0.05, corner / centre
    assert estimate_flatfield(tiles[:5]) is None  # too few tiles for a median to see past the content


def test_a_stage_grid_takes_the_flat_field_out_and_says_so(tmp_path):
    spec = GridSpec(rows=3, cols=4, content="tissue", bits=16, peak=4000, vignetting=0.3, overlap=0.12, seed=10)
    pano, err, _ = _grid_errors(tmp_path, spec, flatfield="auto")
    assert "flat field estimated from 12 tiles divided out (its corners at" in pano.alignment.note
    assert max(err.values()) <= 2.0
    pano, _, _ = _grid_errors(tmp_path, spec)  # none unless asked for
    assert "flat field" not in pano.alignment.note
    import cv2  # a profile given as an image file (e.g. one recorded on a blank slide)

    w, h = spec.tile
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    shade = 1 - spec.vignetting * ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    (tmp_path / "flat").mkdir()
    profile = tmp_path / "flat" / "profile.png"
    cv2.imwrite(str(profile), np.rint(shade * 60000).astype(np.uint16))
    pano, err, _ = _grid_errors(tmp_path, spec, flatfield=str(profile))
    assert "flat field from profile.png divided out (its corners at 70 % of its centre)" in pano.alignment.note
    assert max(err.values()) <= 2.0


def test_a_mosaic_is_written_as_a_pyramidal_ome_tiff(tmp_path, monkeypatch):
    """-o mosaic.ome.tif: an OME-TIFF (OME-XML naming the axes and channel) whose full resolution
    holds the same 16-bit pixels as a plain TIFF of the same stitch, and reduced levels as
    SubIFDs, each half the one before, down to 1024 pixels; an array written by write_image too."""
    import tifffile

    from stitcher.cli import main
    from stitcher.io import write_image

    spec = GridSpec(rows=4, cols=8, content="tissue", bits=16, peak=4000, overlap=0.12, seed=11)
    tiles = tmp_path / "tiles"
    render_grid(tiles, spec)
    for name in ("m.tif", "m.ome.tif"):
        assert main(["stitch", str(tiles), "-o", str(tmp_path / name), "--grid", "4x8", "--overlap", "0.12", "-q"]) == 0
    plain = tifffile.imread(tmp_path / "m.tif")
    with tifffile.TiffFile(tmp_path / "m.ome.tif") as t:
        assert t.is_ome and 'Name="gray"' in t.ome_metadata and 'DimensionOrder="XYCZT"' in t.ome_metadata
        levels = t.series[0].levels
        assert np.array_equal(levels[0].asarray(), plain) and levels[0].dtype == np.uint16
        assert [lv.shape for lv in levels[1:]] == [(-(-plain.shape[0] // 2), -(-plain.shape[1] // 2))]
    rgb = np.random.default_rng(0).integers(0, 255, (2100, 1500, 3), dtype=np.uint8)
    write_image(tmp_path / "a.ome.tif", rgb)
    with tifffile.TiffFile(tmp_path / "a.ome.tif") as t:
        assert t.is_ome and [lv.shape for lv in t.series[0].levels] == [(2100, 1500, 3), (1050, 750, 3), (525, 375, 3)]
        assert np.array_equal(t.series[0].levels[0].asarray(), rgb)
        small = [lv.asarray() for lv in t.series[0].levels[1:]]
    # a large mosaic's first reduced level is kept in a file beside the output: the same levels,
    # and nothing left behind
    from stitcher.io.sinks import strips

    monkeypatch.setattr(strips, "HALF_IN_MEMORY", 0)
    write_image(tmp_path / "b.ome.tif", rgb)
    with tifffile.TiffFile(tmp_path / "b.ome.tif") as t:
        assert all(np.array_equal(lv.asarray(), s) for lv, s in zip(t.series[0].levels[1:], small))
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_multichannel_tiles_register_on_one_channel_and_compose_on_all(tmp_path):
    """2 × 3 tiles of three stains as multi-page TIFFs (axes CYX): registered on channel 0
    (nuclei), every channel composed with the same maps, so each channel of the mosaic shows that
    stain where the truth puts it; -o NAME.ome.tif holds the channels as planes (CYX), with their
    names and the physical pixel size (µm, divided by --scale) in its OME-XML."""
    import tifffile

    from stitcher.cli import main

    spec = GridSpec(rows=2, cols=3, content="tissue", bits=16, peak=4000, channels=3, seed=4)
    truth = render_grid(tmp_path / "tiles", spec)
    files = sorted((tmp_path / "tiles").glob("*.tif"))
    pano = stitch(files, StitchConfig(grid=(2, 3), grid_overlap=0.15))
    assert pano.image.shape[2] == 3 and pano.image.dtype == np.uint16
    assert "registered on channel 0 (channel 0) of 3, composed on all 3" in pano.alignment.note
    rep = report(pano, None, files)
    maps = {Path(i["path"]).name: np.array(i["homography_to_reference"]) for i in rep["images"] if i["included"]}
    e = np.array(list(tile_errors(truth, list(maps), maps).values()))
    assert len(e) == 6 and e.max() <= 0.5, e
    # every channel of the mosaic, where a tile lies, is that tile's channel (up to the blend)
    cx, cy = pano.crop[:2] if pano.crop is not None else (0, 0)
    for f in files[:3]:
        tile = tifffile.imread(f).astype(np.float64)  # (3, h, w)
        # reference pixels → canvas pixels (offset, scale) → the cropped image's pixels
        x0, y0 = (int(round(v)) for v in (maps[f.name][:2, 2] - pano.offset) * pano.scale - (cx, cy))
        h, w = tile.shape[1:]
        for c in range(3):
            got = pano.image[y0 + 20:y0 + h - 20, x0 + 20:x0 + w - 20, c].astype(np.float64)
            want = tile[c, 20:h - 20, 20:w - 20]
            assert np.corrcoef(got.ravel(), want.ravel())[0, 1] > 0.97, (f.name, c)
    out = tmp_path / "m.ome.tif"
    assert main(["stitch", *map(str, files), "-o", str(out), "--grid", "2x3", "--overlap", "0.15",
                 "--register-channel", "1", "--pixel-size", "0.65", "--scale", "0.5", "-q"]) == 0
    with tifffile.TiffFile(out) as t:
        assert t.series[0].axes == "CYX" and t.series[0].shape[0] == 3
        assert t.ome_metadata.count("<Channel ") == 3 and 'PhysicalSizeX="1.3"' in t.ome_metadata
        assert len(t.series[0].levels) >= 1
    # the mosaic's own OME-XML gives the pixel size when it is stitched again (here: as a tile)
    from stitcher.io.read.stacks import pixel_size_of, stack_info

    assert pixel_size_of(out) == 1.3 and stack_info(out).channels == 3


def test_multichannel_inputs_are_refused_with_what_to_do(tmp_path):
    from stitcher.errors import InputError

    spec = GridSpec(rows=1, cols=2, content="tissue", bits=16, peak=4000, channels=2, seed=5)
    render_grid(tmp_path, spec)
    files = sorted(tmp_path.glob("*.tif"))
    with pytest.raises(InputError, match="the tiles hold 2 channels .channel 0, channel 1.; give 0 to 1"):
        stitch(files, StitchConfig(register_channel=2))
    with pytest.raises(InputError, match="2 channels can be written as TIFF"):
        stitch(files, output=tmp_path / "m.jpg")
    rgb = np.zeros((200, 300, 3), np.uint8)
    with pytest.raises(InputError, match="is not a multi-channel image"):
        stitch([files[0], rgb])
    with pytest.raises(InputError, match="channel 3 does not exist"):
        stitch([rgb, rgb], StitchConfig(register_channel=3))


def test_a_multichannel_mosaic_is_composed_again_from_its_report(tmp_path):
    """compose --from-report on multi-channel tiles: every channel again, the same pixels."""
    from stitcher.cli import main

    render_grid(tmp_path / "tiles", GridSpec(rows=1, cols=3, content="tissue", bits=16, peak=4000, channels=2, seed=6))
    files = sorted((tmp_path / "tiles").glob("*.tif"))
    pano = stitch(files, StitchConfig(grid=(1, 3), grid_overlap=0.15))
    alignment, paths, config = from_report(report(pano, None, files))
    again = compose(paths, alignment, config)
    assert again.image.shape == pano.image.shape and np.array_equal(again.image, pano.image)
    rep = tmp_path / "r.json"
    assert main(["stitch", *map(str, files), "-o", str(tmp_path / "a.tif"), "--grid", "1x3", "--overlap", "0.15",
                 "--report", str(rep), "-q"]) == 0
    assert main(["compose", "--from-report", str(rep), "-o", str(tmp_path / "b.tif"), "-q"]) == 0
    import tifffile

    assert np.array_equal(tifffile.imread(tmp_path / "a.tif"), tifffile.imread(tmp_path / "b.tif"))


def test_photos_register_on_one_colour_channel_and_compose_in_colour(tmp_path):
    from datasets_synth.render import RotatingSpec, render_rotating

    render_rotating(tmp_path, RotatingSpec(views=3, size=(480, 360), seed=3))
    files = sorted(p for p in tmp_path.glob("*.png"))
    pano = stitch(files, StitchConfig(register_channel=1))
    assert len(pano.alignment.members) == 3 and pano.image.ndim == 3 and pano.image.shape[2] == 3
    assert "registered on colour channel 1 (green)" in pano.alignment.note
    plain = stitch(files)  # registered on the luminance: the same geometry to a pixel
    assert all(abs(a - b) <= 2 for a, b in zip(pano.image.shape, plain.image.shape)), (pano.image.shape, plain.image.shape)


def test_keypoints_found_at_a_reduced_resolution_map_back_exactly(tmp_path):
    """1024 px tiles are detected at 0.6 MP (0.7565 of their side, resized to 775 px: 0.05 % more).
    Keypoints mapped back by the scale asked for, not the one the whole-pixel resize gave, put
    each tile 0.48 px short per 922 px step (a 30 × 30 grid: 14 px across); mapped back by each
    axis's own scale, the tiles lie within a tenth of a pixel."""
    from datasets_synth.grids import render_large_grid

    truth = render_large_grid(tmp_path, rows=2, cols=3, tile=1024, seed=1)
    files = sorted(tmp_path.glob("*.png"))
    for first, scale in ((0, 0.7565), (0.3, 0.5350)):  # one pass at 0.6 MP; the cascade's first pass (0.3 MP)
        pano = stitch(files, StitchConfig(grid=(2, 3), grid_overlap=0.1, first_megapix=first))
        assert abs(pano.features[0].work_scale - scale) < 1e-3
        rep = report(pano, None, files)
        maps = {Path(i["path"]).name: i["homography_to_reference"] for i in rep["images"] if i["included"]}
        e = np.array(list(tile_errors(truth, list(maps), maps).values()))
        assert len(e) == 6 and e.max() <= 0.1, (first, e)

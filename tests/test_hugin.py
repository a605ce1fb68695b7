"""Hugin projects (.pto) out and in, tested against Hugin's own tools (Debian's hugin-tools):
``pano_trafo`` for the geometry of every lens and panorama projection, ``nona`` renders against
stitcher's, ``autooptimiser`` on the exported control points, and projects made by Hugin's own
pipeline (pto_gen, cpfind, autooptimiser, pano_modify) rendered by ``stitcher compose --from-pto``.

Tests that run a Hugin tool skip, with the reason, where it is not installed (``.ci/run``
installs it)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import FOUR_VIEWS

from stitcher import StitchConfig, stitch
from stitcher.cli import main
from stitcher.errors import InputError
from stitcher.geometry.cameras import Camera, intrinsics
from stitcher.geometry.lenses import LENSES, LensCamera, lens_focal, matrix_to_ypr, ypr_to_matrix
from stitcher.io import read_image
from stitcher.io.projects.hugin import format_pto, parse_pto, read_pto
from stitcher.io.projects.hugin_export import _pt_lens, project_from_report
from stitcher.io.projects.hugin_import import layout_from_project
from stitcher.report import report


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"Hugin's {name} is not installed (Debian: apt-get install hugin-tools enblend; .ci/run does it)")
    return path


def _run(*cmd, cwd=None) -> str:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, cwd=cwd, timeout=600)
    assert r.returncode == 0, f"{cmd[0]} failed: {r.stderr[-2000:]}"
    return r.stdout


def _trafo(pto: Path, image: int, points: np.ndarray, reverse: bool = False) -> np.ndarray:
    """Hugin's pano_trafo: image pixels → panorama pixels (or back with ``reverse``)."""
    r = subprocess.run([_tool("pano_trafo"), *(["-r"] if reverse else []), str(pto), str(image)],
                       input="\n".join(f"{x:.6f} {y:.6f}" for x, y in points), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    return np.array([[float(v) for v in line.split()] for line in r.stdout.strip().splitlines()])


def _patch_shifts(a: np.ndarray, b: np.ndarray, valid: np.ndarray, size: int = 64) -> np.ndarray:
    """Displacements (N, 2) between two renders of one panorama, by phase correlation of textured
    patches both cover (where the features are, to a hundredth of a pixel)."""
    def grey(x):
        x = x[..., :3] if x.ndim == 3 else x
        return (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) if x.ndim == 3 else x).astype(np.float32)

    ga, gb = grey(a), grey(b)
    h, w = ga.shape
    out = []
    for y in range(0, h - size, size // 2):
        for x in range(0, w - size, size // 2):
            if not valid[y:y + size, x:x + size].all():
                continue
            pa, pb = ga[y:y + size, x:x + size], gb[y:y + size, x:x + size]
            if pa.std() < 8 or pb.std() < 8:
                continue
            (dx, dy), response = cv2.phaseCorrelate(pa, pb)
            if response > 0.3:
                out.append((dx, dy))
    return np.array(out)


# --------------------------------------------------------------------------------------------
# The lens model against Hugin's geometry
# --------------------------------------------------------------------------------------------
def _one_image_pto(path: Path, lens: int, values: dict, pano: str = "p f2 w3600 h1800 v360") -> Path:
    i = " ".join(f"{k}{v}" for k, v in values.items())
    path.write_text(f'{pano} n"TIFF_m"\nm i0\ni f{lens} {i} g0 t0 n"x.jpg"\n')
    return path


@pytest.mark.parametrize("lens", sorted(LENSES))
def test_every_lens_maps_as_pano_trafo_does(lens, tmp_path):
    """LensCamera (what a project's images become) against Hugin's pano_trafo, both ways, with
    random rotations, fields of view, a, b, c distortion and d, e shifts."""
    rng = np.random.default_rng(lens)
    for trial in range(3):
        w, h = int(rng.integers(300, 900)), int(rng.integers(300, 900))
        hfov = float(rng.uniform(40, 100) if lens == 0 else rng.uniform(60, 120) if lens == 8 else rng.uniform(90, 170))
        ypr = rng.uniform([-80, -50, -40], [80, 50, 40])
        abc = rng.uniform([-0.01, -0.03, -0.02], [0.01, 0.03, 0.02])
        de = rng.uniform(-20, 20, 2)
        values = dict(w=w, h=h, v=hfov, y=ypr[0], p=ypr[1], r=ypr[2], a=abc[0], b=abc[1], c=abc[2], d=de[0], e=de[1])
        pto = _one_image_pto(tmp_path / f"{trial}.pto", lens, values)
        cam = LensCamera(ypr_to_matrix(*ypr), (w, h), lens, lens_focal(lens, w, hfov), abc, de)
        pts = rng.uniform(0.05, 0.95, (40, 2)) * [w - 1, h - 1]
        hugin = _trafo(pto, 0, pts)
        X = cam.to_world(pts)
        lon, lat = np.arctan2(X[:, 0], X[:, 2]), np.arctan2(X[:, 1], np.hypot(X[:, 0], X[:, 2]))
        ours = np.c_[1799.5 + np.degrees(lon) * 10, 899.5 + np.degrees(lat) * 10]
        shown = ~(hugin == -1).all(axis=1)  # pano_trafo's "no direction" (an orthographic lens's corners)
        assert shown.sum() > 30 and np.array_equal(np.isfinite(ours).all(axis=1), shown), LENSES[lens][0]
        assert np.abs(ours - hugin)[shown].max() < 0.005, f"{LENSES[lens][0]}: image → panorama"
        lon, lat = np.radians((hugin[shown, 0] - 1799.5) / 10), np.radians((hugin[shown, 1] - 899.5) / 10)
        back = cam.from_world(np.c_[np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)])
        assert np.abs(back - pts[shown]).max() < 0.005, f"{LENSES[lens][0]}: panorama → image"


def test_yaw_pitch_roll_round_trip():
    rng = np.random.default_rng(0)
    for ypr in rng.uniform([-179, -89, -179], [179, 89, 179], (50, 3)):
        assert np.allclose(matrix_to_ypr(ypr_to_matrix(*ypr)), ypr, atol=1e-9)


@pytest.mark.parametrize("k", [(-0.12, 0.0, 0.0), (0.08, 0.0, 0.0), (-0.2, 0.05, 0.0), (-0.15, 0.03, -0.01)])
def test_distortion_becomes_hugins_a_b_c(k):
    """Our radial distortion (k1, k2, k3 of focal-normalised points) written as PanoTools' a, b, c
    and ideal focal length: a k1 alone exactly (b), k2 and k3 refitted within a tenth of a pixel
    out to the image's corners (LensCamera is PanoTools' model, checked against pano_trafo)."""
    w, h, f = 1200, 800, 1000.0
    ours = Camera(intrinsics(f, (h, w)), ypr_to_matrix(10, -5, 3), k)
    fpt, abc = _pt_lens(f, k, (w, h))
    pt = LensCamera(ours.R, (w, h), 0, fpt, abc)
    if not k[1] and not k[2]:
        assert abc[0] == 0 and abc[2] == 0
    pts = np.random.default_rng(1).uniform(0, 1, (500, 2)) * [w - 1, h - 1]
    err = np.abs(pt.from_world(ours.to_world(pts)) - pts).max()
    assert err < (1e-6 if not k[1] and not k[2] else 0.1), err


# --------------------------------------------------------------------------------------------
# The file
# --------------------------------------------------------------------------------------------
HUGIN_TEXT = """# hugin project file
#hugin_ptoversion 2
p f1 w3000 h900 v200  k0 E0.5 R0 S10,2990,20,880 n"TIFF_m c:LZW r:CROP"
m i0

#-hugin  cropFactor=1
i w600 h400 f0 v50.5 Ra0 Rb0 Rc0 Rd0 Re0 Eev0.5 Er1 Eb1 r0 p0 y0 TrX0 TrY0 TrZ0 Tpy0 Tpp0 j0 a0 b-0.01 c0 d2 e-3 g0 t0 Va1 Vb0 Vc0 Vd0 Vx0 Vy0  Vm5 n"a b.jpg"
#-hugin  cropFactor=1
i w600 h400 f0 v=0 Ra=0 Rb=0 Rc=0 Rd=0 Re=0 Eev1.5 Er1.1 Eb0.9 r1 p-2 y30 TrX0 TrY0 TrZ0 Tpy0 Tpp0 j0 a=0 b=0 c=0 d=0 e=0 g=0 t=0 Va=0 Vb=0 Vc=0 Vd=0 Vx=0 Vy=0  Vm5 n"c.jpg"

v y1
v p1
v

c n0 N1 x100.5 y200 X30 Y201.25 t0
k i1 t0 p"1 2 3 4 5 6"
#hugin_optimizeReferenceImage 0
"""


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_a_projects_exposure_and_vignetting_are_applied_in_linear_light(dtype, gamma):
    """The correction of a project image equals decoding with the response, multiplying by the
    gains, dividing by the vignetting and encoding again (within a unit of rounding)."""
    from stitcher.io.projects.hugin_import import _corrected

    white = {np.uint8: 255.0, np.uint16: 65535.0, np.float32: 1.0}[dtype]
    rng = np.random.default_rng(1)
    a = (rng.random((60, 80, 3)) * white).astype(dtype)
    gains, vig = (1.1, 0.9, 1.3), (-0.2, 0.05, -0.01, 3.0, -2.0)
    ys, xs = np.mgrid[0:60, 0:80].astype(np.float64)
    r2 = ((xs - (39.5 + 3.0)) ** 2 + (ys - (29.5 - 2.0)) ** 2) / (40.0 ** 2 + 30.0 ** 2)
    v = 1 + r2 * (-0.2 + r2 * (0.05 + r2 * -0.01))
    want = np.clip((a / white) ** gamma * np.array(gains) / v[..., None], 0, 1) ** (1 / gamma) * white
    got = _corrected(a, gains, gamma, vig)
    assert got.dtype == a.dtype and got.shape == a.shape
    assert np.abs(got - want).max() <= (0.51 if dtype != np.float32 else 1e-4)


def test_a_project_is_read_with_its_links_and_written_again():
    p = parse_pto(HUGIN_TEXT)
    assert (p.panorama.projection, p.panorama.width, p.panorama.height, p.panorama.hfov) == (1, 3000, 900, 200.0)
    assert p.panorama.crop == (10, 2990, 20, 880) and p.panorama.exposure == 0.5
    a, b = p.images
    assert a.path == "a b.jpg" and (a.width, a.height) == (600, 400) and a["v"] == 50.5 and a["d"] == 2
    assert b["v"] == 50.5 and b["b"] == -0.01 and b["e"] == -3 and b.links["v"] == 0, "linked to image 0's lens"
    assert (b["y"], b["p"], b["r"], b["Eev"], b["Er"]) == (30, -2, 1, 1.5, 1.1)
    assert p.control_points[0].x == 100.5 and p.control_points[0].Y == 201.25
    assert p.optimise == (("y", 1), ("p", 1)) and len(p.masks) == 1
    again = parse_pto(format_pto(p))
    assert again.panorama == p.panorama and again.control_points == p.control_points
    assert [dict(im.values) for im in again.images] == [dict(im.values) for im in p.images]
    assert [dict(im.links) for im in again.images] == [dict(im.links) for im in p.images]


@pytest.mark.parametrize("text, match", [
    ("i w10 h10 n\"a.jpg\"\n", "no p line"),
    ("p f2 w100 h50 v360\n", "lists no images"),
    ("p f2 w100 h50 v360\ni w10 h10 v=3 n\"a.jpg\"\n", "links to an image the project does not have"),
    ("p f2 w100 h50 v360\ni h10 n\"a.jpg\"\n", "gives no size w"),
    ("p f2 w100 h50 vabc\ni w10 h10 n\"a.jpg\"\n", "line 1: 'abc' is not a number"),
    ("p f2 w100 h50 v360\nq what\n", "line 2: a line of kind 'q'"),
    ("p f2 w100 h50 v360\ni w10 h10 y1e400 n\"a.jpg\"\n", "line 2: '1e400' is not a finite number"),
])
def test_a_damaged_project_is_a_clear_error(text, match):
    with pytest.raises(InputError, match=match):
        parse_pto(text, "broken.pto")


@pytest.mark.parametrize("old, new, match", [
    ("p f2", "p f5", "Mercator"), ("f0 v", "f4 v", "equirectangular image"), ("TrX0", "TrX0.2", "TrX"),
    ("j0 a0", "j=1 a0", "stacks"), ("g0 t0", "g0.5 t0", "shear"), ("R0", "R1", "HDR"),
    ("w800 h400", "w0 h0", "canvas is 0x0"), ("v360 E0", "v-5 E0", "-5° across"), ("p f2", "p f4", "under 360°"),
    ("j0 a0", "j0 Er0 a0", "white balance"),
])
def test_what_stitcher_does_not_render_is_refused_by_name(tmp_path, old, new, match):
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((40, 60, 3), np.uint8))
    text = ("p f2 w800 h400 v360 E0 R0 n\"TIFF\"\n"
            "i w60 h40 f0 v50 y0 p0 r0 TrX0 TrY0 TrZ0 j0 a0 b0 c0 d0 e0 g0 t0 n\"a.jpg\"\n"
            "i w60 h40 f0 v50 y20 p0 r0 TrX0 TrY0 TrZ0 j0 a0 b0 c0 d0 e0 g0 t0 n\"a.jpg\"\n")
    text = text.replace(old, new, 1)
    with pytest.raises(InputError, match=match):
        layout_from_project(parse_pto(text), tmp_path)


def test_masks_are_read_as_regions_and_a_missing_image_is_named(tmp_path):
    """A k line's polygon becomes its image's remove (t0) or keep (t1) region, pixel centres
    inside it; t4 spreads over the images of the lens."""
    cv2.imwrite(str(tmp_path / "a.jpg"), np.zeros((40, 60, 3), np.uint8))
    text = ("p f2 w800 h400 v360 E0 R0 n\"TIFF\"\ni w60 h40 f0 v50 y0 p0 r0 n\"a.jpg\"\n"
            "i w60 h40 f0 v=0 y20 p0 r0 n\"a.jpg\"\nk i0 t0 p\"10 5 30 5 30 25 10 25\"\n"
            "k i1 t1 p\"0 0 59 0 59 9 0 9\"\n")
    layout = layout_from_project(parse_pto(text), tmp_path)
    box = np.zeros((40, 60), bool)
    box[5:26, 10:31] = True
    assert np.array_equal(layout.remove[0], box) and set(layout.remove) == {0}
    assert layout.keep[1][:10].all() and not layout.keep[1][10:].any()
    lens = layout_from_project(parse_pto(text.replace("k i0 t0", "k i0 t4")), tmp_path)
    assert set(lens.remove) == {0, 1} and np.array_equal(lens.remove[1], box)
    with pytest.raises(InputError, match="t9"):
        layout_from_project(parse_pto(text.replace("k i0 t0", "k i0 t9")), tmp_path)
    with pytest.raises(InputError, match="gone.jpg"):
        layout_from_project(parse_pto(text.replace('n"a.jpg"\nk', 'n"gone.jpg"\nk')), tmp_path)


def test_a_homography_mosaic_is_not_exported(tmp_path, rendered):
    _, files, _ = rendered(**FOUR_VIEWS)
    pano = stitch(files, StitchConfig(model="homography"))
    with pytest.raises(InputError, match="aligned by homographies.*--model rotation"):
        project_from_report(report(pano, None, files))


# --------------------------------------------------------------------------------------------
# Export: a stitch as a project, against Hugin
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exported(rendered, tmp_path_factory):
    """The four rendered views stitched by the CLI with --pto, for each projection."""
    _, files, _ = rendered(**FOUR_VIEWS)
    d = tmp_path_factory.mktemp("export")
    out = {}
    for projection in ("cylindrical", "spherical", "stereographic", "plane"):
        pano_path, pto, rep = d / f"{projection}.png", d / f"{projection}.pto", d / f"{projection}.json"
        assert main(["stitch", *map(str, files), "-o", str(pano_path), "--report", str(rep), "--pto", str(pto),
                     "--projection", projection, "--no-crop", "-q"]) == 0
        out[projection] = (pano_path, pto, json.loads(rep.read_text()))
    return files, out


@pytest.mark.parametrize("projection", ["cylindrical", "spherical", "stereographic", "plane"])
def test_the_exported_project_maps_every_pixel_where_stitcher_put_it(exported, projection):
    """pano_trafo on the exported project puts the images' pixels where stitcher's panorama has
    them (the project's canvas is stitcher's, cropped to it)."""
    from stitcher import compose
    from stitcher.report import from_report

    files, out = exported
    pano_path, pto, rep = out[projection]
    project = read_pto(pto)
    alignment, paths, cfg = from_report(rep)
    again = compose(paths, alignment, cfg)  # the report's panorama, for its project()
    left, top = (project.panorama.crop or (0, 0, 0, 0))[0], (project.panorama.crop or (0, 0, 0, 0))[2]
    for n, k in enumerate(alignment.members):
        pts = np.random.default_rng(k).uniform(0, 1, (60, 2)) * [639, 479]
        hugin = _trafo(pto, n, pts) - [left, top]
        assert np.abs(hugin - again.project(k, pts)).max() < 0.01, f"image {k}"


@pytest.mark.slow
@pytest.mark.parametrize("projection", ["cylindrical", "plane"])
def test_nona_renders_the_exported_project_on_stitchers_panorama(exported, projection, tmp_path):
    """Hugin's nona renders the exported project: its features lie within a pixel of stitcher's
    panorama (median a few hundredths), and its colours agree (the gains as exposure and white
    balance with a linear response)."""
    _, out = exported
    pano_path, pto, _ = out[projection]
    _run(_tool("nona"), "-m", "TIFF", "-o", tmp_path / "nona", pto)
    theirs = read_image(tmp_path / "nona.tif").pixels
    ours = read_image(pano_path).pixels
    assert theirs.shape[:2] == ours.shape[:2]
    valid = (theirs[..., 3] > 0) & (ours.max(axis=2) > 0)
    s = np.hypot(*_patch_shifts(ours, theirs, valid).T)
    assert len(s) > 30 and np.median(s) < 0.1 and s.max() < 1.0, (len(s), np.median(s), s.max())
    diff = np.abs(ours[valid].astype(float) - theirs[..., :3][valid]).mean(axis=0)
    assert diff.max() < 4.0, diff


def test_images_hugin_cannot_read_are_exported_as_tiff_copies(rendered, tmp_path):
    """A stitch of HEICs, a DNG and a JPEG turned by its EXIF orientation: the project names TIFF
    copies of what stitcher read (Hugin reads no HEIC or raw, and turns no pixels by EXIF), and
    nona renders it onto stitcher's panorama."""
    from datasets_synth.formats import exif_block, write_dng, write_heic

    _, files, truth = rendered(**FOUR_VIEWS)
    views = [cv2.imread(str(f))[..., ::-1].copy() for f in files]
    h, w = views[0].shape[:2]
    f = truth["images"][files[0].name]["focal"]
    inputs = [write_heic(tmp_path / "IMG_0001.HEIC", views[0], exif=exif_block(f, w, h)),
              write_heic(tmp_path / "IMG_0002.HEIC", views[1], exif=exif_block(f, w, h)),
              write_dng(tmp_path / "IMG_0001.DNG", views[2], focal_px=f)]
    turned = tmp_path / "turned.jpg"  # stored a quarter turn anticlockwise; its tag turns it back
    from PIL import Image as PILImage

    PILImage.fromarray(np.ascontiguousarray(np.rot90(views[3], 1))).save(
        turned, quality=95, exif=exif_block(f, w, h, orientation=6))
    inputs.append(turned)
    pano, pto = tmp_path / "pano.png", tmp_path / "out" / "set.pto"
    pto.parent.mkdir()
    assert main(["stitch", *map(str, inputs), "-o", str(pano), "--pto", str(pto), "--no-crop", "-q"]) == 0
    project = read_pto(pto)
    names = sorted(Path(im.path).name for im in project.images)
    assert names == ["IMG_0001.tif", "IMG_0001_2.tif", "IMG_0002.tif", "turned.tif"], names
    for im in project.images:
        copy = read_image(pto.parent / im.path).pixels
        assert copy.shape[:2] == (im.height, im.width) == (h, w)
    _run(_tool("nona"), "-m", "TIFF", "-o", tmp_path / "nona", pto, cwd=pto.parent)
    theirs = read_image(tmp_path / "nona.tif").pixels
    ours = read_image(pano).pixels
    ours8 = (ours // 257).astype(np.uint8) if ours.dtype == np.uint16 else ours
    theirs8 = (theirs // 257).astype(np.uint8) if theirs.dtype == np.uint16 else theirs
    valid = (theirs[..., 3] > 0) & (ours8.max(axis=2) > 0)
    s = np.hypot(*_patch_shifts(ours8, theirs8, valid).T)
    assert len(s) > 30 and np.median(s) < 0.1 and s.max() < 1.0, (len(s), np.median(s), s.max())


@pytest.mark.slow
def test_autooptimiser_keeps_the_exported_alignment(exported, tmp_path):
    """Hugin's optimiser, given the exported control points and variables, finds the alignment
    already there: its RMS is a small fraction of a pixel and no pixel moves by one."""
    _, out = exported
    _, pto, _ = out["cylindrical"]
    opt = tmp_path / "opt.pto"
    said = _run(_tool("autooptimiser"), "-n", "-o", opt, pto)
    rms = [float(line.split()[-2]) for line in said.splitlines() if "iteration(s):" in line]
    assert rms and rms[-1] < 0.3, said[-500:]
    stats = _run(_tool("checkpto"), opt)
    mean = float(next(line for line in stats.splitlines() if "Mean error" in line).split(":")[1])
    assert mean < 0.3, stats
    pts = np.random.default_rng(0).uniform(0, 1, (50, 2)) * [639, 479]
    for n in range(len(read_pto(pto).images)):
        assert np.abs(_trafo(opt, n, pts) - _trafo(pto, n, pts)).max() < 1.0


def test_export_from_a_report_is_the_stitchs_project(exported, tmp_path, capsys):
    _, out = exported
    _, pto, rep = out["spherical"]
    (tmp_path / "r.json").write_text(json.dumps(rep))
    assert main(["export", "--from-report", str(tmp_path / "r.json"), "-o", str(tmp_path / "again.pto")]) == 0
    assert "control points" in capsys.readouterr().out
    a, b = read_pto(pto), read_pto(tmp_path / "again.pto")
    assert a.panorama == b.panorama and a.control_points == b.control_points
    assert [dict(i.values) for i in a.images] == [dict(i.values) for i in b.images]
    assert len(a.control_points) >= 8 * 3, "control points of every verified pair"
    with pytest.raises(SystemExit):
        main(["export", "--from-report", str(tmp_path / "r.json")])
    assert main(["export", "--from-report", str(tmp_path / "r.json"), "-o", str(tmp_path / "x.txt")]) == 1
    cut = dict(rep, images=rep["images"][:2])  # a damaged report: its panorama names images it does not list
    (tmp_path / "cut.json").write_text(json.dumps(cut))
    capsys.readouterr()
    assert main(["export", "--from-report", str(tmp_path / "cut.json"), "-o", str(tmp_path / "cut.pto")]) == 1
    assert "refers to image 2, but it lists 2 images" in capsys.readouterr().err
    assert not (tmp_path / "cut.pto").exists()


def test_a_project_renders_as_the_stitch_it_came_from(exported, tmp_path):
    """compose --from-pto of an exported project gives stitcher's panorama again: the same
    canvas, every feature in place, the same colours (the exposure read back exactly)."""
    _, out = exported
    pano_path, pto, _ = out["cylindrical"]
    again = tmp_path / "again.png"
    assert main(["compose", "--from-pto", str(pto), "-o", str(again), "-q"]) == 0
    a, b = read_image(pano_path).pixels, read_image(again).pixels
    assert a.shape == b.shape
    valid = (a.max(axis=2) > 0) & (b.max(axis=2) > 0)
    s = np.hypot(*_patch_shifts(a, b, valid).T)
    assert np.median(s) < 0.05 and s.max() < 0.3
    assert np.abs(a[valid].astype(float) - b[valid]).mean() < 2.0


# --------------------------------------------------------------------------------------------
# Import: projects made by Hugin, rendered by stitcher against nona
# --------------------------------------------------------------------------------------------
def _hugin_pipeline(folder: Path, images: list[Path]) -> Path:
    """Hugin's own scripted pipeline: pto_gen, cpfind, cpclean, autooptimiser, pano_modify."""
    gen, cp, clean, opt, mod = (folder / f"{n}.pto" for n in ("gen", "cp", "clean", "opt", "project"))
    _run(_tool("pto_gen"), "-o", gen, *images)
    _run(_tool("cpfind"), "--multirow", "-o", cp, gen)
    _run(_tool("cpclean"), "-o", clean, cp)
    _run(_tool("autooptimiser"), "-a", "-m", "-l", "-s", "-o", opt, clean)
    _run(_tool("pano_modify"), "--canvas=AUTO", "--crop=AUTO", "-o", mod, opt)
    return mod


def _compare_with_nona(project: Path, tmp_path: Path) -> tuple[np.ndarray, float]:
    """Each image of a project remapped by nona and by stitcher onto the project's canvas: the
    displacements of their textured patches (N,) and the largest difference of an image's mean
    brightness between the two (8-bit levels).  Image by image, so that where the two put a
    seam does not matter; the full render with seams and blending is checked as well (it runs)."""
    from dataclasses import replace

    from stitcher import compose

    ours = tmp_path / "ours.tif"
    assert main(["compose", "--from-pto", str(project), "-o", str(ours), "-q"]) == 0
    layers = project.parent / "layers.pto"  # beside the project: its image paths are relative to it
    layers.write_text(re.sub(r'^(p .*)n"[^"]*"', r'\1n"TIFF_m"', project.read_text(), flags=re.M))
    _run(_tool("nona"), "-m", "TIFF_m", "-o", tmp_path / "layer", layers, cwd=project.parent)
    layout = layout_from_project(read_pto(project), project.parent)
    cfg = StitchConfig(exposure="none", seams="none", blend="none", crop=False)
    shifts, brightness = [], 0.0
    for k in layout.alignment.members:
        one = replace(layout.alignment, reference=k, members=(k,), transforms={k: layout.alignment.transforms[k]})
        a = compose(list(layout.images), one, cfg, layout=(layout.projection, layout.canvas))
        b = read_image(tmp_path / f"layer{k:04d}.tif").pixels
        img = a.image if a.image.ndim == 3 else np.dstack([a.image] * 3)
        assert img.shape[:2] == b.shape[:2], (img.shape, b.shape)
        valid = cv2.erode(((b[..., 3] > 0) & a.mask).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        shifts.extend(np.hypot(*_patch_shifts(img, b, valid).T))
        brightness = max(brightness, float(np.abs(img[valid].astype(float).mean(0) - b[..., :3][valid].mean(0)).max()))
    return np.array(shifts), brightness


#: How close (8-bit levels) stitcher's approximation of the EMoR mean curve (a power,
#: ``EMOR_GAMMA``) brings an image to nona's at exposures up to ±0.5 EV apart: measured 1.5 on
#: goldengate (``python -m benchmarks hugin --part response``), 5.3 with the former γ 2.2.
EMOR_LEVELS = 3.0


def _photometry(project: Path, name: str, *, linear: bool, exposures=None) -> Path:
    """A copy of a project beside it (its image paths are relative) with the response made linear
    (``Rt1``) or Hugin's EMoR mean curve (``Rt0``, Ra–Re 0), and optionally other exposures
    (Eev per image); everything else as Hugin fitted it."""
    lines, k = [], 0
    for line in project.read_text().splitlines():
        if line.startswith("i "):
            line = "i Rt1 " + line[2:] if linear else "i Rt0 " + re.sub(r" R([a-e])[-+0-9.e]+", r" R\g<1>0", line[2:])
            if exposures is not None:
                line = re.sub(r" Eev[-+0-9.e]+", f" Eev{exposures[k]}", line)
            k += 1
        lines.append(line)
    out = project.parent / f"{name}.pto"
    out.write_text("\n".join(lines) + "\n")
    return out


def _brightness_as_nona(project: Path, tmp_path: Path, exposures) -> tuple[float, float]:
    """The largest difference of an image's mean brightness from nona's (8-bit levels) with the
    project's photometry as Hugin fitted it but a linear response, where stitcher's correction is
    exact, and with the EMoR mean curve and the given exposures, which stitcher approximates by a
    power (:data:`stitcher.io.projects.hugin_import.EMOR_GAMMA`).  Hugin's own fit of the response moves from run to
    run and machine to machine (cpfind's threads give other control points), so it is pinned here."""
    found = []
    for name, linear, ev in (("linear", True, None), ("emor", False, exposures)):
        (tmp_path / name).mkdir()
        found.append(_compare_with_nona(_photometry(project, name, linear=linear, exposures=ev), tmp_path / name)[1])
    return found[0], found[1]


@pytest.mark.slow
def test_a_project_made_by_hugins_pipeline_renders_as_nona_renders_it(rendered, tmp_path):
    """pto_gen → cpfind → autooptimiser (geometry, photometry, levelling) → pano_modify: stitcher
    puts every image of that project where nona does (patches' shifts a few hundredths of a
    pixel), as bright as nona (its exposure, white balance and vignetting; the response pinned), and
    renders the whole of it."""
    _, files, _ = rendered(**FOUR_VIEWS)
    work = tmp_path / "hugin"
    work.mkdir()
    for f in files:
        shutil.copy(f, work / f.name)
    project = _hugin_pipeline(work, sorted(work.glob("*.png")))
    shifts, _ = _compare_with_nona(project, tmp_path)
    assert len(shifts) > 300 and np.median(shifts) < 0.1 and shifts.max() < 0.5, (np.median(shifts), shifts.max())
    linear, emor = _brightness_as_nona(project, tmp_path, exposures=(0.4, -0.3, 0.2, -0.5))
    assert linear < 0.5, f"a linear response is exact: {linear:.2f} levels"
    assert emor < EMOR_LEVELS, f"the EMoR curve, approximated: {emor:.2f} levels at exposures ±0.5 EV"


@pytest.mark.slow
def test_a_hugin_project_of_real_photos(real_data, tmp_path):
    """The same on Adobe's goldengate set (six real photos), with the lens distortion, vignetting
    and exposures Hugin's optimiser fitted."""
    src = real_data / "adobe_goldengate"
    work = tmp_path / "hugin"
    work.mkdir()
    for f in sorted(src.glob("*.png")):
        shutil.copy(f, work / f.name)
    project = _hugin_pipeline(work, sorted(work.glob("*.png")))
    assert any(abs(float(im["b"])) > 0 for im in read_pto(project).images), "Hugin fitted a distortion"
    shifts, _ = _compare_with_nona(project, tmp_path)
    assert len(shifts) > 300 and np.median(shifts) < 0.1 and shifts.max() < 1.0, (np.median(shifts), shifts.max())
    linear, emor = _brightness_as_nona(project, tmp_path, exposures=(0.4, -0.3, 0.2, -0.5, 0.3, 0.0))
    assert linear < 0.5, f"a linear response is exact: {linear:.2f} levels"
    assert emor < EMOR_LEVELS, f"the EMoR curve, approximated: {emor:.2f} levels at exposures ±0.5 EV"


@pytest.mark.slow
def test_fisheye_images_render_as_nona_renders_them(tmp_path):
    """Three full-frame fisheye views (150°) of a synthetic world, made by nona itself, in a
    project stitched to an equirectangular panorama: stitcher's render lies on nona's."""
    from datasets_synth.render import world_texture

    nona = _tool("nona")
    world = world_texture(2400, 1200, seed=5)
    cv2.imwrite(str(tmp_path / "world.png"), world[..., ::-1])
    views = [(-70.0, 5.0, 0.0), (0.0, -5.0, 3.0), (70.0, 0.0, -2.0)]
    for k, (yaw, pitch, roll) in enumerate(views):
        # a view of the world: the world image (equirectangular, f4) seen by a fisheye panorama (p f3)
        (tmp_path / f"v{k}.pto").write_text(
            'p f3 w640 h480 v150 E0 R0 n"TIFF"\nm i0\n'
            'i w2400 h1200 f4 v360 y0 p0 r0 a0 b0 c0 d0 e0 g0 t0 Eev0 Er1 Eb1 n"world.png"\n')
        # turning the camera by (yaw, pitch, roll) is turning the world the other way
        wy, wp, wr = matrix_to_ypr(ypr_to_matrix(yaw, pitch, roll).T)
        text = (tmp_path / f"v{k}.pto").read_text().replace("y0 p0 r0", f"y{wy} p{wp} r{wr}")
        (tmp_path / f"v{k}.pto").write_text(text)
        _run(nona, "-m", "TIFF", "-o", tmp_path / f"view{k}", tmp_path / f"v{k}.pto", cwd=tmp_path)
        img = read_image(tmp_path / f"view{k}.tif").pixels[..., :3]
        cv2.imwrite(str(tmp_path / f"view{k}.png"), img[..., ::-1])
    lines = "".join(f'i w640 h480 f3 v150 y{y} p{p} r{r} a0 b0 c0 d0 e0 g0 t0 Eev0 Er1 Eb1 n"view{k}.png"\n'
                    for k, (y, p, r) in enumerate(views))
    project = tmp_path / "fisheye.pto"
    project.write_text(f'p f2 w2000 h1000 v360 E0 R0 S300,1700,250,750 n"TIFF"\nm i0\n{lines}')
    shifts, brightness = _compare_with_nona(project, tmp_path)
    assert len(shifts) > 300 and np.median(shifts) < 0.1 and shifts.max() < 0.5, (np.median(shifts), shifts.max())
    assert brightness < 1.0, "no exposure to apply: the same pixels"

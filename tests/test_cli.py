"""The command line, through main([...]): success, report, debug pictures, and clean failures
that leave no partial output."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from datasets_synth.metrics import grid_distance
from datasets_synth.render import RotatingSpec, render_rotating
from stitcher.cli import main


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_views")
    truth = render_rotating(d, RotatingSpec(views=3, step_deg=15, seed=11))
    return d, truth


def test_stitch_writes_panorama_report_and_debug(views, tmp_path, capsys):
    d, truth = views
    files = sorted(str(p) for p in d.glob("*.png"))
    out = tmp_path / "pano.png"
    rep = tmp_path / "report.json"
    dbg = tmp_path / "debug"
    rc = main(["stitch", *files, "-o", str(out), "--report", str(rep), "--debug-dir", str(dbg), "-q"])
    assert rc == 0
    said = capsys.readouterr().out
    assert "stitched 3 of 3 images" in said
    # the least faithful photo is named with its score, the one the report calls worst
    worst = json.loads(rep.read_text())["fidelity"]
    assert f"least faithful {Path(files[worst['worst']]).name} ({worst['worst_ssim']:.2f})" in said, said
    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    r = json.loads(rep.read_text())
    assert r["output"] == str(out)
    assert {"output", "reference", "images", "pairs", "timings", "projection", "panoramas"} <= r.keys()
    assert all(i["included"] and len(i["homography_to_reference"]) == 3 for i in r["images"])
    assert np.allclose(r["images"][r["reference"]]["homography_to_reference"], np.eye(3))
    assert all(isinstance(p["rounds"], list) and p["inliers"] > 0 for p in r["pairs"] if p["verified"])
    # a code beside every reason: null exactly where the reason is
    from stitcher.types import Reason

    codes = {c.value for c in Reason}
    for item in r["images"] + r["pairs"]:
        assert "code" in item and (item["code"] is None) == (item["reason"] is None), item
        assert item["code"] is None or item["code"] in codes
    # a verified pair's own map i -> j agrees with the one the global maps imply
    size = tuple(truth["size"])
    Hr = [np.array(i["homography_to_reference"]) for i in r["images"]]
    for p in r["pairs"]:
        if not p["verified"]:
            assert p["homography"] is None
            continue
        via_ref = np.linalg.inv(Hr[p["j"]]) @ Hr[p["i"]]
        assert grid_distance(np.array(p["homography"]), via_ref, size) < 1.0, p
    assert (dbg / "match_graph.png").is_file() and (dbg / "outlines.png").is_file()
    assert any(dbg.glob("pair_*.png"))


def test_alpha_png_is_transparent_outside(views, tmp_path):
    d, _ = views
    files = sorted(str(p) for p in d.glob("*.png"))
    out = tmp_path / "pano.png"
    assert main(["stitch", *files, "-o", str(out), "--alpha", "-q", "--no-crop"]) == 0
    img = iio.imread(out)
    assert img.shape[2] == 4
    assert (img[..., 3] == 0).any() and (img[..., 3] == 255).any()


def _assert_failed_cleanly(rc: int, capsys, out: Path, *words: str) -> str:
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("stitcher: error:") and "Traceback" not in err
    for w in words:
        assert w in err, err
    assert not out.exists(), "no partial output"
    assert not list(out.parent.glob(f".{out.name}*")), "no temporary file left behind"
    return err


def test_corrupt_file(views, tmp_path, capsys):
    d, _ = views
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0 this is not really a jpeg")
    out = tmp_path / "o.jpg"
    rc = main(["stitch", str(sorted(d.glob("*.png"))[0]), str(bad), "-o", str(out), "-q"])
    _assert_failed_cleanly(rc, capsys, out, "broken.jpg")


def test_mixed_resolutions_hint_and_scale(views, tmp_path, capsys):
    """An image with finer pixels than the panorama is pointed out, with the --scale that keeps
    them; with that --scale the panorama has about twice the pixels each way."""
    import cv2

    from stitcher import stitch

    d, _ = views
    files = sorted(d.glob("*.png"))
    ref = stitch(files).alignment.reference
    other = next(k for k in range(len(files)) if k != ref)
    mixed = []
    for k, f in enumerate(files):
        a = iio.imread(f)
        if k == other:
            a = cv2.resize(a, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
        mixed.append(tmp_path / f.name)
        iio.imwrite(mixed[-1], a)
    out1, out2 = tmp_path / "one.png", tmp_path / "two.png"
    assert main(["stitch", *map(str, mixed), "-o", str(out1), "-q", "--no-crop"]) == 0
    said = capsys.readouterr().out
    assert f"note: {files[other].name} has" in said and "finer pixels than the panorama (--scale " in said, said
    assert main(["stitch", *map(str, mixed), "-o", str(out2), "-q", "--scale", "2", "--no-crop"]) == 0
    assert "finer pixels" not in capsys.readouterr().out
    h1, w1 = iio.imread(out1).shape[:2]
    h2, w2 = iio.imread(out2).shape[:2]
    assert abs(w2 - 2 * w1) <= 3 and abs(h2 - 2 * h1) <= 3


def test_an_invalid_setting_says_what_is_allowed(views, tmp_path, capsys):
    d, _ = views
    files = [str(f) for f in sorted(d.glob("*.png"))[:2]]
    out = tmp_path / "o.jpg"
    for flag, value, rule in [("--scale", "0", "scale=0.0: must be from 0.01 to 16"),
                              ("--min-inliers", "3", "min_inliers=3: must be at least 4"),
                              ("--min-overlap-support", "1.5", "min_overlap_support=1.5: must be in [0, 1)")]:
        _assert_failed_cleanly(main(["stitch", *files, "-o", str(out), "-q", flag, value]), capsys, out,
                               "invalid setting " + rule)


def test_damaged_tiffs_give_one_clean_line(views, tmp_path, capsys, caplog):
    """tifffile logs its own warning about a damaged file; the command shows only its error."""
    import tifffile

    d, _ = views
    good = tmp_path / "good.tif"
    tifffile.imwrite(good, np.zeros((60, 80, 3), np.uint8))
    cut = tmp_path / "cut.tif"
    cut.write_bytes(good.read_bytes()[:5000])
    nopages = tmp_path / "nopages.tif"
    nopages.write_bytes(b"II*\x00" + bytes(100))
    first = str(sorted(d.glob("*.png"))[0])
    for bad in (cut, nopages):
        out = tmp_path / "o.jpg"
        err = _assert_failed_cleanly(main(["stitch", first, str(bad), "-o", str(out), "-q"]), capsys, out, bad.name)
        assert len(err.strip().splitlines()) == 1, err
    # (pytest catches log records before they reach stderr: look for them there)
    assert not [r.getMessage() for r in caplog.records if r.name.startswith("tifffile")]


def test_empty_and_missing_files(tmp_path, capsys):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    out = tmp_path / "o.jpg"
    _assert_failed_cleanly(main(["stitch", str(empty), str(tmp_path / "nope.jpg"), "-o", str(out), "-q"]), capsys, out, "empty")


def test_one_image(views, tmp_path, capsys):
    d, _ = views
    out = tmp_path / "o.jpg"
    rc = main(["stitch", str(sorted(d.glob("*.png"))[0]), "-o", str(out), "-q"])
    _assert_failed_cleanly(rc, capsys, out, "at least 2 images")


def test_two_non_overlapping_images(tmp_path, capsys):
    rng = np.random.default_rng(0)
    files = []
    for k in range(2):
        img = (rng.random((240, 320, 3)) * 255).astype(np.uint8)  # independent noise: nothing shared
        p = tmp_path / f"noise{k}.png"
        iio.imwrite(p, img)
        files.append(str(p))
    out = tmp_path / "o.png"
    rc = main(["stitch", *files, "-o", str(out), "-q"])
    err = _assert_failed_cleanly(rc, capsys, out, "noise0.png", "noise1.png")
    assert "overlap" in err


def test_output_equal_to_input_is_refused(views, tmp_path, capsys):
    d, _ = views
    files = sorted(d.glob("*.png"))
    copy = tmp_path / files[0].name
    copy.write_bytes(files[0].read_bytes())
    before = copy.read_bytes()
    rc = main(["stitch", str(copy), str(files[1]), "-o", str(copy), "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and "input" in err
    assert copy.read_bytes() == before, "the input was not modified"


def test_bad_usage_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["stitch", "a.jpg"])  # no -o
    assert e.value.code == 2


@pytest.mark.parametrize("name, extra, words", [("o.xyz", [], "format"), ("o.jpg", ["--alpha"], "transparency")])
def test_output_format_checked_before_any_work(views, tmp_path, capsys, name, extra, words):
    d, _ = views
    files = sorted(str(p) for p in d.glob("*.png"))
    out = tmp_path / name
    rc = main(["stitch", *files, "-o", str(out), "-q", *extra])
    _assert_failed_cleanly(rc, capsys, out, words)


def test_16_bit_colour_pngs_in_16_bit_png_out(views, tmp_path, capsys):
    """16-bit RGB PNG files (which Pillow alone would read as 8-bit and could not write) are read
    and stitched at their depth, and the panorama is written as a 16-bit PNG."""
    import cv2

    d, _ = views
    files = []
    for f in sorted(d.glob("*.png")):
        deep = tmp_path / f.name
        cv2.imwrite(str(deep), cv2.imread(str(f)).astype(np.uint16) * 257)
        files.append(str(deep))
    out = tmp_path / "pano16.png"
    assert main(["stitch", *files, "-o", str(out), "-q"]) == 0
    assert "stitched 3 of 3 images" in capsys.readouterr().out
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.ndim == 3 and img.max() > 255


def test_too_few_inputs_say_why(tmp_path, capsys):
    """A shell pattern that matched nothing reaches us as itself; an empty folder holds nothing."""
    out = tmp_path / "o.jpg"
    _assert_failed_cleanly(main(["stitch", str(tmp_path / "photos" / "*.jpg"), "-o", str(out), "-q"]), capsys, out,
                           "no such file (no file matches this pattern)")
    (tmp_path / "empty").mkdir()
    _assert_failed_cleanly(main(["stitch", str(tmp_path / "empty"), "-o", str(out), "-q"]), capsys, out,
                           "holds 0 image(s)", "need at least 2")


def test_a_folder_with_two_panoramas_writes_both(tmp_path, capsys):
    """Two unrelated sets in one folder: the larger goes to OUT, the other to OUT_2; the report
    lists both with their members and files; --largest-only writes one."""
    import shutil

    folder = tmp_path / "photos"
    folder.mkdir()
    a, b = tmp_path / "a", tmp_path / "b"
    render_rotating(a, RotatingSpec(views=4, step_deg=15, seed=21))
    render_rotating(b, RotatingSpec(views=3, step_deg=15, seed=22))
    for d, tag in ((a, "a"), (b, "b")):
        for f in d.glob("*.png"):
            shutil.copy(f, folder / f"{tag}_{f.name}")
    out, rep = tmp_path / "pano.jpg", tmp_path / "r.json"
    assert main(["stitch", str(folder), "-o", str(out), "--report", str(rep), "-q"]) == 0
    said = capsys.readouterr().out
    second = tmp_path / "pano_2.jpg"
    assert out.is_file() and second.is_file()
    assert "stitched 4 of 7 images" in said and f"also stitched 3 of 7 images into {second}" in said, said
    r = json.loads(rep.read_text())
    names = [Path(i["path"]).name for i in r["images"]]
    assert [len(p["members"]) for p in r["panoramas"]] == [4, 3]
    assert [p["output"] for p in r["panoramas"]] == [str(out), str(second)]
    assert {names[m][0] for m in r["panoramas"][1]["members"]} == {"b"}
    assert all(i["panorama"] == (0 if n.startswith("a") else 1) for n, i in zip(names, r["images"]))
    only = tmp_path / "only.jpg"
    assert main(["stitch", str(folder), "-o", str(only), "-q", "--largest-only"]) == 0
    assert only.is_file() and not (tmp_path / "only_2.jpg").exists()
    assert "forms a separate panorama" in capsys.readouterr().out


def test_model_projection_and_lens_flags(views, tmp_path, capsys):
    d, _ = views
    files = sorted(str(p) for p in d.glob("*.png"))
    out, rep = tmp_path / "o.png", tmp_path / "r.json"
    assert main(["stitch", *files, "-o", str(out), "--report", str(rep), "-q", "--projection", "cylindrical",
                 "--lens", "0.01,0"]) == 0
    r = json.loads(rep.read_text())
    assert r["projection"] == "cylindrical" and r["model"] == "rotation"
    assert all(i["camera"]["distortion"] == [0.01, 0.0, 0.0] for i in r["images"])
    assert "(" in capsys.readouterr().out
    assert main(["stitch", *files, "-o", str(out), "--report", str(rep), "-q", "--model", "homography"]) == 0
    r = json.loads(rep.read_text())
    assert r["model"] == "homography" and r["projection"] == "plane" and all(i["camera"] is None for i in r["images"])
    _assert_failed_cleanly(main(["stitch", *files, "-o", str(tmp_path / "x.png"), "-q", "--model", "homography",
                                 "--projection", "spherical"]), capsys, tmp_path / "x.png", "needs the rotating-camera model")
    with pytest.raises(SystemExit) as e:
        main(["stitch", *files, "-o", str(out), "--lens", "abc"])
    assert e.value.code == 2


def test_compose_from_report_renders_the_same_panorama_again(tmp_path, capsys, rendered):
    """stitch --report, then compose --from-report: the same pixels with the report's settings,
    another projection and size when asked, no registration."""
    import json

    from conftest import FOUR_VIEWS

    import stitcher.run.pipeline as pipeline

    _, files, _ = rendered(**FOUR_VIEWS)
    out, rep = tmp_path / "pano.png", tmp_path / "pano.json"
    assert main(["stitch", *map(str, files), "-o", str(out), "--report", str(rep), "-q", "--blend", "feather"]) == 0
    report = json.loads(rep.read_text())
    assert report["settings"]["blend"] == "feather" and report["model"] == "rotation"
    again = tmp_path / "again.png"
    called = []
    real_stitch = pipeline.stitch
    pipeline.stitch = lambda *a, **k: called.append(1) or real_stitch(*a, **k)
    try:
        assert main(["compose", "--from-report", str(rep), "-o", str(again), "-q"]) == 0
    finally:
        pipeline.stitch = real_stitch
    assert not called, "compose registers nothing"
    assert "composed 4 images into" in capsys.readouterr().out
    assert np.array_equal(iio.imread(again), iio.imread(out))
    other = tmp_path / "sphere.tif"
    rep2 = tmp_path / "sphere.json"
    assert main(["compose", "--from-report", str(rep), "-o", str(other), "-q", "--projection", "spherical",
                 "--scale", "0.5", "--report", str(rep2)]) == 0
    r2 = json.loads(rep2.read_text())
    assert r2["projection"] == "spherical" and r2["settings"]["blend"] == "feather"
    a, b = iio.imread(out), iio.imread(other)
    assert abs(b.shape[1] - a.shape[1] / 2) < 0.1 * a.shape[1]
    # the report's images found beside it when the working folder differs
    moved = tmp_path / "moved"
    moved.mkdir()
    for f in files:
        (moved / f.name).write_bytes(f.read_bytes())
    report["images"] = [dict(i, path=Path(i["path"]).name) for i in report["images"]]
    (moved / "pano.json").write_text(json.dumps(report))
    assert main(["compose", "--from-report", str(moved / "pano.json"), "-o", str(tmp_path / "m.png"), "-q"]) == 0
    assert np.array_equal(iio.imread(tmp_path / "m.png"), iio.imread(out))


def test_compose_from_a_report_of_another_version_or_without_geometry_says_so(tmp_path, capsys):
    """A report without a schema version (written before reports were versioned), of a version
    this stitcher does not read, or lacking fields is refused with what to do; nothing is taken
    as a default."""
    bad = tmp_path / "r.json"
    for text, said in (('{"images": []}', "has no schema_version"),
                       ('{"schema_version": 99, "images": []}', "has schema_version 99; this stitcher reads"),
                       ('{"schema_version": 1, "images": []}', "the report's top level lacks output, reference, model")):
        bad.write_text(text)
        assert main(["compose", "--from-report", str(bad), "-o", str(tmp_path / "x.png")]) == 1
        err = capsys.readouterr().err
        assert said in err and "Traceback" not in err, err


def test_compose_refuses_a_curved_projection_for_homographies(tmp_path, capsys):
    """A cylinder needs cameras: from homographies compose() refuses (the library and the CLI)
    instead of rendering a plane."""
    import json

    from datasets_synth.render import RotatingSpec, render_rotating
    from stitcher import StitchConfig, compose, stitch
    from stitcher.errors import InputError

    d = tmp_path / "set"
    render_rotating(d, RotatingSpec(views=3, step_deg=18, seed=3))
    files = sorted(d.glob("*.png"))
    rep = tmp_path / "pano.json"
    assert main(["stitch", *map(str, files), "-o", str(tmp_path / "p.png"), "--report", str(rep), "-q",
                 "--model", "homography"]) == 0
    report = json.loads(rep.read_text())
    assert report["model"] == "homography"
    assert main(["compose", "--from-report", str(rep), "-o", str(tmp_path / "c.png"), "-q",
                 "--projection", "cylindrical"]) == 1
    assert "needs the rotating-camera model" in capsys.readouterr().err  # the settings say homography
    # settings of 'auto' (which chose homographies for this set): the geometry decides
    report["settings"]["model"] = "auto"
    rep.write_text(json.dumps(report))
    assert main(["compose", "--from-report", str(rep), "-o", str(tmp_path / "c.png"), "-q",
                 "--projection", "cylindrical"]) == 1
    assert "cylindrical panorama needs cameras" in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists()
    pano = stitch(files, StitchConfig(model="homography"))
    with pytest.raises(InputError, match="needs cameras"):
        compose(files, pano.alignment, StitchConfig(projection="cylindrical"))


def test_a_defect_is_one_line_and_exit_3_not_a_traceback(views, tmp_path, capsys, monkeypatch):
    """Were stitcher itself to fail (anything but a StitchError), the command says so in one line
    naming where, and exits 3, rather than print a traceback at the user."""
    from stitcher.run import files as stitching_files

    def broken(*a, **k):
        raise TypeError("unsupported operand type(s) for *: 'NoneType' and 'NoneType'")

    monkeypatch.setattr(stitching_files, "stitch", broken)
    files = sorted(views[0].glob("*.png"))[:2]
    assert main(["stitch", *map(str, files), "-o", str(tmp_path / "p.jpg")]) == 3
    err = capsys.readouterr().err
    assert err.startswith("stitcher: internal error: TypeError: unsupported operand") and "Traceback" not in err
    assert "test_cli.py:" in err and "please report it" in err


def test_a_full_file_system_is_a_clear_error(views, tmp_path, capsys):
    """-o onto a file system with no room: one line with the system's reason, exit 1 (skipped
    where a small file system cannot be mounted)."""
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    got = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if got.returncode != 0:
        pytest.skip(f"cannot mount a small file system here ({got.stderr.strip() or got.returncode})")
    files = sorted(views[0].glob("*.png"))[:2]
    try:
        assert main(["stitch", *map(str, files), "-o", str(mnt / "p.jpg"), "-q"]) == 1
        err = capsys.readouterr().err
        assert "could not be written ([Errno 28] No space left on device)" in err and "Traceback" not in err, err
        assert not list(mnt.iterdir()), "nothing left behind"
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_stitch_imports_only_what_it_uses(views, tmp_path):
    """`stitcher stitch` on JPEGs pays for no import it does not use (each is 0.05-0.2 s of a small
    set's wait): not SciPy (small bundle adjustments solve densely), not imageio (JPEG goes
    through Pillow), not the batch job, Dask or the progress bar under --quiet."""
    import subprocess
    import sys

    from PIL import Image as PILImage

    d, _ = views
    jpegs = []
    for p in sorted(d.glob("*.png")):
        q = tmp_path / (p.stem + ".jpg")
        PILImage.open(p).convert("RGB").save(q, quality=95)
        jpegs.append(str(q))
    code = ("import sys; from stitcher.cli import main; "
            f"rc = main(['stitch', *{jpegs!r}, '-o', {str(tmp_path / 'p.jpg')!r}, '-q']); "
            "print(rc, sorted({m.split('.')[0] for m in sys.modules} & "
            "{'scipy', 'imageio', 'distributed', 'dask', 'tqdm', 'skimage'}), 'stitcher.batch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[-2] == "0 [] False", out
    assert (tmp_path / "p.jpg").is_file()


def test_the_summary_counts_a_large_set_s_left_out_images():
    from stitcher.cli.summary import SUMMARY_REASONS, _left_out
    from stitcher.types import Exclusion, Reason

    names = [f"frame_{k:04d}.jpg" for k in range(1000)]
    few = {k: Exclusion(Reason.NO_OVERLAP, f"{names[k]} overlaps no other image") for k in range(SUMMARY_REASONS)}
    line = _left_out(few, names)
    assert all(ex.message in line for ex in few.values())
    many = {k: Exclusion(Reason.NO_OVERLAP if k % 3 else Reason.TOO_SMALL, f"{names[k]} long reason") for k in range(40)}
    many.update({k: Exclusion(Reason.TOO_WIDE, "wide") for k in range(500, 900)})
    line = _left_out(many, names)
    assert "40 images (26 no_overlap, 14 too_small; frame_0000.jpg, frame_0001.jpg, frame_0002.jpg, ...: every " \
           "reason is in the report)" in line
    assert "400 too far from the reference" in line and line.count("frame_") == 3 + 10
    assert len(line) < 500, "one line, however many are left out"

"""Compositing masks (keep / remove): honoured pixel-exactly, on a rendered turn with a known
geometry, through the library and the CLI; and every wrong mask refused with its reason."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from datasets_synth.metrics import panorama_tables
from datasets_synth.render import RotatingSpec, render_rotating
from stitcher import StitchConfig, compose, stitch
from stitcher.errors import InputError

RED = (255, 0, 0)


@pytest.fixture(scope="module")
def turn(tmp_path_factory):
    """Three views of a turn, their alignment, and a red block pasted into the second view in the
    middle of its overlap with the first (the block's box x0, y0, x1, y1 in that view)."""
    root = tmp_path_factory.mktemp("turn")
    render_rotating(root, RotatingSpec(views=3, step_deg=20.0, size=(360, 270), focal=330.0, seed=4))
    files = sorted(root.glob("*.png"))
    base = stitch(files)
    assert len(base.alignment.members) == 3
    tables = panorama_tables(base)
    # a block in the second view where it overlaps another
    inside = [(t[0] >= 0) & (t[0] < 359) & (t[1] >= 0) & (t[1] < 269) for t in (tables[n] for n in base.names)]
    ys, xs = np.nonzero(inside[1] & inside[0])
    cy, cx = int(np.median(ys)), int(np.median(xs))
    t = tables[base.names[1]]
    px, py = float(t[0][cy, cx]), float(t[1][cy, cx])
    box = (int(px) - 25, int(py) - 40, int(px) + 25, int(py) + 40)
    clean = [cv2.imread(str(f))[..., ::-1].copy() for f in files]
    red = [c.copy() for c in clean]
    x0, y0, x1, y1 = box
    red[1][y0:y1, x0:x1] = RED
    mask = np.zeros((270, 360), np.uint8)
    mask[y0:y1, x0:x1] = 255
    return {"files": files, "alignment": base.alignment, "clean": clean, "red": red, "mask": mask, "box": box}


def _red_share(image: np.ndarray) -> float:
    """The share of pixels near the block's red."""
    px = image.reshape(-1, image.shape[-1])[:, :3].astype(int)
    return float(((px[:, 0] > 150) & (px[:, 1] < 70) & (px[:, 2] < 70)).mean())


def _exact_red(image: np.ndarray) -> int:
    """Pixels of exactly the block's red (the scene has none)."""
    return int((image[..., :3] == RED).all(-1).sum())


@pytest.mark.parametrize("blend", ["multiband", "feather", "none"])
def test_a_removed_region_never_shows_not_one_pixel(turn, blend):
    """The second view's red block removed: the panorama is, pixel for pixel, the one made from
    the clean view with the same region removed — the removed pixels reach nothing (not the
    gains, nor the seams, nor one pixel of the blend) — while without the mask the block changes
    the panorama."""
    cfg = StitchConfig(blend=blend, crop=False)
    masks = [None, turn["mask"], None]
    with_red = compose(turn["red"], turn["alignment"], cfg, remove=masks)
    with_clean = compose(turn["clean"], turn["alignment"], cfg, remove=masks)
    assert np.array_equal(with_red.image, with_clean.image)
    assert _exact_red(with_red.image) == 0
    plain = compose(turn["red"], turn["alignment"], cfg)
    assert not np.array_equal(plain.image, compose(turn["clean"], turn["alignment"], cfg).image)


def test_a_kept_region_wins_the_seam_pixel_exactly(turn):
    """The second view's red block kept: every panorama pixel whose source position in that view
    lies in the block (all four pixels it is interpolated from) shows the block — no blend, no
    gains: exactly red — whatever the seam said; the grey form of the mask gives the same
    panorama; with the default blend the block's interior shows red too."""
    cfg = StitchConfig(blend="none", exposure="none", crop=False)
    pano = compose(turn["red"], turn["alignment"], cfg, keep=[None, turn["mask"], None])
    mx, my = panorama_tables(pano)[pano.names[1]]
    x0, y0, x1, y1 = turn["box"]
    footprint = (mx >= x0) & (mx <= x1 - 1) & (my >= y0) & (my <= y1 - 1) & pano.mask
    assert footprint.sum() > 1000
    assert (pano.image[footprint] == RED).all()
    # without the mask the seams give the block's place to the first view (the block is a thing
    # that moved: shown once, from one photo, and here not at all)
    plain = compose(turn["red"], turn["alignment"], cfg)
    assert _exact_red(plain.image[footprint]) < 0.1 * footprint.sum()
    # the grey form says the same: white keep
    grey = np.full((270, 360), 128, np.uint8)
    grey[turn["mask"] > 0] = 255
    same = compose(turn["red"], turn["alignment"], cfg, compose_masks=[None, grey, None])
    assert np.array_equal(same.image, pano.image)
    # and with the default blend the block shows whole there (its interior red)
    soft = compose(turn["red"], turn["alignment"], StitchConfig(crop=False), keep=[None, turn["mask"], None])
    core = cv2.erode(footprint.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert _red_share(soft.image[core]) > 0.99


def test_keep_and_remove_through_stitch_and_the_cli(turn, tmp_path, capsys):
    """stitch() takes the masks (paths or arrays); the CLI takes --remove with 'none' for the
    photos without one, and writes a panorama without the removed block."""
    from stitcher.cli import main

    folder = tmp_path / "set"
    folder.mkdir()
    files = []
    for f, px in zip(turn["files"], turn["red"]):
        files.append(folder / f.name)
        cv2.imwrite(str(files[-1]), px[..., ::-1])
    cv2.imwrite(str(tmp_path / "mask.png"), turn["mask"])
    pano = stitch(files, remove=[None, tmp_path / "mask.png", None])
    assert len(pano.alignment.members) == 3 and _exact_red(pano.image) == 0
    kept = stitch(files, keep=[None, tmp_path / "mask.png", None])
    assert _red_share(kept.image) > _red_share(pano.image) + 0.002  # kept, the block shows
    out = tmp_path / "pano.png"
    assert main(["stitch", *map(str, files), "-o", str(out), "-q", "--remove", "none", str(tmp_path / "mask.png"),
                 "none"]) == 0
    written = cv2.imread(str(out))[..., ::-1]
    assert _exact_red(written) == 0
    assert (tmp_path / "mask.png").is_file()  # the mask is an input: never written over


@pytest.mark.parametrize("case, words", [
    ("count", "2 remove masks for 3 images"),
    ("size", "remove mask of image 1"),
    ("both", "not both"),
])
def test_wrong_masks_are_refused_with_the_reason(turn, case, words):
    clean = turn["clean"]
    mask = turn["mask"]
    kwargs = {"count": {"remove": [None, mask]},
              "size": {"remove": [None, mask[:100], None]},
              "both": {"keep": [None, mask, None], "compose_masks": [None, mask, None]}}[case]
    with pytest.raises(InputError, match=words):
        compose(clean, turn["alignment"], StitchConfig(crop=False), **kwargs)


def test_the_cli_names_a_wrong_mask_without_a_traceback(turn, tmp_path, capsys):
    from stitcher.cli import main

    cv2.imwrite(str(tmp_path / "small.png"), turn["mask"][:50])
    files = [str(f) for f in turn["files"]]
    code = main(["stitch", *files, "-o", str(tmp_path / "p.jpg"), "-q", "--keep", "none", str(tmp_path / "small.png"),
                 "none"])
    err = capsys.readouterr().err
    assert code != 0 and "keep mask of image 1" in err and "Traceback" not in err


def test_masks_go_out_and_come_back_as_hugin_k_lines(turn, tmp_path, capsys):
    """stitch --pto writes the --remove mask as an exclude polygon (k … t0) on its image, which
    reads back as the same region, and so does export from the stitch's report; compose --from-pto of that project removes the block as the
    stitch did, and without the k line it shows."""
    from stitcher.cli import main
    from stitcher.io.projects.hugin import read_pto
    from stitcher.io.projects.hugin_import import layout_from_project

    folder = tmp_path / "set"
    folder.mkdir()
    files = []
    for f, px in zip(turn["files"], turn["red"]):
        files.append(folder / f.name)
        cv2.imwrite(str(files[-1]), px[..., ::-1])
    cv2.imwrite(str(tmp_path / "mask.png"), turn["mask"])
    pto = tmp_path / "p.pto"
    rep = tmp_path / "p.json"
    assert main(["stitch", *map(str, files), "-o", str(tmp_path / "p.png"), "-q", "--pto", str(pto),
                 "--report", str(rep), "--remove", "none", str(tmp_path / "mask.png"), "none"]) == 0
    assert "1 mask polygon)" in capsys.readouterr().out
    project = read_pto(pto)
    assert len(project.masks) == 1 and " t0 " in project.masks[0]
    # the report records the mask, and export writes it as the stitch did
    assert main(["export", "--from-report", str(rep), "-o", str(tmp_path / "again.pto")]) == 0
    assert read_pto(tmp_path / "again.pto").masks == project.masks
    layout = layout_from_project(project, pto.parent)
    k = [n for n, im in enumerate(project.images) if Path(im.path).name == files[1].name][0]
    assert np.array_equal(layout.remove[k], turn["mask"] > 0) and not layout.keep
    out = tmp_path / "from_pto.png"
    assert main(["compose", "--from-pto", str(pto), "-o", str(out), "-q"]) == 0
    assert "masks: the project's k lines on 1 image(s)" in capsys.readouterr().out
    assert _exact_red(cv2.imread(str(out))[..., ::-1]) == 0
    bare = tmp_path / "bare.pto"
    bare.write_text("\n".join(line for line in pto.read_text().splitlines() if not line.startswith("k ")) + "\n")
    assert main(["compose", "--from-pto", str(bare), "-o", str(tmp_path / "bare.png"), "-q", "--seams", "none"]) == 0
    assert _red_share(cv2.imread(str(tmp_path / "bare.png"))[..., ::-1]) > 0.002

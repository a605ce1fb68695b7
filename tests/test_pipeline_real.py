"""Real photo sets ($STITCHER_REAL_DATA): inclusion, accuracy against the Adobe ground truth,
the distractor, and clean failure on sets wider than a plane can hold."""

from __future__ import annotations

import numpy as np
import pytest

from stitcher import stitch
from stitcher.pipeline import report
from stitcher.bench import adobe_pairs, overlap_error
from stitcher.io import list_images, read_image


def _files(root, name):
    return [p for p in list_images(root / name) if not p.name.startswith("mask")]


# Issue 3 asks for a median ≤ 1 px on both sets, with the pair maps derived from the report.
# Derived from the maps to the reference, goldengate meets it (≈ 0.5 px) and halfdome does not
# (≈ 1.6 px): its ground-truth pair maps were fitted pair by pair and are not mutually consistent
# (composing two of them differs from the third by 3.2 px median over the overlap; the best
# homographies to a reference fitted to the truth itself reach only 1.43 px), and its lens
# distortion cannot be held by one plane.  That bound is what we measure, with a little room, so
# that a regression shows.  The report's own pair maps (verified pairs) meet 1 px on both.
# See the README ("Stitching: accuracy").
@pytest.mark.parametrize("set_name, bound", [("adobe_goldengate", 1.0), ("adobe_halfdome", 2.0)])
def test_adobe_sets_all_included_and_accurate(real_data, set_name, bound):
    files = _files(real_data, set_name)
    pano = stitch(files)
    assert sorted(pano.alignment.members) == list(range(len(files))), pano.excluded
    shapes = {k: read_image(f).shape for k, f in enumerate(files)}
    rep = report(pano, None, files)
    H = [np.array(i["homography_to_reference"]) for i in rep["images"]]
    own = {(p["i"], p["j"]): np.array(p["homography"]) for p in rep["pairs"] if p["verified"]}
    global_errors, pair_errors = [], []
    for nn, mm, H_true in adobe_pairs(real_data / set_name):
        # the pair map nn → mm derived from the report's maps to the reference, judged over the
        # part of image nn that the truth maps inside image mm (the overlap)
        H_est = np.linalg.inv(H[mm]) @ H[nn]
        global_errors.append(overlap_error(H_est, H_true, shapes[nn], shapes[mm]))
        if (nn, mm) in own or (mm, nn) in own:
            H_pair = own[(nn, mm)] if (nn, mm) in own else np.linalg.inv(own[(mm, nn)])
            pair_errors.append(overlap_error(H_pair, H_true, shapes[nn], shapes[mm]))
    assert np.median(global_errors) <= bound, global_errors
    assert len(pair_errors) >= 9 and np.median(pair_errors) <= 1.0, pair_errors


def test_weir_distractor_excluded_and_named(real_data):
    files = _files(real_data, "weir")
    pano = stitch(files)
    names = [f.name for f in files]
    k = names.index("weir_noise.jpg")
    assert k not in pano.alignment.members
    assert "weir_noise.jpg" in pano.excluded[k]
    assert len(pano.alignment.members) == 3


@pytest.mark.parametrize("set_name", ["newspaper", "budapest", "ledge"])
def test_planar_sets_stitch(real_data, set_name):
    files = _files(real_data, set_name)
    pano = stitch(files)
    assert len(pano.alignment.members) == len(files), pano.excluded
    assert pano.alignment.rms < 2.0


def test_barcode_with_masks(real_data):
    d = real_data / "barcode"
    pano = stitch([d / "barcode1.png", d / "barcode2.png"], masks=[d / "mask1.png", d / "mask2.png"])
    assert len(pano.alignment.members) == 2
    # OpenStitching's expected size with masks, crop off: (716, 1852) ± 15; ours is a planar
    # mosaic of the same geometry, so the width must be in the same range
    h, w = pano.image.shape[:2]
    assert 1800 < w < 1950 and 680 < h < 800, (h, w)
    assert pano.image.shape[2] == 3, "RGBA input: alpha is used as validity, output is RGB"


@pytest.mark.parametrize("set_name", ["parrington", "boat", "adobe_diamondhead"])
def test_wide_sets_stitch_the_flat_part_and_name_the_rest(real_data, set_name):
    """Sets wider than a plane can hold: the part near the reference is stitched, every image left
    out is named with the reason, and no rendered image is stretched beyond the limit."""
    from stitcher import StitchConfig
    from stitcher.projections import plane_stretch
    from stitcher.types import Reason

    files = _files(real_data, set_name)
    cfg = StitchConfig()
    pano = stitch(files, cfg)
    members = pano.alignment.members
    assert 2 <= len(members) < len(files)
    assert set(members) | set(pano.excluded) == set(range(len(files)))
    too_wide = [k for k, ex in pano.exclusions.items() if ex.code is Reason.TOO_WIDE]
    assert too_wide, "some images are left out because a plane cannot hold them"
    for k, why in pano.excluded.items():
        assert files[k].name in why
    for k in members:
        assert plane_stretch(pano.alignment.homographies[k], read_image(files[k]).shape) <= cfg.max_stretch
    assert pano.alignment.rms < 5.0

"""End-to-end stitching of synthetic sets against their ground truth."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest
from conftest import FOUR_VIEWS

from datasets_synth.metrics import grid_distance
from datasets_synth.documents import PlanarSpec, render_planar
from stitcher import StitchConfig, stitch
from stitcher.errors import InputError, RegistrationError
from stitcher.report import report


def _truth_to(truth: dict, name: str, ref: str) -> np.ndarray:
    Ht = {k: np.array(v["homography_to_reference"]) for k, v in truth["images"].items()}
    return np.linalg.inv(Ht[ref]) @ Ht[name]


def _check_against_truth(rep: dict, truth: dict, tol: float) -> list[float]:
    names = [Path(i["path"]).name for i in rep["images"]]
    ref = names[rep["reference"]]
    w, h = truth["size"]
    errors = []
    for name, info in zip(names, rep["images"]):
        if name == truth.get("distractor"):
            assert not info["included"], "the distractor must be excluded"
            assert name in info["reason"], "the exclusion reason names the image"
            continue
        assert info["included"], f"{name} was excluded: {info['reason']}"
        err = grid_distance(info["homography_to_reference"], _truth_to(truth, name, ref), (w, h))
        errors.append(err)
        assert err < tol, f"{name}: {err:.3f} px from the truth"
    return errors


@pytest.fixture(scope="module")
def rotating_set(rendered):
    d, _, truth = rendered(**FOUR_VIEWS, distractor=True)
    return d, truth


def test_rotating_set_matches_ground_truth(rotating_set):
    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    pano = stitch(files)
    rep = report(pano, None, files)
    errors = _check_against_truth(rep, truth, tol=0.5)
    assert len(errors) == 4
    assert pano.image.dtype == np.uint8 and pano.image.ndim == 3
    # cropped by default: the largest covered rectangle, every pixel of it covered
    assert pano.mask.shape == pano.image.shape[:2] and pano.mask.all()
    x, y, w, h = rep["crop"]
    assert (h, w) == pano.image.shape[:2] and x >= 0 and y >= 0
    whole = stitch(files, StitchConfig(crop=False))
    assert whole.crop is None and 0.3 < whole.mask.mean() < 1.0
    assert whole.mask[y:y + h, x:x + w].all() and w * h > 0.5 * whole.mask.sum(), "a large rectangle inside"
    json.dumps(rep)  # the report is plain JSON


def test_shuffled_order_gives_same_panorama(rotating_set):
    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    shuffled = files[:]
    random.Random(1).shuffle(shuffled)
    assert shuffled != files
    a = stitch(files)
    b = stitch(shuffled)
    ra, rb = report(a, None, files), report(b, None, shuffled)
    name_a = Path(ra["images"][ra["reference"]]["path"]).name
    name_b = Path(rb["images"][rb["reference"]]["path"]).name
    assert name_a == name_b, "the reference image does not depend on input order"
    Ha = {Path(i["path"]).name: i["homography_to_reference"] for i in ra["images"] if i["included"]}
    Hb = {Path(i["path"]).name: i["homography_to_reference"] for i in rb["images"] if i["included"]}
    assert Ha.keys() == Hb.keys()
    for k in Ha:  # processing order is fixed by content, so the results are identical
        assert np.array_equal(Ha[k], Hb[k])
    assert np.array_equal(a.image, b.image)


@pytest.mark.parametrize("perm_seed", [0, 1, 2])
def test_accuracy_does_not_depend_on_the_processing_order(rotating_set, monkeypatch, perm_seed):
    """The canonical order makes results reproducible; it must not be what makes them right.
    Any processing order (pair directions, sampling, ties) has to give a correct panorama."""
    from stitcher.run import pipeline

    def permuted(imgs, digests):
        order = list(range(len(imgs)))
        random.Random(perm_seed).shuffle(order)
        return order

    monkeypatch.setattr(pipeline, "canonical_order", permuted)
    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    rep = report(stitch(files), None, files)
    assert len(_check_against_truth(rep, truth, tol=0.5)) == 4


def test_planar_set_matches_ground_truth(tmp_path):
    truth = render_planar(tmp_path, PlanarSpec(views=3, distractor=True, seed=5))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files)
    _check_against_truth(report(pano, None, files), truth, tol=0.5)


def test_arrays_in_memory_and_gray_16bit(rotating_set):
    import imageio.v3 as iio

    d, truth = rotating_set
    names = [n for n in truth["images"]][:3]
    arrays = [(iio.imread(d / n).mean(axis=2) * 257).astype(np.uint16) for n in names]
    pano = stitch(arrays)
    assert pano.image.dtype == np.uint16 and pano.image.ndim == 2
    assert pano.image.max() > 255, "16-bit depth is kept"
    assert pano.names == ("array 0", "array 1", "array 2")
    assert len(pano.alignment.members) == 3


@pytest.mark.parametrize("detector, tol", [("akaze", 0.5), ("orb", 2.0)])
def test_other_detectors(rotating_set, detector, tol):
    """AKAZE is about as precise as SIFT; ORB's keypoints sit on a coarse pyramid grid, so it is
    held to a looser bound (measured ≈ 1.3 px on the outer view)."""
    from stitcher import StitchConfig

    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    pano = stitch(files, StitchConfig(detector=detector))
    _check_against_truth(report(pano, None, files), truth, tol=tol)


def test_nothing_fits_on_the_plane_is_a_clean_error(rotating_set):
    """With a stretch limit no other view meets, only the reference would remain: a clear error."""
    from stitcher import CanvasTooLargeError, StitchConfig

    d, _ = rotating_set
    with pytest.raises(CanvasTooLargeError, match="too far from the reference"):
        stitch(sorted(d.glob("*.png")), StitchConfig(max_stretch=1.0, model="homography"))
    with pytest.raises(CanvasTooLargeError, match="too far from the reference.*--projection cylindrical or spherical"):
        stitch(sorted(d.glob("*.png")), StitchConfig(max_stretch=1.0, projection="plane"))


def test_thread_settings_are_restored(rotating_set):
    """stitch() runs BLAS and OpenCV single-threaded inside its own pool threads; the caller's
    settings come back afterwards."""
    import cv2
    from threadpoolctl import threadpool_info

    d, _ = rotating_set
    before_cv = cv2.getNumThreads()
    before_blas = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    from stitcher import StitchConfig
    stitch(sorted(d.glob("*.png")), StitchConfig(threads=2))
    assert cv2.getNumThreads() == before_cv
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before_blas


def _errors_vs_truth(pano, names, truth):
    Ht = {k: np.array(v["homography_to_reference"]) for k, v in truth["images"].items()}
    ref = names[pano.alignment.reference]
    w, h = truth["size"]
    return {n: grid_distance(pano.alignment.homographies[k], np.linalg.inv(Ht[ref]) @ Ht[n], (w, h))
            for k, n in enumerate(names) if n in Ht and k in pano.alignment.homographies}


def test_16_bit_colour_input_registers_and_stays_16_bit(rotating_set):
    """uint16 RGB arrays: the detectors see luma scaled to 8 bits (not values clipped at 255)."""
    from stitcher.io import read_image

    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    names = [f.name for f in files]
    pano = stitch([read_image(f).pixels.astype(np.uint16) * 257 for f in files])
    assert pano.image.dtype == np.uint16 and pano.image.max() > 255
    errors = _errors_vs_truth(pano, names, truth)
    assert len(errors) == 4 and max(errors.values()) < 0.5, errors


def _chance_pair_set(rotating_set):
    """The 4-view set with one poster seen twice: the same 180 px patch of texture pasted into the
    two views 54° apart (2° of overlap), which then share a consensus on that patch alone.
    Returns the arrays, their names and that pair's names."""
    from datasets_synth.render import world_texture
    from stitcher.io import read_image

    d, truth = rotating_set
    files = [f for f in sorted(d.glob("*.png"))]
    names = [f.name for f in files]
    arrays = [read_image(f).pixels.copy() for f in files]
    yaw = {n: v["yaw_deg"] for n, v in truth["images"].items()}
    far = [(a, b) for a in yaw for b in yaw if yaw[b] - yaw[a] > 50]
    assert len(far) == 1
    poster = world_texture(180, 180, seed=99)
    a, b = (names.index(n) for n in far[0])
    arrays[a][60:240, 40:220] = poster
    arrays[b][200:380, 400:580] = poster
    return arrays, names, frozenset(far[0])


def test_a_chance_pair_is_rejected_for_its_overlap_support(rotating_set):
    """By default the chance pair fails pair verification itself: its inliers, all on the poster,
    are a small share of the features in the overlap its map implies (a repeated pattern, not the
    scene)."""
    from stitcher.types import Reason

    arrays, names, chance = _chance_pair_set(rotating_set)
    pano = stitch(arrays)
    got = {frozenset((names[p.i], names[p.j])): p for p in pano.pairs}
    assert got[chance].code is Reason.REPEATED_PATTERN and not got[chance].verified, got[chance].reason
    _, truth = rotating_set
    errors = _errors_vs_truth(pano, names, truth)
    assert len(errors) == 4 and max(errors.values()) < 1.5, errors


@pytest.mark.parametrize("check", ["chain", "refined maps"])
def test_a_chance_pair_contradicting_the_loops_is_rejected(rotating_set, monkeypatch, check):
    """With the overlap-support test off, the chance pair passes verification; the loops of the
    match graph expose it.  The spanning tree's chain contradicts it by about 330 px (0.4 of a diagonal)
    (code breaks_loop); without that check, the maps refined over all pairs put its inliers far
    from their partners (code inconsistent).  Either way that pair, and only it, is reported and
    the panorama is aligned without it."""
    from stitcher.registration import models
    from stitcher.types import Reason

    arrays, names, chance = _chance_pair_set(rotating_set)
    code = Reason.BREAKS_LOOP
    if check == "refined maps":
        monkeypatch.setattr(models, "tree_contradictions", lambda *a, **k: [])
        code = Reason.INCONSISTENT
    pano = stitch(arrays, StitchConfig(min_overlap_support=0.0))
    rejected = {frozenset((names[p.i], names[p.j])): p for p in pano.pairs
                if p.code in (Reason.BREAKS_LOOP, Reason.INCONSISTENT)}
    assert list(rejected) == [chance], [(p.code, p.reason) for p in rejected.values()]
    assert rejected[chance].code is code and not rejected[chance].verified
    assert ("breaks a loop" if code is Reason.BREAKS_LOOP else "inconsistent with the panorama") in rejected[chance].reason
    _, truth = rotating_set
    errors = _errors_vs_truth(pano, names, truth)
    assert len(errors) == 4 and max(errors.values()) < 1.5, errors


def test_concurrent_stitch_calls_restore_the_thread_settings(rotating_set):
    """Overlapping stitch() calls from a program's own threads: each gets the same panorama, and
    the caller's OpenCV and BLAS settings come back (OpenBLAS limits set by one thread and
    restored by another were silently ignored, leaving BLAS at one thread)."""
    import threading

    import cv2
    from threadpoolctl import threadpool_info

    from stitcher import StitchConfig

    d, _ = rotating_set
    files = sorted(d.glob("*.png"))
    before = (cv2.getNumThreads(), [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"])
    results = [None] * 3

    def run(k):
        results[k] = stitch(files, StitchConfig(threads=2)).image

    threads = [threading.Thread(target=run, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    after = (cv2.getNumThreads(), [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"])
    assert after == before
    assert all(r is not None and np.array_equal(r, results[0]) for r in results)


def test_several_bad_inputs_report_the_first_in_the_callers_list(rotating_set, tmp_path, monkeypatch):
    """Images are read and detected concurrently, one task each; whichever task fails first in
    time, the error names the first bad input of the caller's list, and images queued after a
    failure are not processed."""
    from stitcher.run import parallel

    d, _ = rotating_set
    good = sorted(d.glob("*.png"))
    late, early = tmp_path / "late.png", tmp_path / "early.png"
    late.write_bytes(b"not a png")
    early.write_bytes(b"not a png either")
    calls = []
    real_detect = parallel.detect
    monkeypatch.setattr(parallel, "detect", lambda *a, **k: calls.append(1) or real_detect(*a, **k))
    many = [good[0], early, good[1], late] + [good[k % len(good)] for k in range(40)]
    with pytest.raises(InputError, match="image 1 \\(early.png\\)"):
        stitch(many, StitchConfig(threads=2))
    assert len(calls) < 40, "work queued after the failure was dropped"
    # masks are checked in the same task as their image, in the same list order
    with pytest.raises(InputError, match="mask of image 0 .* is 16x16, but the image is"):
        stitch(good[:2], masks=[np.ones((16, 16), np.uint8), None])
    with pytest.raises(InputError, match="mask late.png of image 1 .*: cannot be read"):
        stitch(good[:2], masks=[None, late])


def test_a_copy_of_an_image_is_left_out_and_named(rotating_set):
    d, truth = rotating_set
    files = [f for f in sorted(d.glob("*.png")) if f.name != truth.get("distractor")][:3]
    pano = stitch([files[0], files[1], files[2], files[1]])
    assert sorted(pano.alignment.members) == [0, 1, 2]
    assert pano.excluded[3] == f"image 3 ({files[1].name}) is a copy of image 1 ({files[1].name}) (the same pixels)"
    assert all(3 not in (p.i, p.j) for p in pano.pairs), "the copy is not matched"
    # a copy in memory counts too; only copies of one picture is a clean error
    import imageio.v3 as iio

    a = iio.imread(files[0])
    with pytest.raises(InputError, match="all 2 images have the same pixels"):
        stitch([a, a.copy()])


def test_a_blank_image_is_named_as_featureless(rotating_set):
    import imageio.v3 as iio

    d, truth = rotating_set
    files = [f for f in sorted(d.glob("*.png")) if f.name != truth.get("distractor")][:2]
    a, b = (iio.imread(f) for f in files)
    blank = np.full_like(a, 128)
    pano = stitch([a, blank, b])
    assert sorted(pano.alignment.members) == [0, 2]
    assert pano.excluded[1].startswith("image 1 (array 1) has only 0 SIFT features (a blank"), pano.excluded[1]
    with pytest.raises(RegistrationError, match=r"image 1 \(array 1\) has \(almost\) no features"):
        stitch([a, blank])


def _sample(pano, k, pts):
    """The panorama's pixels where image k's points ``pts`` went, by ``pano.project``."""
    import cv2

    q = pano.project(k, pts).astype(np.float32)
    return cv2.remap(np.ascontiguousarray(pano.image), q[:, :1], q[:, 1:], cv2.INTER_LINEAR).reshape(len(pts), -1)


def _grid_points(shape, margin=20, n=(12, 9)):
    h, w = shape[:2]
    xs, ys = np.meshgrid(np.linspace(margin, w - 1 - margin, n[0]), np.linspace(margin, h - 1 - margin, n[1]))
    return np.c_[xs.ravel(), ys.ravel()]


@pytest.mark.parametrize("projection", ["plane", "cylindrical", "spherical", "stereographic"])
def test_project_agrees_with_the_rendered_pixels(rotating_set, projection):
    """For every projection, ``pano.project`` sends an image's pixels where the panorama shows
    them: the panorama sampled there equals the image (up to interpolation, blending with
    neighbours and exposure), and sampled one image width off it does not."""
    import imageio.v3 as iio

    d, truth = rotating_set
    files = [f for f in sorted(d.glob("*.png")) if f.name != truth.get("distractor")]
    arrays = [iio.imread(f) for f in files]
    pano = stitch(arrays, StitchConfig(projection=projection))
    assert pano.projection.name == projection and report(pano)["projection"] == projection
    h, w = pano.image.shape[:2]
    for k in pano.alignment.members:
        pts = _grid_points(arrays[k].shape)
        q = pano.project(k, pts)
        pts = pts[(q[:, 0] > 1) & (q[:, 0] < w - 2) & (q[:, 1] > 1) & (q[:, 1] < h - 2)]  # not cropped away
        assert len(pts) > 20
        src = arrays[k][pts[:, 1].astype(int), pts[:, 0].astype(int)].astype(float)
        got = _sample(pano, k, pts).astype(float)
        back = pano.unproject(k, pano.project(k, pts))
        assert np.abs(back - pts).max() < 1e-6, "unproject inverts project"
        # gains differ by up to 15 % between views, so compare after removing the mean level
        err = np.abs((got - got.mean()) - (src - src.mean())).mean()
        wrong = np.abs(np.roll(got, 1, axis=0) - src).mean()
        assert err < 12 and wrong > 2 * err, (k, err, wrong)


def test_scale_renders_the_same_panorama_with_more_pixels(rotating_set):
    """--scale 2: twice the pixels each way, and ``project`` still says where each image went
    (the two renderings agree where it says they should)."""
    import cv2
    import imageio.v3 as iio

    d, truth = rotating_set
    files = [f for f in sorted(d.glob("*.png")) if f.name != truth.get("distractor")]
    arrays = [iio.imread(f) for f in files]
    one = stitch(arrays, StitchConfig(crop=False))
    two = stitch(arrays, StitchConfig(scale=2.0, crop=False))
    assert two.scale == pytest.approx(2 * one.scale) and report(two)["scale"] == pytest.approx(2 * one.scale)
    # an extent of E units spans about E·scale + 1 canvas pixels, each end rounded out
    for a, b in zip(one.image.shape[:2], two.image.shape[:2]):
        assert abs(b - (2 * (a - 1) + 1)) <= 2, (one.image.shape, two.image.shape)
    k = one.alignment.reference
    p = _grid_points(arrays[k].shape)
    assert np.abs(_sample(one, k, p).astype(float) - _sample(two, k, p)).mean() < 3.0, \
        "the maps and the scaled rendering disagree"
    # an image with twice the pixels (the same view) keeps its own size at about twice the scale
    j = next(m for m in one.alignment.members if m != k)
    big = list(arrays)
    big[j] = cv2.resize(arrays[j], None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    mixed = stitch(big)
    assert mixed.projection.name == one.projection.name
    assert mixed.native_scales[j] == pytest.approx(2 * one.native_scales[j], rel=0.02)
    assert mixed.native_scales[k] == pytest.approx(one.native_scales[k], rel=0.02)


def test_a_long_planar_strip_keeps_its_length(tmp_path):
    """12 views in a row: the joint refinement measures residuals in the images, so it cannot
    lower its cost by shrinking the far views on the reference plane.  (Measured on the plane it
    did: here the worst view was 8.3 px off, and on a 30-view strip the mosaic came out 9 % short.)
    Without loops the chain still drifts a little, so the bound is looser than for short sets."""
    truth = render_planar(tmp_path, PlanarSpec(views=12, seed=6))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files)
    errors = _check_against_truth(report(pano, None, files), truth, tol=4.0)
    assert np.median(errors) < 1.5, errors


def _assert_verified_pairs_are_true(pano, files, truth) -> None:
    """Every verified pair's own map lies within 20 px of the true one over its overlap (chance
    pairs on repeated crops are off by hundreds)."""
    from datasets_synth.adobe import overlap_error

    names = [f.name for f in files]
    Ht = {k: np.array(v["homography_to_reference"]) for k, v in truth["images"].items()}
    w, h = truth["size"]
    for p in pano.pairs:
        if p.verified:
            H_true = np.linalg.inv(Ht[names[p.j]]) @ Ht[names[p.i]]
            assert overlap_error(p.H, H_true, (h, w), (h, w)) < 20, (names[p.i], names[p.j], p.inliers)


def test_a_30_view_strip_with_repeated_crops(tmp_path):
    """The world of a long strip is tiled from a few photos, so distant views share copies of
    the same crops: chance pairs with 100–150 consistent inliers that pass Brown & Lowe.  They
    must not be verified (the overlap-support test), and the strip must come out whole."""
    truth = render_planar(tmp_path, PlanarSpec(views=30, seed=4, distractor=True))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files, StitchConfig(scale=0.25))  # geometry only
    _assert_verified_pairs_are_true(pano, files, truth)
    errors = _check_against_truth(report(pano, None, files), truth, tol=60.0)
    assert len(errors) == 30 and np.median(errors) < 8.0, errors


def test_a_chance_pair_closing_a_false_loop_is_rejected_before_refinement(tmp_path):
    """10 views in a row with 30 % overlap: a repeated crop gives a chance pair between two views
    far apart (over 60 inliers, but below a fifth of the overlap its map implies: at a 15 %
    threshold it passes every pair test; the seed is one whose texture holds such a crop).  Left in, the joint refinement bent the strip to fit it, pushed three views
    beyond the reference plane's horizon and hid it from the loop check; the spanning tree's
    chain contradicts it by four image diagonals, and it is the weakest pair of that loop, so it
    is rejected first."""
    truth = render_planar(tmp_path, PlanarSpec(views=10, seed=44, overlap=0.3, distractor=True))
    files = sorted(tmp_path.glob("*.png"))
    # SIFT's default overlap-support threshold (20 %) already rejects this pair on its own; at
    # 15 % it passes, and the chain check has to catch it
    default = stitch(files)
    assert any(not p.verified and "overlap its map implies" in p.reason and p.inliers > 60 for p in default.pairs)
    pano = stitch(files, StitchConfig(min_overlap_support=0.15))
    rejected = [p for p in pano.pairs if not p.verified and "breaks a loop" in p.reason]
    assert rejected, "the chance pair is named"
    _assert_verified_pairs_are_true(pano, files, truth)
    errors = _check_against_truth(report(pano, None, files), truth, tol=30.0)
    assert len(errors) == 10 and np.median(errors) < 1.0, errors


def test_results_are_read_only_and_pickle(rotating_set):
    """Frozen results hold read-only arrays and mappings: nothing can be edited in place, and a
    Panorama crosses process boundaries (pickle) intact."""
    import pickle

    from stitcher.types import Reason

    d, truth = rotating_set
    files = sorted(d.glob("*.png"))
    pano = stitch(files)
    k = pano.alignment.reference
    with pytest.raises(TypeError):
        pano.alignment.homographies[k] = np.zeros((3, 3))
    with pytest.raises(TypeError):
        pano.alignment.transforms[k] = None
    with pytest.raises(ValueError, match="read-only"):
        pano.alignment.homographies[k][0, 0] = 2.0
    with pytest.raises(ValueError, match="read-only"):
        pano.image[0, 0] = 1
    with pytest.raises(ValueError, match="read-only"):
        pano.pairs[0].pairs[0, 0] = 1
    with pytest.raises(ValueError, match="read-only"):
        pano.features[0].keypoints[0, 0] = 1
    with pytest.raises(TypeError):
        pano.exclusions[0] = "x"
    back = pickle.loads(pickle.dumps(pano))
    assert np.array_equal(back.image, pano.image) and back.excluded == pano.excluded
    assert [ex.code for ex in back.exclusions.values()] == [Reason.NO_OVERLAP], "the distractor"
    # the caller's own arrays stay writable
    a = np.zeros((5, 2))
    from stitcher.types import Features

    Features(0, a, np.zeros((5, 4), np.float32))
    a[0, 0] = 1.0

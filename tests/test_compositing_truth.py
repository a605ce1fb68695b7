"""Compositing scored against ground truth: synthetic rotating-camera sets whose true panorama
``datasets_synth.render.true_view`` renders for any projection, size and crop.

Exposure: known gains recovered, every image's exposure agreeing in the output.  Seams: an
object pasted into one view only (it "moved") comes out whole or not at all.  Blending: the
default compositor beats the plain feathering it replaced.  Tiles, depths, alpha, crop.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import imageio.v3 as iio
import numpy as np
import pytest

from datasets_synth.metrics import panorama_rays
from datasets_synth.render import OBJECT_RGB, RotatingSpec, render_rotating, true_view
from stitcher import StitchConfig, compose, stitch
from stitcher.compositing.crop import largest_rectangle
from stitcher.compositing.plan import plan
from stitcher.compositing.render import Settings, compose_panorama


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------
def rays(pano, truth, files) -> np.ndarray:
    """(h, w, 3) viewing directions of the panorama's pixels in its reference camera's frame."""
    if hasattr(pano.alignment.transforms[pano.alignment.reference], "R"):
        return panorama_rays(pano)
    # the homography model's world is the reference image's pixel plane
    return panorama_rays(pano, np.asarray(truth["images"][Path(files[pano.alignment.reference]).name]["K"]))


def truth_of(pano, truth, files) -> np.ndarray:
    return true_view(truth, rays(pano, truth, files), Path(files[pano.alignment.reference]).name)


def psnr(pano, truth, files, exclude=None) -> float:
    """PSNR against the true panorama over the covered pixels (away from the border, and from
    ``exclude``), after one gain per channel (the panorama's overall exposure is free)."""
    tv = truth_of(pano, truth, files)
    m = cv2.erode(pano.mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    if exclude is not None:
        m &= ~exclude
    a, b = pano.image[m].astype(np.float64), tv[m].astype(np.float64)
    g = (a * b).sum(0) / (b * b).sum(0)
    return float(10 * np.log10(255.0**2 / ((a - b * g) ** 2).mean()))


def turned(alignment, pixels: float, seed: int = 0):
    """The alignment with every camera but the reference's turned by ``pixels`` (yaw, at its
    focal length), either way: a small misalignment."""
    rng = np.random.default_rng(seed)

    def yaw(t):
        a = rng.choice([-1.0, 1.0]) * pixels / t.focal
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        return dataclasses.replace(t, R=R @ t.R)

    tr = {k: t if k == alignment.reference else yaw(t) for k, t in alignment.transforms.items()}
    return dataclasses.replace(alignment, transforms=tr)


@pytest.fixture(scope="module")
def moving_set(tmp_path_factory):
    """Four views with exposure differences, vignetting and an object in one view only."""
    d = tmp_path_factory.mktemp("moving")
    truth = render_rotating(d, RotatingSpec(views=4, step_deg=18, seed=3, vignetting=0.25, moving_object=True))
    files = sorted(d.glob("*.png"))
    base = stitch(files, StitchConfig(crop=False))
    assert base.alignment.model == "rotation" and len(base.alignment.members) == 4
    return files, truth, base.alignment


def _object_footprint(pano, files, truth):
    """The panorama pixels the moving object's box maps to (inside it by 3 px, stripes left out),
    and a mask of its neighbourhood."""
    mv = truth["moving"]
    k = [f.name for f in files].index(mv["view"])
    x, y, w, h = mv["box"]
    xs, ys = np.meshgrid(np.arange(x + 3, x + w - 3), np.arange(y + 3, y + h - 3))
    keep = ys % 8 != 0  # not on a stripe
    pts = np.c_[xs[keep], ys[keep]].astype(float)
    q = np.rint(pano.project(k, pts)).astype(int)
    near = np.zeros(pano.mask.shape, np.uint8)
    near[q[:, 1], q[:, 0]] = 1
    return q, cv2.dilate(near, np.ones((15, 15), np.uint8)) > 0


def _object_verdict(pano, files, truth) -> tuple[float, float]:
    """(share of the object's pixels showing the object, share showing the background)."""
    q, _ = _object_footprint(pano, files, truth)
    got = pano.image[q[:, 1], q[:, 0]].astype(np.float64)
    tv = truth_of(pano, truth, files)[q[:, 1], q[:, 0]]
    m = pano.mask
    g = (pano.image[m].astype(float) * truth_of(pano, truth, files)[m]).sum(0) / (truth_of(pano, truth, files)[m] ** 2).sum(0)
    obj = np.abs(got - np.asarray(OBJECT_RGB)).max(axis=1) < 45
    bg = np.abs(got - tv * g).max(axis=1) < 45
    return float(obj.mean()), float(bg.mean())


# --------------------------------------------------------------------------------------------
# Exposure
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def gain_set(tmp_path_factory):
    d = tmp_path_factory.mktemp("gains")
    truth = render_rotating(d, RotatingSpec(views=5, step_deg=18, seed=3, gain_range=(0.8, 1.2)))
    return sorted(d.glob("*.png")), truth


def test_known_gains_are_recovered_and_exposures_agree(gain_set):
    """Relative gains within 2 % of the truth's; in the output, panorama / (source / true gain)
    is the same for every image within 3 %."""
    files, truth = gain_set
    pano = stitch(files, StitchConfig(crop=False))
    true = np.array([truth["images"][f.name]["gain"] for f in files])
    assert true.max() / true.min() > 1.2, "the set has exposure differences to correct"
    est = np.array([pano.gains[k] for k in range(len(files))])  # (images, 3)
    prod = est * true[:, None]
    rel = prod / prod.mean(axis=0)
    assert np.abs(rel - 1).max() < 0.02, rel
    # the output: every image's pixels, divided by what the image saw without its gain
    def agreement(p) -> float:
        ratios = []
        for k, f in enumerate(files):
            src = iio.imread(f).astype(np.float64)
            h, w = src.shape[:2]
            xs, ys = np.meshgrid(np.linspace(40, w - 41, 16), np.linspace(40, h - 41, 12))
            pts = np.c_[xs.ravel(), ys.ravel()]
            q = p.project(k, pts).astype(np.float32)
            got = cv2.remap(np.ascontiguousarray(p.image), q[:, :1], q[:, 1:], cv2.INTER_LINEAR).reshape(-1, 3)
            seen = src[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)] / true[k]
            ok = (seen > 30).all(axis=1) & (seen < 200).all(axis=1)
            ratios.append(np.median(got[ok].sum(axis=1) / seen[ok].sum(axis=1)))
        return float(np.max(ratios) / np.min(ratios))

    assert agreement(pano) < 1.03
    # without compensation the images keep their own exposures, which this measure sees: the
    # 20 % spread of the rendered gains shows in the output
    plain = stitch(files, StitchConfig(crop=False, exposure="none"))
    assert all(np.allclose(plain.gains.get(k, 1.0), 1.0) for k in range(len(files)))
    assert agreement(plain) > 1.1, agreement(plain)


def test_vignetting_is_measured_and_corrected(tmp_path):
    """The renderer darkens each view by 1 − v r² (r = 1 at the corners); the fitted correction
    exp(a r² + b r⁴) undoes it within 3 % out to the corners, and the panorama gets closer to the
    truth (the block grid on top does no harm)."""
    v = 0.35
    truth = render_rotating(tmp_path, RotatingSpec(views=4, step_deg=18, seed=4, vignetting=v))
    files = sorted(tmp_path.glob("*.png"))
    base = stitch(files, StitchConfig(crop=False))
    scores = {}
    for mode in ("gain", "vignetting", "blocks"):
        pano = compose(files, base.alignment, StitchConfig(crop=False, exposure=mode))
        scores[mode] = psnr(pano, truth, files)
        if mode == "vignetting":
            a, b = pano.vignetting
            r2 = np.linspace(0, 1, 11)
            fix = np.exp((a + b * r2) * r2) * (1 - v * r2)
            assert np.abs(fix / fix[0] - 1).max() < 0.03, fix
    assert scores["vignetting"] > scores["gain"] + 1.0 and scores["blocks"] > scores["gain"] + 1.0, scores


# --------------------------------------------------------------------------------------------
# Seams and blending
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("misalignment", [0.0, 0.7])
@pytest.mark.parametrize("seams,blend", [("dp", "multiband"), ("graphcut", "multiband"), ("dp", "none")])
def test_moving_object_is_whole_or_absent(moving_set, seams, blend, misalignment):
    files, truth, alignment = moving_set
    pano = compose(files, turned(alignment, misalignment), StitchConfig(crop=False, seams=seams, blend=blend))
    obj, bg = _object_verdict(pano, files, truth)
    assert obj > 0.9 or bg > 0.9, f"the object is cut or ghosted: {obj:.0%} object, {bg:.0%} background"


def test_seams_found_on_a_shrunk_overview_keep_the_object_whole(moving_set):
    """A large set's seams are found on views shrunk onto a coarser grid: still whole or absent,
    and the panorama as good against the truth (within 0.3 dB)."""
    from stitcher.compositing.overview import build_overview, overview_factor
    from stitcher.compositing.seams import SEAM_PIXELS

    files, truth, alignment = moving_set
    shifted = turned(alignment, 0.7)
    # the overview's pixels, as the compositor builds it
    shapes = {k: iio.imread(files[k]).shape[:2] for k in shifted.members}
    rendered, projection, canvas, native = plan(shifted, shapes, {k: str(k) for k in shapes}, StitchConfig(crop=False))
    pixels = {k: iio.imread(files[k]) for k in rendered.members}
    ov = build_overview(pixels, rendered.transforms, projection, canvas, overview_factor(canvas, shapes, native),
                        {k: 255.0 for k in pixels})
    views = sum(v.weight.size for vs in ov.views.values() for v in vs)
    assert views <= SEAM_PIXELS, "this small set's seams use the whole overview"
    full = compose(files, shifted, StitchConfig(crop=False))
    shrunk = compose(files, shifted, StitchConfig(crop=False), tuning={"seam_pixels": views // 9})  # 3x each way
    obj, bg = _object_verdict(shrunk, files, truth)
    assert obj > 0.9 or bg > 0.9, f"the object is cut or ghosted: {obj:.0%} object, {bg:.0%} background"
    assert not np.array_equal(shrunk.image, full.image), "the shrunk seams differ"
    assert psnr(shrunk, truth, files) > psnr(full, truth, files) - 0.3


def test_feathering_ghosts_the_moving_object(moving_set):
    """What the seams prevent: averaged across the overlap, the object is neither there nor gone."""
    files, truth, alignment = moving_set
    pano = compose(files, alignment, StitchConfig(crop=False, seams="none", blend="feather"))
    obj, bg = _object_verdict(pano, files, truth)
    assert obj < 0.5 and bg < 0.5, (obj, bg)


def test_default_compositing_beats_plain_feathering(moving_set):
    """Gains, seams and multi-band against the compositor they replace (feathering, no exposure
    compensation) on the set with exposure differences, vignetting, a moved object and a
    0.7-pixel misalignment: higher PSNR against the true panorama."""
    files, truth, alignment = moving_set
    shifted = turned(alignment, 0.7)
    default = compose(files, shifted, StitchConfig(crop=False))
    plain = compose(files, shifted, StitchConfig(crop=False, exposure="none", seams="none", blend="feather"))
    assert psnr(default, truth, files) > psnr(plain, truth, files) + 1.0


def test_tiles_blend_like_one_region(moving_set):
    """The multi-band blender on 64-pixel tiles (each with its 128-pixel margin) equals one
    region over the whole canvas, to rounding; so does feathering by strips."""
    files, truth, alignment = moving_set
    images = {k: iio.imread(files[k]) for k in alignment.members}
    shapes = {k: a.shape[:2] for k, a in images.items()}
    alignment, projection, canvas, native = plan(alignment, shapes, {k: str(k) for k in images}, StitchConfig())
    whole = compose_panorama(images, alignment.transforms, projection, canvas, Settings(tile=1 << 20), native)
    tiled = compose_panorama(images, alignment.transforms, projection, canvas, Settings(tile=64), native)
    diff = np.abs(whole.image.astype(int) - tiled.image.astype(int))
    assert (whole.mask == tiled.mask).all() and diff.max() <= 1 and (diff > 0).mean() < 0.01


# --------------------------------------------------------------------------------------------
# Depths and alpha
# --------------------------------------------------------------------------------------------
def test_sixteen_bit_and_float_keep_their_depth(moving_set, tmp_path):
    files, truth, alignment = moving_set
    eight = compose(files, alignment, StitchConfig(crop=False))
    sixteen = compose([iio.imread(f).astype(np.uint16) * 257 for f in files], alignment, StitchConfig(crop=False))
    floats = compose([iio.imread(f).astype(np.float32) / 255 for f in files], alignment, StitchConfig(crop=False))
    assert sixteen.image.dtype == np.uint16 and floats.image.dtype == np.float32
    assert np.abs(sixteen.image / 257.0 - eight.image).mean() < 0.6
    assert np.abs(floats.image * 255.0 - eight.image).mean() < 0.6
    assert sixteen.image.max() > 255 * 100, "the values span the 16-bit range"


def test_transparent_pixels_never_show(moving_set):
    """RGBA inputs: pixels with alpha 0 (painted green here) contribute nothing, with every
    blend; the alpha output marks the covered pixels."""
    files, truth, alignment = moving_set
    rgba = []
    for f in files:
        a = iio.imread(f)
        alpha = np.full(a.shape[:2], 255, np.uint8)
        alpha[:, :60] = 0
        a = a.copy()
        a[:, :60] = (0, 255, 0)
        rgba.append(np.dstack([a, alpha]))
    def green(img):
        rgb = img[..., :3].astype(int)
        return int(((rgb[..., 1] > 200) & (rgb[..., 0] < 60) & (rgb[..., 2] < 60)).sum())

    for blend in ("multiband", "feather", "none"):
        pano = compose(rgba, alignment, StitchConfig(crop=False, blend=blend, alpha=True))
        img = pano.image
        assert img.shape[2] == 4
        # the scene has a few green blobs of its own: no more green than without the painted strips
        plain = compose(files, alignment, StitchConfig(crop=False, blend=blend))
        assert green(img) <= green(plain.image) + 20, f"{blend}: transparent pixels show"
        assert ((img[..., 3] > 0) == pano.mask).all()


# --------------------------------------------------------------------------------------------
# Crop
# --------------------------------------------------------------------------------------------
def _brute_largest(mask):
    best = 0
    H, W = mask.shape
    for y0 in range(H):
        for y1 in range(y0 + 1, H + 1):
            cols = mask[y0:y1].all(axis=0)
            run = 0
            for c in cols:
                run = run + 1 if c else 0
                best = max(best, run * (y1 - y0))
    return best


def test_largest_rectangle_is_the_largest():
    rng = np.random.default_rng(0)
    for _ in range(30):
        m = rng.random((14, 17)) < 0.8
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)) > 0
        r = largest_rectangle(m)
        best = _brute_largest(m)
        if best == 0:
            assert r is None
            continue
        x, y, w, h = r
        assert m[y:y + h, x:x + w].all() and w * h == best


@pytest.mark.parametrize("case", ["empty", "full", "one pixel", "holes", "two pieces", "ring", "thin"])
def test_largest_rectangle_corner_cases(case):
    m = np.zeros((600, 900), bool)
    if case == "full":
        m[:] = True
    elif case == "one pixel":
        m[300, 450] = True
    elif case == "holes":
        m[50:550, 100:800] = True
        m[200:220, 300:330] = False
        m[400, 600] = False
    elif case == "two pieces":
        m[10:100, 10:100] = True
        m[200:500, 300:800] = True
    elif case == "ring":
        m[100:500, 100:800] = True
        m[150:450, 150:750] = False
    elif case == "thin":
        m[300, :] = True
    r = largest_rectangle(m)
    if case == "empty":
        assert r is None
        return
    x, y, w, h = r
    assert m[y:y + h, x:x + w].all()
    expect = {"full": 600 * 900, "one pixel": 1, "two pieces": 300 * 500, "thin": 900, "ring": 700 * 50}
    if case in expect:
        assert w * h == expect[case], (case, r)
    if case == "holes":
        assert w * h >= 0.45 * 500 * 700 and not (x <= 300 < x + w and y <= 200 < y + h and x <= 329 < x + w)


def test_crop_of_a_full_turn_and_of_one_image(tmp_path):
    """Cropping never throws: a full 360° turn (asked for explicitly) and a single image."""
    render_rotating(tmp_path, RotatingSpec(views=8, full_turn=True, focal=420, seed=5, size=(480, 360)))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files, StitchConfig(crop=True))
    assert pano.wrap and pano.crop is not None and pano.mask.all()
    assert pano.image.shape[1] == pano.crop[2] and pano.crop[2] > 0.9 * (2 * np.pi * pano.scale)
    k = pano.alignment.reference
    image = iio.imread(files[k])
    alone = dataclasses.replace(pano.alignment, members=(k,), transforms={k: pano.alignment.transforms[k]})
    _, projection, canvas, native = plan(alone, {k: image.shape[:2]}, {k: "one"}, StitchConfig(projection="plane"))
    one = compose_panorama({k: image}, alone.transforms, projection, canvas, Settings(crop=True), native)
    x, y, w, h = one.crop
    assert one.mask.all() and w * h > 0.97 * image.shape[0] * image.shape[1]


def test_a_coarse_scale_is_low_pass_filtered(moving_set):
    """--scale 0.25: each image is area-averaged before warping, so the panorama matches the
    full-resolution one shrunk by area averaging far better than plain bilinear sampling does
    (which aliases the fine texture)."""
    files, truth, alignment = moving_set
    cfg = dict(crop=False, exposure="none", seams="none", blend="feather")
    full = compose(files, alignment, StitchConfig(**cfg))
    coarse = compose(files, alignment, StitchConfig(scale=0.25, **cfg))
    aliased = compose(files, alignment, StitchConfig(scale=0.25, **cfg), tuning={"prefilter": float("inf")})
    h, w = coarse.image.shape[:2]
    # the full panorama's pixels under the coarse one's (offsets agree to a coarse pixel's fraction)
    x0, y0 = (np.asarray(coarse.offset) - np.asarray(full.offset)) * full.scale
    M = np.array([[full.scale / coarse.scale, 0, x0], [0, full.scale / coarse.scale, y0]])
    ref = cv2.warpAffine(cv2.GaussianBlur(full.image, (0, 0), 1.6), M, (w, h), flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)
    inner = cv2.erode(coarse.mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0

    def err(p):
        return np.abs(p.image.astype(float) - ref)[inner].mean()

    assert err(coarse) < 0.7 * err(aliased), (err(coarse), err(aliased))


def _tilting_strip(width=1200, height=400, band=100, flat=800, drop=150):
    """A sweep's covered area: a band ``band`` px tall, level for ``flat`` px, then sloping down by
    ``drop`` px to the end (a pan that tilts at its end)."""
    m = np.zeros((height, width), bool)
    x = np.arange(width)
    top = 100 + np.where(x < flat, 0.0, drop * (x - flat) / (width - flat))
    ys = np.arange(height)[:, None]
    m[(ys >= top[None, :]) & (ys < top[None, :] + band)] = True
    return m


def _tallest(m, min_width):
    """Brute force: the height of the tallest all-covered rectangle of ``m`` at least
    ``min_width`` wide."""
    def longest_run(row):
        d = np.diff(np.r_[0, row.astype(np.int8), 0])
        return int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max(initial=0))

    best = 0
    for y0 in range(m.shape[0]):
        cols = np.ones(m.shape[1], bool)
        for y1 in range(y0 + 1, m.shape[0] + 1):
            cols &= m[y1 - 1]
            if longest_run(cols) < min_width:
                break  # taller only gets narrower
            best = max(best, y1 - y0)
    return best


def test_the_crop_of_a_sweep_keeps_its_span_and_its_height():
    """A strip that bends gently at its end keeps 90 % of its span; one that bends further would
    keep a sliver at 90 % (the tallest such rectangle is under 60 % of the strip's thickness), so
    it gives up span for height: at least 60 % of the thickness and half the span; a band that
    runs diagonally keeps no picture at all, and is not cropped, with the reason.  Upright, the
    same."""
    from stitcher.compositing.crop import PICTURE_SHARE, SWEEP_SHARE, crop_rectangle, sweep, thickness

    gentle = _tilting_strip(drop=20)
    direction, span = sweep(gentle)
    assert direction == "horizontal" and thickness(gentle, direction) == 100
    x, y, w, h = largest_rectangle(gentle)
    assert gentle[y:y + h, x:x + w].all() and w >= SWEEP_SHARE * span - 4 and h >= 80
    m = _tilting_strip()  # 150 px down over the last 400 of 1200
    direction, span = sweep(m)
    thick = thickness(m, direction)
    assert _tallest(m, int(SWEEP_SHARE * span)) < PICTURE_SHARE * thick  # what the 90 % rule kept
    x, y, w, h = largest_rectangle(m)
    assert m[y:y + h, x:x + w].all() and h >= PICTURE_SHARE * thick - 2 and w >= 0.5 * span
    assert largest_rectangle(m, keep_sweep=False)[2] < w  # and still more of the sweep than the plain largest
    xt, yt, wt, ht = largest_rectangle(m.T)  # upright: a vertical sweep
    assert m.T[yt:yt + ht, xt:xt + wt].all() and wt >= PICTURE_SHARE * thick - 2 and ht >= 0.5 * span
    diagonal = np.zeros((700, 1200), bool)
    for x in range(1200):
        diagonal[x // 2: x // 2 + 100, x] = True
    rect, why = crop_rectangle(diagonal)
    assert rect is None and why.startswith("no crop: the horizontal sweep bends too far"), why


def test_a_rendered_pan_that_tilts_far_at_its_end_keeps_a_picture(tmp_path):
    """Twelve 320 × 240 views 14° apart whose last four tilt down by up to 40° (a canyon pan):
    keeping 90 % of the sweep's span would keep under 60 % of the strip's thickness (a sliver),
    so the crop keeps 60 % of the thickness and as much of the span as that allows (79 %), and
    the report says what it kept."""
    from stitcher.compositing.crop import PICTURE_SHARE, SWEEP_SHARE, sweep, thickness
    from stitcher.report import report

    render_rotating(tmp_path, RotatingSpec(views=12, step_deg=14.0, size=(320, 240), focal=300.0, jitter_deg=0.5,
                                           pitch_ramp_deg=40.0, seed=6))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files, StitchConfig(projection="cylindrical", warp="global"))
    assert len(pano.alignment.members) == 12
    full = compose(files, pano.alignment, StitchConfig(projection="cylindrical", crop=False))
    covered = np.asarray(full.mask) > 0
    direction, span = sweep(covered)
    thick = thickness(covered, direction)
    assert direction == "horizontal"
    assert 2 * _tallest(covered[::2, ::2], int(SWEEP_SHARE * span / 2)) < PICTURE_SHARE * thick  # the 90 % rule's sliver
    x, y, w, h = pano.crop
    assert covered[y:y + h, x:x + w].mean() > 0.999
    assert h >= PICTURE_SHARE * thick - 4 and w >= 0.5 * span, (pano.crop, span, thick)
    note = report(pano, None, files)["crop_note"]
    assert note.startswith("a horizontal sweep: the crop keeps") and "of the strip's thickness" in note, note


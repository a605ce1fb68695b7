"""Scenes that broke a stitcher tested only on its own renderer: content repeated around the turn
(the same poster on several walls, a tiled floor, a row of identical façades), a hand-held turn
with parallax, a distorting lens nobody declared, and odd images among good ones.  Every one is
scored against the rendered truth, in degrees."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from datasets_synth.render import CourtyardSpec, RotatingSpec, render_courtyard, render_rotating, sphere_spec
from stitcher import StitchConfig, stitch
from stitcher.errors import InputError
from stitcher.types import Reason

#: The panorama at a quarter of its resolution: these tests check the geometry, which compositing
#: does not change (and is most of a large set's time).
GEOMETRY = StitchConfig(scale=0.25)


def _angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _rotation_errors(pano, truth, names) -> list[float]:
    """Errors (degrees) of every relative rotation R_b R_aᵀ between included views."""
    al = pano.alignment
    T = truth["images"]
    idx = sorted(al.members)
    return [_angle((np.asarray(al.transforms[b].R) @ np.asarray(al.transforms[a].R).T)
                   @ (np.array(T[names[b]]["R"]) @ np.array(T[names[a]]["R"]).T).T)
            for a in idx for b in idx if a < b]


def _apart(truth, names, p) -> float:
    """How far apart (degrees) the optical axes of a pair's two views truly are."""
    T = truth["images"]
    return _angle(np.array(T[names[p.j]]["R"]) @ np.array(T[names[p.i]]["R"]).T)


def _render(tmp_path, spec):
    truth = render_rotating(tmp_path, spec)
    files = sorted(tmp_path.glob("*.png"))
    return files, [f.name for f in files], truth


#: 12 views 30° apart around a full turn, an 83° lens (f = 362 px at 640 × 480), pitch and roll
#: jitter and exposure differences: neighbours overlap by about 64 %.
TURN = dict(views=12, full_turn=True, focal=361.7, jitter_deg=1.0, gain_range=(0.8, 1.2))


@pytest.mark.parametrize("content", [dict(repeat=3, seed=1), dict(pattern="facades", seed=2),
                                     dict(pattern="floor", seed=3)], ids=["posters", "facades", "floor"])
def test_a_full_turn_whose_scene_repeats_itself(tmp_path, content):
    """Views 90–180° apart share a picture, a façade or the floor's tiles and reach a consensus
    with hundreds of inliers; every view still lands where it belongs, and the chance pairs are
    named.  Those below a fifth of their overlap's features are rejected on their evidence (their
    inliers cover a part of the overlap, where the images disagree); those above it (identical
    façades fill a third of a view) pass pair verification, and the cameras the other pairs agree
    on take them out."""
    files, names, truth = _render(tmp_path, RotatingSpec(**TURN, **content))
    pano = stitch(files, GEOMETRY)
    assert sorted(pano.alignment.members) == list(range(12)), pano.excluded
    assert pano.alignment.model == "rotation" and pano.wrap, pano.alignment.note
    errors = _rotation_errors(pano, truth, names)
    assert np.median(errors) <= 0.1 and max(errors) < 0.5, (np.median(errors), max(errors))
    for p in pano.pairs:
        if p.verified:
            assert _apart(truth, names, p) < 83, (names[p.i], names[p.j], p.inliers)
    # the scene really is a trap: pairs of views that cannot overlap have a consensus
    chance = [p for p in pano.pairs if p.inliers > 30 and _apart(truth, names, p) > 83]
    assert chance, [(p.code, p.inliers) for p in pano.pairs]
    assert all(p.code in (Reason.REPEATED_PATTERN, Reason.BREAKS_LOOP, Reason.INCONSISTENT) for p in chance)
    assert all(p.evidence.score < 0 for p in chance if p.code is Reason.REPEATED_PATTERN)
    broken = [p for p in chance if p.code is Reason.BREAKS_LOOP]
    if content.get("pattern") == "facades":
        assert broken, [(p.code, p.inliers, p.reason) for p in chance]
        assert "contradicts the cameras that the other pairs agree on" in broken[0].reason


@pytest.mark.slow
def test_a_90_view_sphere_with_repeated_pictures_and_a_tiled_floor(tmp_path):
    """Three rows of 30 views (bench scale's sphere) in a scene with four copies of each of three
    pictures and a tiled floor: all 90 views, each within a tenth of a degree."""
    files, names, truth = _render(tmp_path, replace(sphere_spec(3, 30), repeat=4, pattern="floor"))
    pano = stitch(files, GEOMETRY)
    assert len(pano.alignment.members) == 90, pano.excluded
    errors = _rotation_errors(pano, truth, names)
    assert np.median(errors) <= 0.1, (np.median(errors), max(errors))


@pytest.mark.slow
def test_a_hand_held_turn_with_parallax_keeps_every_image(tmp_path):
    """A photographer turning on the spot with the camera at arm's length in a courtyard: near
    pillars and floor shift against the walls, no rotation explains the matches to a pixel, and
    the rotation model fits too poorly by the usual measure; but the plane of homographies would
    keep only the views near the reference.  A model that cannot show the set does not win on
    fit: the rotation model keeps all 24, and the report says why."""
    truth = render_courtyard(tmp_path, CourtyardSpec(views=24, offset=0.55, radius=4.5, wobble=0.1, seed=1))
    files = sorted(tmp_path.glob("*.png"))
    pano = stitch(files, GEOMETRY)
    note = pano.alignment.note
    assert pano.alignment.model == "rotation" and len(pano.alignment.members) == 24, (note, pano.excluded)
    assert "fits too poorly, but a flat panorama of homographies would leave out" in note, note
    assert pano.wrap and pano.projection.name == "spherical"
    names = [f.name for f in files]
    # the cameras' headings around the turn stay in order and about 15° apart
    yaw = {n: truth["images"][n]["yaw_deg"] for n in names}
    order = sorted(range(24), key=lambda k: yaw[names[k]])
    R = {k: np.asarray(pano.alignment.transforms[k].R) for k in order}
    steps = [_angle(R[b] @ R[a].T) for a, b in zip(order, order[1:] + order[:1])]
    assert 10 < np.median(steps) < 20 and max(steps) < 30, steps


@pytest.mark.slow
def test_an_undeclared_distorting_lens_is_estimated(tmp_path):
    """A full turn through a lens with k1 = -0.05 (71° across): the pinhole cameras explain the
    matches clearly worse than the pairs' homographies, which once made auto choose a plane
    (3 of 12 images).  auto now estimates k1 first, takes it, says so, and recovers it."""
    files, names, truth = _render(tmp_path, RotatingSpec(views=12, full_turn=True, size=(900, 600), focal=632.0,
                                                         k1=-0.05, jitter_deg=1.0, seed=4))
    pano = stitch(files, GEOMETRY)
    al = pano.alignment
    assert al.model == "rotation" and len(al.members) == 12, (al.note, pano.excluded)
    assert "distortion estimated (k1 = -0.05" in al.note, al.note
    assert al.transforms[al.reference].distortion[0] == pytest.approx(-0.05, abs=0.005)
    errors = _rotation_errors(pano, truth, names)
    assert np.median(errors) <= 0.1, (np.median(errors), max(errors))


def test_slivers_lines_and_thumbnails_among_good_images_are_left_out(tmp_path):
    """A 2000×1 sliver, a 900×1 line, a 9×6 thumbnail and an 8×8 patch of noise given with three
    good views: the three are stitched, the others named with a reason code each; with fewer
    than two usable images it is an error that says so."""
    import imageio.v3 as iio

    files, names, truth = _render(tmp_path, RotatingSpec(views=3, seed=3))
    good = [iio.imread(f) for f in files]
    rng = np.random.default_rng(0)
    odd = [rng.integers(0, 255, (1, 2000, 3), dtype=np.uint8), rng.integers(0, 255, (1, 900), dtype=np.uint8),
           rng.integers(0, 255, (6, 9, 3), dtype=np.uint8), rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)]
    pano = stitch(good + odd)
    assert sorted(pano.alignment.members) == [0, 1, 2]
    codes = {k: e.code for k, e in pano.exclusions.items()}
    assert codes == {3: Reason.TOO_SMALL, 4: Reason.TOO_SMALL, 5: Reason.TOO_SMALL, 6: Reason.FEATURELESS}, codes
    assert "is only 2000x1 pixels" in pano.exclusions[3].message
    with pytest.raises(InputError, match="only 1 of the 4 images is large enough"):
        stitch([good[0]] + odd[:3])
    assert InputError("x").code == "invalid_input"


def test_the_truth_of_a_repeated_scene_is_its_own_world(tmp_path):
    """The copies are part of the world the truth renders (true_view), so a panorama of such a
    scene is scored against the pictures it really shows."""
    from datasets_synth.render import true_view

    truth = render_rotating(tmp_path, RotatingSpec(views=2, repeat=3, pattern="floor", seed=5))
    name = truth["reference"]
    K = np.array(truth["images"][name]["K"])
    h, w = 480, 640
    ys, xs = np.mgrid[0:h:8, 0:w:8]
    rays = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs, float)], -1)
    seen = true_view(truth, rays)
    import imageio.v3 as iio

    img = iio.imread(tmp_path / name).astype(np.float32)[::8, ::8]
    gain = truth["images"][name]["gain"]
    assert np.median(np.abs(img - gain * seen)) < 6, "the view is the world it was rendered from"
    assert json.loads((tmp_path / "truth.json").read_text())["world"]["pattern"] == "floor"


# --------------------------------------------------------------------------------------------
# Any set at all: a panorama or a StitchError, never anything else
# --------------------------------------------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from datasets_synth.fuzz import RANGES, FuzzSpec, describe, render_case  # noqa: E402
from stitcher.errors import StitchError  # noqa: E402


def _strategy(r):
    if isinstance(r[0], bool) or not isinstance(r[0], (int, float)) or len(r) != 2:
        return st.sampled_from(r)
    return st.integers(*r) if isinstance(r[0], int) else st.floats(*r, allow_nan=False)


SPECS = st.builds(FuzzSpec, **{name: _strategy(r) for name, r in RANGES.items()})


@settings(max_examples=8, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(spec=SPECS)
def test_any_set_ends_in_a_panorama_or_a_stitch_error(tmp_path_factory, spec):
    """Hypothesis draws sets over rows, step, lens, jitter, gains, distortion, repeated content,
    blank and distractor views, slivers, thumbnails, strips and copies (datasets_synth.fuzz):
    stitch() returns a panorama of at least two images or raises a StitchError with a code.
    ``python -m benchmarks fuzz`` runs many more of the same (counts in docs/robustness.md)."""
    inputs = render_case(spec, tmp_path_factory.mktemp("fuzz"))
    try:
        pano = stitch(inputs)
    except StitchError as exc:
        assert exc.code and str(exc), describe(spec)
        return
    except Exception as exc:  # a defect: say which set, so it can be pasted into a test
        raise AssertionError(f"{type(exc).__name__}: {exc} on {describe(spec)}") from exc
    assert len(pano.alignment.members) >= 2 and pano.image is not None and pano.image.size, describe(spec)
    assert set(pano.alignment.members).isdisjoint(pano.exclusions), describe(spec)


def _with_exif(folder, focal_px: float) -> list:
    """The PNG views of ``folder`` as JPEGs whose EXIF says a Canon at 24 mm with sensor tags that
    make ``focal_px`` pixels: a resized photo whose FocalPlaneXResolution was not rewritten."""
    from PIL import Image as PILImage

    out = []
    for f in sorted(folder.glob("*.png")):
        with PILImage.open(f) as im:
            rgb = im.convert("RGB")
        exif = PILImage.Exif()
        exif[0x010F], exif[0x0110] = "Canon", "Canon EOS 5D Mark II"
        sub = exif.get_ifd(0x8769)
        sub[0x920A], sub[0xA20E], sub[0xA210] = 24.0, focal_px / 24.0 * 25.4, 2  # mm, px per inch, inches
        sub[0xA002], sub[0xA003] = rgb.size
        rgb.save(f.with_suffix(".jpg"), quality=95, exif=exif)
        out.append(f.with_suffix(".jpg"))
    return out


@pytest.mark.slow
def test_an_exif_focal_length_the_matches_contradict_does_not_break_the_loop(tmp_path):
    """A hand-held full turn whose EXIF focal length is five times the true one (the palace set's
    photos were resized and kept the sensor's tags: 3637 px for 718).  The EXIF focal is a
    hypothesis the pairs' evidence can refute: cameras started there contradicted four true
    pairs of up to 478 inliers, which the loop check threw away (the error doubled).  Every true
    pair stays verified, the cameras are as good as with no EXIF at all, and the note says why
    EXIF was not taken."""
    spec = CourtyardSpec(views=16, seed=0, size=(540, 360), focal=360.0)
    truth = render_courtyard(tmp_path, spec)
    files = _with_exif(tmp_path, 5 * spec.focal)
    names = [f.with_suffix(".png").name for f in files]
    pano = stitch(files, GEOMETRY)
    assert len(pano.alignment.members) == 16 and pano.wrap, pano.excluded
    lost = [(names[p.i], names[p.j], p.inliers) for p in pano.pairs
            if p.code in (Reason.BREAKS_LOOP, Reason.INCONSISTENT) and _apart(truth, names, p) < 60]
    assert not lost, lost
    assert "EXIF focal length (1800 px) is contradicted" in pano.alignment.note, pano.alignment.note
    focals = [pano.alignment.transforms[k].focal for k in pano.alignment.members]
    assert abs(np.median(focals) / spec.focal - 1) < 0.05, np.median(focals)
    errors = _rotation_errors(pano, truth, names)
    assert np.median(errors) < 0.7, (np.median(errors), max(errors))  # 0.49 without EXIF; 1.05 before


def test_focal_lengths_split_into_groups_are_a_wrong_start_not_a_zoom(tmp_path, monkeypatch):
    """Two rows of a narrow lens (f = 2200 px) whose quick bundle adjustment comes out with the
    second row's focal lengths at 0.38 × the first's, as the held-out waterfront's did (1,134-1,213
    against 2,976-3,792 px for one camera with no zoom): cameras that other evidence contradicts.
    Trusted, they made the loop check throw away the true pairs between the rows.  A split with
    no zoom in EXIF is tried against one shared focal; the cameras that explain more verified
    inliers win, every true pair stays, and the note says why."""
    from stitcher.registration import models

    spec = RotatingSpec(views=6, rows=2, step_deg=6.0, row_pitch_deg=7.0, size=(480, 360), focal=2200.0,
                        jitter_deg=0.3, seed=1)
    files, names, truth = _render(tmp_path, spec)
    # one row (the sign of its optical axes' y: either row will do)
    second = {k for k, n in enumerate(names) if (np.array(truth["images"][n]["R"]).T @ [0, 0, 1])[1] > 0}
    assert len(second) == spec.views
    real = models.adjust_cameras

    def split_start(root, cams, edges, features, *, shared_focal=False, focal_priors=None, max_rows_per_pair=None,
                    **kw):
        fit = real(root, cams, edges, features, shared_focal=shared_focal, focal_priors=focal_priors,
                   max_rows_per_pair=max_rows_per_pair, **kw)
        if shared_focal or max_rows_per_pair != 50:  # only the free-focal quick adjustment goes wrong
            return fit
        from dataclasses import replace as swap

        from stitcher.geometry.cameras import intrinsics
        bad = {m: (swap(c, K=intrinsics(0.38 * c.focal, spec.size[::-1])) if m in second else c)
               for m, c in fit.cameras.items()}
        return swap(fit, cameras=bad)

    monkeypatch.setattr(models, "adjust_cameras", split_start)
    pano = stitch(files)
    assert len(pano.alignment.members) == 12, pano.excluded
    lost = [(names[p.i], names[p.j], p.inliers) for p in pano.pairs
            if p.code in (Reason.BREAKS_LOOP, Reason.INCONSISTENT) and _apart(truth, names, p) < 8]
    assert not lost, lost
    assert "one focal length for all" in pano.alignment.note, pano.alignment.note
    focals = [pano.alignment.transforms[k].focal for k in pano.alignment.members]
    assert max(focals) / min(focals) < 1.02 and abs(np.median(focals) / spec.focal - 1) < 0.03, focals
    assert np.median(_rotation_errors(pano, truth, names)) < 0.1


def test_the_no_overlap_error_names_each_image_once(tmp_path):
    """Blank tiles (a microscope's background) and two textured tiles that do not overlap: the
    error names every image exactly once, the blank ones as having no features."""
    import cv2

    rng = np.random.default_rng(3)
    files = []
    for k in range(3):
        f = tmp_path / f"blank_{k}.png"
        cv2.imwrite(str(f), np.full((200, 240, 3), 90 + k, np.uint8))
        files.append(f)
    for k in range(2):  # textured, and unrelated to each other
        f = tmp_path / f"texture_{k}.png"
        cv2.imwrite(str(f), cv2.GaussianBlur(rng.integers(0, 255, (200, 240, 3), dtype=np.uint8), (0, 0), 2))
        files.append(f)
    with pytest.raises(StitchError) as err:
        stitch(files)
    msg = str(err.value)
    for f in files:
        assert msg.count(f.name) == 1, (f.name, msg)
    assert "(almost) no features" in msg

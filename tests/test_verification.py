"""Pair verification on what real photos and videos hold, against the truth: foliage in the wind,
water under a bare sky, low texture, motion blur and low resolution join; pictures repeated
around a turn do not.  Real videos (beside ``$STITCHER_REAL_DATA``) stitch whole."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from datasets_synth.render import RotatingSpec, render_rotating
from datasets_synth.video import VideoSpec, render_video
from stitcher import StitchConfig, stitch
from stitcher.cli import main
from stitcher.registration.features import detect
from stitcher.registration.matching import putative
from stitcher.registration.pairs import pair_geometry


def _angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _apart(truth, a: str, b: str) -> float:
    T = truth["images"]
    return _angle(np.array(T[b]["R"]) @ np.array(T[a]["R"]).T)


def _neighbours(truth, names):
    """Index pairs of views next to each other in yaw."""
    order = sorted(range(len(names)), key=lambda k: truth["images"][names[k]]["yaw_deg"])
    return [(min(a, b), max(a, b)) for a, b in zip(order, order[1:])]


# --------------------------------------------------------------------------------------------
# Renders that look like what failed
# --------------------------------------------------------------------------------------------
CONTENT = {
    "foliage": dict(texture="foliage", wind_px=2.5),
    "water": dict(texture="water"),
    "low texture": dict(texture="lowtex"),
    "motion blur": dict(blur_px=16.0),
    "low resolution": dict(size=(320, 180), focal=230.0),
}


@pytest.mark.parametrize("kind", list(CONTENT))
def test_a_strip_of_hard_content_stitches_with_the_true_cameras(tmp_path, kind):
    """Five views 22° apart over content that keeps few of its features as inliers: every view
    is kept and the relative rotations are within two pixels' angle of the truth (median; foliage
    in the wind: and the 2.5 px its leaves moved) — few features, or blurred ones, place the
    cameras less precisely than the photo sets' 0.1°."""
    spec = RotatingSpec(views=5, step_deg=22.0, seed=21, **CONTENT[kind])
    truth = render_rotating(tmp_path, spec)
    files = sorted(tmp_path.glob("view_*.png"))
    names = [f.name for f in files]
    pano = stitch(files, StitchConfig(warp="global"))
    assert sorted(pano.alignment.members) == list(range(5)), pano.exclusions
    R = {k: np.asarray(pano.alignment.transforms[k].R) for k in range(5)}
    T = {k: np.array(truth["images"][names[k]]["R"]) for k in range(5)}
    errors = [_angle((R[b] @ R[a].T) @ (T[b] @ T[a].T).T) for a in range(5) for b in range(a + 1, 5)]
    tol = np.degrees((2.0 + spec.wind_px) / spec.focal)
    assert np.median(errors) < tol and max(errors) < 3 * tol, errors
    fov = 2 * np.degrees(np.arctan(spec.size[0] / 2 / spec.focal))
    for p in pano.pairs:  # every pair verified truly overlaps, and says what its evidence was
        if p.verified:
            assert _apart(truth, names[p.i], names[p.j]) < fov and p.evidence.score >= 0


@settings(max_examples=6, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(sorted(CONTENT)), seed=st.integers(0, 10_000), step=st.floats(18.0, 26.0),
       wind=st.floats(0.0, 2.0), blur=st.floats(0.0, 12.0))
def test_every_true_neighbour_pair_of_a_rendered_sweep_is_verified(tmp_path_factory, kind, seed, step, wind, blur):
    """Hypothesis draws sweeps over the content above, with wind and motion blur on top: pair
    verification accepts every pair of views next to each other (overlapping by 60-70 %)."""
    spec = dict(CONTENT[kind])
    spec["wind_px"] = max(spec.get("wind_px", 0.0), wind)
    spec["blur_px"] = max(spec.get("blur_px", 0.0), blur)
    folder = tmp_path_factory.mktemp("sweep")
    truth = render_rotating(folder, RotatingSpec(views=3, step_deg=step, seed=seed, **spec))
    files = sorted(folder.glob("view_*.png"))
    names = [f.name for f in files]
    import imageio.v3 as iio

    images = [iio.imread(f) for f in files]
    feats = [detect(im, k, work_megapix=0.6, max_features=2000) for k, im in enumerate(images)]
    cfg = StitchConfig()
    for i, j in _neighbours(truth, names):
        g = pair_geometry(feats[i], feats[j], putative(feats[i], feats[j]), images[i].shape[:2], cfg,
                          images[j].shape[:2])
        assert g.verified, (kind, seed, step, wind, blur, g.reason)


def _turn(**kw):
    """12 views 30° apart through an 83° lens (the repeated-content scenes of test_robustness, at
    480 × 360)."""
    return RotatingSpec(views=12, full_turn=True, size=(480, 360), focal=271.3, jitter_deg=1.0, gain_range=(0.8, 1.2),
                        **kw)


@settings(max_examples=3, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(content=st.sampled_from([dict(repeat=3), dict(repeat=4), dict(pattern="facades"), dict(pattern="floor"),
                                dict(pattern="floor", repeat=3)]), seed=st.integers(0, 10_000))
def test_no_chance_pair_of_a_repeated_content_scene_is_admitted(tmp_path_factory, content, seed):
    """Hypothesis draws full turns whose scene repeats itself (posters on several walls, identical
    façades, a tiled floor): no pair of views that do not overlap ends verified."""
    folder = tmp_path_factory.mktemp("repeated")
    truth = render_rotating(folder, _turn(seed=seed, **content))
    files = sorted(folder.glob("view_*.png"))
    names = [f.name for f in files]
    pano = stitch(files, StitchConfig(warp="global", blend="feather", seams="none"))
    fov = 2 * np.degrees(np.arctan(240 / 271.3))
    admitted = [(names[p.i], names[p.j], p.inliers) for p in pano.pairs
                if p.verified and _apart(truth, names[p.i], names[p.j]) > fov]
    assert not admitted, (content, seed, admitted)
    assert len(pano.alignment.members) == 12, (content, seed, pano.exclusions)


# --------------------------------------------------------------------------------------------
# Videos are sequences
# --------------------------------------------------------------------------------------------
def test_a_fast_blurred_pan_keeps_all_of_its_sweep(tmp_path):
    """A pan turning 200° in 4 s through a 69° lens, every frame smeared by 10 px by the turn and
    one in six by 14 px more by a jerk of the hand: every keyframe is in the panorama, its cameras
    within two tenths of a degree (1.6 px) of the truth, and the panorama spans the whole sweep."""
    path = tmp_path / "pan.mp4"
    truth = render_video(path, VideoSpec(seconds=4.0, size=(640, 360), focal=466.0, sweep_deg=200.0, exposure=0.8,
                                         jerk_share=0.15, pause=(0.0, 0.0), shaky=(2.0, 2.5), seed=3))
    rep = tmp_path / "pano.json"
    assert main(["stitch", str(path), "-o", str(tmp_path / "pano.jpg"), "--report", str(rep), "-q"]) == 0
    r = json.loads(rep.read_text())
    assert all(im["included"] for im in r["images"]), [im["reason"] for im in r["images"] if not im["included"]]
    frames = [im["frame"] for im in r["images"]]
    yaw = [truth["frames"][f]["yaw_deg"] for f in frames]
    fov = 2 * np.degrees(np.arctan(320 / 466.0))
    assert max(yaw) - min(yaw) > 200 - fov  # the keyframes reach both ends of the sweep
    R = {im["frame"]: np.array(im["camera"]["R"]) for im in r["images"]}
    T = {f["frame"]: np.array(f["R"]) for f in truth["frames"]}
    errs = [_angle((R[b] @ R[a].T) @ (T[b] @ T[a].T).T) for a in R for b in R if a < b]
    assert np.median(errs) <= 0.2, errs


def test_frames_between_keyframes_that_do_not_match_are_added(tmp_path, capsys):
    """Keyframes chosen to overlap by only 30 % of a blurred, low-texture pan do not all match;
    the frames between them are decoded and matched, the pan stays whole, and the summary and the
    report say what was added and why."""
    path = tmp_path / "pan.mp4"
    render_video(path, VideoSpec(seconds=4.0, size=(480, 270), focal=300.0, sweep_deg=150.0, exposure=0.8,
                                 jerk_share=0.2, pause=(0.0, 0.0), seed=5))
    rep = tmp_path / "pano.json"
    assert main(["stitch", str(path), "-o", str(tmp_path / "pano.jpg"), "--report", str(rep), "--frame-overlap",
                 "0.3"]) == 0
    r = json.loads(rep.read_text())
    added = [a for a in r["videos"][0]["added"] if "frame" in a]
    keys = r["videos"][0]["keyframes"]
    assert added, r["videos"][0]
    for a in added:  # each added frame lies between the two frames whose pair did not match
        assert a["between"][0] < a["frame"] < a["between"][1] and "do not match" in a["why"]
        assert any(im["frame"] == a["frame"] for im in r["images"])
    assert len(r["images"]) == len(keys) + len(added)
    assert all(im["included"] for im in r["images"]), [im["reason"] for im in r["images"] if not im["included"]]
    assert f"{len(added)} more between keyframes that did not match" in capsys.readouterr().out


def _videos(real_data: Path) -> Path:
    folder = real_data.parent / "video"
    if not folder.is_dir():
        pytest.skip(f"no real videos beside STITCHER_REAL_DATA ({folder})")
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("name", ["garden_park_pan_rot90.mp4", "iguazu_falls_pan.mp4"])
def test_a_real_video_stitches_whole(real_data, tmp_path, name):
    """A phone walking a garden path into a park (rotation tag -90°, parallax, foliage) and a
    camcorder pan along waterfalls (duplicated frames, mist): one panorama of every keyframe,
    a wide strip, nothing left out."""
    video = _videos(real_data) / name
    if not video.is_file():
        pytest.skip(f"{video} is missing")
    rep = tmp_path / "pano.json"
    assert main(["stitch", str(video), "-o", str(tmp_path / "pano.jpg"), "--report", str(rep), "-q"]) == 0
    r = json.loads(rep.read_text())
    assert len(r["panoramas"]) == 1 or all(len(p["members"]) < 2 for p in r["panoramas"][1:]), r["panoramas"]
    assert all(im["included"] for im in r["images"]), [im["reason"] for im in r["images"] if not im["included"]]
    w, h = r["size"]
    assert w > 2.5 * h and r["projection"] in ("cylindrical", "spherical"), (w, h, r["projection"])
    verified = [p for p in r["pairs"] if p["verified"]]
    assert all(p["evidence"] is not None and p["evidence"]["score"] >= 0 for p in verified)


def test_a_video_that_cuts_gives_a_panorama_per_scene_named_by_its_frames(tmp_path, capsys):
    """Two pans of different scenes joined in one file (a cut): the frames each side of the cut
    do not match, so the video gives two panoramas; the report records the cut and the summary
    names each panorama's frames."""
    import av

    parts = []
    for seed in (1, 2):
        part = tmp_path / f"part{seed}.mp4"
        render_video(part, VideoSpec(seconds=2.0, size=(320, 180), focal=250.0, sweep_deg=70.0, pause=(0.0, 0.0),
                                     shaky=(0.0, 0.0), jerks=(0.0, 0.0), jerk_share=0.0, seed=seed))
        parts.append(part)
    joined = tmp_path / "cut.mp4"
    with av.open(str(joined), "w") as out:
        stream = out.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = 320, 180, "yuv420p"
        for part in parts:
            with av.open(str(part)) as src:
                for frame in src.decode(video=0):
                    for packet in stream.encode(av.VideoFrame.from_ndarray(frame.to_ndarray(format="rgb24"),
                                                                           format="rgb24")):
                        out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    rep = tmp_path / "pano.json"
    assert main(["stitch", str(joined), "-o", str(tmp_path / "pano.jpg"), "--report", str(rep)]) == 0
    said = capsys.readouterr().out
    r = json.loads(rep.read_text())
    cuts = [a["cut"] for a in r["videos"][0]["added"] if "cut" in a]
    assert cuts and all(b == a + 1 for a, b in cuts), r["videos"][0]["added"]
    assert any(a < 60 <= b for a, b in cuts), cuts  # at the join: frames 59 and 60
    big = [p for p in r["panoramas"] if len(p["members"]) > 1]
    assert len(big) == 2, r["panoramas"]
    assert "also stitched" in said and "(frames " in said and "of cut.mp4)" in said, said
    assert "it cuts between frames" in said

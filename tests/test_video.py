"""Video input against the truth of a rendered pan (datasets_synth.video): the keyframes cover the
sweep, blurred frames are passed over, the cameras are right; bad videos give clear errors."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from datasets_synth.video import VideoSpec, render_video
from stitcher import StitchConfig, stitch
from stitcher.cli import main
from stitcher.errors import InputError
from stitcher.io.read.video import select_keyframes

SPEC = VideoSpec()


@pytest.fixture(scope="module")
def pan(tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    truth = render_video(d / "pan.mp4", SPEC)
    return d / "pan.mp4", truth


def _fov_deg(truth) -> float:
    return float(np.degrees(2 * np.arctan(truth["size"][0] / 2 / truth["K"][0][0])))


def test_keyframes_cover_the_sweep_and_pass_over_blurred_frames(pan):
    path, truth = pan
    keys, summary = select_keyframes(path, overlap=0.6)
    frames = truth["frames"]
    yaw = [frames[k.frame]["yaw_deg"] for k in keys]
    fov = _fov_deg(truth)
    assert summary.frames == len(frames) and summary.keyframes == tuple(k.frame for k in keys)
    assert yaw == sorted(yaw), "keyframes in the order of the pan"
    # the whole sweep is covered: from its start to its end, each step leaving at least 45 % overlap
    assert yaw[0] - frames[0]["yaw_deg"] < 0.1 * fov and frames[-1]["yaw_deg"] - yaw[-1] < 0.3 * fov
    steps = np.diff(yaw)  # the last one closes the sweep and may be short
    assert steps.max() < 0.55 * fov and steps[:-1].min() > 0.2 * fov, steps
    # no keyframe is one of the frames a jerk of the hand blurred, though 1 in 8 of them are
    jerks = [f["frame"] for f in frames if f["jerk"]]
    assert len(jerks) >= 10
    assert not set(summary.keyframes) & set(jerks)
    # the pause is seen as standing still, and every frame is accounted for
    assert summary.skipped.get("still", 0) >= 0.5 * (SPEC.pause[1] - SPEC.pause[0]) * SPEC.fps
    assert sum(summary.skipped.values()) + len(keys) == len(frames)
    assert all(k.pixels.shape == (SPEC.size[1], SPEC.size[0], 3) and k.sharpness > 0 for k in keys)


def test_a_video_stitches_with_the_true_rotations_and_its_report_recomposes(pan, tmp_path, capsys):
    path, truth = pan
    out, rep = tmp_path / "pano.jpg", tmp_path / "pano.json"
    debug = tmp_path / "debug"  # its outlines drawn on a cylindrical panorama
    assert main(["stitch", str(path), "-o", str(out), "--report", str(rep), "--debug-dir", str(debug), "-q"]) == 0
    assert (debug / "outlines.png").is_file()
    said = capsys.readouterr().out
    assert "keyframes of 150 frames" in said
    r = json.loads(rep.read_text())
    assert r["videos"][0]["frames"] == len(truth["frames"]) and len(r["images"]) == len(r["videos"][0]["keyframes"])
    assert all(im["included"] and im["frame"] is not None and im["time_s"] is not None for im in r["images"])
    # the cameras against the truth: every pair's relative rotation, in degrees
    R = {im["frame"]: np.array(im["camera"]["R"]) for im in r["images"]}
    T = {f["frame"]: np.array(f["R"]) for f in truth["frames"]}
    errs = []
    for a in R:
        for b in R:
            if a < b:
                D = (R[b] @ R[a].T) @ (T[b] @ T[a].T).T
                errs.append(np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))))
    assert np.median(errs) <= 0.1, errs
    # compose --from-report decodes the same frames again and renders the same panorama
    again = tmp_path / "again.jpg"
    assert main(["compose", "--from-report", str(rep), "-o", str(again), "-q"]) == 0
    import imageio.v3 as iio

    assert np.array_equal(iio.imread(out), iio.imread(again))
    # a report written before the video fields existed is read as before
    from stitcher.report import Report

    old = json.loads(rep.read_text())
    del old["videos"]
    for im in old["images"]:
        for k in ("frame", "time_s", "sharpness"):
            del im[k]
    assert Report.from_json(old).images[0].frame is None


def test_frame_step_and_max_frames(pan):
    path, truth = pan
    keys, summary = select_keyframes(path, step=30)
    assert [k.frame for k in keys] == list(range(0, len(truth["frames"]), 30))
    assert summary.skipped == {"stepped": len(truth["frames"]) - len(keys)}
    keys, summary = select_keyframes(path, overlap=0.8, max_frames=3)
    assert len(keys) == 3 and summary.skipped["thinned"] >= 1
    assert keys[0].frame == summary.keyframes[0] and keys[-1].frame == summary.keyframes[-1]
    with pytest.raises(InputError, match="frame_overlap"):
        StitchConfig(frame_overlap=0.95)


def _write(path, frames, rate=30, rotation=0):
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=rate)
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        if rotation:
            s.set_display_rotation(rotation)
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def test_bad_videos_say_what_is_wrong(tmp_path):
    (tmp_path / "junk.mp4").write_bytes(b"not a video" * 50)
    with pytest.raises(InputError, match="junk.mp4: cannot be decoded"):
        stitch([tmp_path / "junk.mp4"])
    with pytest.raises(InputError, match="no such file"):
        stitch([tmp_path / "missing.mov"])
    with av.open(str(tmp_path / "audio.m4v"), "w") as c:  # sound only
        s = c.add_stream("aac", rate=44100)
        for _ in range(10):
            f = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            f.sample_rate = 44100
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    with pytest.raises(InputError, match="no video stream \\(an audio-only file\\)"):
        stitch([tmp_path / "audio.m4v"])
    rng = np.random.default_rng(0)
    still = rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)
    _write(tmp_path / "still.mp4", [still] * 40)
    with pytest.raises(InputError, match="never pans"):
        stitch([tmp_path / "still.mp4"])


def test_a_rotation_tag_turns_the_frames_and_a_damaged_tail_keeps_the_frames_before(pan, tmp_path):
    a = np.zeros((90, 160, 3), np.uint8)
    a[:10] = 255  # a white band along the stored top
    _write(tmp_path / "portrait.mp4", [a] * 5, rotation=-90)  # a phone's "rotate 90": shown turned clockwise
    from stitcher.io.read.video import FrameRef, read_frame

    shown = read_frame(FrameRef(tmp_path / "portrait.mp4", 0, 0.0))
    assert shown.shape[:2] == (160, 90)
    assert shown[:, -10:].mean() > 200 and shown[:, :10].mean() < 60, "the top band is now on the right"
    # a Matroska file cut short (a recording that stopped): the frames before the damage are used
    render_video(tmp_path / "pan.mkv", SPEC)
    data = (tmp_path / "pan.mkv").read_bytes()
    (tmp_path / "cut.mkv").write_bytes(data[: len(data) * 6 // 10] + b"\0" * 4096)
    keys, summary = select_keyframes(tmp_path / "cut.mkv")
    assert 0.4 * len(pan[1]["frames"]) < summary.frames < len(pan[1]["frames"])
    assert len(keys) >= 2


def test_a_batch_folder_holding_a_video_is_stitched(pan, tmp_path):
    import shutil

    from stitcher import stitch_batch

    (tmp_path / "root" / "pan").mkdir(parents=True)
    shutil.copy(pan[0], tmp_path / "root" / "pan" / "pan.mp4")
    summary = stitch_batch(tmp_path / "root", tmp_path / "out", workers=1)
    assert summary.ok and summary.counts.get("done") == 1
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    included = manifest["jobs"]["pan"]["panoramas"][0]["included"]
    assert len(included) >= 4 and all(name.startswith("pan.mp4#") for name in included)


def test_a_full_turn_video_closes_its_loop(tmp_path):
    """380° of pan: the keyframes at the end see the first ones again; the panorama is one full turn
    with every keyframe (neighbours in time are matched, the loop found from the features)."""
    spec = VideoSpec(seconds=8, size=(400, 224), focal=316, sweep_deg=380, pause=(2.0, 2.4), shaky=(4, 5),
                     jerks=(6, 6.2), seed=3)
    truth = render_video(tmp_path / "turn.mp4", spec)
    pano = stitch([tmp_path / "turn.mp4"])
    assert pano.wrap and len(pano.alignment.members) == len(pano.names) >= 8
    T = {f["frame"]: np.array(f["R"]) for f in truth["frames"]}
    frames = [f["frame"] for f in pano.frames]
    errs = []
    for a in pano.alignment.members:
        for b in pano.alignment.members:
            if a < b:
                Ra, Rb = np.asarray(pano.alignment.transforms[a].R), np.asarray(pano.alignment.transforms[b].R)
                D = (Rb @ Ra.T) @ (T[frames[b]] @ T[frames[a]].T).T
                errs.append(np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))))
    assert np.median(errs) <= 0.1, np.median(errs)


def test_a_variable_frame_rate_gives_each_keyframe_its_own_time(pan, tmp_path):
    """Frames 33 ms apart with a 100 ms gap every tenth: ``time_s`` follows the timestamps, not
    frame / fps."""
    from fractions import Fraction

    def stamp(k: int) -> int:  # milliseconds
        return 33 * k + 67 * ((k + 9) // 10)

    with av.open(str(pan[0])) as c, av.open(str(tmp_path / "vfr.mkv"), "w") as o:
        s = o.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = SPEC.size[0], SPEC.size[1], "yuv420p"
        s.codec_context.time_base = Fraction(1, 1000)
        for k, f in enumerate(c.decode(video=0)):
            g = av.VideoFrame.from_ndarray(f.to_ndarray(format="rgb24"), format="rgb24")
            g.pts, g.time_base = stamp(k), Fraction(1, 1000)
            for p in s.encode(g):
                o.mux(p)
        for p in s.encode():
            o.mux(p)
    keys, _ = select_keyframes(tmp_path / "vfr.mkv")
    assert len(keys) >= 4
    assert all(abs(k.time_s - stamp(k.frame) / 1000) < 0.002 for k in keys), [(k.frame, k.time_s) for k in keys]

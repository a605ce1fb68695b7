"""A panning video: keyframe selection's throughput, the whole stitch, and the usual alternative —
one frame a second cut out and stitched (by stitcher and by cv2.Stitcher) — each in a fresh process."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from .common import run_process
from .pipeline import _cli_env, _stitcher_command


def _select_worker(video: str) -> dict:
    from stitcher.io.read.video import select_keyframes

    t0 = time.perf_counter()
    keys, summary = select_keyframes(video)
    return {"seconds": time.perf_counter() - t0, "keyframes": list(summary.keyframes), "frames": summary.frames,
            "fps": summary.fps}


def _cut_worker(video: str, out: str) -> dict:
    """Every fps-th frame written as a PNG, as `ffmpeg -vf fps=1` would give, and the time it took."""
    import av
    import cv2

    t0 = time.perf_counter()
    files = []
    with av.open(video) as c:
        stream = c.streams.video[0]
        stream.thread_type = "AUTO"
        step = max(1, round(float(stream.average_rate)))
        for k, frame in enumerate(c.decode(stream)):
            if k % step == 0:
                p = Path(out) / f"frame_{k:05d}.png"
                cv2.imwrite(str(p), frame.to_ndarray(format="bgr24"))
                files.append(str(p))
    return {"seconds": time.perf_counter() - t0, "files": files}


def bench_video(args) -> int:
    from datasets_synth.video import VideoSpec

    w, h = args.size
    spec = VideoSpec(seconds=args.seconds, size=(w, h), focal=0.79 * w, sweep_deg=args.sweep_deg,
                     pause=(0.2 * args.seconds, 0.25 * args.seconds), shaky=(0.5 * args.seconds, 0.6 * args.seconds),
                     jerks=(0.7 * args.seconds, 0.72 * args.seconds), seed=args.seed)
    env = _cli_env()
    with tempfile.TemporaryDirectory(prefix="bench_video_") as tmp:
        work = Path(args.data) if args.data else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        video = work / f"pan_{w}x{h}_{args.seconds:g}s.mp4"
        if not video.is_file() or not Path(str(video) + ".json").is_file():
            # in a process of its own: a child's max RSS starts from its parent's size at the fork
            # (Linux), so this process must stay small for the peaks below to be the children's
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", "import sys, json; from datasets_synth.video import VideoSpec, "
                            "render_video; render_video(sys.argv[1], VideoSpec(**json.loads(sys.argv[2])))",
                            str(video), json.dumps(asdict(spec))], check=True, env=env)
            print(f"# rendered {video.name} in {time.perf_counter() - t0:.0f} s (not timed below)")
        truth = json.loads(Path(str(video) + ".json").read_text())
        n, fps = len(truth["frames"]), truth["fps"]
        print(f"# python -m benchmarks video: a {args.seconds:g} s {w}x{h} pan at {fps} fps ({n} frames, "
              f"{args.sweep_deg:g}° of yaw, a pause, a shaky stretch, jerks); each step a fresh process; "
              f"peak = max RSS")
        run = run_process([sys.executable, "-m", "benchmarks", "_video_select_worker", str(video)], env)
        sel = json.loads(run.stdout.strip().splitlines()[-1]) if run.code == 0 else {}
        if sel:
            blurred = sum(truth["frames"][k]["jerk"] for k in sel["keyframes"])
            print(f"decode + selection: {sel['seconds']:.2f} s for {sel['frames']} frames = "
                  f"{sel['frames'] / sel['seconds']:.0f} frames/s, {sel['frames'] / sel['seconds'] / fps:.1f}x real time; "
                  f"{len(sel['keyframes'])} keyframes ({blurred} blurred by a jerk); process {run.wall:.2f} s, {run.peak_mb:.0f} MB")
        out = work / "pano_video.jpg"
        rep = work / "pano_video.json"
        whole = run_process(_stitcher_command() + ["stitch", str(video), "-o", str(out), "--report", str(rep), "--quiet"],
                            env)
        wall, peak, code = whole.wall, whole.peak_mb, whole.code
        inc = sum(im["included"] for im in json.loads(rep.read_text())["images"]) if code == 0 else 0
        imgs = len(json.loads(rep.read_text())["images"]) if code == 0 else 0
        print(f"stitcher stitch {video.name}: {wall:.2f} s, {peak:.0f} MB, {inc}/{imgs} keyframes included"
              + ("" if code == 0 else f" (exit {code})"))
        frames_dir = work / "one_a_second"
        frames_dir.mkdir(exist_ok=True)
        cut = json.loads(run_process([sys.executable, "-m", "benchmarks", "_video_cut_worker", str(video),
                                      str(frames_dir)], env).stdout.strip().splitlines()[-1])
        files, cut_s = [Path(f) for f in cut["files"]], cut["seconds"]
        blurred = sum(truth["frames"][int(p.stem.split("_")[1])]["jerk"] for p in files)
        print(f"one frame a second: {len(files)} frames cut in {cut_s:.2f} s ({blurred} of them blurred by a jerk)")
        out2 = work / "pano_frames.jpg"
        rep2 = work / "pano_frames.json"
        frames_run = run_process(_stitcher_command() + ["stitch", *map(str, files), "-o", str(out2), "--report", str(rep2),
                                                         "--quiet"], env)
        wall2, peak2, code2 = frames_run.wall, frames_run.peak_mb, frames_run.code
        inc2 = sum(im["included"] for im in json.loads(rep2.read_text())["images"]) if code2 == 0 else 0
        print(f"  stitcher on them: {wall2:.2f} s, {peak2:.0f} MB, {inc2}/{len(files)} included"
              + ("" if code2 == 0 else f" (exit {code2})"))
        worker = Path(__file__).parent / "peers" / "cv2_cli_worker.py"
        peer = run_process([sys.executable, str(worker), str(work / "pano_cv2.jpg"), *map(str, files)], env)
        wall3, peak3, code3, text3 = peer.wall, peer.peak_mb, peer.code, peer.stdout
        try:
            res3 = json.loads(text3.strip().splitlines()[-1])
        except (ValueError, IndexError):
            res3 = {"ok": False, "error": f"exit {code3}"}
        print(f"  cv2.Stitcher on them: {wall3:.2f} s, {peak3:.0f} MB, "
              + (f"{res3['included']}/{len(files)} included" if res3.get("ok") else f"failed ({res3.get('error')})"))
        if code == 0 and res3.get("ok"):
            print(f"whole video with stitcher / cv2.Stitcher on one frame a second: {wall / (cut_s + wall3):.2f} "
                  f"(time incl. cutting the frames), {imgs} images against {len(files)}")
    return 0

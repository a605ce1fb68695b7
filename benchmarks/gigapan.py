"""``bench gigapan``: registration as a gigapan grid grows (100, 300, 1000 frames).

Each grid (:func:`datasets_synth.gigapan.render_gigapan`, 640×480 frames of a 3000-pixel lens,
35 % overlap, serpentine file order) is stitched by a fresh ``stitcher stitch`` process with a
``--report`` (what a user waits for, and its peak RSS); the report's stage times give the
registration's share (reading, features, matching, alignment) per frame, and its cameras the
rotation error against the truth (each frame's rotation relative to the reference, degrees).
cv2.Stitcher runs on the smallest grid beside it (it is not asked to do the larger ones).
The ratio the targets name — registration time per frame at the largest grid over the smallest —
is printed last.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import run_process

#: Grid (rows, columns) per frame count.
GRIDS = {100: (10, 10), 300: (15, 20), 1000: (25, 40)}
#: The report's stages that are registration (the rest is compositing).
REGISTRATION = ("read", "features", "matching", "alignment")


def _angle(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _errors(report: dict, truth: dict) -> tuple[int, list[float]]:
    cams = {Path(im["path"]).name: np.array(im["camera"]["R"]) for im in report["images"]
            if im.get("included") and im.get("camera")}
    T = {n: np.array(v["R"]) for n, v in truth["images"].items()}
    ref = truth["reference"] if truth["reference"] in cams else next(iter(cams))
    errs = [_angle((cams[n] @ cams[ref].T) @ (T[n] @ T[ref].T).T) for n in cams if n != ref]
    return len(cams), errs


_CV2 = r"""
import sys, time, json, resource, cv2
files = sys.argv[1:]
imgs = [cv2.imread(f) for f in files]
t = time.perf_counter()
status, pano = cv2.Stitcher_create(cv2.Stitcher_PANORAMA).stitch(imgs)
print(json.dumps({"status": int(status), "wall": time.perf_counter() - t,
                  "size": None if pano is None else list(pano.shape[:2])}))
"""


_THREADS = r"""
import dataclasses, json, sys
from pathlib import Path
import stitcher
rep, out, scale, threads = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
alignment, paths, cfg = stitcher.from_report(json.loads(Path(rep).read_text()), base=Path(rep).parent)
cfg = dataclasses.replace(cfg, scale=scale, threads=threads)
pano = stitcher.compose(paths, alignment, cfg, output=out)
print(json.dumps(dict(pano.timings)))
"""


def bench_gigapan(args) -> int:
    sizes = [int(n) for n in (args.frames or [100, 300])]
    data = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="stitcher-gigapan-"))
    print(f"# python -m benchmarks gigapan {' '.join(map(str, sizes))}: 640x480 frames, a 3000-pixel lens, 35 % overlap, "
          "serpentine order; a fresh `stitcher stitch` process each (-o a TIFF, --report), peak RSS; registration = "
          "read + features + matching + alignment from the report")
    print(f"{'frames':>6s} {'grid':>7s} | {'incl':>5s} {'wall s':>7s} {'reg s':>7s} {'reg ms/frame':>12s} {'peak MB':>8s} | "
          f"{'median°':>8s} {'max°':>7s} | stages (s)")
    per_frame = {}
    from datasets_synth.gigapan import GigapanSpec, render_gigapan

    for n in sizes:
        rows, cols = GRIDS.get(n, (int(round(n ** 0.5)), int(round(n / round(n ** 0.5)))))
        folder = data / f"grid{rows}x{cols}"
        if not (folder / "truth.json").is_file():
            t = time.perf_counter()
            render_gigapan(folder, GigapanSpec(rows=rows, cols=cols, seed=0))
            print(f"  (rendered {rows}x{cols} in {time.perf_counter() - t:.0f} s)", flush=True)
        truth = json.loads((folder / "truth.json").read_text())
        files = sorted(folder.glob("*.jpg"))
        out, rep = data / f"pano{n}.tif", data / f"report{n}.json"
        run = run_process([sys.executable, "-m", "stitcher", "stitch", *map(str, files), "-o", str(out), "--report",
                           str(rep), "-q"], time_limit=args.limit)
        if run.code != 0 or not rep.is_file():
            print(f"{n:6d} {rows:3d}x{cols:<3d} | failed (exit {run.code}{', timed out' if run.expired else ''})")
            continue
        report = json.loads(rep.read_text())
        timings = report.get("timings", {})
        reg = sum(float(timings.get(k, 0.0)) for k in REGISTRATION)
        per_frame[n] = reg / len(files)
        included, errs = _errors(report, truth)
        stages = " ".join(f"{k} {float(v):.1f}" for k, v in timings.items())
        print(f"{n:6d} {rows:3d}x{cols:<3d} | {included:5d} {run.wall:7.1f} {reg:7.1f} {1000 * per_frame[n]:12.0f} "
              f"{run.peak_mb:8.0f} | {np.median(errs):8.4f} {max(errs):7.4f} | {stages}", flush=True)
        if n == min(sizes) and not args.no_cv2:
            cv = run_process([sys.executable, "-c", _CV2, *map(str, files)], time_limit=args.limit)
            try:
                r = json.loads(cv.stdout.strip().splitlines()[-1])
                what = "stitched" if r["status"] == 0 else f"status {r['status']}"
                print(f"{'':6s} {'':7s} | cv2.Stitcher on the same frames: {what} in {r['wall']:.1f} s "
                      f"({cv.wall:.1f} s with reading), peak {cv.peak_mb:.0f} MB", flush=True)
            except (ValueError, IndexError, KeyError):
                print(f"{'':6s} {'':7s} | cv2.Stitcher: no result (exit {cv.code}{', timed out' if cv.expired else ''})")
    if len(per_frame) >= 2:
        lo, hi = min(per_frame), max(per_frame)
        print(f"registration per frame at {hi} frames / at {lo}: {per_frame[hi] / per_frame[lo]:.2f}")
    if args.compose and per_frame:
        _bench_compose(data, max(per_frame), args)
    return 0


def _bench_compose(data: Path, n: int, args) -> None:
    """The largest grid's stitch composited again (``compose --from-report``, a TIFF) in one
    process and on LocalClusters of 1 and 2 single-threaded workers: wall time (a fresh process,
    the cluster's start included), the overview's share (on the driver in every case), peak RSS
    of the driver, and whether the three give the same pixels."""
    import tifffile

    rep = data / f"report{n}.json"
    print(f"# compose --from-report of the {n}-frame stitch at --scale {args.scale:g}: one process (2 threads) and "
          "--scheduler local:1 / local:2 (single-threaded worker processes); wall of a fresh process; overview = "
          "gains, seams, crop on the driver")
    print(f"{'how':>12s} | {'wall s':>7s} {'overview s':>10s} {'strips s':>8s} {'driver MB':>9s} | size")
    walls, images = {}, {}
    # the machine's own ceiling: the same compose in one process on 1 thread and on 2
    for threads in (1, 2):
        out = data / f"compose{n}_threads{threads}.tif"
        run = run_process([sys.executable, "-c", _THREADS, str(rep), str(out), str(args.scale), str(threads)],
                          time_limit=args.limit)
        try:
            t = json.loads(run.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            print(f"{f'{threads} thread(s)':>12s} | failed (exit {run.code})")
            continue
        walls[f"threads{threads}"] = run.wall
        print(f"{f'1 process, {threads} thr':>12s} | {run.wall:7.1f} {t['overview']:10.1f} {t['blending']:8.1f} "
              f"{run.peak_mb:9.0f} |", flush=True)
        out.unlink(missing_ok=True)
    for how in ("one process", "local:1", "local:2"):
        out, rep_out = data / f"compose{n}_{how.replace(' ', '_').replace(':', '')}.tif", data / "compose_report.json"
        cmd = [sys.executable, "-m", "stitcher", "compose", "--from-report", str(rep), "-o", str(out), "--scale",
               str(args.scale), "--report", str(rep_out), "-q"]
        if how != "one process":
            cmd += ["--scheduler", how]
        run = run_process(cmd, time_limit=args.limit)
        if run.code != 0:
            print(f"{how:>12s} | failed (exit {run.code}{', timed out' if run.expired else ''})")
            continue
        written = json.loads(rep_out.read_text())
        t, (w, h) = written["timings"], written["size"]
        walls[how] = run.wall
        print(f"{how:>12s} | {run.wall:7.1f} {t.get('overview', 0):10.1f} {t.get('blending', 0):8.1f} "
              f"{run.peak_mb:9.0f} | {w}x{h} ({w * h / 1e6:.0f} MP)", flush=True)
        images[how] = tifffile.imread(out)
        out.unlink()
    if "threads1" in walls and "threads2" in walls:
        print(f"one process, 2 threads against 1: {walls['threads1'] / walls['threads2']:.2f}x faster (this machine's "
              "ceiling for two renders side by side)")
    if "local:1" in walls and "local:2" in walls:
        print(f"2 workers against 1: {walls['local:1'] / walls['local:2']:.2f}x faster")
    ref = images.get("one process")
    if ref is not None:
        same = {how: bool(np.array_equal(ref, im)) for how, im in images.items() if how != "one process"}
        print("the same pixels as one process: " + ", ".join(f"{h} {'yes' if v else 'NO'}" for h, v in same.items()))

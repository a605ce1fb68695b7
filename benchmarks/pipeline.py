"""stitch() against cv2.Stitcher (and optionally the stitching package) on the real photo sets, each
run in a fresh process, both at their defaults."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .common import geo, need_real_data, run_isolated, run_process, set_files

PIPELINE_METHODS = ("stitcher", "cv2_stitcher")


def summarise(runs: dict[str, list[dict]]) -> dict[str, dict]:
    """Per method: the last run's fields with the median time, the largest peak and ok only if
    every run was; this shared machine's speed moves by tens of percent between single runs."""
    r = {}
    for m, rs in runs.items():
        res = dict(rs[-1])
        res["seconds"] = float(np.median([x["seconds"] for x in rs]))
        res["peak_mb"] = max(x["peak_mb"] for x in rs)
        res["ok"] = all(x["ok"] for x in rs)
        r[m] = res
    return r


def ratios(a: dict, b: dict) -> tuple[float, float]:
    """Time and memory ratios of a over b; NaN unless both stitched."""
    if not (a["ok"] and b["ok"]):
        return math.nan, math.nan
    return a["seconds"] / b["seconds"], a["peak_mb"] / b["peak_mb"]


def cell(x: dict, n: int) -> str:
    if not x["ok"]:
        return f"{'fail':>10s} {x['seconds']:7.2f} {x['peak_mb']:8.0f} ({x.get('error', '')[:16]})"
    return f"{x['included']:>6d}/{n:<3d} {x['seconds']:7.2f} {x['peak_mb']:8.0f}"


def bench_pipeline(args) -> int:
    if args.cli:
        return bench_pipeline_cli(args)
    root = need_real_data(args.real_data)
    if root is None:
        return 2
    sets = args.sets or sorted(p.name for p in root.iterdir() if p.is_dir())
    print(f"# python -m benchmarks pipeline: each run in its own process, both at their defaults (all cores), "
          f"median of {max(1, args.repeats)} interleaved runs,")
    print("# time = wall seconds of the stitch call incl. reading the images (libraries imported before); peak = max RSS of the process")
    methods = list(PIPELINE_METHODS)
    header = f"{'set':<20s} {'n':>3s} | {'stitcher: incl  time s  peak MB':>32s} | {'cv2.Stitcher: incl  time s  peak MB':>36s} | time ratio  mem ratio"
    if args.peer_python:
        methods.append("stitching")
        header += f" | {'stitching: incl  time s  peak MB':>32s} | vs stitching"
        print(f"# peer: the stitching package at its defaults, run by {args.peer_python}")
    print(header)
    ratios_t, ratios_m, ratios_s = [], [], []
    for name in sets:
        n = len(set_files(root, name))
        if n < 2:
            continue
        # methods interleaved run by run
        runs = {m: [] for m in methods}
        for _ in range(max(1, args.repeats)):
            for m in methods:
                runs[m].append(run_isolated(m, root / name, args.peer_python))
        r = summarise(runs)
        a, b = r["stitcher"], r["cv2_stitcher"]
        tr, mr = ratios(a, b)
        if a["ok"] and b["ok"]:
            ratios_t.append(tr)
            ratios_m.append(mr)
        line = f"{name:<20s} {n:>3d} | {cell(a, n):>32s} | {cell(b, n):>36s} | {tr:10.2f} {mr:10.2f}"
        if "stitching" in r:
            c = r["stitching"]
            ok = a["ok"] and c["ok"]
            line += f" | {cell(c, n):>32s} | {(a['seconds'] / c['seconds'] if ok else math.nan):10.2f}"
            if ok:
                ratios_s.append(a["seconds"] / c["seconds"])
        print(line)
    if ratios_t:
        print(f"geometric mean over sets both stitched: time ratio {geo(ratios_t):.2f}, memory ratio {geo(ratios_m):.2f}")
    if ratios_s:
        print(f"geometric mean over sets stitcher and stitching both stitched: time ratio {geo(ratios_s):.2f}")
    return 0


# --------------------------------------------------------------------------------------------
# What a user waits for: `stitcher stitch` as a fresh process against a cv2.Stitcher script
# --------------------------------------------------------------------------------------------
STAGES = ("read", "features", "matching", "alignment", "warps", "overview", "blending", "fidelity")


def _cli_env() -> dict:
    """The environment of a user's shell after a pip install: bytecode cached.  With
    PYTHONDONTWRITEBYTECODE set, every run would compile the package again (~0.3 s)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _stitcher_command() -> list[str]:
    """The `stitcher` console script beside this Python (what a user runs), else `python -m stitcher`."""
    script = Path(sys.executable).with_name("stitcher")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "stitcher"]


#: Ten small hand-held sets (2-6 photos) cut from the real and parallax sets: (name, folder under
#: the data root, first and last photo by sorted name or None for all).
SMALL_SETS = (
    ("boat", "real/boat", None), ("barcode", "real/barcode", None), ("temple", "parallax/temple", None),
    ("railtracks", "parallax/railtracks", None), ("palace_01-05", "parallax/palace", (0, 5)),
    ("palace_09-13", "parallax/palace", (8, 13)), ("palace_18-22", "parallax/palace", (17, 22)),
    ("diamondhead_01-05", "real/adobe_diamondhead", (0, 5)), ("parrington_01-06", "real/parrington", (0, 6)),
    ("halfdome_08-12", "real/adobe_halfdome", (7, 12)),
)


def small_sets(real: Path) -> list[tuple[str, list[Path]]]:
    """:data:`SMALL_SETS`' photos (the data root is the real sets' folder's parent); sets whose
    folder is missing are left out."""
    out = []
    for name, folder, cut in SMALL_SETS:
        d = real.parent / folder
        if d.is_dir():
            files = set_files(d.parent, d.name)
            out.append((name, files if cut is None else files[cut[0]:cut[1]]))
    return out


def _run_cli(method: str, files: list[Path], work: Path, env: dict, before: str | None = None) -> dict:
    out = work / f"{method}.jpg"
    out.unlink(missing_ok=True)
    if method in ("stitcher", "before"):
        rep = work / "report.json"
        rep.unlink(missing_ok=True)
        command = _stitcher_command()
        if method == "before":  # another checkout's stitcher, run from its source
            command = [sys.executable, "-m", "stitcher"]
            env = dict(env, PYTHONPATH=str(Path(before).resolve()))
        # from the work folder: ``python -m`` puts the current folder first on the path
        run = run_process(command + ["stitch", *map(str, files), "-o", str(out), "--report", str(rep),
                                     "--quiet"], env, cwd=work)
        code = run.code
        res = {"seconds": run.wall, "peak_mb": run.peak_mb, "ok": code == 0 and out.is_file(), "included": 0,
               "timings": {}}
        if res["ok"] and rep.is_file():
            r = json.loads(rep.read_text())
            res["included"] = sum(1 for im in r["images"] if im["included"] and im.get("panorama", 0) == 0)
            res["timings"] = r.get("timings", {})
        elif not res["ok"]:
            res["error"] = f"exit {code}"
        return res
    worker = Path(__file__).parent / "peers" / "cv2_cli_worker.py"
    run = run_process([sys.executable, str(worker), str(out), *map(str, files)], env)
    code = run.code
    res = {"seconds": run.wall, "peak_mb": run.peak_mb, "ok": code == 0 and out.is_file(), "included": 0}
    try:
        res.update(json.loads(run.stdout.strip().splitlines()[-1]))
    except (ValueError, IndexError):
        res["error"] = f"exit {code}"
    res["ok"] = res["ok"] and code == 0
    return res


def bench_pipeline_cli(args) -> int:
    """`stitcher stitch ... -o pano.jpg` against a cv2.Stitcher script, each a fresh process (and,
    with ``--before DIR``, the stitcher of another checkout beside them)."""
    root = need_real_data(args.real_data)
    if root is None:
        return 2
    names = args.sets or ([] if args.small else sorted(p.name for p in root.iterdir() if p.is_dir()))
    cases = [(name, set_files(root, name)) for name in names] + (small_sets(root) if args.small else [])
    methods = PIPELINE_METHODS + (("before",) if args.before else ())
    env = _cli_env()
    reps = max(1, args.repeats)
    print(f"# python -m benchmarks pipeline --cli: process wall seconds (start to exit) of `stitcher stitch FILES -o "
          f"out.jpg` and of a script running cv2.Stitcher (read, stitch, imwrite), each a fresh process, "
          f"both at their defaults, bytecode cached; median of {reps} interleaved runs after one warm-up; "
          f"peak = max RSS" + (f"; before = the stitcher of {args.before}" if args.before else ""))
    header = (f"{'set':<20s} {'n':>3s} | {'stitcher: incl  wall s  peak MB':>32s} | "
              f"{'cv2.Stitcher: incl  wall s  peak MB':>36s} | time ratio  mem ratio")
    if args.before:
        header += f" | {'before: incl  wall s  peak MB':>32s} | vs before: time  mem"
    print(header)
    ratios_t, ratios_m, ratios_b, breakdown = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="bench_cli_") as tmp:
        work = Path(tmp)
        warmed = False
        for name, files in cases:
            n = len(files)
            if n < 2:
                continue
            if not warmed:  # compiles the bytecode and fills the page cache with the libraries
                for m in methods:
                    _run_cli(m, files, work, env, args.before)
                warmed = True
            runs = {m: [] for m in methods}
            for _ in range(reps):
                for m in methods:
                    runs[m].append(_run_cli(m, files, work, env, args.before))
            r = summarise(runs)
            a, b = r["stitcher"], r["cv2_stitcher"]
            if a["ok"]:
                a["timings"] = {k: float(np.median([x["timings"].get(k, 0.0) for x in runs["stitcher"]]))
                                for k in STAGES}
            tr, mr = ratios(a, b)
            if a["ok"] and b["ok"]:
                ratios_t.append(tr)
                ratios_m.append(mr)
            line = f"{name:<20s} {n:>3d} | {cell(a, n):>32s} | {cell(b, n):>36s} | {tr:10.2f} {mr:10.2f}"
            if args.before:
                c = r["before"]
                br = ratios(a, c)
                if a["ok"] and c["ok"]:
                    ratios_b.append(br)
                line += f" | {cell(c, n):>32s} | {br[0]:10.2f} {br[1]:5.2f}"
            print(line, flush=True)
            if a["ok"]:
                breakdown.append((name, a["seconds"], a["timings"]))
    if ratios_t:
        print(f"geometric mean over sets both stitched: time ratio {geo(ratios_t):.2f}, memory ratio {geo(ratios_m):.2f}")
    if ratios_b:
        print(f"geometric mean against before: time ratio {geo([x[0] for x in ratios_b]):.2f}, "
              f"memory ratio {geo([x[1] for x in ratios_b]):.2f}")
    if breakdown:
        print("\n# stitcher's process wall by stage (the report's timings, medians); outside = start-up, imports, "
              "the report and exit")
        print(f"{'set':<20s} " + " ".join(f"{s:>9s}" for s in STAGES) + f" {'outside':>9s} {'wall':>7s}")
        for name, wall, t in breakdown:
            inside = sum(t.values())
            print(f"{name:<20s} " + " ".join(f"{t[s]:9.2f}" for s in STAGES) + f" {wall - inside:9.2f} {wall:7.2f}")
    if args.profile:
        profile_cli(root, args.profile, env)
    return 0


def profile_cli(root: Path, name: str, env: dict, top: int = 25) -> None:
    """cProfile of one `stitcher stitch` process (its main thread: the pool threads' detection and
    matching appear as waits) and the imports it pays for (``-X importtime``), largest first."""
    import pstats

    files = set_files(root, name)
    with tempfile.TemporaryDirectory(prefix="bench_prof_") as tmp:
        prof = Path(tmp) / "stitch.prof"
        stitch_args = ["stitch", *map(str, files), "-o", str(Path(tmp) / "p.jpg"), "--quiet"]
        subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "stitcher", *stitch_args],
                       env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        print(f"\n# profile of `stitcher stitch` on {name} (cProfile, main thread, by cumulative time)")
        if prof.is_file():
            buf = io.StringIO()
            pstats.Stats(str(prof), stream=buf).strip_dirs().sort_stats("cumulative").print_stats(top)
            print("\n".join(line for line in buf.getvalue().splitlines() if line.strip()))
        imp = subprocess.run([sys.executable, "-X", "importtime", "-m", "stitcher", *stitch_args], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False).stderr.decode()
    own: dict[str, float] = {}
    for line in imp.splitlines():
        parts = line.split("|")
        if not line.startswith("import time:") or len(parts) != 3 or "cumulative" in line:
            continue
        root_pkg = parts[2].strip().split(".")[0]
        own[root_pkg] = own.get(root_pkg, 0.0) + int(parts[0].split(":")[1]) / 1e6
    rows = sorted(((sec, pkg) for pkg, sec in own.items()), reverse=True)
    print(f"\n# imports of that run by package (own time of its modules, python -X importtime); "
          f"total {sum(r[0] for r in rows):.2f} s")
    for sec, pkg in rows[:15]:
        print(f"{pkg:<28s} {sec:6.3f}")

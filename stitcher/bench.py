"""Benchmarks and profiles against OpenCV, measured in the same run.

Usage::

    python -m stitcher.bench ransac [--quick] [--profile] [--real-data DIR] [--repeats K]
    stitcher bench ransac ...

``ransac`` compares :func:`stitcher.ransac.find_homography` with ``cv2.findHomography`` (RANSAC
and USAC_MAGSAC) at the same threshold, confidence and iteration cap, single-threaded, after a
warm-up, methods interleaved case by case, reporting medians of repeats.  Synthetic cases have an
exact ground-truth H; real cases are SIFT correspondences on the Adobe panorama pairs, judged
against the dataset's homographies over the pair's overlap.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import io as _io
import math
import os
import pstats
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets_synth.correspondences import make_correspondences
from datasets_synth.metrics import grid_distance

from .geometry.ransac import find_homography

__all__ = ["main", "adobe_pairs", "adobe_correspondences", "overlap_error", "adobe_errors", "ground_truth_cameras"]

#: A fit whose mean grid error exceeds this many pixels counts as a failure.
FAIL_PX = 5.0
METHODS = ("stitcher", "cv2_ransac", "cv2_magsac")


# --------------------------------------------------------------------------------------------
# Real data: Adobe panoramas with ground-truth homographies
# --------------------------------------------------------------------------------------------
def real_data_dir(explicit: str | None = None) -> Path | None:
    """The real photo sets folder: ``explicit``, else ``$STITCHER_REAL_DATA``, else the
    repository's ``../shared/data/real`` when it exists."""
    for cand in (explicit, os.environ.get("STITCHER_REAL_DATA")):
        if cand:
            return Path(cand)
    guess = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
    return guess if guess.is_dir() else None


def adobe_pairs(set_dir: Path) -> list[tuple[int, int, np.ndarray]]:
    """``(nn, mm, H)`` for every ``homographies/HNNtoMM.txt``: H maps pixels of image NN to MM.

    The dataset's matrices use pixel centres at integers, like this project (checked: the SIFT
    fits agree best without a half-pixel shift).
    """
    out = []
    for f in sorted((set_dir / "homographies").glob("H*to*.txt")):
        m = re.fullmatch(r"H(\d+)to(\d+)\.txt", f.name)
        if m:
            out.append((int(m.group(1)), int(m.group(2)), np.loadtxt(f).reshape(3, 3)))
    return out


def adobe_image(set_dir: Path, k: int) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(set_dir / f"{set_dir.name.removeprefix('adobe_')}-{k:02d}.png")


def adobe_correspondences(set_dir: Path, detector: str = "sift"):
    """Putative SIFT matches for every ground-truth pair of an Adobe set.

    Yields ``(name, src, dst, scores, H_true, src_shape, dst_shape)``.
    """
    from .registration.features import detect
    from .registration.matching import putative

    pairs = adobe_pairs(set_dir)
    images = {k: adobe_image(set_dir, k) for k in sorted({p[0] for p in pairs} | {p[1] for p in pairs})}
    feats = {k: detect(img, k, detector=detector, work_megapix=0) for k, img in images.items()}
    for nn, mm, H in pairs:
        m = putative(feats[nn], feats[mm])
        src, dst = m.points(feats[nn], feats[mm])
        yield (f"{set_dir.name}:{nn:02d}->{mm:02d}", src, dst, m.scores, H, images[nn].shape, images[mm].shape)


def adobe_errors(set_dir: Path, maps, shapes, n: int = 20) -> list[float]:
    """For every ground-truth pair (nn, mm) of an Adobe set, the mean distance (px) over the
    pair's overlap between the true map and ``maps(nn, mm)`` — a (3, 3) homography or a function
    of points (N, 2), e.g. ``lambda p: alignment.transfer(nn, mm, p)``; pairs it gives None for
    are skipped.  ``shapes`` (h, w) by image number."""
    out = []
    for nn, mm, H in adobe_pairs(set_dir):
        est = maps(nn, mm)
        if est is not None:
            out.append(overlap_error(est, H, shapes[nn], shapes[mm], n))
    return out


def ground_truth_cameras(set_dir: Path, shape: tuple[int, int], n: int = 25):
    """Cameras fitted to an Adobe set's ground truth itself: correspondences on an n×n grid over
    the overlap of every ground-truth pair, under each pair's true homography, aligned by the
    rotation model as stitch() aligns features.  The dataset's pair maps were fitted pair by pair
    and are not exactly consistent, so no cameras reproduce them all: these show what cameras
    can reach.  Returns the Alignment (indices are the set's image numbers)."""
    from .registration.graph import components
    from .registration.align import CameraPriors, RotationModel, align_component
    from .types import Features, PairGeometry

    pairs = adobe_pairs(set_dir)
    count = max(max(a, b) for a, b, _ in pairs) + 1
    pts: dict[int, list] = {k: [] for k in range(count)}
    edges = []
    h, w = shape
    g = np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(-1, 2)
    for a, b, H in pairs:
        t = np.c_[g, np.ones(len(g))] @ H.T
        t = t[:, :2] / t[:, 2:]
        inside = (t[:, 0] >= 0) & (t[:, 0] <= w - 1) & (t[:, 1] >= 0) & (t[:, 1] <= h - 1)
        m = int(inside.sum())
        if m < 8:
            continue
        ia = np.arange(len(pts[a]), len(pts[a]) + m)
        ib = np.arange(len(pts[b]), len(pts[b]) + m)
        pts[a].extend(g[inside])
        pts[b].extend(t[inside])
        i, j, pi, pj, Hij = (a, b, ia, ib, H) if a < b else (b, a, ib, ia, np.linalg.inv(H))
        edges.append(PairGeometry(i, j, Hij / Hij[2, 2], np.stack([pi, pj], 1), m, (), True))
    feats = {k: Features(k, np.array(v, float).reshape(-1, 2), np.zeros((len(v), 1), np.float32))
             for k, v in pts.items()}
    shapes = {k: shape for k in range(count)}
    return align_component(components(count, edges)[0], edges, feats, shapes, RotationModel(CameraPriors(), feats))


def overlap_error(H_est, H_true, src_shape, dst_shape, n: int = 20) -> float:
    """Mean distance (px) between ``H_est`` (a homography, or a function of points) and
    ``H_true`` over the n×n grid points of the source image (``src_shape`` (h, w)) that the true
    map sends inside the destination image (the overlap); ``inf`` when ``H_est`` is missing."""
    return grid_distance(H_est, H_true, src_shape[1::-1], n, within=dst_shape[1::-1])


# --------------------------------------------------------------------------------------------
# Running methods
# --------------------------------------------------------------------------------------------
@dataclass
class Instance:
    """One problem: correspondences, optional scores, and the error (px) of an H against truth."""

    src: np.ndarray
    dst: np.ndarray
    scores: np.ndarray | None
    error: object  # callable H -> px


@dataclass
class Case:
    """A benchmark case; repeat ``r`` runs every method on ``instances[r % len(instances)]``.

    Synthetic cases hold one freshly drawn data set per repeat: OpenCV's RANSAC seeds its RNG
    identically on every call, so repeating it on one data set would measure a single draw of
    its luck five times, while ours would get five independent draws.
    """

    group: str  # regime label used for the summary
    name: str
    instances: list[Instance]


def _run(method: str, case: Instance, thr: float, conf: float, max_iters: int, seed: int):
    import cv2

    t0 = time.perf_counter()
    if method == "stitcher":
        fit = find_homography(
            case.src, case.dst, threshold=thr, confidence=conf, max_iters=max_iters, scores=case.scores, seed=seed
        )
        H = fit.H
    else:
        flag = cv2.RANSAC if method == "cv2_ransac" else cv2.USAC_MAGSAC
        H, _ = cv2.findHomography(case.src, case.dst, flag, thr, maxIters=max_iters, confidence=conf)
    return time.perf_counter() - t0, H


def synthetic_cases(quick: bool, repeats: int, seed: int = 0) -> list[Case]:
    ns = (200, 1000) if quick else (200, 1000, 5000)
    ratios = (0.6, 0.3) if quick else (0.6, 0.3, 0.15)
    sigmas = (1.0,) if quick else (0.5, 1.0, 2.0)
    cases = []
    k = 0
    for n in ns:
        for w in ratios:
            for s in sigmas:
                for kind in ("uniform", "structured"):
                    instances = []
                    for r in range(repeats):
                        c = make_correspondences(n, w, s, outliers=kind, seed=seed + k + 1000 * r)
                        # no scores: synthetic ones would flatter PROSAC, and cv2 gets none either
                        err = functools.partial(grid_distance, H_true=c.H, size=c.size)
                        instances.append(Instance(c.src, c.dst, None, err))
                    k += 1
                    cases.append(Case(f"w={w:.2f}", f"N={n:<5d} w={w:.2f} s={s:.1f} {kind}", instances))
    return cases


def real_cases(root: Path, quick: bool) -> list[Case]:
    sets = ("adobe_goldengate",) if quick else ("adobe_goldengate", "adobe_halfdome", "adobe_diamondhead")
    cases = []
    for s in sets:
        d = root / s
        if not d.is_dir():
            continue
        for name, src, dst, sc, H, ss, ds in adobe_correspondences(d):
            if len(src) < 4:
                continue
            err = functools.partial(overlap_error, H_true=H, src_shape=ss, dst_shape=ds)
            cases.append(Case(f"real:{s}", name, [Instance(src, dst, sc, err)]))
    return cases


def _fmt_row(label: str, stats: dict) -> str:
    cells = [f"{label:<34s}"]
    for m in METHODS:
        st = stats[m]
        cells.append(f"{1e3 * np.median(st['t']):8.2f} {1e3 * np.mean(st['t']):8.2f} {_median_err(st['e']):7.3f} {st['fail']:3d}")
    ours = np.array(stats["stitcher"]["t"])
    for m in METHODS[1:]:
        cells.append(f"{_geo(ours / np.array(stats[m]['t'])):6.2f}")
    return " | ".join(cells)


def _median_err(errs) -> float:
    e = np.asarray(errs, float)
    e = e[np.isfinite(e)]  # failed runs (no H) are counted in nf, not in the error
    return float(np.median(e)) if len(e) else math.nan


def _geo(x) -> float:
    x = np.asarray(x, float)
    return float(np.exp(np.mean(np.log(x)))) if len(x) else math.nan


def bench_ransac(args) -> int:
    import cv2

    cv2.setNumThreads(1)
    thr = math.sqrt(5.99) * args.sigma
    conf, max_iters = 0.999, 10_000
    repeats = args.repeats or (3 if args.quick else 5)
    cases = synthetic_cases(args.quick, repeats)
    root = real_data_dir(args.real_data)
    if root is not None and root.is_dir():
        cases += real_cases(root, args.quick)
    else:
        print("# real data not found (set STITCHER_REAL_DATA): synthetic cases only", file=sys.stderr)
    # warm-up: every method once on the first case
    for m in METHODS:
        _run(m, cases[0].instances[0], thr, conf, max_iters, 0)

    per_case = []
    prof = cProfile.Profile() if args.profile else None
    for c in cases:
        st = {m: {"t": [], "e": [], "fail": 0} for m in METHODS}
        for r in range(repeats):
            for m in METHODS:  # interleaved, so drift in machine speed hits all methods alike
                if prof is not None and m == "stitcher":
                    prof.enable()
                inst = c.instances[r % len(c.instances)]
                dt, H = _run(m, inst, thr, conf, max_iters, r)
                if prof is not None and m == "stitcher":
                    prof.disable()
                e = inst.error(H)
                st[m]["t"].append(dt)
                st[m]["e"].append(e if np.isfinite(e) else np.nan)
                st[m]["fail"] += int(not (e <= FAIL_PX))
        # per case: median time, error of the median run
        per_case.append((c, {m: {"t": float(np.median(st[m]["t"])), "e": float(np.nanmedian(st[m]["e"]) if np.isfinite(st[m]["e"]).any() else np.nan), "fail": st[m]["fail"]} for m in METHODS}))

    head = (
        f"{'case / regime':<34s} | " + " | ".join(f"{m:^30s}" for m in METHODS)
        + " | ours/ransac ours/magsac"
    )
    sub = f"{'':<34s} | " + " | ".join(f"{'med ms':>8s} {'mean ms':>8s} {'err px':>7s} {'nf':>3s}" for _ in METHODS)
    print(f"# stitcher bench ransac: threshold {thr:.3f} px, confidence {conf}, max_iters {max_iters}, "
          f"{repeats} repeats, single-threaded; err = median over repeats of the mean grid error vs ground truth; "
          f"nf = runs with err > {FAIL_PX:g} px or no H")
    print(head)
    print(sub)

    def agg(rows):
        out = {}
        for m in METHODS:
            out[m] = {
                "t": [r[m]["t"] for _, r in rows],
                "e": [r[m]["e"] for _, r in rows if np.isfinite(r[m]["e"])],
                "fail": sum(r[m]["fail"] for _, r in rows),
            }
        return out

    if args.verbose:
        for c, r in per_case:
            print(_fmt_row(c.name, {m: {"t": [r[m]["t"]], "e": [r[m]["e"]], "fail": r[m]["fail"]} for m in METHODS}))
        print()
    groups = sorted({c.group for c, _ in per_case}, key=lambda g: (g.startswith("real"), g))
    for g in groups:
        rows = [x for x in per_case if x[0].group == g]
        print(_fmt_row(f"{g} ({len(rows)} cases)", agg(rows)))
    synth = [x for x in per_case if not x[0].group.startswith("real")]
    real = [x for x in per_case if x[0].group.startswith("real")]
    print(_fmt_row(f"synthetic ({len(synth)} cases)", agg(synth)))
    if real:
        print(_fmt_row(f"real ({len(real)} pairs)", agg(real)))
    print(_fmt_row(f"overall ({len(per_case)} cases)", agg(per_case)))
    ratio = _geo([r["stitcher"]["t"] / r["cv2_ransac"]["t"] for _, r in per_case])
    ratio_m = _geo([r["stitcher"]["t"] / r["cv2_magsac"]["t"] for _, r in per_case])
    print(f"geometric-mean time ratio: stitcher/cv2_RANSAC = {ratio:.3f} (target <= 0.5), stitcher/cv2_USAC_MAGSAC = {ratio_m:.3f}")
    if real:
        ours_e = _median_err([r["stitcher"]["e"] for _, r in real])
        mag_e = _median_err([r["cv2_magsac"]["e"] for _, r in real])
        nf = {m: sum(r[m]["fail"] for _, r in per_case) for m in METHODS}
        ran_e = _median_err([r["cv2_ransac"]["e"] for _, r in real])
        print(f"real pairs median error: stitcher {ours_e:.3f} px, cv2_RANSAC {ran_e:.3f} px, cv2_USAC_MAGSAC {mag_e:.3f} px; "
              f"failures stitcher {nf['stitcher']}, cv2_RANSAC {nf['cv2_ransac']}, cv2_USAC_MAGSAC {nf['cv2_magsac']}")
    if prof is not None:
        s = _io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
        print("\n# profile of stitcher.find_homography over all cases (cProfile, by own time)")
        print(s.getvalue())
    return 0


# --------------------------------------------------------------------------------------------
# Pipeline benchmark: stitcher.stitch vs cv2.Stitcher on the real sets
# --------------------------------------------------------------------------------------------
PIPELINE_METHODS = ("stitcher", "cv2_stitcher")

#: The OpenStitching package (``pip install stitching``) as an optional peer.  It needs the
#: non-headless ``opencv-python``, which cannot share an environment with ours, so it runs in an
#: interpreter of its own (``--peer-python``), on the same files, at its defaults.
_STITCHING_WORKER = r"""
import json, sys, time
files = sys.argv[1:]  # the very files stitcher and cv2.Stitcher get
from stitching import Stitcher
kept = {}
_subset = Stitcher.subset
def subset(self, *a):
    r = _subset(self, *a)
    kept["n"] = len(r[0])
    return r
Stitcher.subset = subset
t0 = time.perf_counter()
try:
    pano = Stitcher().stitch(files)
    out = {"included": kept.get("n", len(files)), "ok": True, "size": list(pano.shape[:2])}
except Exception as exc:
    out = {"included": 0, "ok": False, "error": f"{type(exc).__name__}: {exc}"[:100]}
out["seconds"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def _set_files(root: Path, name: str) -> list[Path]:
    from .io import list_images

    return [p for p in list_images(root / name) if not p.name.startswith("mask")]


def _pipeline_worker(method: str, folder: str) -> dict:
    """Run one method on one set in this process; returns what the parent prints."""
    import cv2

    from .errors import StitchError
    from .pipeline import stitch

    files = _set_files(Path(folder).parent, Path(folder).name)
    if method == "stitcher":
        # Libraries are imported before the clock starts, for both methods: cv2 (imported above)
        # brings its image reader with it, while stitcher reads through imageio and its Pillow
        # plugin, which it only imports on first use (about 90 ms of plugin discovery, then
        # about 50 ms for Pillow and its common format modules): that is import time, not
        # stitching, and a long-running program pays it once.
        import imageio.plugins.pillow  # noqa: F401
        import imageio.v3  # noqa: F401
        from PIL import Image

        Image.preinit()  # imports Pillow's JPEG, PNG, BMP, GIF and PPM modules
    t0 = time.perf_counter()
    if method == "stitcher":
        try:
            pano = stitch(files)
            out = {"included": len(pano.alignment.members), "ok": True, "size": list(pano.image.shape[:2]),
                   "rotation_error_deg": _rotation_error(pano, Path(folder), files)}
        except StitchError as exc:
            out = {"included": 0, "ok": False, "error": str(exc)[:100]}
    else:
        imgs = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in files]
        st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
        status, pano = st.stitch(imgs)
        if status == cv2.Stitcher_OK:
            out = {"included": len(st.component()), "ok": True, "size": list(pano.shape[:2])}
        else:
            out = {"included": 0, "ok": False, "error": f"status {status}"}
    out["seconds"] = time.perf_counter() - t0
    return out


def _rotation_error(pano, folder: Path, files) -> float | None:
    """Median error (degrees) of the relative rotations between included views against a
    rendered set's truth; None for a set without one (or under the homography model)."""
    import json

    truth_file = folder / "truth.json"
    if not truth_file.is_file() or pano.alignment.model != "rotation":
        return None
    T = json.loads(truth_file.read_text())["images"]
    al = pano.alignment
    names = [f.name for f in files]
    R = {k: np.asarray(al.transforms[k].R) for k in al.members if names[k] in T}
    errs = []
    for a in R:
        for b in R:
            if a < b:
                D = (R[b] @ R[a].T) @ (np.array(T[names[b]]["R"]) @ np.array(T[names[a]]["R"]).T).T
                errs.append(np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))))
    return float(np.median(errs)) if errs else None


def _run_isolated(method: str, folder: Path, peer_python: str | None = None, time_limit: float | None = None) -> dict:
    """Run the worker in a fresh process, so peak memory (max RSS) is that run's alone; a run
    longer than ``time_limit`` seconds is killed and reported as timed out."""
    if method == "stitching":
        files = _set_files(folder.parent, folder.name)
        cmd = [peer_python, "-c", _STITCHING_WORKER, *map(str, files)]
    else:
        cmd = [sys.executable, "-m", "stitcher.bench", "_pipeline_worker", method, str(folder)]
    return _run_command(cmd, time_limit)


def _run_command(cmd: list[str], time_limit: float | None = None, address_space: int | None = None) -> dict:
    """Run a worker command in a fresh process and read the JSON line it prints last; with its
    peak memory (``peak_mb``, max RSS).  A run longer than ``time_limit`` seconds is killed; with
    ``address_space`` (bytes) its allocations beyond that fail (as on a machine that small)."""
    import json
    import resource
    import signal
    import subprocess
    import threading

    def limit():
        if address_space:
            resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, preexec_fn=limit)
    expired = threading.Event()
    timer = None
    if time_limit:
        def kill():
            expired.set()
            proc.send_signal(signal.SIGKILL)

        timer = threading.Timer(time_limit, kill)
        timer.start()
    out_text = proc.stdout.read().decode()
    _, status, usage = os.wait4(proc.pid, 0)
    if timer is not None:
        timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if expired.is_set():
        res = {"included": 0, "ok": False, "error": f"timed out after {time_limit:g} s", "seconds": float(time_limit)}
    else:
        try:
            res = json.loads(out_text.strip().splitlines()[-1])
        except (ValueError, IndexError):
            res = {"included": 0, "ok": False, "error": f"crashed (exit {proc.returncode})", "seconds": math.nan}
    res["peak_mb"] = usage.ru_maxrss / 1024.0  # Linux: kilobytes
    return res


def bench_pipeline(args) -> int:
    root = real_data_dir(args.real_data)
    if root is None or not root.is_dir():
        print("real data not found: set STITCHER_REAL_DATA or pass --real-data", file=sys.stderr)
        return 2
    sets = args.sets or sorted(p.name for p in root.iterdir() if p.is_dir())
    print(f"# stitcher bench pipeline: each run in its own process, both at their defaults (all cores), "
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
        n = len(_set_files(root, name))
        if n < 2:
            continue
        # methods interleaved run by run; the median time and the largest peak of the repeats,
        # since this shared machine's speed moves by tens of percent between single runs
        runs = {m: [] for m in methods}
        for _ in range(max(1, args.repeats)):
            for m in methods:
                runs[m].append(_run_isolated(m, root / name, args.peer_python))
        r = {}
        for m, rs in runs.items():
            res = dict(rs[-1])
            res["seconds"] = float(np.median([x["seconds"] for x in rs]))
            res["peak_mb"] = max(x["peak_mb"] for x in rs)
            res["ok"] = all(x["ok"] for x in rs)
            r[m] = res
        a, b = r["stitcher"], r["cv2_stitcher"]
        both = a["ok"] and b["ok"]
        tr = a["seconds"] / b["seconds"] if both else math.nan
        mr = a["peak_mb"] / b["peak_mb"] if both else math.nan
        if both:
            ratios_t.append(tr)
            ratios_m.append(mr)
        def cell(x):
            if not x["ok"]:
                return f"{'fail':>10s} {x['seconds']:7.2f} {x['peak_mb']:8.0f} ({x.get('error', '')[:24]})"
            return f"{x['included']:>6d}/{n:<3d} {x['seconds']:7.2f} {x['peak_mb']:8.0f}"
        line = f"{name:<20s} {n:>3d} | {cell(a):>32s} | {cell(b):>36s} | {tr:10.2f} {mr:10.2f}"
        if "stitching" in r:
            c = r["stitching"]
            ok = a["ok"] and c["ok"]
            line += f" | {cell(c):>32s} | {(a['seconds'] / c['seconds'] if ok else math.nan):10.2f}"
            if ok:
                ratios_s.append(a["seconds"] / c["seconds"])
        print(line)
    if ratios_t:
        print(f"geometric mean over sets both stitched: time ratio {_geo(ratios_t):.2f}, memory ratio {_geo(ratios_m):.2f}")
    if ratios_s:
        print(f"geometric mean over sets stitcher and stitching both stitched: time ratio {_geo(ratios_s):.2f}")
    return 0



# --------------------------------------------------------------------------------------------
# Geometry snapshots: are two versions' results the same?
# --------------------------------------------------------------------------------------------
#: Maps of two snapshots agree when they are this close (mean distance over an image grid, px).
SNAPSHOT_TOLERANCE_PX = 0.01


def geometry_snapshot(root: Path, name: str) -> dict:
    """What ``stitch()`` finds on one real set, by file name: the images included, every pair's
    verdict and inliers, each panorama's maps to its reference, and a digest of the pixels."""
    import hashlib

    from .pipeline import stitch

    files = _set_files(root, name)
    pano = stitch(files)
    names = [f.name for f in files]
    from .io import read_image

    sizes = {n: list(read_image(f).shape) for n, f in zip(names, files)}
    return {
        "included": sorted(names[k] for k in pano.alignment.members),
        "pairs": sorted([names[p.i], names[p.j], bool(p.verified), int(p.inliers)] for p in pano.pairs),
        "panoramas": [
            {"reference": names[a.reference],
             "maps": {names[k]: np.asarray(H).tolist() for k, H in a.homographies.items()}}
            for a in pano.panoramas
        ],
        "sizes": sizes,
        "image": {"shape": list(pano.image.shape), "sha256": hashlib.sha256(np.ascontiguousarray(pano.image)).hexdigest()},
    }


def compare_snapshots(old: dict, new: dict, tolerance: float = SNAPSHOT_TOLERANCE_PX) -> list[str]:
    """Differences between two :func:`geometry_snapshot` results of one set (empty: the same).

    Maps are compared by their mean distance over a grid of the image (never entry by entry)."""
    diffs = []
    for key in ("included", "pairs"):
        if old[key] != new[key]:
            diffs.append(f"{key} differ: {old[key]} -> {new[key]}")
    if len(old["panoramas"]) != len(new["panoramas"]):
        return diffs + [f"{len(old['panoramas'])} panoramas -> {len(new['panoramas'])}"]
    worst = 0.0
    for a, b in zip(old["panoramas"], new["panoramas"]):
        if a["reference"] != b["reference"] or a["maps"].keys() != b["maps"].keys():
            diffs.append(f"panorama of {a['reference']}: reference or members differ")
            continue
        for k in a["maps"]:
            h, w = old["sizes"][k][:2]
            d = grid_distance(np.array(b["maps"][k]), np.array(a["maps"][k]), (w, h))
            worst = max(worst, d)
            if not d <= tolerance:
                diffs.append(f"map of {k} moved {d:.4f} px")
    if old["image"] != new["image"]:
        diffs.append(f"panorama pixels differ (shape {old['image']['shape']} -> {new['image']['shape']})")
    return diffs


def bench_snapshot(args) -> int:
    import json

    root = real_data_dir(args.real_data)
    if root is None or not root.is_dir():
        print("real data not found: set STITCHER_REAL_DATA or pass --real-data", file=sys.stderr)
        return 2
    sets = args.sets or list(SNAPSHOT_SETS)
    snaps = {name: geometry_snapshot(root, name) for name in sets}
    if args.save:
        Path(args.save).write_text(json.dumps(snaps))
        print(f"wrote the geometry of {len(snaps)} sets to {args.save}")
    if args.compare:
        old = json.loads(Path(args.compare).read_text())
        failed = 0
        for name, snap in snaps.items():
            diffs = compare_snapshots(old[name], snap) if name in old else ["not in the old snapshot"]
            failed += bool(diffs)
            print(f"{name:<20s} " + ("same (included images, pairs, maps within "
                                     f"{SNAPSHOT_TOLERANCE_PX} px, pixels)" if not diffs else "; ".join(diffs)))
        return 1 if failed else 0
    return 0


#: The sets whose results a refactoring must keep.
SNAPSHOT_SETS = ("adobe_goldengate", "adobe_halfdome", "weir", "budapest", "parrington")


# --------------------------------------------------------------------------------------------
# Pair verification: the 4-point homography against the 2-point rotation
# --------------------------------------------------------------------------------------------
def bench_rotation(args) -> int:
    """Both RANSAC estimators on every examined pair of real rotating sets, as pair verification
    runs them (Lowe ratios as scores, Brown & Lowe's need as the least support), the rotation
    with the focal lengths stitch() found; single-threaded, best of 3 calls each."""
    import cv2

    from .geometry.cameras import intrinsics
    from .io import read_image
    from .registration.matching import putative
    from .pipeline import stitch
    from .config import StitchConfig
    from .geometry.ransac import find_rotation

    cv2.setNumThreads(1)
    root = real_data_dir(args.real_data)
    if root is None or not root.is_dir():
        print("real data not found: set STITCHER_REAL_DATA or pass --real-data", file=sys.stderr)
        return 2
    print("# stitcher bench rotation: find_homography (4 points) vs find_rotation (2 points, focal lengths from the "
          "stitched cameras) on every examined pair, as pair verification calls them; best of 3, one thread")
    print(f"{'set':<20s} {'pairs':>5s} {'same verdict':>12s} | {'homography ms':>13s} {'samples':>8s} | "
          f"{'rotation ms':>11s} {'samples':>8s} | ratio")
    for name in args.sets or ["adobe_halfdome", "adobe_diamondhead", "parrington", "boat"]:
        files = _set_files(root, name)
        pano = stitch(files, StitchConfig(model="rotation", threads=1))
        al, F = pano.alignment, pano.features
        shapes = {k: read_image(f).shape for k, f in enumerate(files)}
        th = tr = 0.0
        ih = ir = same = total = 0
        for p in pano.pairs:
            i, j = p.i, p.j
            if i not in al.members or j not in al.members:
                continue
            m = putative(F[i], F[j])
            if len(m) < 4:
                continue
            src, dst = m.points(F[i], F[j])
            need = max(15, int(np.floor(8 + 0.3 * len(m))) + 1)
            sigma = 1.0 / min(F[i].work_scale, F[j].work_scale)
            Ki, Kj = intrinsics(al.transforms[i].focal, shapes[i]), intrinsics(al.transforms[j].focal, shapes[j])
            dh = dr = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                fh = find_homography(src, dst, sigma=sigma, scores=m.scores, seed=0, min_support=need)
                dh = min(dh, time.perf_counter() - t0)
                t0 = time.perf_counter()
                fr = find_rotation(src, dst, Ki, Kj, sigma=sigma, scores=m.scores, seed=0, min_support=need)
                dr = min(dr, time.perf_counter() - t0)
            th, tr, ih, ir = th + dh, tr + dr, ih + fh.iterations, ir + fr.iterations
            total += 1
            same += (fh.success and fh.num_inliers >= need) == (fr.success and fr.num_inliers >= need)
        print(f"{name:<20s} {total:>5d} {same:>12d} | {1e3 * th:>13.0f} {ih:>8d} | {1e3 * tr:>11.0f} {ir:>8d} | "
              f"{tr / th:5.2f}", flush=True)
    return 0


# --------------------------------------------------------------------------------------------
# Batch: throughput of the local pool and of a Dask cluster
# --------------------------------------------------------------------------------------------
def bench_batch(args) -> int:
    """``stitch_batch`` over synthetic folders: 1 and 2 local workers, and a Dask LocalCluster of
    2 single-threaded worker processes against the local pool of 2."""
    import shutil
    import tempfile

    from datasets_synth.render import RotatingSpec, render_rotating

    from .batch import stitch_batch

    root = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="stitcher-batch-"))
    for k in range(args.folders):
        d = root / "sets" / f"set_{k:02d}"
        if not (d / "truth.json").is_file():
            render_rotating(d, RotatingSpec(views=args.views, step_deg=16.0, seed=100 + k))
    print(f"# stitcher bench batch: {args.folders} folders of {args.views} synthetic 640x480 views; wall seconds of "
          "stitch_batch (fresh output folder each run), best of 2")

    def timed(**kw) -> float:
        best = math.inf
        for _ in range(2):
            out = root / "out"
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            s = stitch_batch(root / "sets", out, **kw)
            best = min(best, time.perf_counter() - t0)
            assert s.counts["done"] == args.folders, s.counts
        return best

    one = timed(workers=1)
    two = timed(workers=2)
    print(f"local pool, 1 worker : {one:7.2f} s  ({one / args.folders:.2f} s a folder)")
    print(f"local pool, 2 workers: {two:7.2f} s  throughput x{one / two:.2f} of 1 worker (target >= 1.7)")
    try:
        import distributed
    except ImportError:
        print('dask: not installed (pip install "stitcher[distributed]")')
        return 0
    import logging

    import dask

    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # its shutdown chatter is no result
    for label, settings in (("defaults", {}), ("quiet", DASK_QUIET)):
        with dask.config.set(settings), distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            took = timed(executor=client.get_executor())
        print(f"dask ({label}), 2 worker processes: {took:7.2f} s  overhead {100 * (took / two - 1):+.0f} % against "
              "the local pool (target <= 10 %)")
    return 0


#: Dask settings that keep a worker from slowing the stitching it runs: the nanny's
#: MALLOC_TRIM_THRESHOLD_ of 64 KiB returns freed memory to the system at once, so every large
#: temporary costs fresh page faults again (setting it at all also freezes glibc's mmap
#: threshold, which each batch job raises for itself); the profiler, memory monitor and ticks
#: take the GIL.
#: As environment variables for ``dask worker``: DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__
#: MALLOC_TRIM_THRESHOLD_=1073741824, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False, …
DASK_QUIET = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 2**30,
              "distributed.worker.profile.enabled": False,
              "distributed.worker.memory.monitor-interval": "2s",
              "distributed.admin.tick.interval": "200ms"}


# --------------------------------------------------------------------------------------------
# Scale: synthetic spheres of growing size
# --------------------------------------------------------------------------------------------
def sphere_spec(rows: int, views: int = 30):
    """The synthetic sphere of ``bench scale``: ``rows`` rows (25° apart) of ``views`` views making
    full turns, 480 × 360 px, f = 550 px (a 47° × 36° view; neighbours overlap 72 % across, 30 %
    between rows)."""
    from datasets_synth.render import RotatingSpec

    return RotatingSpec(views=views, rows=rows, row_pitch_deg=25.0, full_turn=True, size=(480, 360), focal=550.0,
                        seed=9)


def bench_scale(args) -> int:
    import tempfile

    from datasets_synth.render import render_rotating

    root = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="stitcher-scale-"))
    print(f"# stitcher bench scale: synthetic full-turn spheres, rows x {args.views} views of 480x360 px (f 550 px), "
          f"each run in its own process at its defaults; peers limited to {args.peer_limit:g} s")
    print(f"{'set':<23s} {'n':>4s} | {'stitcher: incl  time s  peak MB  ms/img':>40s} | {'cv2.Stitcher: incl  time s  peak MB':>38s}")
    from dataclasses import replace

    # each sphere of the world as it is, and the largest again in a scene that repeats itself
    # (four copies of each of three pictures, a tiled floor)
    runs = [(rows, "") for rows in args.rows] + ([(max(args.rows), "_repeated")] if args.repeated else [])
    for rows, kind in runs:
        d = root / f"sphere_{rows}x{args.views}{kind}"
        if not (d / "truth.json").is_file():
            spec = sphere_spec(rows, args.views)
            render_rotating(d, replace(spec, repeat=4, pattern="floor") if kind else spec)
        n = len(_set_files(d.parent, d.name))
        a = _run_isolated("stitcher", d)
        line = f"{d.name:<23s} {n:>4d} | "
        err = a.get("rotation_error_deg")
        line += (f"{a['included']:>10d}/{n:<4d} {a['seconds']:7.2f} {a['peak_mb']:8.0f} {1e3 * a['seconds'] / n:8.0f}"
                 + (f" ({err:.3f} deg)" if err is not None else "")
                 if a["ok"] else f"{'fail':>15s} ({a.get('error', '')[:30]})")
        if rows in args.peer_rows and not kind:
            b = _run_isolated("cv2_stitcher", d, time_limit=args.peer_limit)
            line += " | " + (f"{b['included']:>12d}/{n:<4d} {b['seconds']:7.2f} {b['peak_mb']:8.0f}" if b["ok"] else
                             f"{'fail':>13s} {b['seconds']:7.1f} {b['peak_mb']:8.0f} ({b.get('error', '')[:28]})")
        print(line, flush=True)
    return 0


# --------------------------------------------------------------------------------------------
# Compositing at any size
# --------------------------------------------------------------------------------------------
def _compose_worker(report_path: str, out: str, scale: float) -> dict:
    """Compose the report's panorama again at ``scale`` into ``out`` (a TIFF, tile by tile)."""
    import dataclasses
    import json

    from .pipeline import compose, from_report

    rep = json.loads(Path(report_path).read_text())
    alignment, paths, cfg = from_report(rep, base=Path(report_path).parent)
    cfg = dataclasses.replace(cfg, scale=scale, max_canvas_megapix=1e5)
    t0 = time.perf_counter()
    pano = compose(paths, alignment, cfg, output=out)
    seconds = time.perf_counter() - t0
    w, h = pano.size
    return {"ok": True, "seconds": seconds, "size": [w, h], "megapix": w * h / 1e6,
            "bytes": Path(out).stat().st_size}


def _cv2_compose_worker(folder: str, megapix: float, upscale: float = 1.0) -> dict:
    """cv2.Stitcher with its compositing resolution at ``megapix`` per image (-1: each image's
    own), on the images enlarged ``upscale`` times first (bilinear; not timed)."""
    import cv2

    files = _set_files(Path(folder).parent, Path(folder).name)
    imgs = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in files]
    if upscale != 1.0:
        imgs = [cv2.resize(im, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_LINEAR) for im in imgs]
    st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    st.setCompositingResol(megapix)
    t0 = time.perf_counter()
    try:
        status, pano = st.stitch(imgs)
    except cv2.error as exc:
        # OpenCV's message starts with its source path; the part after "error:" says what failed
        last = str(exc).strip().splitlines()[-1]
        return {"ok": False, "error": last.split("error:", 1)[-1].strip()[:80], "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    if status != cv2.Stitcher_OK:
        return {"ok": False, "error": f"status {status}", "seconds": seconds}
    return {"ok": True, "seconds": seconds, "size": [pano.shape[1], pano.shape[0]],
            "megapix": pano.shape[0] * pano.shape[1] / 1e6}


def bench_compose(args) -> int:
    import json
    import tempfile

    from .compositing.crop import largest_rectangle
    from .pipeline import report, stitch

    root = real_data_dir(args.real_data)
    if root is None or not (root / args.set).is_dir():
        print("real data not found: set STITCHER_REAL_DATA or pass --real-data", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="stitcher-compose-"))
    files = _set_files(root, args.set)
    pano = stitch(files)
    rep_path = work / "report.json"
    rep_path.write_text(json.dumps(report(pano, None, files)))
    w1, h1 = pano.size
    src_mp = w1 * h1 / 1e6
    print(f"# stitcher bench compose: {args.set} ({len(files)} images) composed again from its report into a TIFF "
          f"(tiled, zlib), each run in its own process at the defaults (memory limit 4 GB); "
          f"at --scale 1 the panorama is {w1}x{h1} ({src_mp:.0f} MP)")
    print("# cv2.Stitcher: asked for the same size by its compositing resolution (it never composes above an "
          "image's own pixels), then given the images enlarged to that size (bilinear, not timed; compositing at "
          f"their full resolution), within {args.cv2_memory:g} GB of address space")
    print(f"{'target':>8s} {'scale':>6s} | {'stitcher: size':>22s} {'MP':>6s} {'time s':>7s} {'ms/MP':>6s} {'peak MB':>8s} "
          f"{'file MB':>8s} | {'cv2.Stitcher asked: size':>26s} {'time s':>7s} {'peak MB':>8s} | "
          f"{'cv2.Stitcher on enlarged images: size':>38s} {'time s':>7s} {'peak MB':>8s}")
    image_mp = float(np.mean([np.prod(_shape(f)) for f in files])) / 1e6
    for target in args.targets:
        scale = float(np.sqrt(target / src_mp))
        out = work / f"pano_{target:g}.tif"
        a = _run_command([sys.executable, "-m", "stitcher.bench", "_compose_worker", str(rep_path), str(out), str(scale)],
                         time_limit=args.limit)
        line = f"{target:>6g}MP {scale:6.2f} | "
        if a.get("ok"):
            line += (f"{a['size'][0]:>10d}x{a['size'][1]:<11d} {a['megapix']:6.0f} {a['seconds']:7.1f} "
                     f"{1e3 * a['seconds'] / a['megapix']:6.1f} {a['peak_mb']:8.0f} {a['bytes'] / 1e6:8.0f}")
        else:
            line += f"{'fail':>22s} ({a.get('error', '')[:40]}) {a['peak_mb']:8.0f}"
        out.unlink(missing_ok=True)
        if not args.skip_cv2:
            # cv2.Stitcher scales every image to its compositing resolution: the same panorama
            # size asks each image for target / (the panorama's MP at scale 1) times its pixels
            per_image = image_mp * target / src_mp
            for megapix, up, width in ((per_image, 1.0, 26), (-1.0, scale, 38)):
                b = _run_command([sys.executable, "-m", "stitcher.bench", "_cv2_compose_worker", str(root / args.set),
                                  str(megapix), str(up)], time_limit=args.limit,
                                 address_space=int(args.cv2_memory * 1e9))
                if b.get("ok"):
                    cell = f"{b['size'][0]}x{b['size'][1]}"
                    line += f" | {cell:>{width}s} {b['seconds']:7.1f} {b['peak_mb']:8.0f}"
                else:
                    line += f" | {'fail: ' + b.get('error', '')[:width - 6]:>{width}s} {b['seconds']:7.1f} {b['peak_mb']:8.0f}"
        print(line, flush=True)
    # the crop's search on a 10 MP mask: this panorama's coverage (uncropped), scaled up
    from .config import StitchConfig
    from .pipeline import compose

    whole = compose(files, pano.alignment, StitchConfig(crop=False, scale=0.5, exposure="none", seams="none"))
    cov = cv2_resize_mask(whole.mask, 10e6)
    t0 = time.perf_counter()
    rect = largest_rectangle(cov)
    print(f"crop: largest rectangle of a {cov.shape[1]}x{cov.shape[0]} coverage mask ({cov.size / 1e6:.0f} MP) in "
          f"{time.perf_counter() - t0:.2f} s: {rect}")
    return 0


def _shape(path: Path) -> tuple[int, int]:
    from .io import read_image

    return read_image(path).shape[:2]


def cv2_resize_mask(mask: np.ndarray, pixels: float) -> np.ndarray:
    """A boolean mask resized (nearest) to about ``pixels`` pixels."""
    import cv2

    h, w = mask.shape
    f = np.sqrt(pixels / (h * w))
    return cv2.resize(mask.astype(np.uint8), (round(w * f), round(h * f)), interpolation=cv2.INTER_NEAREST) > 0


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="python -m stitcher.bench", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="bench", required=True)
    r = sub.add_parser("ransac", help="find_homography vs cv2.findHomography (RANSAC, USAC_MAGSAC)")
    r.add_argument("--quick", action="store_true", help="a small subset (a few seconds)")
    r.add_argument("--profile", action="store_true", help="print where stitcher's time goes (cProfile)")
    r.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    r.add_argument("--repeats", type=int, default=0, help="repeats per case (default 5, quick 3)")
    r.add_argument("--sigma", type=float, default=1.0, help="noise level that sets the threshold √5.99·σ")
    r.add_argument("-v", "--verbose", action="store_true", help="one line per case as well")
    r.set_defaults(func=bench_ransac)
    q = sub.add_parser("pipeline", help="stitcher.stitch vs cv2.Stitcher on the real photo sets")
    q.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    q.add_argument("sets", nargs="*", help="set names (default: all)")
    q.add_argument("--repeats", type=int, default=3, help="runs per method and set (default 3)")
    q.add_argument("--peer-python", default=os.environ.get("STITCHER_PEER_PYTHON"),
                   help="a Python with the stitching package installed, to add it as a peer "
                        "(default $STITCHER_PEER_PYTHON; it needs opencv-python, so not this environment)")
    q.set_defaults(func=bench_pipeline)
    o = sub.add_parser("rotation", help="pair verification's RANSAC: 4-point homography vs 2-point rotation")
    o.add_argument("sets", nargs="*", help="set names (default: halfdome, diamondhead, parrington, boat)")
    o.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    o.set_defaults(func=bench_rotation)
    b = sub.add_parser("batch", help="stitch_batch throughput: 1 vs 2 local workers, and a Dask cluster")
    b.add_argument("--folders", type=int, default=8, help="synthetic folders (default 8)")
    b.add_argument("--views", type=int, default=6, help="views per folder (default 6)")
    b.add_argument("--data", help="folder for the rendered sets (kept; default a temporary folder)")
    b.set_defaults(func=bench_batch)
    c = sub.add_parser("scale", help="stitch() on synthetic full-turn spheres of 30 to 90 views (time per image)")
    c.add_argument("--rows", type=int, nargs="+", default=[1, 2, 3], help="rows of the spheres (default 1 2 3)")
    c.add_argument("--views", type=int, default=30, help="views per row (default 30)")
    c.add_argument("--peer-rows", type=int, nargs="*", default=[3], help="sizes cv2.Stitcher also runs on (default 3)")
    c.add_argument("--peer-limit", type=float, default=300.0, help="seconds before cv2.Stitcher is stopped (default 300)")
    c.add_argument("--data", help="folder for the rendered spheres (kept; default a temporary folder)")
    c.add_argument("--no-repeated", dest="repeated", action="store_false",
                   help="skip the largest sphere in a scene that repeats itself (pictures and a tiled floor)")
    c.set_defaults(func=bench_scale)
    m = sub.add_parser("compose", help="compositing at any size: a set composed again into 300 MP and 1 GP TIFFs")
    m.add_argument("--set", default="boat", help="the real set (default boat)")
    m.add_argument("--targets", type=float, nargs="+", default=[300.0, 1000.0],
                   help="output sizes in megapixels (default 300 1000)")
    m.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    m.add_argument("--skip-cv2", action="store_true", help="do not run cv2.Stitcher")
    m.add_argument("--cv2-memory", type=float, default=20.0,
                   help="GB of address space cv2.Stitcher may allocate (default 20, below this machine's memory)")
    m.add_argument("--limit", type=float, default=900.0, help="seconds before a run is stopped (default 900)")
    m.set_defaults(func=bench_compose)
    g = sub.add_parser("snapshot", help="save or compare what stitch() finds on real sets (a refactoring's check)")
    g.add_argument("sets", nargs="*", help=f"set names (default: {', '.join(SNAPSHOT_SETS)})")
    g.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    g.add_argument("--save", metavar="FILE", help="write the snapshot to FILE (JSON)")
    g.add_argument("--compare", metavar="FILE", help="compare with a snapshot saved earlier; exit 1 on a difference")
    g.set_defaults(func=bench_snapshot)
    z = sub.add_parser("fuzz", help="stitch() on random synthetic sets: a panorama or a StitchError, never a traceback")
    z.add_argument("--runs", type=int, default=200, help="random sets (default 200)")
    z.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    z.add_argument("--keep", metavar="DIR", help="keep the sets that raised anything but a StitchError here")
    z.set_defaults(func=bench_fuzz)
    return p


def bench_fuzz(args) -> int:
    """Draw ``--runs`` random sets (datasets_synth.fuzz) and stitch each: count the panoramas,
    the StitchErrors by code and the defects (any other exception), which are listed with
    their specs.  Exit 1 when there is a defect."""
    import shutil
    import tempfile
    import time
    import traceback
    from collections import Counter

    from datasets_synth.fuzz import describe, random_spec, render_case

    from .errors import StitchError
    from .pipeline import stitch

    rng = np.random.default_rng(args.seed)
    counts: Counter = Counter()
    defects, included, seconds = [], [], []
    print(f"# stitcher bench fuzz: {args.runs} random sets (seed {args.seed}), datasets_synth.fuzz.RANGES")
    for n in range(args.runs):
        spec = random_spec(rng)
        folder = Path(tempfile.mkdtemp(prefix="stitcher-fuzz-"))
        try:
            inputs = render_case(spec, folder)
            t0 = time.perf_counter()
            try:
                pano = stitch(inputs)
                counts["panorama"] += 1
                included.append(len(pano.alignment.members) / len(inputs))
            except StitchError as exc:
                counts[f"StitchError {exc.code}"] += 1
            except Exception as exc:  # a defect
                counts["defect"] += 1
                defects.append((spec, f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=-3)))
                if args.keep:
                    shutil.copytree(folder, Path(args.keep) / f"case_{n}", dirs_exist_ok=True)
            seconds.append(time.perf_counter() - t0)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        if (n + 1) % 25 == 0:
            print(f"  {n + 1} sets: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), flush=True)
    print(f"sets {args.runs}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    if included:
        print(f"panoramas include a median {100 * float(np.median(included)):.0f}% of their inputs; "
              f"stitch() took a median {float(np.median(seconds)):.2f} s (max {max(seconds):.1f} s)")
    for spec, what, tb in defects:
        print(f"DEFECT {what}\n  {describe(spec)}\n{tb}")
    return 1 if defects else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["_pipeline_worker"]:  # internal: one isolated run of bench_pipeline
        import json

        print(json.dumps(_pipeline_worker(argv[1], argv[2])))
        return 0
    if argv[:1] == ["_compose_worker"]:  # internal: one isolated run of bench_compose
        import json

        print(json.dumps(_compose_worker(argv[1], argv[2], float(argv[3]))))
        return 0
    if argv[:1] == ["_cv2_compose_worker"]:
        import json

        print(json.dumps(_cv2_compose_worker(argv[1], float(argv[2]), float(argv[3]))))
        return 0
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

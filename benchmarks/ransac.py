"""find_homography against cv2.findHomography (RANSAC and USAC_MAGSAC) at the same threshold,
confidence and iteration cap, single-threaded, after a warm-up, methods interleaved case by case,
reporting medians of repeats.  Synthetic cases have an exact ground-truth H; real cases are SIFT
correspondences on the Adobe panorama pairs, judged against the dataset's homographies over the
pair's overlap."""

from __future__ import annotations

import cProfile
import functools
import io as _io
import math
import pstats
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datasets_synth.adobe import adobe_correspondences, overlap_error
from datasets_synth.correspondences import make_correspondences
from datasets_synth.metrics import grid_distance
from stitcher.geometry.homography import find_homography

from .common import geo, median_err, real_data_dir

#: A fit whose mean grid error exceeds this many pixels counts as a failure.
FAIL_PX = 5.0


METHODS = ("stitcher", "cv2_ransac", "cv2_magsac")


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
        cells.append(f"{1e3 * np.median(st['t']):8.2f} {1e3 * np.mean(st['t']):8.2f} {median_err(st['e']):7.3f} {st['fail']:3d}")
    ours = np.array(stats["stitcher"]["t"])
    for m in METHODS[1:]:
        cells.append(f"{geo(ours / np.array(stats[m]['t'])):6.2f}")
    return " | ".join(cells)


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
    print(f"# python -m benchmarks ransac: threshold {thr:.3f} px, confidence {conf}, max_iters {max_iters}, "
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
    ratio = geo([r["stitcher"]["t"] / r["cv2_ransac"]["t"] for _, r in per_case])
    ratio_m = geo([r["stitcher"]["t"] / r["cv2_magsac"]["t"] for _, r in per_case])
    print(f"geometric-mean time ratio: stitcher/cv2_RANSAC = {ratio:.3f} (target <= 0.5), stitcher/cv2_USAC_MAGSAC = {ratio_m:.3f}")
    if real:
        ours_e = median_err([r["stitcher"]["e"] for _, r in real])
        mag_e = median_err([r["cv2_magsac"]["e"] for _, r in real])
        nf = {m: sum(r[m]["fail"] for _, r in per_case) for m in METHODS}
        ran_e = median_err([r["cv2_ransac"]["e"] for _, r in real])
        print(f"real pairs median error: stitcher {ours_e:.3f} px, cv2_RANSAC {ran_e:.3f} px, cv2_USAC_MAGSAC {mag_e:.3f} px; "
              f"failures stitcher {nf['stitcher']}, cv2_RANSAC {nf['cv2_ransac']}, cv2_USAC_MAGSAC {nf['cv2_magsac']}")
    if prof is not None:
        s = _io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
        print("\n# profile of stitcher.find_homography over all cases (cProfile, by own time)")
        print(s.getvalue())
    return 0

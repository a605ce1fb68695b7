"""stitch() against cv2.Stitcher (and optionally the stitching package) on the real photo sets, each
run in a fresh process, both at their defaults."""

from __future__ import annotations

import math

import numpy as np

from .common import geo, need_real_data, run_isolated, set_files

PIPELINE_METHODS = ("stitcher", "cv2_stitcher")


def bench_pipeline(args) -> int:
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
        # methods interleaved run by run; the median time and the largest peak of the repeats,
        # since this shared machine's speed moves by tens of percent between single runs
        runs = {m: [] for m in methods}
        for _ in range(max(1, args.repeats)):
            for m in methods:
                runs[m].append(run_isolated(m, root / name, args.peer_python))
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
        print(f"geometric mean over sets both stitched: time ratio {geo(ratios_t):.2f}, memory ratio {geo(ratios_m):.2f}")
    if ratios_s:
        print(f"geometric mean over sets stitcher and stitching both stitched: time ratio {geo(ratios_s):.2f}")
    return 0

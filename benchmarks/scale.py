"""stitch() on synthetic full-turn spheres of growing size (time per image, peak memory), cv2.Stitcher
beside it under a time limit."""

from __future__ import annotations

from pathlib import Path

from datasets_synth.render import sphere_spec

from .common import run_isolated, set_files


def bench_scale(args) -> int:
    import tempfile

    from datasets_synth.render import render_rotating

    root = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="stitcher-scale-"))
    print(f"# python -m benchmarks scale: synthetic full-turn spheres, rows x {args.views} views of 480x360 px (f 550 px), "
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
        n = len(set_files(d.parent, d.name))
        a = run_isolated("stitcher", d)
        line = f"{d.name:<23s} {n:>4d} | "
        err = a.get("rotation_error_deg")
        line += (f"{a['included']:>10d}/{n:<4d} {a['seconds']:7.2f} {a['peak_mb']:8.0f} {1e3 * a['seconds'] / n:8.0f}"
                 + (f" ({err:.3f} deg)" if err is not None else "")
                 if a["ok"] else f"{'fail':>15s} ({a.get('error', '')[:30]})")
        if rows in args.peer_rows and not kind:
            b = run_isolated("cv2_stitcher", d, time_limit=args.peer_limit)
            line += " | " + (f"{b['included']:>12d}/{n:<4d} {b['seconds']:7.2f} {b['peak_mb']:8.0f}" if b["ok"] else
                             f"{'fail':>13s} {b['seconds']:7.1f} {b['peak_mb']:8.0f} ({b.get('error', '')[:28]})")
        print(line, flush=True)
    return 0

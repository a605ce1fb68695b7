"""Flat work against its truth: stage grids and hand-laid scans (``datasets_synth.grids``), each
tile's map compared with where it truly lies relative to the reference tile (drift and scale
count, one global offset does not); ASHLAR and m2stitch beside it from a Python that has them
(``--peer-python``; ASHLAR's file-series reader needs no JVM), multiview-stitcher where installed."""

from __future__ import annotations

import importlib.util
import tempfile
import time
from pathlib import Path

import numpy as np

#: (label, GridSpec keyword arguments, stitcher settings): the analogues of the issue's sets.
SETS = (
    ("ASHLAR's recipe 5x5 of 100 px, blurred", dict(rows=5, cols=5, tile=(100, 100), overlap=0.1, blur=1.5, jitter=2.0,
                                                    seed=6), "grid"),
    ("16-bit low range 4x5 (peak 3000)", dict(rows=4, cols=5, bits=16, peak=3000, vignetting=0.25, seed=2), "grid"),
    ("16-bit tissue 4x8", dict(rows=4, cols=8, content="tissue", bits=16, peak=4000, vignetting=0.2, overlap=0.12,
                               seed=4), "grid"),
    ("16-bit sparse points 8x8", dict(rows=8, cols=8, content="points", bits=16, peak=4000, overlap=0.12, seed=5),
     "grid"),
    ("scans laid by hand 4x5", dict(rows=4, cols=5, tile=(320, 240), overlap=0.2, rotation_deg=1.0, scale=0.01,
                                    seed=3), "auto"),
)
PEERS = ("ashlar", "m2stitch", "multiview_stitcher")


def _ours(files, spec, how):
    from stitcher import StitchConfig, report, stitch

    cfg = (StitchConfig(grid=(spec.rows, spec.cols), grid_overlap=spec.overlap) if how == "grid"
           else StitchConfig(model=how))
    t0 = time.perf_counter()
    pano = stitch(files, cfg)
    seconds = time.perf_counter() - t0
    rep = report(pano, None, files)
    maps = {Path(i["path"]).name: i["homography_to_reference"] for i in rep["images"] if i["included"]}
    return maps, seconds


def _peer(python: str, name: str, folder: str):
    """A peer (``peers/NAME_worker.py``) run in the peer Python: translation maps by name,
    seconds, note."""
    import json
    import subprocess

    worker = Path(__file__).with_name("peers") / f"{name}_worker.py"
    run = subprocess.run([python, str(worker), folder], capture_output=True, text=True, timeout=1800)
    if run.returncode:
        raise RuntimeError(run.stderr.strip().splitlines()[-1] if run.stderr.strip() else f"exit {run.returncode}")
    out = json.loads(run.stdout.strip().splitlines()[-1])
    maps = {n: [[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]] for n, (x, y) in out["positions"].items()}
    note = out.get("note", "")
    if "original stage positions" in run.stderr:
        note = "; ".join(filter(None, [note, "could not align enough edges: kept the stage positions"]))
    return maps, out["seconds"], note


def bench_large(args) -> int:
    """A 30 × 30 grid of 1024² 16-bit tiles (0.9 gigapixel): one fresh `stitcher stitch` process
    with --memory-limit 2GB writing a pyramidal OME-TIFF, its wall time, peak memory and the
    tiles' errors against the truth."""
    import json
    import sys

    from datasets_synth.grids import render_large_grid, tile_errors

    from .common import run_process

    rows, cols = args.large
    root = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="bench_large_grid_"))
    tiles = root / f"grid_{rows}x{cols}"
    if not (tiles / "truth.json").is_file():
        t0 = time.perf_counter()
        render_large_grid(tiles, rows=rows, cols=cols, tile=1024, overlap=0.1, seed=0)
        print(f"  rendered {rows * cols} tiles of 1024x1024 (16-bit) in {time.perf_counter() - t0:.0f} s into {tiles}")
    truth = json.loads((tiles / "truth.json").read_text())
    out, rep = root / "large.ome.tif", root / "large.json"
    cmd = [sys.executable, "-m", "stitcher", "stitch", str(tiles), "-o", str(out), "--grid", f"{rows}x{cols}",
           "--overlap", "0.1", "--memory-limit", "2GB", "--report", str(rep), "-q"]
    run = run_process(cmd)
    if run.code:
        print(f"  stitcher failed (exit {run.code})")
        return 1
    r = json.loads(rep.read_text())
    maps = {Path(i["path"]).name: i["homography_to_reference"] for i in r["images"] if i["included"]}
    e = np.array(list(tile_errors(truth, list(maps), maps).values()))
    w, h = r["size"]
    print(f"  {rows}x{cols} tiles of 1024^2 16-bit ({rows * cols * 1024 * 1024 / 1e9:.2f} GP in, {w}x{h} out): "
          f"{len(maps)}/{rows * cols} placed, median {np.median(e):.2f} worst {e.max():.2f} px; "
          f"{run.wall:.0f} s, peak memory {run.peak_mb:.0f} MB (limit 2 GB)")
    print("  timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in r["timings"].items()))
    return 0


def bench_grids(args) -> int:
    from datasets_synth.grids import GridSpec, render_grid, tile_errors

    if getattr(args, "large", None):
        return bench_large(args)

    print("# python -m benchmarks grids: tiles placed in one mosaic, and each tile's error against the truth "
          "(pixels, relative to the reference tile): median / worst; seconds of stitch()")
    peers = []
    for peer in PEERS:
        if peer in ("m2stitch", "ashlar") and args.peer_python:
            peers.append(peer)
            print(f"  {peer}: from {args.peer_python} (translation only, given the grid's rows and columns)")
        elif importlib.util.find_spec(peer) is None:
            print(f"  {peer}: not installed here (pip install {peer.replace('_', '-')}); not measured")
    for label, kw, how in SETS:
        spec = GridSpec(**kw)
        with tempfile.TemporaryDirectory(prefix="bench_grid_") as tmp:
            truth = render_grid(tmp, spec)
            files = sorted(Path(tmp).glob("*.png"))
            try:
                maps, seconds = _ours(files, spec, how)
            except Exception as exc:  # a benchmark reports a failure and goes on
                print(f"  {label:40s} stitcher: {type(exc).__name__}: {exc}")
                continue
            ref = truth["reference"] if truth["reference"] in maps else next(iter(maps))
            e = np.array(list(tile_errors(truth, list(maps), maps, reference=ref).values()))
            setting = "--grid" if how == "grid" else f"--model {how}"
            print(f"  {label:40s} stitcher {setting:20s} {len(maps):3d}/{len(files):<3d} median {np.median(e):5.2f} "
                  f"worst {e.max():5.2f} px  {seconds:5.1f} s")
            for peer in peers:
                try:
                    pm, ps, note = _peer(args.peer_python, peer, tmp)
                except Exception as exc:
                    print(f"  {'':40s} {peer} failed: {exc}")
                    continue
                pe = np.array(list(tile_errors(truth, list(pm), pm).values()))
                print(f"  {'':40s} {peer:8s} {'':20s} {len(pm):3d}/{len(files):<3d} median {np.median(pe):5.2f} "
                      f"worst {pe.max():5.2f} px  {ps:5.1f} s{'  (' + note + ')' if note else ''}")
    return 0

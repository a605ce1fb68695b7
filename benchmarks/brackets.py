"""Bracketed sets: stitcher's fused and radiance panoramas beside Hugin's scripted pipeline.

Four sets rendered by :mod:`datasets_synth.brackets` (their truth is the scene's radiance):

- ``park``: a sunny park, the sun in frame, 5 positions × 3 exposures 2 EV apart (tripod);
- ``interior``: lamps and windows, 5 positions × 5 exposures (−4…+4 EV) through a filmic curve;
- ``sunset``: the sun low, 5 positions × 3 exposures, hand-held (each bracket turned up to 0.6°);
- ``warehouse``: an interior in two rows of 4 positions × 3 exposures.

Per set and method: shots included, wall time and peak memory of a fresh process (the CLI, and
Hugin's steps each a fresh process, their times summed), the share of the panorama's covered
pixels that are clipped (any channel ≥ 254), and for stitcher against the truth: the clipped share
of the pixels the brackets can record (the darkest does not clip there, the brightest is not
black), the local structure of the fused panorama against the true log luminance (SSIM's
structure term over 7 × 7 Gaussian windows), and the radiance panorama's log2-luminance RMSE after
one global scale (per pixel and over 2 × 2 pixels).  Hugin: ``pto_gen`` (its stacks from EXIF) →
``cpfind --multirow`` → ``cpclean`` → ``autooptimiser -a -m -l -s`` → ``pano_modify --canvas=AUTO
--crop=AUTO --output-type=BF`` (stacks fused, then blended) → ``hugin_executor --stitching``;
and ``--output-type=HDR`` for its radiance panorama (time only: its geometry is its own).  Hugin
is given the files in capture order (as a camera numbers them; the rendered names are random),
since pto_gen finds its stacks in the sequence of exposures.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .common import run_process
from .pipeline import _cli_env, _stitcher_command

HUGIN_TOOLS = ("pto_gen", "cpfind", "cpclean", "autooptimiser", "pano_modify", "hugin_executor")


def _sets():
    from datasets_synth.brackets import BracketSpec

    return {
        "park": BracketSpec(positions=5, scene="sun", evs=(-2.0, 0.0, 2.0), seed=11),
        "interior": BracketSpec(positions=5, scene="interior", evs=(-4.0, -2.0, 0.0, 2.0, 4.0), curve="filmic",
                                seed=12),
        "sunset": BracketSpec(positions=5, scene="sun", evs=(-2.0, 0.0, 2.0), handheld_deg=0.6, seed=13),
        "warehouse": BracketSpec(positions=4, rows=2, scene="interior", evs=(-2.0, 0.0, 2.0), seed=14),
    }


def _render(name: str, spec, data: Path) -> tuple[list[Path], dict]:
    from datasets_synth.brackets import render_brackets

    import hashlib

    folder = data / f"{name}-{hashlib.sha1(repr(spec).encode()).hexdigest()[:10]}"
    if not (folder / "truth.json").is_file():
        render_brackets(folder, spec)
    return sorted(folder.glob("*.jpg")), json.loads((folder / "truth.json").read_text())


def _read(path: Path) -> np.ndarray | None:
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        return None
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3] * (a[..., 3:] > 0)
    return a if a.dtype == np.uint8 else (a >> 8).astype(np.uint8) if a.dtype == np.uint16 else None


def _clipped(img: np.ndarray) -> float:
    """Share of the covered (not black) pixels with a channel at 254 or more."""
    covered = img.max(2) > 0
    return float((img[covered].max(1) >= 254).mean()) if covered.any() else math.nan


def _rays(pano) -> np.ndarray:
    h, w = pano.image.shape[:2]
    cx, cy = pano.crop[:2] if pano.crop else (0, 0)
    c, r = np.meshgrid(np.arange(w) + cx, np.arange(h) + cy)
    uv = np.asarray(pano.offset) + np.c_[c.ravel(), r.ravel()] / pano.scale
    return (pano.projection.inverse(uv) @ pano.alignment.transforms[pano.alignment.reference].R.T).reshape(h, w, 3)


def _recordable(true: np.ndarray, truth: dict) -> np.ndarray:
    from datasets_synth.brackets import response

    lo, hi = 2.0 ** min(truth["evs"]), 2.0 ** max(truth["evs"])
    return (response(true * lo, truth["curve"]).max(2) < 0.97) & (response(true * hi, truth["curve"]).min(2) > 0.05)


def _structure(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """SSIM's structure term (local correlation over 7 × 7 Gaussian windows) of a and b, mean over mask."""
    a, b = a.astype(np.float64), b.astype(np.float64)

    def g(x):
        return cv2.GaussianBlur(x, (7, 7), 1.5)

    ma, mb = g(a), g(b)
    va, vb, cov = g(a * a) - ma**2, g(b * b) - mb**2, g(a * b) - ma * mb
    c = (0.03 * (b[mask].max() - b[mask].min())) ** 2 / 2 if mask.any() else 1e-6
    s = (cov + c) / (np.sqrt(np.maximum(va, 0) * np.maximum(vb, 0)) + c)
    return float(s[mask].mean()) if mask.any() else math.nan


def _truth_measures(files: list[Path], truth: dict) -> dict:
    """stitcher's fused and radiance panoramas (in this process) against the truth."""
    from datasets_synth.brackets import true_radiance
    from stitcher import StitchConfig, stitch

    out = {}
    fused = stitch(files, StitchConfig(hdr="fused"))
    true = true_radiance(truth, _rays(fused), fused.names[fused.alignment.reference])
    rec = _recordable(true, truth) & fused.mask
    out["clipped_recordable"] = float((fused.image[rec].max(1) >= 254).mean())
    grey = cv2.cvtColor(fused.image, cv2.COLOR_RGB2GRAY)
    out["structure"] = _structure(grey, np.log2(np.maximum(true.mean(2), 1e-6)), fused.mask & (cv2.erode(
        fused.mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0))
    rad = stitch(files, StitchConfig(hdr="radiance"))
    true = true_radiance(truth, _rays(rad), rad.names[rad.alignment.reference])
    ok = _recordable(true, truth) & rad.mask
    for side in (1, 2):
        k = np.ones((side, side), np.float32) / side**2
        got, want = cv2.filter2D(rad.image.mean(2), -1, k), cv2.filter2D(true.mean(2), -1, k)
        inside = cv2.erode(ok.astype(np.uint8), np.ones((side, side), np.uint8)) > 0
        d = np.log2(np.maximum(got[inside], 1e-9)) - np.log2(want[inside])
        d -= np.median(d)
        out[f"radiance_rmse_{side}"] = float(np.sqrt(np.mean(d**2)))
    return out


def _stitcher(files: list[Path], work: Path, suffix: str, time_limit: float) -> dict:
    out, rep = work / f"stitcher{suffix}", work / f"stitcher{suffix}.json"
    run = run_process(_stitcher_command() + ["stitch", *map(str, files), "-o", str(out), "--report", str(rep),
                                              "--quiet"], _cli_env(), time_limit)
    res = {"ok": run.code == 0 and out.is_file(), "seconds": run.wall, "peak_mb": run.peak_mb, "included": 0}
    if res["ok"]:
        r = json.loads(rep.read_text())
        size = {s[0]: len(s) for s in r.get("stacks", [])}
        names = {n: len(s) for s in r.get("stacks", []) for n in s}
        res["included"] = sum(names.get(Path(im["path"]).name, 1) for im in r["images"]
                              if im["included"] and im.get("panorama", 0) == 0)
        res["stacks"] = len(size)
        if suffix == ".tif":
            img = _read(out)
            res["clipped"] = _clipped(img) if img is not None else math.nan
    return res


def _hugin(files: list[Path], work: Path, kind: str, time_limit: float) -> dict:
    from .hugin import _connected

    from stitcher.io.read.exif import exif_exposure

    # in capture order, as a camera names its files: pto_gen finds stacks in the sequence of exposures
    files = sorted(files, key=lambda f: exif_exposure(f)[1] or 0.0)
    p = {k: str(work / f"h_{kind}_{k}.pto") for k in ("gen", "cp", "clean", "opt", "mod")}
    prefix = work / f"hugin_{kind}"
    steps = [
        ("pto_gen", ["pto_gen", "-o", p["gen"], *map(str, files)]),
        ("cpfind", ["cpfind", "--multirow", "-o", p["cp"], p["gen"]]),
        ("cpclean", ["cpclean", "-o", p["clean"], p["cp"]]),
        ("autooptimiser", ["autooptimiser", "-a", "-m", "-l", "-s", "-o", p["opt"], p["clean"]]),
        ("pano_modify", ["pano_modify", "--canvas=AUTO", "--crop=AUTO", f"--output-type={kind}",
                         "--ldr-file=TIF", "--hdr-file=EXR", "-o", p["mod"], p["opt"]]),
        ("hugin_executor", ["hugin_executor", "--stitching", f"--prefix={prefix}", p["mod"]]),
    ]
    total, peak = 0.0, 0.0
    for name, cmd in steps:
        run = run_process(cmd, time_limit=time_limit, cwd=work)
        total += run.wall
        peak = max(peak, run.peak_mb)
        if run.expired or run.code != 0:
            return {"ok": False, "seconds": total, "peak_mb": peak, "included": 0,
                    "error": f"{name} {'timed out' if run.expired else f'exit {run.code}'}"}
    res = {"ok": True, "seconds": total, "peak_mb": peak, "included": _connected(Path(p["opt"]))}
    outs = sorted(q for q in work.glob(f"{prefix.name}*") if q.suffix.lower() in (".tif", ".exr"))
    if kind == "BF":
        tif = [q for q in outs if q.suffix.lower() == ".tif"]
        img = _read(tif[0]) if tif else None
        res["clipped"] = _clipped(img) if img is not None else math.nan
    res["outputs"] = [q.name for q in outs]
    return res


def bench_brackets(args) -> int:
    sets = _sets()
    names = args.sets or list(sets)
    unknown = [n for n in names if n not in sets]
    if unknown:
        print(f"unknown set(s) {', '.join(unknown)}; the sets are {', '.join(sets)}")
        return 2
    hugin = all(shutil.which(t) for t in HUGIN_TOOLS) and not args.no_hugin
    data = Path(args.data or Path(tempfile.gettempdir()) / "stitcher_bench_brackets")
    data.mkdir(parents=True, exist_ok=True)
    print("# python -m benchmarks brackets: stitcher (CLI, fresh process) beside Hugin's scripted pipeline "
          f"({'run' if hugin else 'not run: its tools are missing or --no-hugin'})")
    print(f"{'set':10s} {'method':18s} {'shots':>9s} {'time s':>7s} {'peak MB':>8s} {'clipped %':>9s}  truth")
    rows, rendered = {}, {}
    # every fresh process first: a child's peak memory counts this process's pages at the fork,
    # so the in-process truth measures (which grow it) come after
    for name in names:
        files, truth = rendered[name] = _render(name, sets[name], data)
        work = Path(tempfile.mkdtemp(prefix=f"brackets_{name}_"))
        try:
            rows[name] = {"stitcher_fused": _stitcher(files, work, ".tif", args.time_limit),
                          "stitcher_radiance": _stitcher(files, work, ".exr", args.time_limit)}
            if hugin:
                for kind, label in (("BF", "Hugin fused"), ("HDR", "Hugin HDR")):
                    rows[name][label] = _hugin(files, work, kind, args.time_limit)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    for name in names:
        files, truth = rendered[name]
        n = len(files)
        measures = rows[name]["truth"] = _truth_measures(files, truth)
        fused, radiance = rows[name]["stitcher_fused"], rows[name]["stitcher_radiance"]
        print(f"{name:10s} {'stitcher fused':18s} {fused['included']:>4d}/{n:<4d} {fused['seconds']:7.2f} "
              f"{fused['peak_mb']:8.0f} {100 * fused.get('clipped', math.nan):9.3f}  clipped of recordable "
              f"{100 * measures['clipped_recordable']:.3f} %, structure {measures['structure']:.3f}")
        print(f"{name:10s} {'stitcher radiance':18s} {radiance['included']:>4d}/{n:<4d} {radiance['seconds']:7.2f} "
              f"{radiance['peak_mb']:8.0f} {'':>9s}  log2 luminance RMSE {measures['radiance_rmse_1']:.3f} "
              f"stops per pixel, {measures['radiance_rmse_2']:.3f} over 2x2")
        for label in ("Hugin fused", "Hugin HDR"):
            if label in rows[name]:
                h = rows[name][label]
                clipped = f"{100 * h['clipped']:9.3f}" if "clipped" in h else f"{'':>9s}"
                print(f"{name:10s} {label:18s} {h['included']:>4d}/{n:<4d} {h['seconds']:7.2f} {h['peak_mb']:8.0f} "
                      f"{clipped}  {'' if h['ok'] else h['error']}")
    if hugin and rows:
        ratios = [r["stitcher_fused"]["seconds"] / r["Hugin fused"]["seconds"] for r in rows.values()
                  if r.get("Hugin fused", {}).get("ok") and r["stitcher_fused"]["ok"]]
        if ratios:
            print(f"geometric mean time ratio stitcher fused / Hugin fused: {math.exp(np.mean(np.log(ratios))):.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0

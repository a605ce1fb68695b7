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
and ``--output-type=HDR`` for its radiance panorama.  Hugin's panoramas are measured against the
truth by the same measures: each output pixel is carried into the photos by ``pano_trafo -r``
(Hugin's own geometry and lens), and the true camera of the photo it lands in gives its ray.  Hugin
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

from datasets_synth.brackets import recordable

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


def _fused_measures(image: np.ndarray, mask: np.ndarray, true: np.ndarray, truth: dict) -> dict:
    """A fused panorama (h, w, 3) uint8 against the true radiance (h, w, 3) at its pixels: the clipped
    share of the pixels the brackets can record, and the local structure against the log luminance."""
    rec = recordable(true, truth) & mask
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    inner = mask & (cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)
    return {"clipped_recordable": float((image[rec].max(1) >= 254).mean()),
            "structure": _structure(grey, np.log2(np.maximum(true.mean(2), 1e-6)), inner)}


def _radiance_measures(image: np.ndarray, mask: np.ndarray, true: np.ndarray, truth: dict) -> dict:
    """A radiance panorama (h, w, 3) against the truth: log2-luminance RMSE after one global scale,
    per pixel and over 2 × 2 pixels, where the brackets can record."""
    ok = recordable(true, truth) & mask
    out = {}
    for side in (1, 2):
        k = np.ones((side, side), np.float32) / side**2
        got = cv2.filter2D(image.mean(2).astype(np.float32), -1, k)
        want = cv2.filter2D(true.mean(2).astype(np.float32), -1, k)
        inside = cv2.erode(ok.astype(np.uint8), np.ones((side, side), np.uint8)) > 0
        d = np.log2(np.maximum(got[inside], 1e-9)) - np.log2(np.maximum(want[inside], 1e-9))
        d -= np.median(d)
        out[f"radiance_rmse_{side}"] = float(np.sqrt(np.mean(d**2)))
    return out


def _truth_measures(files: list[Path], truth: dict) -> dict:
    """stitcher's fused and radiance panoramas (in this process) against the truth."""
    from datasets_synth.brackets import true_radiance
    from datasets_synth.metrics import panorama_rays
    from stitcher import StitchConfig, stitch

    fused = stitch(files, StitchConfig(hdr="fused"))
    out = _fused_measures(fused.image, fused.mask, true_radiance(truth, panorama_rays(fused),
                                                                 fused.names[fused.alignment.reference]), truth)
    rad = stitch(files, StitchConfig(hdr="radiance"))
    true = true_radiance(truth, panorama_rays(rad), rad.names[rad.alignment.reference])
    return out | _radiance_measures(rad.image, rad.mask, true, truth)


def _hugin_rays(project: Path, files: list[Path], truth: dict, shape: tuple[int, int], offset: tuple[int, int],
                step: int = 2) -> np.ndarray:
    """The true directions (h, w, 3), in the reference camera's frame, that Hugin's output pixels
    show: each pixel (on a grid of ``step``, interpolated between) is carried by ``pano_trafo -r``
    into every photo, and the photo it falls nearest the centre of gives its ray through that
    photo's true K and R.  ``offset``: the output's corner in Hugin's canvas (its crop)."""
    import subprocess

    h, w = shape
    gy, gx = np.mgrid[0:h + step:step, 0:w + step:step].astype(np.float64)
    text = "\n".join(f"{x:.2f} {y:.2f}" for x, y in zip(gx.ravel() + offset[0], gy.ravel() + offset[1])) + "\n"
    W, H = truth["size"]
    best, world = np.full(gx.size, np.inf), np.zeros((gx.size, 3))
    for k, f in enumerate(files):
        run = subprocess.run(["pano_trafo", "-r", str(project), str(k)], input=text, capture_output=True, text=True)
        xy = np.array(run.stdout.split(), float).reshape(-1, 2)
        t = truth["images"][f.name]
        d = np.hypot(xy[:, 0] / W - 0.5, xy[:, 1] / H - 0.5)
        take = (xy[:, 0] >= -0.5) & (xy[:, 0] <= W - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] <= H - 0.5) & (d < best)
        world[take] = np.c_[xy[take], np.ones(take.sum())] @ np.linalg.inv(t["K"]).T @ np.asarray(t["R"])
        best[take] = d[take]
    world /= np.maximum(np.linalg.norm(world, axis=1, keepdims=True), 1e-12)
    grid = (world @ np.asarray(truth["images"][truth["reference"]]["R"]).T).reshape(gx.shape + (3,))
    mx, my = np.meshgrid(np.arange(w, dtype=np.float32) / step, np.arange(h, dtype=np.float32) / step)
    return np.dstack([cv2.remap(grid[..., c].astype(np.float32), mx, my, cv2.INTER_LINEAR) for c in range(3)])


def _hugin_measures(kept: Path, files: list[Path], truth: dict) -> dict:
    """Hugin's fused and radiance panoramas (kept in ``kept``) against the truth, by :func:`_hugin_rays`."""
    import re

    from datasets_synth.brackets import true_radiance

    files = _capture_order(files)
    out = {}
    tif, project = next(kept.glob("hugin_BF*.tif"), None), kept / "h_BF_mod.pto"
    if tif is not None and project.is_file():
        img = cv2.imread(str(tif), cv2.IMREAD_UNCHANGED)
        if img is not None and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 4:
            crop = re.search(r"^p .*? S(\d+),\d+,(\d+),", project.read_text(), re.M)
            offset = (int(crop[1]), int(crop[2])) if crop else (0, 0)
            true = true_radiance(truth, _hugin_rays(project, files, truth, img.shape[:2], offset))
            out |= _fused_measures(cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB), img[..., 3] > 0, true, truth)
    exr, project = next(kept.glob("hugin_HDR*.exr"), None), kept / "h_HDR_mod.pto"
    if exr is not None and project.is_file():
        import OpenEXR

        with OpenEXR.File(str(exr)) as f:
            corner = tuple(int(v) for v in f.header()["dataWindow"][0])
            px = next(iter(f.channels().values())).pixels.astype(np.float32)
        if px.ndim == 3 and px.shape[2] == 4:
            true = true_radiance(truth, _hugin_rays(project, files, truth, px.shape[:2], corner))
            out |= _radiance_measures(px[..., :3], (px[..., 3] > 0) & np.isfinite(px[..., :3]).all(2), true, truth)
    return out


def _capture_order(files: list[Path]) -> list[Path]:
    """The files in capture order (EXIF time), as a camera numbers them."""
    from stitcher.io.read.exif import exif_exposure

    return sorted(files, key=lambda f: exif_exposure(f)[1] or 0.0)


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

    # in capture order, as a camera names its files: pto_gen finds stacks in the sequence of exposures
    files = _capture_order(files)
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
    kept = Path(tempfile.mkdtemp(prefix="brackets_hugin_"))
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
                # Hugin's outputs and the projects that made them, measured against the truth below
                keep = kept / name
                keep.mkdir()
                for q in work.iterdir():
                    if q.name.startswith("hugin_") or q.name.endswith("_mod.pto"):
                        shutil.move(str(q), str(keep / q.name))
        finally:
            shutil.rmtree(work, ignore_errors=True)
    try:
        for name in names:
            _print_set(name, rows[name], *rendered[name], kept / name if hugin else None)
    finally:
        shutil.rmtree(kept, ignore_errors=True)
    if hugin and rows:
        ratios = [r["stitcher_fused"]["seconds"] / r["Hugin fused"]["seconds"] for r in rows.values()
                  if r.get("Hugin fused", {}).get("ok") and r["stitcher_fused"]["ok"]]
        if ratios:
            print(f"geometric mean time ratio stitcher fused / Hugin fused: {math.exp(np.mean(np.log(ratios))):.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


def _truth_text(m: dict, kind: str) -> str:
    if kind == "fused" and "structure" in m:
        return f"clipped of recordable {100 * m['clipped_recordable']:.3f} %, structure {m['structure']:.3f}"
    if kind == "radiance" and "radiance_rmse_1" in m:
        return (f"log2 luminance RMSE {m['radiance_rmse_1']:.3f} stops per pixel, {m['radiance_rmse_2']:.3f} "
                "over 2x2")
    return ""


def _print_set(name: str, row: dict, files: list[Path], truth: dict, kept: Path | None) -> None:
    """Measures one set's panoramas against the truth (in this process) and prints its rows."""
    n = len(files)
    ours = row["truth"] = _truth_measures(files, truth)
    theirs = row["hugin_truth"] = _hugin_measures(kept, files, truth) if kept is not None else {}
    for label, kind, m in (("stitcher fused", "fused", ours), ("stitcher radiance", "radiance", ours),
                           ("Hugin fused", "fused", theirs), ("Hugin HDR", "radiance", theirs)):
        key = {"stitcher fused": "stitcher_fused", "stitcher radiance": "stitcher_radiance"}.get(label, label)
        if key not in row:
            continue
        r = row[key]
        clipped = f"{100 * r['clipped']:9.3f}" if "clipped" in r else f"{'':>9s}"
        print(f"{name:10s} {label:18s} {r['included']:>4d}/{n:<4d} {r['seconds']:7.2f} {r['peak_mb']:8.0f} "
              f"{clipped}  {_truth_text(m, kind) if r['ok'] else r.get('error', '')}")

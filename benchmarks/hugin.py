"""stitcher beside Hugin, and the new formats beside JPEG.

Three parts, each printed as a table:

1. ``pipeline``: on the same sets, Hugin's scripted pipeline (pto_gen, cpfind --multirow, cpclean,
   autooptimiser -a -m -l -s, pano_modify, nona, enblend) against ``stitcher stitch``: images
   included, wall time and peak memory.  Every Hugin step is a fresh process; its time is their sum
   and its peak the largest of theirs.  Hugin renders every image it was given, so "included" for
   it is the largest set of images its control points connect.
2. ``render``: one project made by Hugin's pipeline (boat), its canvas enlarged to ``--megapix``
   (300 MP), rendered by ``nona -m TIFF_m`` + ``enblend`` and by ``stitcher compose --from-pto``.
3. ``read``: the time to read one image as HEIC, as a camera raw (DNG, both ``--raw`` modes) and as a
   16-bit TIFF, beside the same pixels as a JPEG read by Pillow.
4. ``response``: how far from nona's each image of a Hugin project comes out when stitcher
   approximates Hugin's EMoR response by a power γ (the project's exposure, white balance and
   vignetting applied through it), for several γ: projects of goldengate fitted by Hugin's pipeline
   (their own exposures, and exposures spread ±0.5 EV), and the EMoR mean curve (Ra–Re 0) with
   exposures spread ±0.5 and ±1 EV.  The largest difference of an image's mean brightness from
   nona's (8-bit levels), as ``stitcher.io.projects.hugin_import.EMOR_GAMMA`` was chosen by.
"""

from __future__ import annotations

import json
import math
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import need_real_data, run_process, set_files
from .pipeline import _cli_env, _stitcher_command

#: The sets part 1 runs by default: real sets of 6–17 photos and the 24-view courtyard turn.
DEFAULT_SETS = ("adobe_goldengate", "boat", "budapest", "adobe_halfdome", "courtyard")

HUGIN_TOOLS = ("pto_gen", "cpfind", "cpclean", "autooptimiser", "pano_modify", "nona", "enblend")


def _missing_tools() -> list[str]:
    return [t for t in HUGIN_TOOLS if shutil.which(t) is None]


def _hugin_steps(files: list[Path], work: Path) -> list[tuple[str, list[str]]]:
    """Hugin's scripted pipeline, one command per step (what Hugin's own scripts and makefile run)."""
    p = {k: str(work / f"{k}.pto") for k in ("gen", "cp", "clean", "opt", "mod")}
    return [
        ("pto_gen", ["pto_gen", "-o", p["gen"], *map(str, files)]),
        ("cpfind", ["cpfind", "--multirow", "-o", p["cp"], p["gen"]]),
        ("cpclean", ["cpclean", "-o", p["clean"], p["cp"]]),
        ("autooptimiser", ["autooptimiser", "-a", "-m", "-l", "-s", "-o", p["opt"], p["clean"]]),
        ("pano_modify", ["pano_modify", "--canvas=AUTO", "--crop=AUTO", "-o", p["mod"], p["opt"]]),
    ] + _render_steps(Path(p["mod"]), work, "layer", work / "hugin.tif")


def _render_steps(project: Path, work: Path, prefix: str, out: Path) -> list[tuple[str, list[str]]]:
    """nona (cropped layers) then enblend, as Hugin's makefile renders a project."""
    return [("nona", ["nona", "-z", "LZW", "-r", "ldr", "-m", "TIFF_m", "-o", str(work / prefix), str(project)]),
            ("enblend", ["sh", "-c", f'exec enblend --compression=LZW -o "{out}" -- "{work / prefix}"[0-9]*.tif'])]


def _run_steps(steps, time_limit: float) -> dict:
    """Run the steps one after another (each a fresh process): total seconds, largest peak, per step."""
    total, peak, per = 0.0, 0.0, {}
    for name, cmd in steps:
        run = run_process(cmd, time_limit=time_limit)
        total += run.wall
        peak = max(peak, run.peak_mb)
        per[name] = (run.wall, run.peak_mb)
        if run.expired or run.code != 0:
            return {"ok": False, "seconds": total, "peak_mb": peak, "steps": per,
                    "error": f"{name} {'timed out' if run.expired else f'exit {run.code}'}"}
    return {"ok": True, "seconds": total, "peak_mb": peak, "steps": per}


def _connected(project_path: Path) -> int:
    """The number of images in the largest group the project's control points connect."""
    from types import SimpleNamespace

    from stitcher.io.projects.hugin import read_pto
    from stitcher.registration.graph import components

    proj = read_pto(project_path)
    links = [SimpleNamespace(i=cp.i, j=cp.j, verified=True) for cp in proj.control_points]
    return len(components(len(proj.images), links)[0]) if proj.images else 0


def _stitcher_run(files: list[Path], work: Path, time_limit: float) -> dict:
    out, rep = work / "stitcher.tif", work / "stitcher.json"
    run = run_process(_stitcher_command() + ["stitch", *map(str, files), "-o", str(out), "--report", str(rep),
                                              "--quiet"], _cli_env(), time_limit)
    res = {"ok": run.code == 0 and out.is_file(), "seconds": run.wall, "peak_mb": run.peak_mb, "included": 0}
    if res["ok"]:
        r = json.loads(rep.read_text())
        res["included"] = sum(1 for im in r["images"] if im["included"] and im.get("panorama", 0) == 0)
    else:
        res["error"] = "timed out" if run.expired else f"exit {run.code}"
    return res


def _set_files(name: str, root: Path | None, data: Path) -> list[Path] | None:
    if name == "courtyard":
        from datasets_synth.render import CourtyardSpec, render_courtyard

        folder = data / "courtyard24"
        if not (folder / "truth.json").is_file():
            render_courtyard(folder, CourtyardSpec(views=24))
        return sorted(p for p in folder.iterdir() if p.suffix == ".png" and "depth" not in p.name)
    if root is None or not (root / name).is_dir():
        return None
    return set_files(root, name)


def bench_pipeline_part(sets, root: Path | None, data: Path, work: Path, time_limit: float) -> dict:
    print("# python -m benchmarks hugin --part pipeline: Hugin's scripted pipeline (pto_gen → cpfind --multirow → "
          "cpclean → autooptimiser -a -m -l -s → pano_modify → nona → enblend) vs `stitcher stitch FILES -o "
          "out.tif`; each step a fresh process, wall seconds summed, peak = largest max RSS")
    print(f"{'set':18s} {'n':>3s} | {'hugin incl':>10s} {'s':>7s} {'MB':>6s} | {'stitcher incl':>13s} {'s':>6s} "
          f"{'MB':>6s} | {'time ×':>6s} {'mem ×':>6s} | hugin's slowest steps")
    ratios_t, ratios_m, projects = [], [], {}
    for name in sets:
        files = _set_files(name, root, data)
        if not files:
            print(f"{name:18s}  (not found: skipped)")
            continue
        wd = work / name
        wd.mkdir(parents=True, exist_ok=True)
        h = _run_steps(_hugin_steps(files, wd), time_limit)
        h["included"] = _connected(wd / "mod.pto") if (wd / "mod.pto").is_file() else 0
        if (wd / "mod.pto").is_file():
            projects[name] = wd / "mod.pto"
        s = _stitcher_run(files, wd, time_limit)
        rt, rm = s["seconds"] / h["seconds"], s["peak_mb"] / h["peak_mb"]
        if h["ok"] and s["ok"]:
            ratios_t.append(rt)
            ratios_m.append(rm)
        slow = sorted(h["steps"].items(), key=lambda kv: -kv[1][0])[:3]
        slow_text = ", ".join(f"{k} {v[0]:.1f} s" for k, v in slow)
        hs = f"{h['included']:>4d}/{len(files):<3d}" + ("" if h["ok"] else f" ({h['error']})")
        ss = f"{s['included']:>4d}/{len(files):<3d}" + ("" if s["ok"] else f" ({s['error']})")
        print(f"{name:18s} {len(files):3d} | {hs:>10s} {h['seconds']:7.1f} {h['peak_mb']:6.0f} | {ss:>13s} "
              f"{s['seconds']:6.1f} {s['peak_mb']:6.0f} | {rt:6.2f} {rm:6.2f} | {slow_text}")
    if ratios_t:
        gt = math.exp(np.mean(np.log(ratios_t)))
        gm = math.exp(np.mean(np.log(ratios_m)))
        print(f"geometric mean over {len(ratios_t)} sets: stitcher takes {gt:.2f}× Hugin's time and "
              f"{gm:.2f}× its peak memory")
    return projects


def _enlarged(project_path: Path, megapix: float, out: Path) -> tuple[Path, tuple[int, int]]:
    """The project with its canvas (and crop) scaled so that the crop holds ``megapix`` megapixels."""
    import dataclasses

    from stitcher.io.projects.hugin import read_pto, write_pto

    proj = read_pto(project_path)
    pan = proj.panorama
    x0, x1, y0, y1 = pan.crop or (0, pan.width, 0, pan.height)
    s = math.sqrt(megapix * 1e6 / ((x1 - x0) * (y1 - y0)))
    crop = tuple(int(round(v * s)) for v in (x0, x1, y0, y1))
    pan = dataclasses.replace(pan, width=int(round(pan.width * s)), height=int(round(pan.height * s)), crop=crop)
    # the images stay where they are: the enlarged project names them by absolute path
    images = tuple(dataclasses.replace(im, path=str((project_path.parent / im.path).resolve()))
                   for im in proj.images)
    write_pto(out, dataclasses.replace(proj, panorama=pan, images=images))
    return out, (crop[1] - crop[0], crop[3] - crop[2])


def bench_render_part(project: Path, megapix: float, work: Path, time_limit: float) -> None:
    big, (w, h) = _enlarged(project, megapix, work / "big.pto")
    print(f"\n# python -m benchmarks hugin --part render: {project.parent.name}'s Hugin project at {w}x{h} "
          f"({w * h / 1e6:.0f} MP): `nona -m TIFF_m` + `enblend` vs `stitcher compose --from-pto` (TIFF, LZW)")
    steps = _render_steps(big, work, "big_layer", work / "big_hugin.tif")
    hr = _run_steps(steps, time_limit)
    for f in work.glob("big_layer*.tif"):
        f.unlink()
    out = work / "big_stitcher.tif"
    run = run_process(_stitcher_command() + ["compose", "--from-pto", str(big), "-o", str(out), "--quiet",
                                               "--max-canvas-megapix", f"{megapix * 1.5:g}"],
                      _cli_env(), time_limit)
    ok = run.code == 0 and out.is_file()
    print(f"{'renderer':26s} {'s':>7s} {'peak MB':>8s}  steps")
    steps_text = ", ".join(f"{k} {v[0]:.1f} s / {v[1]:.0f} MB" for k, v in hr["steps"].items())
    print(f"{'nona + enblend':26s} {hr['seconds']:7.1f} {hr['peak_mb']:8.0f}  {steps_text}"
          + ("" if hr["ok"] else f"  ({hr['error']})"))
    print(f"{'stitcher compose':26s} {run.wall:7.1f} {run.peak_mb:8.0f}" + ("" if ok else f"  (exit {run.code})"))
    if ok and hr["ok"]:
        print(f"stitcher takes {run.wall / hr['seconds']:.2f}× Hugin's time and {run.peak_mb / hr['peak_mb']:.2f}× "
              f"its peak memory (target ≤ 0.5× both)")
    for f in (work / "big_hugin.tif", out):
        f.unlink(missing_ok=True)


def _time_read(fn, repeats: int) -> float:
    fn()  # the first read imports the library and warms the file cache
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_read_part(photo: Path, work: Path, repeats: int) -> None:
    import pillow_heif
    import tifffile
    from PIL import Image as PILImage

    from datasets_synth.formats import write_dng
    from stitcher.io import ReadOptions, read_image

    rgb = np.asarray(PILImage.open(photo).convert("RGB"))
    h, w = rgb.shape[:2]
    rgb = rgb[: h - h % 2, : w - w % 2]
    h, w = rgb.shape[:2]
    files = {"jpg": work / "read.jpg", "heic": work / "read.heic", "avif": work / "read.avif",
             "dng": work / "read.dng", "tif16": work / "read16.tif"}
    PILImage.fromarray(rgb).save(files["jpg"], quality=92)
    pillow_heif.from_bytes(mode="RGB", size=(w, h), data=rgb.tobytes()).save(files["heic"], quality=90)
    PILImage.fromarray(rgb).save(files["avif"], quality=90)
    write_dng(files["dng"], rgb, focal_px=float(w))
    tifffile.imwrite(files["tif16"], rgb.astype(np.uint16) * 257)
    print(f"\n# python -m benchmarks hugin --part read: one {w}x{h} photo ({w * h / 1e6:.1f} MP, {photo.name}) read "
          f"in each format; median of {repeats} reads, the first (imports, file cache) left out")

    def pillow_jpeg():
        with PILImage.open(files["jpg"]) as im:
            return np.asarray(im.convert("RGB"))

    base = _time_read(pillow_jpeg, repeats)
    rows = [("JPEG, Pillow alone", "jpg", base)]
    for label, key, opts in (("JPEG, stitcher", "jpg", ReadOptions()),
                             ("HEIC, stitcher (pillow-heif)", "heic", ReadOptions()),
                             ("AVIF, stitcher (Pillow)", "avif", ReadOptions()),
                             ("DNG --raw srgb (rawpy)", "dng", ReadOptions(raw="srgb")),
                             ("DNG --raw linear (rawpy)", "dng", ReadOptions(raw="linear")),
                             ("TIFF 16-bit, stitcher", "tif16", ReadOptions())):
        rows.append((label, key, _time_read(lambda k=key, o=opts: read_image(files[k], 0, o), repeats)))
    print(f"{'reader':30s} {'file MB':>8s} {'ms':>8s} {'× JPEG':>7s}")
    for label, key, t in rows:
        print(f"{label:30s} {files[key].stat().st_size / 1e6:8.1f} {t * 1e3:8.1f} {t / base:7.2f}")
    real = Path(__file__).resolve().parents[1] / "tests" / "files"
    for name in ("iphone_xs.heic", "kodak_dc50.kdc"):
        f = real / name
        if f.is_file():
            im = read_image(f)
            t = _time_read(lambda f=f: read_image(f), repeats)
            ih, iw = im.pixels.shape[:2]
            print(f"{name + ' (real, ' + f'{iw}x{ih})':30s} {f.stat().st_size / 1e6:8.2f} {t * 1e3:8.1f} "
                  f"{'':>7s}  {t / (iw * ih / 1e6) * 1e3:.1f} ms/MP")


def bench_hugin(args) -> int:
    parts = set(args.part or ("pipeline", "render", "read"))
    missing = _missing_tools()
    if missing and parts & {"pipeline", "render", "response"}:
        print(f"Hugin's tools are not installed ({', '.join(missing)}): Debian/Ubuntu: "
              f"apt-get install hugin-tools enblend", file=sys.stderr)
        return 2
    root = need_real_data(args.real_data)
    if root is None and parts & {"render", "read", "response"}:
        return 2
    keep = Path(args.data) if args.data else None
    with tempfile.TemporaryDirectory(prefix="stitcher-hugin-") as tmp:
        work = Path(tmp)
        data = keep or work
        data.mkdir(parents=True, exist_ok=True)
        projects = {}
        if "pipeline" in parts:
            projects = bench_pipeline_part(args.sets or DEFAULT_SETS, root, data, work, args.limit)
        if "render" in parts:
            name = args.render_set
            project = projects.get(name)
            if project is None:
                wd = work / name
                wd.mkdir(parents=True, exist_ok=True)
                res = _run_steps(_hugin_steps(set_files(root, name), wd)[:5], args.limit)
                if not res["ok"]:
                    print(f"Hugin's pipeline failed on {name}: {res['error']}", file=sys.stderr)
                    return 1
                project = wd / "mod.pto"
            bench_render_part(project, args.megapix, work, args.limit)
        if "read" in parts:
            bench_read_part(set_files(root, "boat")[0], work, args.repeats)
        if "response" in parts:
            bench_response_part(set_files(root, "adobe_goldengate"), work, args.fits, args.limit)
    return 0


#: The γ the response part compares.
RESPONSE_GAMMAS = (1.6, 1.7, 1.8, 2.0, 2.2)
_SPREAD = (0.4, -0.3, 0.2, -0.5, 0.3, 0.0)
_SPREAD_1EV = (1.0, -0.7, 0.0, 0.5, -1.0, 0.2)


def _with_photometry(text: str, exposures=None, mean_curve: bool = False) -> str:
    import re

    lines, k = [], 0
    for line in text.splitlines():
        if line.startswith("i "):
            if mean_curve:
                line = re.sub(r" R([a-e])[-+0-9.e]+", r" R\g<1>0", line)
            if exposures is not None:
                line = re.sub(r" Eev[-+0-9.e]+", f" Eev{exposures[k % len(exposures)]}", line)
            k += 1
        lines.append(line)
    return "\n".join(lines) + "\n"


def _brightness_off(project: Path, work: Path, gamma: float) -> float:
    """The largest difference of an image's mean brightness (8-bit levels, any channel) between
    stitcher's rendering of it alone (no exposure compensation) and nona's layer."""
    import re
    import subprocess
    from dataclasses import replace

    from stitcher import StitchConfig, compose
    from stitcher.io import read_image
    from stitcher.io.projects import hugin_import as H
    from stitcher.io.projects.hugin import read_pto

    layers = project.parent / "layers.pto"
    layers.write_text(re.sub(r'^(p .*)n"[^"]*"', r'\1n"TIFF_m"', project.read_text(), flags=re.M))
    subprocess.run(["nona", "-m", "TIFF_m", "-o", str(work / "layer"), str(layers)], check=True, capture_output=True,
                   cwd=project.parent)
    old, H.EMOR_GAMMA = H.EMOR_GAMMA, gamma
    try:
        layout = H.layout_from_project(read_pto(project), project.parent)
    finally:
        H.EMOR_GAMMA = old
    cfg = StitchConfig(exposure="none", seams="none", blend="none", crop=False)
    worst = 0.0
    for k in layout.alignment.members:
        one = replace(layout.alignment, reference=k, members=(k,), transforms={k: layout.alignment.transforms[k]})
        a = compose(list(layout.images), one, cfg, layout=(layout.projection, layout.canvas))
        b = read_image(work / f"layer{k:04d}.tif").pixels
        img = a.image if a.image.ndim == 3 else np.dstack([a.image] * 3)
        valid = (b[..., 3] > 0) & a.mask
        worst = max(worst, float(np.abs(img[valid].astype(float).mean(0) - b[..., :3][valid].mean(0)).max()))
    return worst


def bench_response_part(files: list[Path], work: Path, fits: int, time_limit: float) -> None:
    print(f"\n# python -m benchmarks hugin --part response: {files[0].parent.name}, {fits} project(s) fitted by "
          "Hugin's pipeline; the largest brightness difference of an image from nona's (8-bit levels) when the "
          "EMoR response is taken as a power γ")
    cases: dict[str, str] = {}
    for n in range(fits):
        wd = work / f"response{n}"
        wd.mkdir(parents=True, exist_ok=True)
        local = []
        for f in files:
            shutil.copy(f, wd / f.name)
            local.append(wd / f.name)
        res = _run_steps(_hugin_steps(local, wd)[:5], time_limit)
        if not res["ok"]:
            print(f"Hugin's pipeline failed: {res['error']}", file=sys.stderr)
            continue
        text = (wd / "mod.pto").read_text()
        cases[f"fit{n}"] = text
        cases[f"fit{n}±0.5EV"] = _with_photometry(text, _SPREAD)
    if not cases:
        return
    first = next(iter(cases.values()))
    cases["mean"] = _with_photometry(first, mean_curve=True)
    cases["mean±0.5EV"] = _with_photometry(first, _SPREAD, mean_curve=True)
    cases["mean±1EV"] = _with_photometry(first, _SPREAD_1EV, mean_curve=True)
    folder = work / "response0"
    print(f"{'γ':>4s} | {'mean':>5s} {'max':>5s} | " + " ".join(f"{k:>10s}" for k in cases))
    for gamma in RESPONSE_GAMMAS:
        found = []
        for k, text in cases.items():
            project = folder / "case.pto"
            project.write_text(text)
            found.append(_brightness_off(project, work, gamma))
        print(f"{gamma:4.1f} | {statistics.mean(found):5.2f} {max(found):5.2f} | "
              + " ".join(f"{v:10.2f}" for v in found), flush=True)


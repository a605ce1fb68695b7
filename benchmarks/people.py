"""Moving people: how panoramas show figures that stand somewhere else in every shot.

Sets rendered by :mod:`datasets_synth.people` (a 6-view turn of real texture, 4 figures walking
8° between shots; the empty views and every view's labels are the truth).  Per set and method,
:func:`datasets_synth.people.people_measures`:

- **ghost %**: the share of the figures' pixels that the panorama shows half-blended (the blend
  weight of the figure between 0.1 and 0.9, read against the empty scene);
- **shown / cut / doubled**: figure instances (a figure in one shot) shown whole, instances a
  seam cuts (10–90 % shown), and figures shown whole twice;
- **seconds**: the stitch (stitcher, in this process) or Hugin's steps summed.

Methods: stitcher's seams (``dp``, the default, and ``graphcut``), and Hugin's scripted pipeline
(pto_gen, cpfind --multirow, cpclean, autooptimiser -a -m -l -s, pano_modify --output-type=N,
hugin_executor: enblend's seams) when its tools are installed; Hugin's output pixels are carried
into the photos by ``pano_trafo -r``, as in ``benchmarks brackets``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def _set(data: Path, seed: int) -> tuple[Path, dict]:
    from datasets_synth.people import PeopleSpec, render_people
    from datasets_synth.render import RotatingSpec

    folder = data / f"people-{seed}"
    if not (folder / "truth.json").is_file():
        render_people(folder, PeopleSpec(rotating=RotatingSpec(views=6, step_deg=20.0, size=(640, 480), focal=600.0,
                                                               seed=seed + 3), people=4, seed=seed))
    return folder, json.loads((folder / "truth.json").read_text())


def _stitcher(folder: Path, truth: dict, seams: str) -> dict:
    from datasets_synth.people import people_measures
    from stitcher import StitchConfig, stitch

    from datasets_synth.metrics import panorama_rays

    files = sorted(folder.glob("*.png"))
    t0 = time.perf_counter()
    pano = stitch(files, StitchConfig(seams=seams))
    seconds = time.perf_counter() - t0
    m = people_measures(folder, truth, panorama_rays(pano), pano.names[pano.alignment.reference], pano.image, pano.mask)
    return m | {"seconds": seconds, "included": len(pano.alignment.members)}


def _hugin(folder: Path, truth: dict, time_limit: float) -> dict:
    import re

    from datasets_synth.people import people_measures

    from .brackets import _hugin as run_hugin
    from .brackets import _hugin_rays

    files = sorted(folder.glob("*.png"))
    work = Path(tempfile.mkdtemp(prefix="people_hugin_"))
    try:
        res = run_hugin(files, work, "N", time_limit)
        tif = next(work.glob("hugin_N*.tif"), None)
        if not res["ok"] or tif is None:
            return {"error": res.get("error", "no output")} | res
        img = cv2.imread(str(tif), cv2.IMREAD_UNCHANGED)
        project = work / "h_N_mod.pto"
        crop = re.search(r"^p .*? S(\d+),\d+,(\d+),", project.read_text(), re.M)
        offset = (int(crop[1]), int(crop[2])) if crop else (0, 0)
        order = sorted(files, key=lambda f: f.name)  # the order pto_gen was given them in
        rays = _hugin_rays(project, order, truth, img.shape[:2], offset)
        rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
        mask = img[..., 3] > 0 if img.shape[2] == 4 else rgb.max(2) > 0
        return people_measures(folder, truth, rays, truth["reference"], rgb, mask) | {
            "seconds": res["seconds"], "included": res["included"]}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_people(args) -> int:
    from .brackets import HUGIN_TOOLS

    data = Path(args.data or Path(tempfile.gettempdir()) / "stitcher_bench_people")
    data.mkdir(parents=True, exist_ok=True)
    hugin = all(shutil.which(t) for t in HUGIN_TOOLS + ("pano_trafo",)) and not args.no_hugin
    print("# python -m benchmarks people: figures that move between shots, against the empty scene")
    print(f"{'set':10s} {'method':18s} {'images':>6s} {'ghost %':>8s} {'shown':>6s} {'cut':>4s} {'doubled':>8s} "
          f"{'of':>4s} {'seconds':>8s}")
    rows = {}
    for seed in args.seeds:
        folder, truth = _set(data, seed)
        name = f"people-{seed}"
        rows[name] = {f"stitcher {s}": _stitcher(folder, truth, s) for s in ("dp", "graphcut")}
        if hugin:
            rows[name]["Hugin (enblend)"] = _hugin(folder, truth, args.time_limit)
        for method, m in rows[name].items():
            if "error" in m:
                print(f"{name:10s} {method:18s} {m['error']}")
                continue
            print(f"{name:10s} {method:18s} {m['included']:>6d} {100 * m['ghost_ratio']:8.2f} {m['shown']:>6d} "
                  f"{m['cut']:>4d} {m['doubled']:>8d} {m['instances']:>4d} {m['seconds']:8.2f}")
    for method in next(iter(rows.values()), {}):
        ms = [r[method] for r in rows.values() if method in r and "error" not in r[method]]
        if ms:
            ghost = sum(m["ghost_ratio"] * m["judged"] for m in ms) / max(1, sum(m["judged"] for m in ms))
            print(f"{'all':10s} {method:18s} {'':>6s} {100 * ghost:8.2f} {sum(m['shown'] for m in ms):>6d} "
                  f"{sum(m['cut'] for m in ms):>4d} {sum(m['doubled'] for m in ms):>8d} "
                  f"{sum(m['instances'] for m in ms):>4d} {np.sum([m['seconds'] for m in ms]):8.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0

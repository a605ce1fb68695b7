"""``bench parallax``: local warps against the global model.

Per set: the held-out error (RMS, panorama pixels, of the correspondences left out of the fit)
under the global model and with local warps, what ``--warp auto`` chose, the warp estimation's
time per image, and the compose time with and without the warps (the local run's alignment
composed again, with and without its meshes, medians of three) — on the parallax pairs
(``../shared/data/parallax``: railtracks, temple), a synthetic hand-held walk with depth (whose
true misalignment in the overlaps is measured too, from its depth maps) and the real sets.  The
two estimators (elastic thin-plate spline, APAP moving DLT) are compared on the same halves.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .common import CHECKOUT, geo, real_data_dir, set_files

#: The parallax pairs' folder, beside the real sets.
PARALLAX = CHECKOUT.parent / "shared" / "data" / "parallax"


def _estimators(pano, shapes) -> dict:
    """Held-out local error of each estimator and setting on the same halves as the stage."""
    from stitcher.registration import warps as W

    a = pano.alignment
    m = W.HeldOut.of(a, pano.pairs, dict(enumerate(pano.features)), shapes, pano.config)
    out = {}
    for name, options in W.PARAMETERS.items():
        best = np.inf
        t0 = time.perf_counter()
        for params in options:
            best = min(best, m.errors(W._with(m.base, W.fit_meshes(m.base, m.fit, shapes, name, **params)))[1])
        out[name] = (best, (time.perf_counter() - t0) / max(len(a.members), 1))
    return out


def _compose_times(files: list, pano, repeats: int = 3) -> dict:
    """Median seconds of :func:`compose` with the local run's warps and with its global transforms
    alone, interleaved ``repeats`` times (a single run here moves by tens of percent)."""
    from dataclasses import replace

    from stitcher import compose

    a = pano.alignment
    plain = replace(a, transforms=dict(a.global_transforms), warp="global")
    times: dict[str, list] = {"compose_global": [], "compose_local": []}
    for _ in range(repeats):
        for key, alignment in (("compose_global", plain), ("compose_local", a)):
            t0 = time.perf_counter()
            compose(files, alignment, pano.config)
            times[key].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def _one(name: str, files: list, truth_dir: Path | None = None) -> dict:
    import imageio.v3 as iio

    from stitcher import StitchConfig, stitch

    runs = {}
    for warp in ("global", "local", "auto"):
        t0 = time.perf_counter()
        runs[warp] = (stitch(files, StitchConfig(warp=warp)), time.perf_counter() - t0)
    g, loc, auto = runs["global"][0], runs["local"][0], runs["auto"][0]
    n = len(loc.alignment.members)
    shapes = {k: iio.improps(f).shape[:2] for k, f in enumerate(files)}
    row = {"set": name, "images": f"{n}/{len(files)}", "heldout_global": loc.alignment.heldout.get("global"),
           "heldout_local": loc.alignment.heldout.get("local"), "auto": auto.alignment.warp,
           # the warps' stage, and the local models that pair verification fits (in "matching")
           "warp_s_per_image": (loc.timings["warps"] + max(0.0, loc.timings["matching"] - g.timings["matching"]))
           / max(n, 1),
           **_compose_times(files, loc),
           "estimators": _estimators(loc, shapes)}
    if truth_dir is not None:
        from datasets_synth.metrics import overlap_summary

        truth = json.loads((truth_dir / "truth.json").read_text())
        for key, p in (("global", g), ("local", loc)):
            members = {k: Path(files[k]).name for k in p.alignment.members}
            verified = {(q.i, q.j) for q in p.pairs if q.verified}
            row[f"true_{key}"], row[f"true_median_{key}"] = overlap_summary(truth_dir, truth, p.project, members,
                                                                            pairs=verified)
    return row


def bench_parallax(args) -> int:
    sets: list[tuple[str, list, Path | None]] = []
    for name in ("railtracks", "temple"):
        folder = PARALLAX / name
        if folder.is_dir():
            sets.append((name, sorted(str(p) for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".png")), None))
    tmp = tempfile.TemporaryDirectory()
    from datasets_synth.render import HandheldSpec, RotatingSpec, render_handheld, render_rotating

    folder = Path(tmp.name) / "rotating"
    render_rotating(folder, RotatingSpec(views=6, seed=3))
    sets.append(("rotating (no parallax)", sorted(str(p) for p in folder.glob("*.png")), None))

    for walk in (0.1, 0.25):
        folder = Path(tmp.name) / f"handheld_{walk}"
        render_handheld(folder, HandheldSpec(walk=walk))
        sets.append((f"handheld walk {walk} m", sorted(str(p) for p in folder.glob("*.png")), folder))
    root = real_data_dir(args.real_data)
    if root is not None and root.is_dir() and not args.no_real:
        for name in args.sets or sorted(p.name for p in root.iterdir() if p.is_dir()):
            sets.append((name, [str(p) for p in set_files(root, name)], None))
    print("held-out error: RMS px (panorama, scale 1) of the correspondences left out of the fit; "
          "warp: estimation s/image; compose: s (median of 3 compose() calls each)")
    print(f"{'set':<22}{'imgs':>6}{'global':>8}{'local':>8}{'ratio':>7}{'auto':>7}{'apap':>7}{'warp s':>8}"
          f"{'compose g/l':>13}{'ratio':>7}  true error g/l")
    rows = []
    for name, files, truth in sets:
        try:
            r = _one(name, files, truth)
        except Exception as exc:  # one set's failure is reported, the others still run
            print(f"{name:<22} failed: {type(exc).__name__}: {exc}")
            continue
        rows.append(r)
        g, loc = r["heldout_global"], r["heldout_local"]
        ratio = loc / g if g and loc is not None else float("nan")
        apap = r["estimators"]["apap"][0]
        cr = r["compose_local"] / r["compose_global"]
        true = (f"  {r['true_global']:.2f}/{r['true_local']:.2f} (median {r['true_median_global']:.2f}/"
                f"{r['true_median_local']:.2f})" if "true_global" in r else "")
        print(f"{name:<22}{r['images']:>6}{g:>8.2f}{loc:>8.2f}{ratio:>7.2f}{r['auto']:>7}{apap:>7.2f}"
              f"{r['warp_s_per_image']:>8.3f}{r['compose_global']:>7.2f}/{r['compose_local']:<5.2f}{cr:>7.2f}{true}")
    if not rows:
        return 1
    def ratio_of(group):
        return geo([r["heldout_local"] / r["heldout_global"] for r in group])

    parallax = [r for r in rows if r["set"] in ("railtracks", "temple") or r["set"].startswith("handheld")]
    rotating = [r for r in rows if r["set"].startswith("rotating")]
    real = [r for r in rows if r not in parallax and r not in rotating]
    if parallax:
        print(f"parallax sets: local/global held-out geomean {ratio_of(parallax):.2f} (target <= 0.5); every image "
              f"included on {sum(r['images'].split('/')[0] == r['images'].split('/')[1] for r in parallax)}/{len(parallax)}")
    if rotating:
        print(f"rotating camera (no parallax): local/global held-out {ratio_of(rotating):.3f} (target within 5 %), "
              f"auto kept global on {sum(r['auto'] == 'global' for r in rotating)}/{len(rotating)}")
    if real:
        print(f"real hand-held sets: local/global held-out geomean {ratio_of(real):.2f}, auto chose local on "
              f"{sum(r['auto'] == 'local' for r in real)}/{len(real)}")
    print(f"warp estimation: max {max(r['warp_s_per_image'] for r in rows):.3f} s/image (target <= 0.3); compose "
          f"local/global geomean {geo([r['compose_local'] / r['compose_global'] for r in rows]):.2f} (target <= 1.3)")
    tmp.cleanup()
    return 0

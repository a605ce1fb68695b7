"""``bench fidelity``: how faithfully each stitcher's panorama shows every photo of a set, scored the
same way for stitcher, cv2.Stitcher and Hugin (:mod:`stitcher.fidelity`: each photo found in the
panorama by its own features, the panorama warped back into the photo's frame, SSIM where it
covers the photo)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from .common import real_data_dir, set_files

METHODS = ("stitcher", "cv2_stitcher", "hugin")


def _read_rgb(path) -> np.ndarray:
    """A rendered view (PNG) as RGB."""
    import cv2

    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def _stitcher(files: list[Path], work: Path):
    from stitcher import stitch

    pano = stitch(files)
    return pano.image, pano.mask, sorted(pano.alignment.members)


def _cv2(files: list[Path], work: Path):
    import cv2

    imgs = [cv2.imread(str(f)) for f in files]
    st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    status, pano = st.stitch(imgs)
    if status != 0:
        return None, None, []
    return cv2.cvtColor(pano, cv2.COLOR_BGR2RGB), None, sorted(int(k) for k in np.ravel(st.component()))


def _hugin(files: list[Path], work: Path):
    from .hugin import _hugin_steps, _missing_tools, _run_steps

    if _missing_tools():
        return None, None, None
    run = _run_steps(_hugin_steps(files, work), time_limit=900)
    out = work / "hugin.tif"
    if not run["ok"] or not out.is_file():
        return None, None, []
    from PIL import Image as PILImage  # enblend's LZW TIFF (tifffile needs imagecodecs for LZW)

    with PILImage.open(out) as im:
        a = np.asarray(im)
    mask = a[..., -1] > 0 if a.ndim == 3 and a.shape[2] in (2, 4) else None
    rgb = a[..., :3] if a.ndim == 3 else a
    if rgb.dtype == np.uint16:
        rgb = (rgb / 257).astype(np.uint8)
    return rgb, mask, list(range(len(files)))  # Hugin's project keeps every image; the score says which it shows


RUNNERS = {"stitcher": _stitcher, "cv2_stitcher": _cv2, "hugin": _hugin}


def score_set(files: list[Path], methods=METHODS, work: Path | None = None) -> dict:
    """Per method: the photos it included, each photo's fidelity, and the summary."""
    from stitcher.colour import colour_consistency
    from stitcher.fidelity import fidelity, summary
    from stitcher.io import read_image

    photos = [np.asarray(read_image(f).pixels) for f in files]
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_fidelity_") as tmp:
        for m in methods:
            wd = (work or Path(tmp)) / m
            wd.mkdir(parents=True, exist_ok=True)
            try:
                image, mask, included = RUNNERS[m](files, wd)
            except Exception as exc:  # a peer that raises is a failure of the peer, scored as such
                out[m] = {"error": f"{type(exc).__name__}: {exc}"[:80]}
                continue
            if included is None:
                out[m] = {"error": "not installed"}
                continue
            if image is None:
                out[m] = {"error": "failed"}
                continue
            scores = fidelity([photos[k] for k in included], image, mask)
            s = summary(scores)
            s["missing"] = [included[k] for k in s["missing"]]
            # colours no photo shows there, and colour steps at seams, against every photo of the set
            colour = colour_consistency(photos, image, mask)
            out[m] = {"included": included, "scores": {included[k]: v for k, v in enumerate(scores)}, "summary": s,
                      "colour": colour}
    return out


def sky_unevenness(image: np.ndarray, mask: np.ndarray | None = None) -> float:
    """How far a panorama's sky is from smooth (grey levels): over the rows below the first row
    covered from edge to edge (250 of them), each column's mean colour, smoothed over 12 columns,
    against a straight line fitted along the columns (the true sky of :func:`render_clipped_sky`
    is linear in x); the largest deviation over the channels and the columns."""
    if mask is None:
        mask = (image > 0).any(axis=2)
    full = np.flatnonzero(mask.all(axis=1))
    if not len(full):
        return float("nan")
    rows = image[full[0] + 10:full[0] + 260].astype(np.float64)
    prof = rows.mean(axis=0)  # (W, 3)
    k = np.ones(12) / 12
    smooth = np.stack([np.convolve(prof[:, c], k, mode="valid") for c in range(prof.shape[1])], 1)
    x = np.arange(len(smooth))
    fit = np.stack([np.polyval(np.polyfit(x, smooth[:, c], 1), x) for c in range(smooth.shape[1])], 1)
    return float(np.abs(smooth - fit).max())


#: The white balance of the clipped-sky render's views where it differs between shots.
SKY_WHITE_BALANCE = ((1, 1, 1), (1.12, 1.0, 0.85), (1, 1, 1), (0.88, 1.0, 1.12))


def bench_clipped_sky() -> None:
    """The clipped-sky render: each method's fidelity and how uneven its sky is."""
    import cv2

    from datasets_synth.render import render_clipped_sky
    from stitcher import StitchConfig, stitch
    from stitcher.fidelity import fidelity, summary

    print("# clipped sky: four views, the second and fourth exposed 1.35x (their sky clips to white); the "
          "true sky is smooth, so its unevenness is how far the panorama's sky is from a straight line "
          "along the columns (grey levels); then the same with a warmer and a cooler white balance on the "
          "brighter views (their red and green clip, blue does not)")
    for label, wb in (("one white balance", None), ("white balance differing", SKY_WHITE_BALANCE)):
        with tempfile.TemporaryDirectory(prefix="bench_sky_") as tmp:
            render_clipped_sky(tmp, white_balance=wb)
            files = sorted(Path(tmp).glob("v*.png"))
            photos = [_read_rgb(f) for f in files]
            print(f"  {label}")
            runs = [(f"stitcher --exposure {m}", dict(model="homography", exposure=m, crop=False))
                    for m in ("gain", "blocks", "none")]
            for name, cfg in runs:
                p = stitch(files, StitchConfig(**cfg))
                sm = summary(fidelity(photos, p.image, p.mask))
                print(f"    {name:28s} ssim {sm['mean_ssim']:.3f} structure {sm['mean_structure']:.3f} "
                      f"sky unevenness {sky_unevenness(p.image, p.mask):5.1f}")
            st = cv2.Stitcher_create(cv2.Stitcher_SCANS)
            status, pano = st.stitch([cv2.imread(str(f)) for f in files])
            if status == 0:
                rgb = cv2.cvtColor(pano, cv2.COLOR_BGR2RGB)
                sm = summary(fidelity(photos, rgb))
                print(f"    {'cv2.Stitcher (SCANS)':28s} ssim {sm['mean_ssim']:.3f} structure {sm['mean_structure']:.3f} "
                      f"sky unevenness {sky_unevenness(rgb):5.1f}")
            else:
                print(f"    cv2.Stitcher (SCANS): status {status}")


#: Renders with depth whose true panorama is known: (label, renderer, spec keyword arguments).
DEPTH_RENDERS = (
    *((f"hand-held walk 0.25 m, seed {s}", "handheld", dict(walk=0.25, seed=s)) for s in (0, 1, 2)),
    ("hand-held walk 0.1 m", "handheld", dict(walk=0.1, seed=0)),
    ("courtyard turn 24 x 1080x720", "courtyard",
     dict(views=24, size=(1080, 720), focal=720.0, offset=0.3, gain_range=(0.7, 1.4))),
)


def _render_depth(kind: str, folder: Path, kw: dict) -> dict:
    from datasets_synth.render import CourtyardSpec, HandheldSpec, render_courtyard, render_handheld

    if kind == "handheld":
        return render_handheld(folder, HandheldSpec(true_views=True, **kw))
    return render_courtyard(folder, CourtyardSpec(true_views=True, **kw))


def score_true_panorama(folder: Path, truth: dict, runs) -> dict:
    """Per run (name → callable(files) → (image, mask, included)): the photos included, the mean
    fidelity of the photos and of the true panorama in each included photo's frame (the scene
    from the views' mean centre, ``true/<name>``), and how many of either were not found."""
    from stitcher.fidelity import fidelity, summary

    files = sorted(folder.glob("*.png"))
    photos = [_read_rgb(f) for f in files]
    true = [_read_rgb(folder / truth["images"][f.name]["true_view"]) for f in files]
    out = {}
    for name, run in runs.items():
        image, mask, included = run(files)
        if image is None:
            out[name] = None
            continue
        a = summary(fidelity([photos[k] for k in included], image, mask))
        b = summary(fidelity([true[k] for k in included], image, mask))
        out[name] = {"n": len(files), "included": len(included), "photo": a, "true": b}
    return out


def _depth_runs() -> dict:
    from stitcher import StitchConfig, stitch

    def ours(**cfg):
        def run(files):
            p = stitch(files, StitchConfig(**cfg))
            return p.image, p.mask, sorted(p.alignment.members)
        return run

    def cv2_stitcher(files):
        return _cv2(files, Path("."))

    return {"stitcher": ours(), "stitcher --warp global": ours(warp="global"), "cv2.Stitcher": cv2_stitcher}


def bench_true_panorama() -> None:
    """Renders with depth: each method's fidelity to its photos and to the true panorama."""
    print("# renders with depth (datasets_synth: hand-held walk-and-turn, courtyard turn): fidelity to the photos "
          "and to the true panorama (the scene cast from the views' mean centre, seen in each included photo's "
          "frame); mean SSIM / structure over the photos found, photos or true views not found")
    with tempfile.TemporaryDirectory(prefix="bench_true_") as tmp:
        for k, (label, kind, kw) in enumerate(DEPTH_RENDERS):
            folder = Path(tmp) / f"r{k}"
            truth = _render_depth(kind, folder, kw)
            res = score_true_panorama(folder, truth, _depth_runs())
            print(f"  {label}")
            for name, r in res.items():
                if r is None:
                    print(f"    {name:24s} failed")
                    continue
                a, b = r["photo"], r["true"]
                print(f"    {name:24s} {r['included']:>2d}/{r['n']:<2d} photos {a['mean_ssim']:.3f} / "
                      f"{a['mean_structure']:.3f}  true panorama {b['mean_ssim']:.3f} / {b['mean_structure']:.3f}  "
                      f"not found {len(a['missing'])} / {len(b['missing'])}", flush=True)


#: The labelled corpus of ``--warp auto``'s rule: renders with depth over the parallax a
#: hand-held photographer gives (a sideways walk between shots; a turn at arm's length, near walls).
WARP_CORPUS = (
    *(("handheld", dict(walk=w, seed=s)) for w in (0.05, 0.1, 0.2, 0.3, 0.5) for s in (0, 1, 2)),
    *(("courtyard", dict(views=12, full_turn=False, step_deg=25.0, offset=o, wobble=0.05, seed=s))
      for o in (0.15, 0.3) for s in (0, 1)),
    *(("courtyard", dict(views=12, full_turn=False, step_deg=25.0, offset=0.55, radius=4.5, wobble=0.1, seed=s))
      for s in (0, 1)),
)
#: Differences of true-panorama fidelity below this are ties (neither choice is wrong).
TIE = 0.005


def warp_corpus(real_roots=()) -> list[dict]:
    """Per render of :data:`WARP_CORPUS`: the held-out errors of the global model and of local
    warps (as ``--warp local`` measures them) and the true-panorama fidelity (mean structure) of
    the panorama with ``--warp global`` and with ``--warp local``; then per real set under
    ``real_roots`` the same with the photos' own fidelity (a real set has no true panorama: the
    photos are the nearest thing to it)."""
    from stitcher import StitchConfig, stitch
    from stitcher.fidelity import fidelity, summary
    from stitcher.io import read_image

    def row_of(label, files, truth_images):
        row = {"render": label}
        for warp in ("global", "local"):
            p = stitch(files, StitchConfig(warp=warp))
            inc = sorted(p.alignment.members)
            s = summary(fidelity([truth_images[i] for i in inc], p.image, p.mask))
            row[warp] = {"true": s["mean_structure"], "lost": len(files) - len(inc) + len(s["missing"])}
            if warp == "local":
                row["heldout"] = {k: math.nan if v is None else v for k, v in p.alignment.heldout.items()}
        print(f"  {label:36s} held-out global {row['heldout']['global']:5.2f} local {row['heldout']['local']:5.2f} px"
              f" | {'photos       ' if label.startswith('real') else 'true panorama'} global {row['global']['true']:.3f}"
              f" local {row['local']['true']:.3f} | lost {row['global']['lost']} / {row['local']['lost']}", flush=True)
        return row

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_warp_rule_") as tmp:
        for k, (kind, kw) in enumerate(WARP_CORPUS):
            folder = Path(tmp) / f"r{k}"
            truth = _render_depth(kind, folder, kw)
            files = sorted(folder.glob("*.png"))
            true = [_read_rgb(folder / truth["images"][f.name]["true_view"]) for f in files]
            label = kind + " " + " ".join(f"{a}={b}" for a, b in kw.items() if a in ("walk", "offset", "seed"))
            rows.append(row_of(label, files, true))
    for root in real_roots:
        for d in sorted(p for p in root.iterdir() if p.is_dir()):
            files = set_files(root, d.name)
            if len(files) >= 2:
                rows.append(row_of(f"real {d.name}", files, [np.asarray(read_image(f).pixels) for f in files]))
    return rows


def bench_warp_rule(real_roots=()) -> None:
    """``--warp auto``'s rule on the labelled corpus: which of local warps and the global model
    shows the true panorama (renders) or the photos (real sets) better, and how often each
    candidate rule picks the better one, on each kind and overall."""
    from stitcher.registration import warps as W

    print("# --warp auto's rule: label = the choice with the higher fidelity (mean structure; renders with depth: "
          f"to the true panorama, real sets: to the photos; ties under {TIE}); held-out errors as the stage measures them")
    rows = warp_corpus(real_roots)
    rules = {
        "held-out (--warp auto)": lambda h: W.auto_uses_local(h["global"], h["local"]),
        # the rule --warp auto followed until this corpus was measured: no upper bound
        "held-out without the bound": lambda h: h["global"] >= W.ALIGNED_PX and h["local"] <= W.CLEAR_GAIN * h["global"]
        and h["global"] - h["local"] >= W.CLEAR_PIXELS,
        "always global": lambda h: False,
        "always local": lambda h: True,
        **{f"held-out global {lo:g}-{hi:g} px": (lambda lo, hi: lambda h: lo <= h["global"] < hi)(lo, hi)
           for lo, hi in ((1.0, 2.0), (1.0, 2.5), (1.0, 3.0), (1.0, 4.0), (1.0, 5.0))},
    }
    groups = {"renders": [r for r in rows if not r["render"].startswith("real")],
              "real sets": [r for r in rows if r["render"].startswith("real")]}
    for name, rule in rules.items():
        cells = []
        for gname, group in (*groups.items(), ("all", rows)):
            if not group:
                continue
            wrong = loss = 0
            for r in group:
                d = r["local"]["true"] - r["global"]["true"]
                pick_local = bool(rule(r["heldout"]))
                if abs(d) >= TIE and (d > 0) != pick_local:
                    wrong += 1
                loss += max(0.0, -d if pick_local else d)
            cells.append(f"{gname} wrong {wrong:2d}/{len(group):<2d} lost {loss / len(group):.4f}")
        print(f"  rule {name:28s} " + " | ".join(cells))


def _line(name: str, n: int, res: dict) -> str:
    cells = []
    for m in METHODS:
        r = res.get(m)
        if r is None or "error" in r:
            cells.append(f"{(r or {}).get('error', '-')[:24]:>44s}")
            continue
        s, c = r["summary"], r["colour"]
        cells.append(f"{len(r['included']):>3d}/{n:<3d} {s['mean_ssim']:5.3f} {s['mean_structure']:5.3f} "
                     f"{s['mean_covered']:4.2f} miss {len(s['missing'])} inv {100 * c.invented:4.1f}% "
                     f"step {100 * c.steps:4.2f}%")
    return f"{name:22s} " + " | ".join(cells)


def bench_fidelity(args) -> int:
    roots = []
    real = real_data_dir(args.real_data)
    if real is not None:
        roots.append(real)
        if (real.parent / "parallax").is_dir():
            roots.append(real.parent / "parallax")
    if getattr(args, "warp_rule", False):
        bench_warp_rule(roots)
        return 0
    if not roots:
        print("bench fidelity: the real sets are skipped: set STITCHER_REAL_DATA (or --real-data) to them")
    sets = [(r, d.name) for r in roots for d in sorted(r.iterdir()) if d.is_dir()]
    if args.sets:
        sets = [(r, n) for r, n in sets if n in args.sets]
    methods = tuple(m for m in METHODS if m in (args.methods or METHODS))
    print("# python -m benchmarks fidelity: each photo found in each method's panorama by its own SIFT features "
          "and a RANSAC homography (+ a cubic correction), the panorama warped back, SSIM (grey, ~0.5 MP) where "
          "it covers the photo; per method: photos included, mean SSIM over those found, the same with each "
          "photo's exposure matched to the panorama's (structure), mean covered share, included photos not "
          "found in the panorama")
    print("  colour (stitcher.colour, every photo of the set found in the panorama, at ~0.25 MP, in smooth "
          "areas): inv = share whose chroma is more than 10 ΔE from every photo showing the place and from "
          "every blend of two; step = share with a chroma step of 8 ΔE per 2 px that no photo there shows")
    print(f"{'set':22s} " + " | ".join(f"{m:>44s}" for m in METHODS))
    means = {m: [] for m in methods}
    structure = {m: [] for m in methods}
    invented = {m: [] for m in methods}
    steps = {m: [] for m in methods}
    wins = swins = 0
    both = 0
    for root, name in sets:
        files = set_files(root, name)
        if len(files) < 2:
            continue
        res = score_set(files, methods)
        print(_line(name, len(files), res), flush=True)
        for m in methods:
            if "summary" in res.get(m, {}) and math.isfinite(res[m]["summary"]["mean_ssim"]):
                means[m].append(res[m]["summary"]["mean_ssim"])
                structure[m].append(res[m]["summary"]["mean_structure"])
                if math.isfinite(res[m]["colour"].invented):
                    invented[m].append(res[m]["colour"].invented)
                    steps[m].append(res[m]["colour"].steps)
        a, b = res.get("stitcher", {}), res.get("cv2_stitcher", {})
        if "summary" in a and "summary" in b:
            both += 1
            wins += a["summary"]["mean_ssim"] >= b["summary"]["mean_ssim"]
            swins += a["summary"]["mean_structure"] >= b["summary"]["mean_structure"]
        if args.verbose:
            for m in methods:
                for k, sc in sorted(res.get(m, {}).get("scores", {}).items()):
                    print(f"    {m:13s} {files[k].name:28s} found {sc.found!s:5s} ssim {sc.ssim:6.3f} "
                          f"structure {sc.structure:6.3f} "
                          f"covered {sc.covered:4.2f} inliers {sc.inliers:5d} {sc.note}")
    if sets:
        print("mean over sets, ssim: " + ", ".join(f"{m} {np.mean(v):.3f} ({len(v)} sets)" for m, v in means.items() if v))
        print("mean over sets, structure: " + ", ".join(f"{m} {np.mean(v):.3f}" for m, v in structure.items() if v))
        print("mean over sets, colour: " + ", ".join(f"{m} invented {100 * np.mean(invented[m]):.2f}%, steps "
                                                    f"{100 * np.mean(steps[m]):.3f}%" for m in methods if invented[m]))
        print(f"stitcher at least cv2.Stitcher's on {wins} (ssim) and {swins} (structure) of the {both} sets both stitched")
    if not args.sets:
        bench_true_panorama()
        bench_clipped_sky()
    return 0

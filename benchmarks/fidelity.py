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
            out[m] = {"included": included, "scores": {included[k]: v for k, v in enumerate(scores)}, "summary": s}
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


def bench_clipped_sky() -> None:
    """The clipped-sky render: each method's fidelity and how uneven its sky is."""
    import cv2

    from datasets_synth.render import render_clipped_sky
    from stitcher import StitchConfig, stitch
    from stitcher.fidelity import fidelity, summary

    with tempfile.TemporaryDirectory(prefix="bench_sky_") as tmp:
        render_clipped_sky(tmp)
        files = sorted(Path(tmp).glob("v*.png"))
        photos = [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]
        print("# clipped sky: four views, the second and fourth exposed 1.35x (their sky clips to white); the "
              "true sky is smooth, so its unevenness is how far the panorama's sky is from a straight line "
              "along the columns (grey levels)")
        runs = [(f"stitcher --exposure {m}", dict(model="homography", exposure=m, crop=False))
                for m in ("gain", "blocks", "none")]
        for name, cfg in runs:
            p = stitch(files, StitchConfig(**cfg))
            sm = summary(fidelity(photos, p.image, p.mask))
            print(f"  {name:28s} ssim {sm['mean_ssim']:.3f} structure {sm['mean_structure']:.3f} "
                  f"sky unevenness {sky_unevenness(p.image, p.mask):5.1f}")
        st = cv2.Stitcher_create(cv2.Stitcher_SCANS)
        status, pano = st.stitch([cv2.imread(str(f)) for f in files])
        if status == 0:
            rgb = cv2.cvtColor(pano, cv2.COLOR_BGR2RGB)
            sm = summary(fidelity(photos, rgb))
            print(f"  {'cv2.Stitcher (SCANS)':28s} ssim {sm['mean_ssim']:.3f} structure {sm['mean_structure']:.3f} "
                  f"sky unevenness {sky_unevenness(rgb):5.1f}")
        else:
            print(f"  cv2.Stitcher (SCANS): status {status}")


def _line(name: str, n: int, res: dict) -> str:
    cells = []
    for m in METHODS:
        r = res.get(m)
        if r is None or "error" in r:
            cells.append(f"{(r or {}).get('error', '-')[:24]:>26s}")
            continue
        s = r["summary"]
        cells.append(f"{len(r['included']):>3d}/{n:<3d} {s['mean_ssim']:5.3f} {s['mean_structure']:5.3f} "
                     f"{s['mean_covered']:4.2f} miss {len(s['missing'])}")
    return f"{name:22s} " + " | ".join(cells)


def bench_fidelity(args) -> int:
    roots = []
    real = real_data_dir(args.real_data)
    if real is not None:
        roots.append(real)
        if (real.parent / "parallax").is_dir():
            roots.append(real.parent / "parallax")
    if not roots:
        print("bench fidelity: set STITCHER_REAL_DATA (or --real-data) to the real photo sets")
        return 1
    sets = [(r, d.name) for r in roots for d in sorted(r.iterdir()) if d.is_dir()]
    if args.sets:
        sets = [(r, n) for r, n in sets if n in args.sets]
    methods = tuple(m for m in METHODS if m in (args.methods or METHODS))
    print("# python -m benchmarks fidelity: each photo found in each method's panorama by its own SIFT features "
          "and a RANSAC homography (+ a cubic correction), the panorama warped back, SSIM (grey, ~0.5 MP) where "
          "it covers the photo; per method: photos included, mean SSIM over those found, the same with each "
          "photo's exposure matched to the panorama's (structure), mean covered share, included photos not "
          "found in the panorama")
    print(f"{'set':22s} " + " | ".join(f"{m:>26s}" for m in METHODS))
    means = {m: [] for m in methods}
    structure = {m: [] for m in methods}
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
    print("mean over sets, ssim: " + ", ".join(f"{m} {np.mean(v):.3f} ({len(v)} sets)" for m, v in means.items() if v))
    print("mean over sets, structure: " + ", ".join(f"{m} {np.mean(v):.3f}" for m, v in structure.items() if v))
    print(f"stitcher at least cv2.Stitcher's on {wins} (ssim) and {swins} (structure) of the {both} sets both stitched")
    bench_clipped_sky()
    return 0

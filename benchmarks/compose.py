"""Compositing at any size: a set composed again from its report into 300 MP and 1 GP TIFFs, and
cv2.Stitcher asked the same."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from .common import need_real_data, run_command, set_files


def _compose_worker(report_path: str, out: str, scale: float) -> dict:
    """Compose the report's panorama again at ``scale`` into ``out`` (a TIFF, tile by tile)."""
    import dataclasses
    import json

    from stitcher.run.pipeline import compose
    from stitcher.report import from_report

    rep = json.loads(Path(report_path).read_text())
    alignment, paths, cfg = from_report(rep, base=Path(report_path).parent)
    cfg = dataclasses.replace(cfg, scale=scale, max_canvas_megapix=1e5)
    t0 = time.perf_counter()
    pano = compose(paths, alignment, cfg, output=out)
    seconds = time.perf_counter() - t0
    w, h = pano.size
    return {"ok": True, "seconds": seconds, "size": [w, h], "megapix": w * h / 1e6,
            "bytes": Path(out).stat().st_size}


def _cv2_compose_worker(folder: str, megapix: float, upscale: float = 1.0) -> dict:
    """cv2.Stitcher with its compositing resolution at ``megapix`` per image (-1: each image's
    own), on the images enlarged ``upscale`` times first (bilinear; not timed)."""
    import cv2

    files = set_files(Path(folder).parent, Path(folder).name)
    imgs = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in files]
    if upscale != 1.0:
        imgs = [cv2.resize(im, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_LINEAR) for im in imgs]
    st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    st.setCompositingResol(megapix)
    t0 = time.perf_counter()
    try:
        status, pano = st.stitch(imgs)
    except cv2.error as exc:
        # OpenCV's message starts with its source path; the part after "error:" says what failed
        last = str(exc).strip().splitlines()[-1]
        return {"ok": False, "error": last.split("error:", 1)[-1].strip()[:80], "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    if status != cv2.Stitcher_OK:
        return {"ok": False, "error": f"status {status}", "seconds": seconds}
    return {"ok": True, "seconds": seconds, "size": [pano.shape[1], pano.shape[0]],
            "megapix": pano.shape[0] * pano.shape[1] / 1e6}


def bench_compose(args) -> int:
    import json
    import tempfile

    from stitcher.compositing.crop import largest_rectangle
    from stitcher.run.pipeline import stitch
    from stitcher.report import report

    root = need_real_data(args.real_data, args.set)
    if root is None:
        return 2
    work = Path(tempfile.mkdtemp(prefix="stitcher-compose-"))
    files = set_files(root, args.set)
    pano = stitch(files)
    rep_path = work / "report.json"
    rep_path.write_text(json.dumps(report(pano, None, files)))
    w1, h1 = pano.size
    src_mp = w1 * h1 / 1e6
    print(f"# python -m benchmarks compose: {args.set} ({len(files)} images) composed again from its report into a TIFF "
          f"(tiled, zlib), each run in its own process at the defaults (memory limit 4 GB); "
          f"at --scale 1 the panorama is {w1}x{h1} ({src_mp:.0f} MP)")
    print("# cv2.Stitcher: asked for the same size by its compositing resolution (it never composes above an "
          "image's own pixels), then given the images enlarged to that size (bilinear, not timed; compositing at "
          f"their full resolution), within {args.cv2_memory:g} GB of address space")
    print(f"{'target':>8s} {'scale':>6s} | {'stitcher: size':>22s} {'MP':>6s} {'time s':>7s} {'ms/MP':>6s} {'peak MB':>8s} "
          f"{'file MB':>8s} | {'cv2.Stitcher asked: size':>26s} {'time s':>7s} {'peak MB':>8s} | "
          f"{'cv2.Stitcher on enlarged images: size':>38s} {'time s':>7s} {'peak MB':>8s}")
    image_mp = float(np.mean([np.prod(_shape(f)) for f in files])) / 1e6
    for target in args.targets:
        scale = float(np.sqrt(target / src_mp))
        out = work / f"pano_{target:g}.tif"
        a = run_command([sys.executable, "-m", "benchmarks", "_compose_worker", str(rep_path), str(out), str(scale)],
                         time_limit=args.limit)
        line = f"{target:>6g}MP {scale:6.2f} | "
        if a.get("ok"):
            line += (f"{a['size'][0]:>10d}x{a['size'][1]:<11d} {a['megapix']:6.0f} {a['seconds']:7.1f} "
                     f"{1e3 * a['seconds'] / a['megapix']:6.1f} {a['peak_mb']:8.0f} {a['bytes'] / 1e6:8.0f}")
        else:
            line += f"{'fail':>22s} ({a.get('error', '')[:40]}) {a['peak_mb']:8.0f}"
        out.unlink(missing_ok=True)
        if not args.skip_cv2:
            # cv2.Stitcher scales every image to its compositing resolution: the same panorama
            # size asks each image for target / (the panorama's MP at scale 1) times its pixels
            per_image = image_mp * target / src_mp
            for megapix, up, width in ((per_image, 1.0, 26), (-1.0, scale, 38)):
                b = run_command([sys.executable, "-m", "benchmarks", "_cv2_compose_worker", str(root / args.set),
                                  str(megapix), str(up)], time_limit=args.limit,
                                 address_space=int(args.cv2_memory * 1e9))
                if b.get("ok"):
                    cell = f"{b['size'][0]}x{b['size'][1]}"
                    line += f" | {cell:>{width}s} {b['seconds']:7.1f} {b['peak_mb']:8.0f}"
                else:
                    line += f" | {'fail: ' + b.get('error', '')[:width - 6]:>{width}s} {b['seconds']:7.1f} {b['peak_mb']:8.0f}"
        print(line, flush=True)
    # the crop's search on a 10 MP mask: this panorama's coverage (uncropped), scaled up
    from stitcher.config import StitchConfig
    from stitcher.run.pipeline import compose

    whole = compose(files, pano.alignment, StitchConfig(crop=False, scale=0.5, exposure="none", seams="none"))
    cov = cv2_resize_mask(whole.mask, 10e6)
    t0 = time.perf_counter()
    rect = largest_rectangle(cov)
    print(f"crop: largest rectangle of a {cov.shape[1]}x{cov.shape[0]} coverage mask ({cov.size / 1e6:.0f} MP) in "
          f"{time.perf_counter() - t0:.2f} s: {rect}")
    return 0


def _shape(path: Path) -> tuple[int, int]:
    from stitcher.io import read_image

    return read_image(path).shape[:2]


def cv2_resize_mask(mask: np.ndarray, pixels: float) -> np.ndarray:
    """A boolean mask resized (nearest) to about ``pixels`` pixels."""
    import cv2

    h, w = mask.shape
    f = np.sqrt(pixels / (h * w))
    return cv2.resize(mask.astype(np.uint8), (round(w * f), round(h * f)), interpolation=cv2.INTER_NEAREST) > 0

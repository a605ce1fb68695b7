"""Moving people: how panoramas show figures that stand somewhere else in every shot.

Two kinds of set, each with its empty views as the truth:

- **rendered** (:mod:`datasets_synth.people`): a 6-view turn of real texture, 4 figures walking
  8° between shots; read through the true cameras;
- **pasted** (``--real``): the real and parallax sets with 3 figures pasted into every photo,
  each somewhere else in each shot (:func:`datasets_synth.people.paste_people`); read through
  each photo found in the panorama by its features (:func:`found_tables`), the same way for
  every method, and for stitcher through its own geometry too.

Per set and method, :func:`datasets_synth.people.figure_measures`:

- **ghost %**: the share of the figures' pixels that the panorama shows half-blended (the blend
  weight of the figure between 0.1 and 0.9, read against the empty scene);
- **shown / cut / doubled**: figure instances (a figure in one shot) shown whole, instances a
  seam cuts (10–90 % shown), and figures shown whole twice;
- **seconds**: the stitch (stitcher and cv2.Stitcher in this process) or Hugin's steps summed.

Methods: stitcher's seams (``dp``, the default, and ``graphcut``), stitcher's dp seams from
colour alone (``before``: without :mod:`stitcher.compositing.objects`), cv2.Stitcher (PANORAMA:
graph-cut seams) and Hugin's scripted pipeline (pto_gen, cpfind --multirow, cpclean,
autooptimiser -a -m -l -s, pano_modify --output-type=N, hugin_executor: enblend's seams) when
its tools are installed; on the rendered sets Hugin's output pixels are carried into the photos
by ``pano_trafo -r``, as in ``benchmarks brackets``.

``--rules`` scores the disagreement rule of :mod:`stitcher.compositing.objects` and its
neighbours on the same corpus (figures' pixels missed, overlaps falsely marked).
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


class _ColourSeamsOnly:
    """Within: stitcher's seams from colour alone (no whole objects), the seams before issue 42."""

    def __enter__(self):
        import stitcher.compositing.seams as seams

        self.seams, self.kept = seams, seams.whole_objects
        seams.whole_objects = lambda labels, *a, **k: labels

    def __exit__(self, *exc):
        self.seams.whole_objects = self.kept


def _stitcher(folder: Path, truth: dict, seams: str, before: bool = False, found: bool = False) -> dict:
    """stitcher's panorama of a set, read through the true cameras (rendered sets), or else its
    own geometry; with ``found`` also through :func:`found_tables` (as the peers are)."""
    import contextlib

    from datasets_synth.metrics import panorama_rays, panorama_tables
    from datasets_synth.people import figure_measures, people_measures
    from stitcher import StitchConfig, stitch

    files = [folder / n for n in truth["order"]]
    t0 = time.perf_counter()
    with _ColourSeamsOnly() if before else contextlib.nullcontext():
        pano = stitch(files, StitchConfig(seams=seams))
    seconds = time.perf_counter() - t0
    extra = {"seconds": seconds, "included": len(pano.alignment.members)}
    if "images" in truth:
        m = people_measures(folder, truth, panorama_rays(pano), pano.names[pano.alignment.reference], pano.image,
                            pano.mask)
    else:
        tables = {Path(n).name: t for n, t in panorama_tables(pano).items()}
        m = figure_measures(folder, tables, pano.image, pano.mask)
    out = {"own": m | extra}
    if found:
        out["found"] = _found_measures(folder, files, pano.image, pano.mask) | extra
    return out


def _found_measures(folder: Path, files: list[Path], rgb: np.ndarray, mask: np.ndarray) -> dict:
    from datasets_synth.people import figure_measures

    empty = {f.name: cv2.imread(str(folder / "empty" / f.name))[..., ::-1] for f in files}
    return figure_measures(folder, found_tables(rgb, mask, empty), rgb, mask)


def _hugin(folder: Path, truth: dict, time_limit: float) -> dict:
    import re

    from datasets_synth.people import people_measures

    from .brackets import _hugin as run_hugin
    from .brackets import _hugin_rays

    files = [folder / n for n in truth["order"]]
    work = Path(tempfile.mkdtemp(prefix="people_hugin_"))
    try:
        res = run_hugin(sorted(files), work, "N", time_limit)
        tif = next(work.glob("hugin_N*.tif"), None)
        if not res["ok"] or tif is None:
            return {"error": res.get("error", "no output")} | res
        img = cv2.imread(str(tif), cv2.IMREAD_UNCHANGED)
        rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
        mask = img[..., 3] > 0 if img.shape[2] == 4 else rgb.max(2) > 0
        extra = {"seconds": res["seconds"], "included": res["included"]}
        if "images" not in truth:
            return _found_measures(folder, files, rgb, mask) | extra
        project = work / "h_N_mod.pto"
        crop = re.search(r"^p .*? S(\d+),\d+,(\d+),", project.read_text(), re.M)
        offset = (int(crop[1]), int(crop[2])) if crop else (0, 0)
        order = sorted(files, key=lambda f: f.name)  # the order pto_gen was given them in
        rays = _hugin_rays(project, order, truth, img.shape[:2], offset)
        return people_measures(folder, truth, rays, truth["reference"], rgb, mask) | extra
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _cv2_stitcher(folder: Path, truth: dict) -> dict:
    """cv2.Stitcher (PANORAMA: its graph-cut seams, block gains, multi-band), read by :func:`found_tables`."""
    files = [folder / n for n in truth["order"]]
    imgs = [cv2.imread(str(f)) for f in files]
    t0 = time.perf_counter()
    try:
        status, pano = cv2.Stitcher.create(cv2.Stitcher_PANORAMA).stitch(imgs)
    except cv2.error as e:
        return {"error": f"cv2.Stitcher: {str(e).strip().splitlines()[-1]}"}
    seconds = time.perf_counter() - t0
    if status != cv2.Stitcher_OK:
        return {"error": f"cv2.Stitcher status {status}"}
    rgb = np.ascontiguousarray(pano[..., ::-1])
    m = _found_measures(folder, files, rgb, rgb.max(2) > 0)
    return m | {"seconds": seconds, "included": len(files)}


def _pasted(data: Path, root: Path, seed: int) -> tuple[Path, dict]:
    from datasets_synth.people import paste_people

    from .common import set_files

    folder = data / f"pasted-{root.name}-{seed}"
    if not (folder / "truth.json").is_file():
        paste_people(set_files(root.parent, root.name), folder, people=3, height=0.3, seed=seed)
    return folder, json.loads((folder / "truth.json").read_text())


def _row(name: str, method: str, m: dict) -> None:
    if "error" in m:
        print(f"{name:24s} {method:22s} {m['error']}")
        return
    print(f"{name:24s} {method:22s} {m['included']:>6d} {100 * m['ghost_ratio']:8.2f} {m['shown']:>6d} "
          f"{m['cut']:>4d} {m['doubled']:>8d} {m['instances']:>4d} {m['seconds']:8.2f}")


def _total(rows: dict, label: str) -> None:
    methods = list(dict.fromkeys(k for r in rows.values() for k in r))
    for method in methods:
        ms = [r[method] for r in rows.values() if method in r and "error" not in r[method]]
        if ms:
            ghost = sum(m["ghost_ratio"] * m["judged"] for m in ms) / max(1, sum(m["judged"] for m in ms))
            failed = sum(1 for r in rows.values() if method in r and "error" in r[method])
            print(f"{label:24s} {method:22s} {'':>6s} {100 * ghost:8.2f} {sum(m['shown'] for m in ms):>6d} "
                  f"{sum(m['cut'] for m in ms):>4d} {sum(m['doubled'] for m in ms):>8d} "
                  f"{sum(m['instances'] for m in ms):>4d} {np.sum([m['seconds'] for m in ms]):8.2f}"
                  + (f"  ({failed} set(s) failed)" if failed else ""))


def _methods(folder: Path, truth: dict, hugin: bool, time_limit: float) -> dict:
    pasted = "images" not in truth
    dp = _stitcher(folder, truth, "dp", found=pasted)
    out = {"stitcher dp": dp["own"]}
    if pasted:
        out["stitcher dp (found)"] = dp["found"]
    out["stitcher graphcut"] = _stitcher(folder, truth, "graphcut")["own"]
    out["stitcher before"] = _stitcher(folder, truth, "dp", before=True)["own"]
    out["cv2.Stitcher"] = _cv2_stitcher(folder, truth)
    if hugin:
        out["Hugin (enblend)"] = _hugin(folder, truth, time_limit)
    return out


def bench_people(args) -> int:
    from .brackets import HUGIN_TOOLS
    from .common import real_data_dir

    data = Path(args.data or Path(tempfile.gettempdir()) / "stitcher_bench_people")
    data.mkdir(parents=True, exist_ok=True)
    hugin = all(shutil.which(t) for t in HUGIN_TOOLS + ("pano_trafo",)) and not args.no_hugin
    print("# python -m benchmarks people: figures that move between shots, against the empty scene")
    print("# rendered sets read through the true cameras (cv2.Stitcher through found maps); pasted sets through "
          "found maps for every method ('stitcher dp' there: its own geometry)")
    print(f"{'set':24s} {'method':22s} {'images':>6s} {'ghost %':>8s} {'shown':>6s} {'cut':>4s} {'doubled':>8s} "
          f"{'of':>4s} {'seconds':>8s}")
    rendered, pasted = {}, {}
    for seed in args.seeds:
        folder, truth = _set(data, seed)
        rendered[folder.name] = _methods(folder, truth, hugin, args.time_limit)
        for method, m in rendered[folder.name].items():
            _row(folder.name, method, m)
    _total(rendered, "all rendered")
    real = []
    if args.real or args.rules:
        root = real_data_dir(args.real_data)
        if root is None:
            print("# pasted sets: no real data (give --real-data or set STITCHER_REAL_DATA)")
        else:
            for r in (root, root.parent / "parallax"):
                real += sorted(d for d in r.iterdir() if d.is_dir()) if r.is_dir() else []
    if args.real:
        for root in real:
            folder, truth = _pasted(data, root, args.paste_seed)
            pasted[folder.name] = _methods(folder, truth, hugin, args.time_limit)
            for method, m in pasted[folder.name].items():
                _row(folder.name, method, m)
        _total(pasted, "all pasted")
    rows = {"rendered": rendered, "pasted": pasted}
    if args.moving:
        rows["moving"] = bench_moving(data, args.moving_seeds, hugin, args.time_limit)
    if args.rules:
        rows["rules"] = bench_rules([_set(data, seed)[0] for seed in args.seeds],
                                    [_pasted(data, r, args.paste_seed)[0] for r in real])
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


#: The disagreement rule's neighbours scored beside it: (difference, opening, least area, block
#: of the smooth ratio taken out, forgiven shift) — the arguments of ``find_disagreement``.
RULES = ([(d, o, 0.002, 0.0, 0) for d in (0.06, 0.1, 0.15) for o in (1, 3, 5, 7)]
         + [(0.1, 5, 0.0005, 0.0, 0), (0.1, 5, 0.008, 0.0, 0)]
         + [(d, o, 0.002, b, s) for b in (0.0, 0.25, 0.5) for s in (0, 1, 2, 3) for d in (0.06, 0.1) for o in (1, 3)
            if b or s] + [(0.06, 5, 0.002, 0.25, 2), (0.06, 5, 0.002, 0.0, 2)])


def _overview(files: list[Path]):
    """The overview and gains a default stitch decides its seams on, and what built it (the
    images' transforms, projection, canvas, factor and whites), caught from the compositor."""
    import stitcher.compositing.render as render
    from stitcher import stitch

    caught = {}
    build, find = render.build_overview, render.SEAM_FINDERS["dp"].find

    def catch_build(images, transforms, projection, canvas, factor, whites):
        ov = build(images, transforms, projection, canvas, factor, whites)
        caught.update(ov=ov, images=images, transforms=transforms, projection=projection, canvas=canvas, factor=factor)
        return ov

    def catch_find(ov, gains=None, *a, **k):
        caught["gains"] = gains
        return find(ov, gains, *a, **k)

    render.build_overview = catch_build
    object.__setattr__(render.SEAM_FINDERS["dp"], "find", catch_find)
    try:
        pano = stitch(files)
    finally:
        render.build_overview = build
        object.__delattr__(render.SEAM_FINDERS["dp"], "find")
    return pano, caught


def _overlaps(ov) -> np.ndarray:
    """(H, W) bool: overview pixels two or more images cover."""
    count = np.zeros((ov.canvas.height, ov.canvas.width), np.int32)
    for k in ov.views:
        seen = np.zeros_like(count, dtype=bool)
        for v in ov.views[k]:
            c0, r0, c1, r1 = v.box
            seen[r0:r1, c0:c1] |= v.weight > 0
        count += seen
    return count >= 2


def _rule_tallies(folder: Path) -> dict:
    """For one labelled set: per rule, the figures' overlapping overview pixels it misses and the
    overlap pixels away from any figure it marks."""
    from stitcher.compositing.objects import find_disagreement
    from stitcher.compositing.overview import build_overview

    truth = json.loads((folder / "truth.json").read_text())
    pano, c = _overview([folder / n for n in truth["order"]])
    ov = c["ov"]
    # the compositor's index of each photo, found by its pixels
    shots = {n: cv2.imread(str(folder / n))[..., ::-1] for n in truth["order"]}
    names = {k: next(n for n, s in shots.items() if s.shape == np.shape(c["images"][k])
                     and np.array_equal(s, c["images"][k])) for k in ov.views}
    labels = {k: np.where(cv2.imread(str(folder / "people" / names[k]), cv2.IMREAD_UNCHANGED) > 0, 255,
                          0).astype(np.uint8) for k in ov.views}
    lab = build_overview(labels, c["transforms"], c["projection"], c["canvas"], c["factor"], {k: 255.0 for k in labels})
    figure = np.zeros((ov.canvas.height, ov.canvas.width), bool)
    for vs in lab.views.values():
        for v in vs:
            c0, r0, c1, r1 = v.box
            figure[r0:r1, c0:c1] |= v.pixels[..., 0] > 0.5
    over = _overlaps(ov)
    truth_px = figure & over
    near = cv2.dilate(figure.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    out = {}
    for r in RULES:
        m = find_disagreement(ov, c["gains"], *r).mask
        out[r] = {"missed": int((truth_px & ~m).sum()), "figures": int(truth_px.sum()),
                  "false": int((m & over & ~near).sum()), "overlap": int((over & ~near).sum())}
    return out


def bench_rules(rendered: list[Path], pasted: list[Path]) -> dict:
    """The disagreement rule (:mod:`stitcher.compositing.objects`) and its neighbours on a labelled
    corpus: the share of the figures' overlapping pixels it misses and the share of the overlaps
    away from any figure it marks, on the rendered and the pasted sets.  On a pasted set a false
    mark is parallax, a misregistration or something that really moved."""
    from stitcher.compositing.objects import BLOCK, DIFFERENCE, MIN_AREA, OPENING, SHIFT

    sums = {kind: {r: {"missed": 0, "figures": 0, "false": 0, "overlap": 0} for r in RULES}
            for kind in ("rendered", "pasted")}
    for kind, folders in (("rendered", rendered), ("pasted", pasted)):
        for folder in folders:
            for r, t in _rule_tallies(folder).items():
                for key, v in t.items():
                    sums[kind][r][key] += v
    chosen = (DIFFERENCE, OPENING, MIN_AREA, BLOCK, SHIFT)
    print(f"\n# the disagreement rule on a labelled corpus ({len(rendered)} rendered, {len(pasted)} pasted sets): "
          "figures' overlapping pixels missed, overlaps away from figures marked")
    print(f"{'difference':>10s} {'opening':>7s} {'area':>7s} {'block':>5s} {'shift':>5s} {'rendered missed %':>18s} {'false %':>8s} "
          f"{'pasted missed %':>16s} {'false %':>8s} {'sum':>7s}")
    out = {}
    for r in RULES:
        shares = []
        for kind in ("rendered", "pasted"):
            t = sums[kind][r]
            shares += [100 * t["missed"] / max(1, t["figures"]), 100 * t["false"] / max(1, t["overlap"])]
        out[str(r)] = shares
        print(f"{r[0]:10.2f} {r[1]:7d} {r[2]:7.4f} {r[3]:5.2f} {r[4]:5d} {shares[0]:18.2f} {shares[1]:8.2f} {shares[2]:16.2f} "
              f"{shares[3]:8.2f} {sum(shares):7.2f}" + (" <- the rule" if r == chosen else ""))
    return out


def found_tables(image: np.ndarray, mask: np.ndarray, photos: dict, step: int = 2) -> dict:
    """Per photo name, the (x, y) positions in that photo ((h, w) float32) of a panorama's pixels,
    for any stitcher's panorama: each photo (``photos``: name → (h, w, 3) RGB, the empty views)
    found in it by :func:`stitcher.fidelity.find_photo` (features, RANSAC, a cubic correction),
    that map inverted by the same fit the other way on a grid over the photo.  A photo not found
    is left out."""
    from stitcher.fidelity import PanoramaIndex, _fit_map, find_photo

    index = PanoramaIndex(image, mask)
    h, w = image.shape[:2]
    gy, gx = np.mgrid[0:h:step, 0:w:step].astype(np.float64)
    grid = np.c_[gx.ravel(), gy.ravel()]
    out = {}
    for name, photo in photos.items():
        _, to_pano = find_photo(photo, index)
        if to_pano is None:
            continue
        ph, pw = photo.shape[:2]
        py, px = np.mgrid[0:ph:4, 0:pw:4].astype(np.float64)
        p = np.c_[px.ravel(), py.ravel()]
        q = to_pano(p)
        ok = np.isfinite(q).all(1)
        H, _ = cv2.findHomography(q[ok], p[ok], 0)
        back = _fit_map(q[ok], p[ok], H, w, h)
        xy = back(grid).reshape(gx.shape + (2,)).astype(np.float32)
        mx, my = np.meshgrid(np.arange(w, dtype=np.float32) / step, np.arange(h, dtype=np.float32) / step)
        out[name] = tuple(cv2.remap(xy[..., c], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                          for c in range(2))
    return out


def _moving_set(data: Path, seed: int) -> tuple[Path, dict]:
    """A turn shot with much overlap (7 views 5° apart: three or more cover most places), four
    figures walking 8° between shots."""
    from datasets_synth.people import PeopleSpec, render_people
    from datasets_synth.render import RotatingSpec

    folder = data / f"moving-{seed}"
    if not (folder / "truth.json").is_file():
        render_people(folder, PeopleSpec(rotating=RotatingSpec(views=7, step_deg=5.0, size=(480, 360), focal=450.0,
                                                               seed=seed + 7), people=4, step_deg=8.0, seed=seed))
    return folder, json.loads((folder / "truth.json").read_text())


def _empty_psnr(truth: dict, rays: np.ndarray, view: str, image: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """PSNR (dB) of a panorama against the empty scene (one gain matched), over its pixels that
    three or more views cover (through the true cameras), and how many there are."""
    from datasets_synth.people import views_covering
    from datasets_synth.render import true_view

    judged = mask.ravel() & (views_covering(truth, rays, view).ravel() >= 3)
    empty = true_view(truth, rays, view).reshape(-1, 3)[judged]
    P = image.reshape(-1, 3)[judged].astype(np.float64)
    g = float(np.median(P.mean(1) / np.maximum(empty.mean(1), 1.0)))
    mse = float(((P / g - empty) ** 2).mean())
    return 10 * np.log10(255.0**2 / max(mse, 1e-9)), int(judged.sum())


def _hugin_median(folder: Path, truth: dict, time_limit: float) -> dict:
    """Hugin's pipeline, then its layers (nona -m TIFF_m) stacked by hugin_stacker --mode=median."""
    import re

    from .brackets import _hugin as run_hugin
    from .brackets import _hugin_rays
    from .common import run_process

    files = [folder / n for n in truth["order"]]
    work = Path(tempfile.mkdtemp(prefix="people_stacker_"))
    try:
        res = run_hugin(sorted(files), work, "N", time_limit)
        if not res["ok"]:
            return {"error": res.get("error", "no output")}
        project = work / "h_N_mod.pto"
        seconds = res["seconds"]
        for cmd in (lambda: ["nona", "-m", "TIFF_m", "-o", str(work / "layer_"), str(project)],
                    lambda: ["hugin_stacker", "--mode=median", f"--output={work / 'median.tif'}",
                             *sorted(str(p) for p in work.glob("layer_*.tif"))]):  # the layers nona wrote
            cmd = cmd()
            run = run_process(cmd, time_limit=time_limit, cwd=work)
            seconds += run.wall
            if run.expired or run.code != 0:
                return {"error": f"{cmd[0]} {'timed out' if run.expired else f'exit {run.code}'}"}
        img = cv2.imread(str(work / "median.tif"), cv2.IMREAD_UNCHANGED)
        rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
        mask = img[..., 3] > 0 if img.ndim == 3 and img.shape[2] == 4 else rgb.max(2) > 0
        crop = re.search(r"^p .*? S(\d+),\d+,(\d+),", project.read_text(), re.M)
        offset = (int(crop[1]), int(crop[2])) if crop else (0, 0)
        rays = _hugin_rays(project, sorted(files, key=lambda f: f.name), truth, img.shape[:2], offset)
        psnr, n = _empty_psnr(truth, rays, truth["reference"], rgb, mask)
        return {"psnr": psnr, "judged": n, "seconds": seconds}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_moving(data: Path, seeds: list[int], hugin: bool, time_limit: float) -> dict:
    """--remove-moving against the empty scene, with hugin_stacker --mode median beside it."""
    from datasets_synth.metrics import panorama_rays
    from datasets_synth.people import people_measures
    from stitcher import StitchConfig, stitch

    print("\n# passers-by removed: PSNR to the empty scene where three or more photos cover (dB), figures shown")
    print(f"{'set':12s} {'method':34s} {'PSNR dB':>8s} {'pixels':>9s} {'shown':>6s} {'of':>4s} {'seconds':>8s}")
    out = {}
    for seed in seeds:
        folder, truth = _moving_set(data, seed)
        files = [folder / n for n in truth["order"]]
        rows = {}
        for label, rm in (("stitcher (seams)", False), ("stitcher --remove-moving", True)):
            t0 = time.perf_counter()
            pano = stitch(files, StitchConfig(remove_moving=rm))
            seconds = time.perf_counter() - t0
            rays = panorama_rays(pano)
            ref = pano.names[pano.alignment.reference]
            psnr, n = _empty_psnr(truth, rays, ref, pano.image, pano.mask)
            m = people_measures(folder, truth, rays, ref, pano.image, pano.mask)
            rows[label] = {"psnr": psnr, "judged": n, "shown": m["shown"], "instances": m["instances"],
                           "seconds": seconds}
        if hugin:
            rows["hugin_stacker --mode median"] = _hugin_median(folder, truth, time_limit)
        for label, r in rows.items():
            if "error" in r:
                print(f"{folder.name:12s} {label:34s} {r['error']}")
                continue
            shown = f"{r['shown']:>6d} {r['instances']:>4d}" if "shown" in r else f"{'':>6s} {'':>4s}"
            print(f"{folder.name:12s} {label:34s} {r['psnr']:8.2f} {r['judged']:>9d} {shown} {r['seconds']:8.2f}")
        out[folder.name] = rows
    return out

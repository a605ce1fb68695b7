"""Command-line front end: ``stitcher stitch …``, ``stitcher compose …``, ``stitcher batch …`` (and
``stitcher bench …``, which runs the source checkout's benchmarks).

Exit codes: 0 success, 1 a stitching failure (:class:`StitchError`: the message names the failing
images and what to try), 2 bad usage.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from pathlib import Path

from ._version import __version__
from .errors import InputError, StitchError

__all__ = ["main", "build_parser"]


#: What each progress stage counts.
_UNITS = {"matching": "pair", "blending": "strip"}


def _add_settings(s) -> None:
    """The stitching settings (StitchConfig), shared by ``stitch`` and ``batch``."""
    from .config import (
        BLENDS,
        DETECTORS,
        EXPOSURE_MODES,
        MODELS,
        PROJECTION_NAMES,
        RAW_MODES,
        SEAM_METHODS,
        TILE_FORMATS,
        TILE_SIZES,
        WARPS,
        StitchConfig,
    )

    d = StitchConfig()
    g = s.add_argument_group("stitching settings")
    g.add_argument("--model", choices=MODELS, default=d.model,
                   help="how the photos relate: a camera turning about its centre (rotation), or flat scenes shot from "
                        "different places (homography); default: chosen per panorama from the evidence")
    g.add_argument("--projection", choices=PROJECTION_NAMES, default=d.projection,
                   help="the panorama's projection (default: from the field of view)")
    g.add_argument("--lens", type=_lens, default=None, metavar="K1,K2[,K3]",
                   help="known radial lens distortion of focal-normalised points, x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶)")
    g.add_argument("--estimate-distortion", action="store_true", help="estimate k1 in the bundle adjustment")
    g.add_argument("--scale", type=float, default=d.scale,
                   help="times the native resolution (default 1: the reference image's pixels on the plane, the "
                        "median focal length per radian otherwise); e.g. 2 keeps the detail of images with twice the "
                        "resolution; below 1: a quick preview")
    g.add_argument("--work-megapix", type=float, default=d.work_megapix,
                   help=f"feature detection resolution (default {d.work_megapix})")
    g.add_argument("--detector", choices=sorted(DETECTORS), default=d.detector, help=f"feature detector (default {d.detector})")
    g.add_argument("--max-features", type=int, default=d.max_features, help=f"features per image (default {d.max_features})")
    g.add_argument("--min-inliers", type=int, default=d.min_inliers, help=f"inliers a pair needs (default {d.min_inliers})")
    g.add_argument("--min-overlap-support", type=float, default=None,
                   help="verify pairs by one ratio instead of their evidence (support, coverage, photometric "
                        "agreement, priors): the fraction of the features in a pair's implied overlap that must be "
                        "inliers (e.g. 0.2; 0: off; default: the evidence)")
    g.add_argument("--max-canvas-megapix", type=float, default=d.max_canvas_megapix,
                   help=f"refuse panoramas larger than this (default {d.max_canvas_megapix:g} MP)")
    g.add_argument("--exposure", choices=EXPOSURE_MODES, default=d.exposure,
                   help="exposure compensation: a gain per image (gain); a gain per image and colour channel, "
                        "which also evens out white balance (channels); a gain and the lens's vignetting (radial "
                        "fall-off); and a grid of gains over each image (blocks: uneven light); or none "
                        "(default gain)")
    g.add_argument("--seams", choices=SEAM_METHODS, default=d.seams,
                   help="where images meet: the path of least difference in each overlap (dynamic programming, or "
                        "a slower graph cut), or none (default dp)")
    g.add_argument("--blend", choices=BLENDS, default=d.blend, help="multi-band, feathering or none (default multiband)")
    g.add_argument("--warp", choices=WARPS, default=d.warp,
                   help="local warps for photos taken from slightly different places (parallax): local, global (one "
                        "transform per image), or auto: local where the held-out error shows mild misalignment "
                        "(1-3 px) that they remove (default auto; the report says which and why)")
    g.add_argument("--crop", dest="crop", action="store_true", default=None,
                   help="crop to the largest rectangle inside the covered area (the default, but for a full turn)")
    g.add_argument("--no-crop", dest="crop", action="store_false", help="keep the whole canvas")
    g.add_argument("--alpha", action="store_true", help="transparent background (PNG/TIFF, .dzi with PNG tiles)")
    g.add_argument("--tile-format", choices=TILE_FORMATS, default=d.tile_format,
                   help="tiles of a Deep Zoom output (-o pano.dzi: pano.dzi and pano_files/; default jpg)")
    g.add_argument("--tile-size", type=int, choices=TILE_SIZES, default=d.tile_size,
                   help="side of a Deep Zoom output's tiles, without the 1-pixel overlap (default 254)")
    g.add_argument("--memory-limit", type=_memory, default=None, metavar="SIZE",
                   help="memory the compositing may use, e.g. 2G or 500M (default: 4G, or 3/4 of the machine's "
                        "memory if less); a TIFF output is composed tile by tile within it whatever its size")
    g.add_argument("--seed", type=int, default=d.seed, help="seed of every random choice")
    v = s.add_argument_group("video input (a .mp4, .mov, .mkv, .webm, .avi or .m4v file stands for its keyframes)")
    v.add_argument("--frame-overlap", type=float, default=d.frame_overlap,
                   help=f"overlap of consecutive keyframes, a fraction of the frame (default {d.frame_overlap})")
    v.add_argument("--frame-step", type=int, default=d.frame_step,
                   help="take every N-th frame instead of choosing by motion and sharpness (default: choose)")
    v.add_argument("--max-frames", type=int, default=d.max_frames, help="at most this many keyframes (default: no limit)")
    r = s.add_argument_group("camera raw input (DNG, CR2, CR3, NEF, ARW, RAF, ORF, RW2, PEF, ...)")
    r.add_argument("--raw", choices=RAW_MODES, default=d.raw,
                   help="decode raws to 16-bit sRGB (as a photo shows them) or linear (sRGB primaries, no tone "
                        "curve); the panorama keeps 16 bits in TIFF and PNG (default srgb)")


def _config(args):
    from .config import StitchConfig

    return StitchConfig(detector=args.detector, work_megapix=args.work_megapix, max_features=args.max_features,
                        min_inliers=args.min_inliers, min_overlap_support=args.min_overlap_support,
                        max_canvas_megapix=args.max_canvas_megapix, scale=args.scale, model=args.model,
                        projection=args.projection, lens=args.lens, estimate_distortion=args.estimate_distortion,
                        exposure=args.exposure, seams=args.seams, blend=args.blend, warp=args.warp, crop=args.crop,
                        alpha=args.alpha, tile_format=args.tile_format, tile_size=args.tile_size,
                        memory_limit=args.memory_limit, seed=args.seed,
                        frame_overlap=args.frame_overlap, frame_step=args.frame_step, max_frames=args.max_frames,
                        raw=args.raw)


_SCHEDULER_HELP = ("spread the work over a Dask cluster (features, pair verification, the compositing's strips): a "
                   "scheduler's address (tcp://host:port; its workers must see the images' paths) or local:N (N worker "
                   "processes on this machine); needs pip install \"stitcher[distributed]\"")


@contextlib.contextmanager
def _client(args):
    """The Dask client ``--scheduler`` asks for, or None."""
    if not getattr(args, "scheduler", None):
        yield None
        return
    from .cluster import connect

    with connect(args.scheduler) as client:
        yield client


def _add_stitch(sub) -> None:
    s = sub.add_parser("stitch", help="stitch overlapping photos into one panorama",
                       description="Stitch overlapping photos (any order) into one panorama.")
    s.add_argument("files", nargs="+", help="input images (JPEG, PNG, TIFF, WebP, HEIC/HEIF/AVIF, camera raws; 8/16-bit; "
                                            "gray/RGB/RGBA), videos, or a folder of them")
    s.add_argument("-o", "--output", required=True, help="output image (.jpg, .png, .tif; .dzi: a Deep Zoom tile pyramid)")
    s.add_argument("--report", help="write a JSON report of the geometry to this file")
    s.add_argument("--pto", metavar="PROJECT", help="also write the alignment as a Hugin project (.pto) to this file")
    s.add_argument("--debug-dir", help="write pictures of matches, match graph and outlines here")
    s.add_argument("--masks", nargs="+", help="feature masks, one per input image in the same order (white = use)")
    s.add_argument("--largest-only", action="store_true",
                   help="write only the largest panorama (by default every set of overlapping images found is written: "
                        "OUT, OUT_2, OUT_3, ...)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.add_argument("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP)
    _add_settings(s)
    s.set_defaults(func=_cmd_stitch)


def _add_batch(sub) -> None:
    b = sub.add_parser("batch", help="stitch every image folder under a root, in parallel or on a Dask cluster",
                       description="Stitch every folder under ROOT that holds at least two images. Outputs mirror the "
                                   "folder tree under OUTDIR (panorama.jpg, panorama.json and thumbnails per folder), "
                                   "with manifest.json, summary.json and a results page, index.html. A rerun skips "
                                   "folders whose images and settings have not changed.")
    b.add_argument("root", help="folder of image folders")
    b.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created if needed)")
    b.add_argument("--workers", type=int, default=None,
                   help="jobs at once (default: the number of cores; each job single-threaded)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the jobs on a Dask cluster: a scheduler's address (tcp://host:port; workers must see the "
                        "same paths) or local:N (N worker processes here); needs pip install \"stitcher[distributed]\"")
    b.add_argument("--pattern", metavar="GLOB", help="which files are images, e.g. '*.jpg' (default: every image type)")
    b.add_argument("--format", default="jpg", help="output format of the panoramas (default jpg)")
    b.add_argument("--force", action="store_true", help="redo folders already done")
    b.add_argument("--json", action="store_true", help="one JSON line per finished job on stdout")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar or per-job lines")
    _add_settings(b)
    b.set_defaults(func=_cmd_batch)


def _cmd_batch(args) -> int:
    import json

    from .batch import stitch_batch

    cfg = _config(args)
    bar = None
    if not args.quiet and not args.json:
        from tqdm import tqdm

        bar = tqdm(desc="folders", unit="folder", file=sys.stderr, leave=False, dynamic_ncols=True, disable=None)

    def progress(result, done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()
        if args.json:
            print(json.dumps(result.to_json()), flush=True)
        elif not args.quiet:
            line = _job_line(result)
            (bar.write(line) if bar is not None and not bar.disable else print(line, flush=True))

    try:
        with _client(args) as client:
            summary = stitch_batch(args.root, args.output, cfg, executor=None if client is None else client.get_executor(),
                                   progress=progress, workers=args.workers, pattern=args.pattern, force=args.force,
                                   ext=args.format)
    finally:
        if bar is not None:
            bar.close()
    c = summary.counts
    if not args.json:
        print(f"batch: {c.get('done', 0)} done, {c.get('skipped', 0)} skipped (unchanged), {c.get('failed', 0)} failed "
              f"in {summary.seconds:.1f} s; results: {Path(args.output) / 'index.html'}")
        for r in summary.results:
            if r.status == "failed":
                print(f"  failed {r.rel}: {r.message}")
    return 0 if summary.ok else 1


def _job_line(result) -> str:
    if result.status == "failed":
        return f"failed  {result.rel}: {result.message}"
    if result.status == "skipped":
        return f"skipped {result.rel} (unchanged)"
    parts = [f"{len(p['included'])} images -> {p['image']} ({p['size'][0]}x{p['size'][1]})" for p in result.panoramas]
    return f"done    {result.rel}: " + "; ".join(parts) + f" in {result.seconds:.1f} s"


def _memory(text: str) -> float:
    """``--memory-limit``: a size in GB, with an optional unit (G, GB, M, MB)."""
    t = text.strip().upper().removesuffix("B")
    unit = 1.0
    if t.endswith("G"):
        t = t[:-1]
    elif t.endswith("M"):
        t, unit = t[:-1], 1e-3
    try:
        value = float(t) * unit
    except ValueError:
        raise argparse.ArgumentTypeError(f"--memory-limit {text!r}: give a size such as 2G or 500M")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"--memory-limit {text!r}: must be above 0")
    return value


def _lens(text: str) -> tuple[float, ...]:
    try:
        k = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--lens {text!r}: give 2 or 3 numbers separated by commas, e.g. -0.1,0.02")
    if len(k) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--lens {text!r}: give 2 or 3 numbers (k1,k2[,k3])")
    return k


def _cmd_stitch(args) -> int:
    from .io import IMAGE_SUFFIXES, check_output, list_images
    from .pipeline import stitch_to_files

    cfg = _config(args)
    files = []
    for f in map(Path, args.files):  # a folder stands for the images in it
        files.extend(list_images(f) if f.is_dir() else [f])
    from .io.video import is_video

    if len(files) < 2 and not any(map(is_video, files)):  # say why: a pattern that matched nothing, an empty folder
        for f in map(Path, args.files):
            if not f.exists():
                hint = " (no file matches this pattern)" if any(c in f.name for c in "*?[") else ""
                raise InputError(f"{f}: no such file{hint}")
            if f.is_dir():
                raise InputError(f"folder {f} holds {len(list_images(f))} image(s) ({', '.join(IMAGE_SUFFIXES)}, or "
                                 "a video); "
                                 "need at least 2 to stitch")
    out = Path(args.output)
    check_output(out, files + [Path(m) for m in (args.masks or [])], args.alpha)  # before any work
    pto = Path(args.pto) if args.pto else None
    if pto is not None:
        _check_pto_path(pto, files + [out])
    progress, done = _progress_bar(args.quiet)
    try:
        with _client(args) as client:
            written = stitch_to_files(files, out, cfg, report_path=Path(args.report) if args.report else None,
                                      masks=args.masks, largest_only=args.largest_only, progress=progress,
                                      keep_report=pto is not None, client=client)
    finally:
        done()
    pano = written.panorama
    exported = _write_pto(written.report, pto, files + [out], None) if pto is not None else ""
    if args.debug_dir:
        from .debug import write_debug

        write_debug(args.debug_dir, pano, list(_pixels(pano, files)), list(pano.features))
    print(_summary(pano, out, len(pano.names)) + _frames_of(pano, pano.alignment.members)
          + _left_out(pano.exclusions, pano.names, len(written.outputs) > 1) + _finer(pano, args.scale) + _videos(pano)
          + _notes(pano) + exported)
    for extra, other in written.outputs[1:]:
        print("also " + _summary(other, extra, len(pano.names)) + _frames_of(pano, other.alignment.members))
    return 0


def _frames_of(pano, members) -> str:
    """Which stretch of each video a panorama holds (a video that cuts gives several): ``frames
    0-116 of garden.mp4``."""
    spans: dict[str, list[int]] = {}
    for k in members:
        if k < len(pano.frames) and pano.frames[k]:
            spans.setdefault(Path(pano.paths[k]).name, []).append(pano.frames[k]["frame"])
    if len(spans) == 0 or not any(len(v) < len([f for f in pano.frames if f]) for v in spans.values()):
        return ""  # no video, or every keyframe in this panorama
    return " (" + "; ".join(f"frames {min(v)}-{max(v)} of {name}" for name, v in spans.items()) + ")"


def _videos(pano) -> str:
    """What was taken from each video: keyframes of frames, and why the others were skipped."""
    parts = []
    for v in pano.videos:
        why = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in v.skipped.items())
        added = [a["frame"] for a in v.added if "frame" in a]
        cuts = [a["cut"] for a in v.added if "cut" in a]
        parts.append(f"{Path(v.path).name}: {len(v.keyframes)} keyframes of {v.frames} frames"
                     + (f" (skipped: {why})" if why else "")
                     + (f"; {len(added)} more between keyframes that did not match (frames "
                        f"{', '.join(map(str, sorted(added)))})" if added else "")
                     + (f"; it cuts between frames {', '.join(f'{a} and {b}' for a, b in cuts)}" if cuts else "")
                     + (f"; {v.note}" if v.note else ""))
    return "".join(f"\n  {p}" for p in parts)


def _check_pto_path(pto: Path, protect) -> None:
    """Refuse, before any work, a project path that is not a .pto or would overwrite an input."""
    if pto.suffix.lower() != ".pto":
        raise InputError(f"{pto}: a Hugin project file ends in .pto")
    if not pto.parent.exists():
        raise InputError(f"{pto}: folder {pto.parent} does not exist")
    if any(Path(p).resolve() == pto.resolve() for p in protect):
        raise InputError(f"refusing to write {pto} over an input file; choose another path")


def _write_pto(rep: dict, pto: Path, protect, report_dir) -> str:
    """Write a report's main panorama as a Hugin project; what to say of it."""
    from .io.hugin import export_project

    project, notes = export_project(rep, pto, report_dir=report_dir, protect=tuple(protect))
    said = (f"\n  Hugin project: {pto} ({len(project.images)} images, {len(project.control_points)} control points)")
    return said + "".join(f"\n  note: {n}" for n in notes)


def _add_export(sub) -> None:
    e = sub.add_parser("export", help="write a report's alignment as a Hugin project (.pto)",
                       description="Write the geometry of a report written by stitcher stitch --report as a Hugin "
                                   "project (.pto): lenses, yaw/pitch/roll, exposure, control points, and the canvas "
                                   "and crop of stitcher's panorama. Hugin opens it with the alignment intact.")
    e.add_argument("--from-report", required=True, metavar="REPORT", help="the JSON report of a stitch")
    e.add_argument("-o", "--output", required=True, metavar="PROJECT", help="the Hugin project to write (.pto)")
    e.set_defaults(func=_cmd_export)


def _read_report(src: Path) -> dict:
    """A report written by ``stitcher stitch --report``, as its JSON; an InputError naming it."""
    import json

    try:
        return json.loads(src.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{src}: not a readable JSON report ({exc})") from None


def _cmd_export(args) -> int:
    src = Path(args.from_report)
    rep = _read_report(src)
    pto = Path(args.output)
    _check_pto_path(pto, [src])
    print(_write_pto(rep, pto, [src], src.parent).strip().replace("\n  ", "\n"))
    return 0


def _notes(pano) -> str:
    """What the readers said of the files (a HEIF file holding several images), one per line."""
    return "".join(f"\n  note: {n}" for n in dict.fromkeys(n for n in pano.notes if n))


def _progress_bar(quiet: bool):
    """A progress callback drawing one bar per stage on stderr (on a terminal), and its closer."""
    state = {"stage": None, "bar": None}

    def progress(stage: str, done: int, total: int) -> None:
        if quiet:
            return
        bar = state["bar"]
        if stage != state["stage"]:  # one bar per stage, replaced in place
            from tqdm import tqdm

            if bar is not None:
                bar.close()
            bar = state["bar"] = tqdm(total=total, desc=stage, file=sys.stderr, unit=_UNITS.get(stage, "img"),
                                      leave=False, dynamic_ncols=True, disable=None)  # None: only on a terminal
            state["stage"] = stage
        bar.n = done
        bar.refresh()

    def close() -> None:
        if state["bar"] is not None:
            state["bar"].close()

    return progress, close


#: The settings ``stitcher compose`` may change (the rest render as the report says).
_COMPOSE_SETTINGS = ("projection", "scale", "exposure", "seams", "blend", "crop", "alpha", "memory_limit",
                     "max_canvas_megapix", "tile_format", "tile_size")


def _add_compose(sub) -> None:
    from .config import BLENDS, EXPOSURE_MODES, PROJECTION_NAMES, SEAM_METHODS, TILE_FORMATS, TILE_SIZES

    c = sub.add_parser("compose", help="render a panorama from a report's geometry or a Hugin project (no registration)",
                       description="Render a panorama again from the geometry in a report written by stitcher stitch "
                                   "--report: another projection, size, crop, blend or exposure in seconds, with no "
                                   "features or matching (settings not given are the report's); or render a Hugin/"
                                   "PTGui project (.pto) with stitcher's exposure compensation, seams, multi-band "
                                   "blending and tiled output (its canvas and crop as the project gives them).")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--from-report", metavar="REPORT", help="the JSON report of a stitch")
    src.add_argument("--from-pto", metavar="PROJECT",
                     help="a Hugin or PTGui project (.pto): its lenses, rotations, canvas, crop and exposure, rendered "
                          "with stitcher's exposure compensation, seams and blending")
    c.add_argument("-o", "--output", required=True, help="output image (.jpg, .png, .tif, .dzi: a TIFF or a Deep Zoom pyramid is "
                                                                 "written tile by tile)")
    c.add_argument("--panorama", type=int, default=1, metavar="N",
                   help="which panorama of the report (1: the main one, 2: the one written to OUT_2, ...)")
    c.add_argument("--report", help="write the new panorama's report to this file")
    c.add_argument("--projection", choices=PROJECTION_NAMES, default=None)
    c.add_argument("--scale", type=float, default=None, help="times the native resolution")
    c.add_argument("--exposure", choices=EXPOSURE_MODES, default=None)
    c.add_argument("--seams", choices=SEAM_METHODS, default=None)
    c.add_argument("--blend", choices=BLENDS, default=None)
    c.add_argument("--crop", dest="crop", action="store_true", default=None, help="crop to the largest covered rectangle")
    c.add_argument("--no-crop", dest="crop", action="store_false", help="keep the whole canvas")
    c.add_argument("--alpha", action="store_true", default=None, help="transparent background (PNG/TIFF)")
    c.add_argument("--tile-format", choices=TILE_FORMATS, default=None, help="tiles of a .dzi output")
    c.add_argument("--tile-size", type=int, choices=TILE_SIZES, default=None, help="side of a .dzi output's tiles")
    c.add_argument("--memory-limit", type=_memory, default=None, metavar="SIZE", help="e.g. 2G or 500M")
    c.add_argument("--max-canvas-megapix", type=float, default=None)
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.add_argument("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP)
    c.set_defaults(func=_cmd_compose)


def _cmd_compose(args) -> int:
    import dataclasses

    from .io import check_output
    from .report import from_report

    if args.from_pto:
        return _compose_pto(args)
    src = Path(args.from_report)
    rep = _read_report(src)
    alignment, paths, cfg = from_report(rep, args.panorama - 1, base=src.parent)
    changes = {n: getattr(args, n) for n in _COMPOSE_SETTINGS if getattr(args, n) is not None}
    cfg = dataclasses.replace(cfg, **changes)
    out = Path(args.output)
    files = [Path(getattr(p, "path", p)) for p in paths]  # a video's keyframe: the video
    check_output(out, files, cfg.alpha)
    pano = _compose_files(args, paths, alignment, cfg, src, files)
    print(f"composed {len(pano.alignment.members)} images into {out} ({pano.size[0]}x{pano.size[1]}, "
          f"{pano.projection.name}{', a full turn' if pano.wrap else ''}"
          f"{', local warps' if pano.alignment.warp == 'local' else ''}) in {_compose_seconds(pano):.1f} s")
    return 0


def _compose_seconds(pano) -> float:
    """A compose's time: the overview pass and the strips."""
    return pano.timings["blending"] + pano.timings.get("overview", 0.0)


def _compose_files(args, sources, alignment, cfg, src: Path, files: list, layout=None):
    """Compose into ``args.output`` with a progress bar, and write ``args.report`` if asked; the
    inputs (``src`` and the image ``files``) are never written over."""
    from .io import write_json
    from .pipeline import compose
    from .report import report

    out = Path(args.output)
    progress, done = _progress_bar(args.quiet)
    try:
        with _client(args) as client:
            pano = compose(list(sources), alignment, cfg, progress=progress, output=out, protect=[src, *files],
                           layout=layout, client=client)
    finally:
        done()
    if args.report:
        write_json(args.report, report(pano, str(out), files), protect=tuple(files) + (src, out))
    return pano


def _compose_pto(args) -> int:
    """``stitcher compose --from-pto PROJECT``: render a Hugin project."""
    import dataclasses

    from .config import StitchConfig
    from .io import check_output
    from .io.hugin import layout_from_project, read_pto

    src = Path(args.from_pto)
    layout = layout_from_project(read_pto(src), src.parent)
    if args.projection is not None:
        raise InputError("--projection cannot change a Hugin project's projection; change it in Hugin (the p line)")
    if args.scale is not None:
        raise InputError("--scale cannot change a Hugin project's canvas; set its size in Hugin (the p line)")
    # the project's canvas is the panorama: cropped already (S), so no crop unless asked
    changes = {n: getattr(args, n) for n in _COMPOSE_SETTINGS if getattr(args, n) is not None}
    cfg = dataclasses.replace(StitchConfig(crop=False), **changes)
    out = Path(args.output)
    files = [im.path for im in layout.images]
    check_output(out, files + [src], cfg.alpha)
    pano = _compose_files(args, layout.images, layout.alignment, cfg, src, files, (layout.projection, layout.canvas))
    print(f"composed {len(pano.alignment.members)} images of {src.name} into {out} ({pano.size[0]}x{pano.size[1]}, "
          f"{pano.projection.name}{', a full turn' if pano.wrap else ''}) in {_compose_seconds(pano):.1f} s"
          + "".join(f"\n  note: {n}" for n in layout.notes))
    return 0


def _summary(pano, out: Path, n_files: int) -> str:
    w, h = pano.size
    kind = pano.projection.name + (", a full turn" if pano.wrap else "")
    if pano.alignment.warp == "local":  # parallax: say so, with the held-out error it removed
        held = pano.alignment.heldout
        kind += (f", local warps: held-out error {held['global']:.1f} -> {held['local']:.1f} px" if held.get("local")
                 else ", local warps")
    line = f"stitched {len(pano.alignment.members)} of {n_files} images into {out} ({w}x{h}, {kind})"
    from .fidelity import overall

    o = overall(pano.fidelity)
    if o is not None and len(pano.fidelity) > 1:  # the photo shown least faithfully: the one to look at first
        line += f"; fidelity {o.mean_ssim:.2f}, least faithful {pano.names[o.worst]} ({o.worst_ssim:.2f})"
    if pano.crop is None and pano.crop_note.startswith("no crop"):  # a crop was asked for and refused
        line += f"; {pano.crop_note}"
    return line


def _finer(pano, scale: float) -> str:
    """A hint when some image has clearly finer pixels than the panorama (mixed resolutions);
    ``scale`` is the --scale the panorama was made with."""
    if not pano.native_scales:
        return ""
    k, s = max(pano.native_scales.items(), key=lambda kv: kv[1])
    if s < 1.25 * pano.scale:
        return ""
    return (f"; note: {pano.names[k]} has {s / pano.scale:.1f}x finer pixels than the panorama "
            f"(--scale {scale * s / pano.scale:.1f} keeps its detail)")


def _left_out(exclusions, names, others_written: bool = False) -> str:
    """Summary of the images left out: each reason in full, except that the many images a flat
    panorama cannot hold are listed by name once (their full reasons are in the report), and that
    images of the other panoramas are not named when those are written too."""
    from .types import Reason

    wide = sorted(k for k, ex in exclusions.items() if ex.code is Reason.TOO_WIDE)
    rest = [(k, ex) for k, ex in sorted(exclusions.items())
            if k not in wide and not (others_written and ex.code is Reason.SEPARATE)]
    if len(rest) > SUMMARY_REASONS:  # a large set: counts by reason, the first few named
        counts: dict[str, int] = {}
        for _, ex in rest:
            counts[ex.code.value] = counts.get(ex.code.value, 0) + 1
        parts = [f"{len(rest)} images ({', '.join(f'{n} {code}' for code, n in sorted(counts.items()))}; "
                 f"{', '.join(names[k] for k, _ in rest[:3])}, ...: every reason is in the report)"]
    else:
        parts = [ex.message for _, ex in rest]
    if wide:
        which = ", ".join(names[k] for k in wide[:SUMMARY_NAMES]) + (", ..." if len(wide) > SUMMARY_NAMES else "")
        parts.append(f"{len(wide)} too far from the reference for a flat panorama "
                     f"({which}); a rotating-camera projection is needed to include them")
    return "; left out: " + "; ".join(parts) if parts else ""


#: Past this many images left out, the summary line counts them by reason instead of giving each
#: reason (a 1000-frame grid's line stays one line); names listed in one group at most.
SUMMARY_REASONS = 5
SUMMARY_NAMES = 10


def _pixels(pano, files):
    """The images' pixels in the panorama's order (a video's keyframes decoded again)."""
    from .io import as_image, read_image
    from .io.video import frame_refs, with_pixels

    if pano.frames:
        refs = frame_refs(pano.paths, pano.frames)
        yield from (as_image(r, k).pixels for k, r in enumerate(with_pixels(refs, range(len(refs)))))
        return
    options = pano.config.read_options if pano.config is not None else None
    for k, f in enumerate(files):
        yield (read_image(f, k, options) if options is not None else read_image(f, k)).pixels


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stitcher", description="Panorama stitching.")
    p.add_argument("--version", action="version", version=f"stitcher {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    _add_stitch(sub)
    _add_compose(sub)
    _add_export(sub)
    _add_batch(sub)
    _add_view(sub)
    b = sub.add_parser("bench", help="benchmarks against OpenCV, from a source checkout (python -m benchmarks)",
                       add_help=False)
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=_cmd_bench)
    return p


def _add_view(sub) -> None:
    v = sub.add_parser("view", help="open a panorama's viewer page (a .dzi's pano.html) in the browser",
                       description="Open the viewer page of a Deep Zoom output (-o pano.dzi writes pano.html beside "
                                   "it) in the default browser; with --serve, from a local web server on 127.0.0.1 "
                                   "(a photo sphere with cube faces is always served: its 360° page loads them by "
                                   "script).")
    v.add_argument("path", help="the .dzi, its .html page, or the folder holding one")
    v.add_argument("--serve", action="store_true", help="serve the page's folder on 127.0.0.1 (until interrupted)")
    v.add_argument("--port", type=int, default=0, help="port for --serve (default: a free one)")
    v.add_argument("--no-browser", action="store_true", help="print the page's address without opening a browser")
    v.set_defaults(func=_cmd_view)


def _viewer_page(path: Path) -> Path:
    if path.is_dir():
        pages = sorted(p for p in path.glob("*.html") if p.with_suffix(".dzi").is_file())
        if not pages:
            raise InputError(f"{path}: no viewer page (NAME.html beside NAME.dzi) in this folder")
        return pages[0]
    from .io.pyramid import viewer_page

    page = viewer_page(path)
    if path.suffix.lower() not in (".dzi", ".html") or not page.is_file():
        raise InputError(f"{path}: no viewer page {page.name} beside it; a Deep Zoom output (-o pano.dzi) writes one")
    return page


def _cmd_view(args) -> int:
    import webbrowser

    page = _viewer_page(Path(args.path))
    from .io.pyramid import cube_folder

    # a sphere's full-resolution cube faces are loaded by script, which a browser allows over HTTP only
    cube = cube_folder(page.with_suffix(".dzi")).is_dir()
    if cube and not args.serve:
        print("stitcher view: serving the folder, where the 360° page shows the cube faces at full resolution "
              "(opened from disk it shows the sphere at 8192 pixels)", file=sys.stderr)
    if not (args.serve or cube):
        url = page.resolve().as_uri()
        print(f"viewer: {url}", flush=True)
        if not args.no_browser and not webbrowser.open(url):
            print("stitcher view: no browser found here; open the address above in one", file=sys.stderr)
        return 0
    import functools
    import http.server

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a):  # the tiles' requests are not the user's business
            pass

    folder = page.parent.resolve()
    server = http.server.ThreadingHTTPServer(("127.0.0.1", args.port), functools.partial(Quiet, directory=str(folder)))
    from urllib.parse import quote

    url = f"http://127.0.0.1:{server.server_address[1]}/{quote(page.name)}"
    print(f"viewer: {url} (serving {folder}; Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0


def _cmd_bench(args) -> int:
    """``stitcher bench NAME ...`` is ``python -m benchmarks NAME ...``: the benchmarks live in the
    source checkout (they are not part of the installed package), found beside the package or in
    the current folder."""
    import importlib
    import os

    for root in (Path(__file__).resolve().parents[1], Path.cwd()):
        if (root / "benchmarks" / "__main__.py").is_file():
            if str(root) not in sys.path:
                sys.path.insert(0, str(root))
            os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))
            return importlib.import_module("benchmarks.__main__").main(args.rest)
    raise InputError("the benchmarks are in stitcher's source checkout (benchmarks/), not in the installed package: "
                     "run `python -m benchmarks NAME` (or `stitcher bench NAME`) from the checkout")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if argv[:1] == ["bench"]:  # everything after it is the benchmarks' own (--help included)
        args = argparse.Namespace(func=_cmd_bench, rest=argv[1:])
    else:
        args = parser.parse_args(argv)
    # tifffile logs its own complaint about a damaged file ("... contains no pages") before the
    # error that stitch() turns into one clean message naming the file; the command owns its
    # process's logging, so it keeps that noise off stderr (a library caller's logging is left
    # as the caller set it up)
    logging.getLogger("tifffile").setLevel(logging.ERROR)
    try:
        return int(args.func(args) or 0)
    except StitchError as exc:
        print(f"stitcher: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("stitcher: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a defect of stitcher's, never the user's: said in one line, not a traceback
        import traceback

        where = traceback.extract_tb(exc.__traceback__)[-1]
        print(f"stitcher: internal error: {type(exc).__name__}: {exc} (at {Path(where.filename).name}:{where.lineno}); "
              "this is a defect in stitcher, please report it with the command and its input", file=sys.stderr)
        return 3

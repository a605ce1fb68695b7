"""The options every command shares and what they turn into: the stitch settings (one
:class:`~stitcher.config.StitchConfig` from the parsed arguments), the Dask client of
``--scheduler``, sizes and lens values, the progress bar, a report read back."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from ..errors import InputError


#: What each progress stage counts.
_UNITS = {"matching": "pair", "blending": "strip"}


def _add_settings(s) -> None:
    """The stitching settings (StitchConfig), shared by ``stitch`` and ``batch``."""
    from ..config import (
        BLENDS,
        DETECTORS,
        EXPOSURE_MODES,
        GRID_ORDERS,
        HDR_MODES,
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
                   help="how the photos relate: a camera turning about its centre (rotation), flat scenes shot from "
                        "different places (homography), or flat work whose tiles only shift (translation: a microscope "
                        "stage, a scanner), shift, turn and scale a little (similarity: scans laid by hand) or shear "
                        "(affine), each solved over all pairs at once; default: chosen per panorama from the evidence")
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
    g.add_argument("--first-megapix", type=float, default=d.first_megapix,
                   help="the detection cascade's first pass, e.g. 0.3: every image detected at this resolution "
                        "first, and again at --work-megapix where its pairs are in doubt (default 0: one pass at "
                        "--work-megapix)")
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
    g.add_argument("--hdr", choices=HDR_MODES, default=d.hdr,
                   help="bracketed shots (several exposures of each position, found from EXIF and the images): "
                        "fused (each stack's brackets blended by exposure fusion), radiance (merged to scene "
                        "radiance, for -o .exr or .hdr, with a tone-mapped preview), none (every shot a photo), "
                        "or auto: radiance for .exr/.hdr outputs, else fused (default auto)")
    g.add_argument("--crop", dest="crop", action="store_true", default=None,
                   help="crop to the largest rectangle inside the covered area (the default, but for a full turn)")
    g.add_argument("--no-crop", dest="crop", action="store_false", help="keep the whole canvas")
    g.add_argument("--alpha", action="store_true", help="transparent background (PNG/TIFF, .dzi with PNG tiles)")
    g.add_argument("--remove-moving", action="store_true",
                   help="where three or more photos cover a place, show what most of them agree on (their median), "
                        "so people walking through vanish")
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
    t = s.add_argument_group("tiles from a stage (microscope, scanner): flat work on a grid")
    t.add_argument("--grid", type=_grid, default=None, metavar="ROWSxCOLS",
                   help="the images are a grid's tiles in acquisition order (the files as given, folders' "
                        "contents by name): only neighbours are registered, by features or phase correlation, "
                        "and a tile that matches nothing is placed at its grid position; --model auto then "
                        "means translation")
    t.add_argument("--overlap", type=float, default=d.grid_overlap, metavar="F",
                   help=f"the grid's nominal overlap between neighbours, a share of a tile's side (default "
                        f"{d.grid_overlap})")
    t.add_argument("--order", choices=GRID_ORDERS, default=d.grid_order,
                   help="how the grid was acquired: row by row, column by column, or snake (every other row "
                        "reversed) (default row)")
    t.add_argument("--stage-error", type=float, default=None, metavar="PX",
                   help="how far a tile may lie from its grid position, in pixels (default: half the overlap strip)")
    t.add_argument("--flatfield", default=None, metavar="auto|none|FILE",
                   help="divide out the illumination profile the tiles share: estimated from the tiles (auto), not "
                        "at all (none, the default), or an image of it (FILE); auto suits sparse content (fluorescence: "
                        "point sources, nuclei), not photographs")
    t.add_argument("--register-channel", type=int, default=None, metavar="N",
                   help="register on channel N (from 0) of multi-channel tiles (a TIFF's pages), which are then "
                        "composed on every channel; of colour photos, 0 red, 1 green, 2 blue (default: channel 0 of "
                        "multi-channel tiles, the luminance of photos)")
    t.add_argument("--pixel-size", type=float, default=None, metavar="UM",
                   help="micrometres per pixel of the tiles, written into an OME-TIFF output (default: what the "
                        "first tile's OME-XML says, if anything)")


def _grid(text: str) -> tuple[int, int]:
    """``--grid``: ROWSxCOLS, e.g. 4x8."""
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--grid {text!r}: give rows and columns as ROWSxCOLS, e.g. 4x8") from None
    return rows, cols


def _config(args):
    from ..config import StitchConfig

    return StitchConfig(detector=args.detector, work_megapix=args.work_megapix, first_megapix=args.first_megapix,
                        max_features=args.max_features,
                        min_inliers=args.min_inliers, min_overlap_support=args.min_overlap_support,
                        max_canvas_megapix=args.max_canvas_megapix, scale=args.scale, model=args.model,
                        projection=args.projection, lens=args.lens, estimate_distortion=args.estimate_distortion,
                        exposure=args.exposure, seams=args.seams, blend=args.blend, warp=args.warp, hdr=args.hdr, crop=args.crop,
                        alpha=args.alpha, remove_moving=args.remove_moving, tile_format=args.tile_format, tile_size=args.tile_size,
                        memory_limit=args.memory_limit, seed=args.seed,
                        frame_overlap=args.frame_overlap, frame_step=args.frame_step, max_frames=args.max_frames,
                        raw=args.raw, grid=args.grid, grid_overlap=args.overlap, grid_order=args.order,
                        stage_error=args.stage_error, flatfield=args.flatfield,
                        register_channel=args.register_channel, pixel_size=args.pixel_size)


_SCHEDULER_HELP = ("spread the work over a Dask cluster (features, pair verification, the compositing's strips): a "
                   "scheduler's address (tcp://host:port; its workers must see the images' paths) or local:N (N worker "
                   "processes on this machine); needs pip install \"stitcher[distributed]\"")


@contextlib.contextmanager
def _client(args):
    """The Dask client ``--scheduler`` asks for, or None."""
    if not getattr(args, "scheduler", None):
        yield None
        return
    from ..run.cluster import connect

    with connect(args.scheduler) as client:
        yield client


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


def _read_report(src: Path) -> dict:
    """A report written by ``stitcher stitch --report``, as its JSON; an InputError naming it."""
    import json

    try:
        return json.loads(src.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{src}: not a readable JSON report ({exc})") from None

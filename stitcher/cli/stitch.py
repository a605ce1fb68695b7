"""``stitcher stitch FILES -o OUT``: photos, folders or videos in, one panorama (and its report) out."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .options import _SCHEDULER_HELP, _add_settings, _client, _config, _progress_bar
from .projects import _check_pto_path, _write_pto
from .summary import _finer, _frames_of, _left_out, _notes, _pixels, _summary, _videos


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
    s.add_argument("--keep", nargs="+", metavar="MASK",
                   help="compositing masks, one per input image in the same order: white where that photo is to show "
                        "the place (it wins the seam); 'none' for an image without one")
    s.add_argument("--remove", nargs="+", metavar="MASK",
                   help="compositing masks, one per input image in the same order: white where that photo must not "
                        "show anything (a tripod, a passer-by): another photo shows the place, or there is a hole; "
                        "'none' for an image without one")
    s.add_argument("--compose-masks", nargs="+", metavar="MASK",
                   help="--keep and --remove in one grey mask per input image: white keep, black remove, grey "
                        "neutral; 'none' for an image without one")
    s.add_argument("--largest-only", action="store_true",
                   help="write only the largest panorama (by default every set of overlapping images found is written: "
                        "OUT, OUT_2, OUT_3, ...)")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.add_argument("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP)
    s.add_argument("--positions", metavar="FILE",
                   help="stage positions of the tiles: Fiji's TileConfiguration.txt (name; ; (x, y)) or a CSV "
                        "(file,x,y), matched to the tiles by file name; only neighbours are registered, a tile "
                        "that matches nothing keeps its position, and --model auto means translation")
    s.add_argument("--positions-out", metavar="FILE",
                   help="write the registered tile positions in Fiji's format (TileConfiguration.registered.txt)")
    _add_settings(s)
    s.set_defaults(func=_cmd_stitch)


def _cmd_stitch(args) -> int:
    from ..io import IMAGE_SUFFIXES, check_output, list_images
    from ..run.files import stitch_to_files

    cfg = _config(args)
    files = []
    for f in map(Path, args.files):  # a folder stands for the images in it
        files.extend(list_images(f) if f.is_dir() else [f])
    from ..io.read.video import is_video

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
    shown = {name: None if getattr(args, name) is None else [None if m.lower() == "none" else m
                                                             for m in getattr(args, name)]
             for name in ("keep", "remove", "compose_masks")}
    check_output(out, files + [Path(m) for m in (args.masks or [])] + [Path(m) for ms in shown.values()
                                                                      for m in (ms or []) if m is not None],
                 args.alpha)  # before any work
    pto = Path(args.pto) if args.pto else None
    if pto is not None:
        _check_pto_path(pto, files + [out])
    positions = None
    if args.positions:
        from ..io.projects.positions import read_positions

        positions = read_positions(args.positions)
    progress, done = _progress_bar(args.quiet)
    try:
        with _client(args) as client:
            written = stitch_to_files(files, out, cfg, report_path=Path(args.report) if args.report else None,
                                      masks=args.masks, largest_only=args.largest_only, progress=progress,
                                      keep_report=pto is not None, client=client, positions=positions, **shown)
    finally:
        done()
    pano = written.panorama
    if args.positions_out:
        _write_positions(pano, Path(args.positions_out), files + [out])
    exported = _write_pto(written.report, pto, files + [out], None) if pto is not None else ""
    if args.debug_dir:
        from ..debug import write_debug

        write_debug(args.debug_dir, pano, list(_pixels(pano, files)), list(pano.features))
    print(_summary(pano, out, len(pano.names)) + _frames_of(pano, pano.alignment.members)
          + _left_out(pano.exclusions, pano.names, len(written.outputs) > 1) + _finer(pano, args.scale) + _videos(pano)
          + _notes(pano) + exported)
    for extra, other in written.outputs[1:]:
        print("also " + _summary(other, extra, len(pano.names)) + _frames_of(pano, other.alignment.members))
    return 0


def _write_positions(pano, path: Path, protect) -> None:
    """The main mosaic's tiles' registered top-left corners (the translation of each map onto
    the reference tile's pixels) in Fiji's TileConfiguration format."""
    from ..io.projects.positions import write_tile_configuration

    hs = pano.alignment.homographies
    names = {k: Path(p).name if p is not None else n for k, (p, n) in enumerate(zip(pano.paths, pano.names))}
    write_tile_configuration(path, {names[k]: (float(H[0, 2] / H[2, 2]), float(H[1, 2] / H[2, 2]))
                                    for k, H in sorted(hs.items())}, protect=tuple(protect))

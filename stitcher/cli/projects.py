"""``stitcher export`` and ``stitcher compose``: a report's geometry as a Hugin project, and a
panorama rendered from a report or a Hugin project without registration."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .options import _SCHEDULER_HELP, _client, _memory, _progress_bar, _read_report


def _check_pto_path(pto: Path, protect) -> None:
    """Refuse, before any work, a project path that is not a .pto or would overwrite an input."""
    if pto.suffix.lower() != ".pto":
        raise InputError(f"{pto}: a Hugin project file ends in .pto")
    if not pto.parent.exists():
        raise InputError(f"{pto}: folder {pto.parent} does not exist")
    if any(Path(p).resolve() == pto.resolve() for p in protect):
        raise InputError(f"refusing to write {pto} over an input file; choose another path")


def _write_pto(rep: dict, pto: Path, protect, report_dir) -> str:
    """Write a report's main panorama as a Hugin project, the compositing masks it records as
    ``k`` lines; what to say of it."""
    from ..io.projects.hugin_export import export_project
    from ..run.masking import mask_regions

    images = rep.get("images", [])
    kinds = {kind for im in images for kind in (im.get("masks") or {})}
    given = {kind: [(im.get("masks") or {}).get(kind) for im in images] for kind in kinds}
    for paths in given.values():
        for path in paths:
            if path is not None and not Path(path).is_file():
                raise InputError(f"the report's mask {path} was not found; it is needed for the project's k lines")
    masks = mask_regions(len(images), **given) if given else None
    project, notes = export_project(rep, pto, report_dir=report_dir, protect=tuple(protect), masks=masks)
    said = (f"\n  Hugin project: {pto} ({len(project.images)} images, {len(project.control_points)} control points"
            + (f", {len(project.masks)} mask polygon{'s' if len(project.masks) != 1 else ''}" if project.masks else "")
            + ")")
    return said + "".join(f"\n  note: {n}" for n in notes)


def _add_export(sub) -> None:
    e = sub.add_parser("export", help="write a report's alignment as a Hugin project (.pto)",
                       description="Write the geometry of a report written by stitcher stitch --report as a Hugin "
                                   "project (.pto): lenses, yaw/pitch/roll, exposure, control points, and the canvas "
                                   "and crop of stitcher's panorama. Hugin opens it with the alignment intact.")
    e.add_argument("--from-report", required=True, metavar="REPORT", help="the JSON report of a stitch")
    e.add_argument("-o", "--output", required=True, metavar="PROJECT", help="the Hugin project to write (.pto)")
    e.set_defaults(func=_cmd_export)


def _cmd_export(args) -> int:
    src = Path(args.from_report)
    rep = _read_report(src)
    pto = Path(args.output)
    _check_pto_path(pto, [src])
    print(_write_pto(rep, pto, [src], src.parent).strip().replace("\n  ", "\n"))
    return 0


#: The settings ``stitcher compose`` may change (the rest render as the report says).
_COMPOSE_SETTINGS = ("projection", "scale", "exposure", "seams", "blend", "crop", "alpha", "remove_moving",
                     "memory_limit", "max_canvas_megapix", "tile_format", "tile_size")


def _add_compose(sub) -> None:
    from ..config import BLENDS, EXPOSURE_MODES, PROJECTION_NAMES, SEAM_METHODS, TILE_FORMATS, TILE_SIZES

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
    c.add_argument("--remove-moving", action="store_true", default=None,
                   help="where three or more photos cover a place, show their median (people walking through vanish)")
    c.add_argument("--tile-format", choices=TILE_FORMATS, default=None, help="tiles of a .dzi output")
    c.add_argument("--tile-size", type=int, choices=TILE_SIZES, default=None, help="side of a .dzi output's tiles")
    c.add_argument("--memory-limit", type=_memory, default=None, metavar="SIZE", help="e.g. 2G or 500M")
    c.add_argument("--max-canvas-megapix", type=float, default=None)
    c.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    c.add_argument("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP)
    c.set_defaults(func=_cmd_compose)


def _cmd_compose(args) -> int:
    import dataclasses

    from ..io import check_output
    from ..report import from_report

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


def _compose_files(args, sources, alignment, cfg, src: Path, files: list, layout=None, masks=None):
    """Compose into ``args.output`` with a progress bar, and write ``args.report`` if asked; the
    inputs (``src`` and the image ``files``) are never written over.  ``masks``: keep and remove
    masks (compose's arguments)."""
    from ..io import write_json
    from ..run.pipeline import compose
    from ..report import report

    out = Path(args.output)
    progress, done = _progress_bar(args.quiet)
    try:
        with _client(args) as client:
            pano = compose(list(sources), alignment, cfg, progress=progress, output=out, protect=[src, *files],
                           layout=layout, client=client, **(masks or {}))
    finally:
        done()
    if args.report:
        write_json(args.report, report(pano, str(out), files), protect=tuple(files) + (src, out))
    return pano


def _compose_pto(args) -> int:
    """``stitcher compose --from-pto PROJECT``: render a Hugin project."""
    import dataclasses

    from ..config import StitchConfig
    from ..io import check_output
    from ..io.projects.hugin import read_pto
    from ..io.projects.hugin_import import layout_from_project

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
    n = len(layout.images)
    masks = {name: [regions.get(k) for k in range(n)] for name, regions in (("keep", layout.keep),
                                                                             ("remove", layout.remove)) if regions}
    pano = _compose_files(args, layout.images, layout.alignment, cfg, src, files, (layout.projection, layout.canvas),
                          masks)
    print(f"composed {len(pano.alignment.members)} images of {src.name} into {out} ({pano.size[0]}x{pano.size[1]}, "
          f"{pano.projection.name}{', a full turn' if pano.wrap else ''}) in {_compose_seconds(pano):.1f} s"
          + (f"\n  masks: the project's k lines on {len(set(layout.keep) | set(layout.remove))} image(s), "
             "include regions kept, exclude regions removed" if layout.keep or layout.remove else "")
          + "".join(f"\n  note: {n}" for n in layout.notes))
    return 0

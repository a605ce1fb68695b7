"""``stitcher batch ROOT -o OUT``: every image folder under ROOT stitched, in parallel or on a Dask cluster."""

from __future__ import annotations

import sys
from pathlib import Path

from .options import _add_settings, _client, _config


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

    from ..batch import stitch_batch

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

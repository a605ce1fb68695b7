"""Command-line front end: ``stitcher bench …`` (and, with the pipeline, ``stitcher stitch …``).

Exit codes: 0 success, 1 a stitching failure (:class:`StitchError`), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys

from . import __version__
from .errors import StitchError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stitcher", description="Panorama stitching.")
    p.add_argument("--version", action="version", version=f"stitcher {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    from .bench import build_parser as bench_parser

    bench_parser(sub.add_parser("bench", help="benchmarks against OpenCV (see python -m stitcher.bench)"))
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except StitchError as exc:
        print(f"stitcher: error: {exc}", file=sys.stderr)
        return 1

"""The ``stitcher`` command: its parser (one sub-command per family, each in its own module) and
``main``, which turns every failure into one line and an exit code (0 success, 1 a stitching
failure, 2 bad usage, 130 interrupted)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .._version import __version__
from ..errors import InputError, StitchError
from .batch import _add_batch
from .projects import _add_compose, _add_export
from .stitch import _add_stitch
from .view import _add_view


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


def _cmd_bench(args) -> int:
    """``stitcher bench NAME ...`` is ``python -m benchmarks NAME ...``: the benchmarks live in the
    source checkout (they are not part of the installed package), found beside the package or in
    the current folder."""
    import importlib
    import os

    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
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

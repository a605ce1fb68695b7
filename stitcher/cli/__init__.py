"""Command-line front end: ``stitcher stitch …``, ``stitcher compose …``, ``stitcher export …``,
``stitcher batch …``, ``stitcher view …`` (and ``stitcher bench …``, which runs the source
checkout's benchmarks): one module per command family (:mod:`.stitch`, :mod:`.batch`,
:mod:`.projects` for export and compose, :mod:`.view`), the options they share in
:mod:`.options`, what a stitch prints in :mod:`.summary`, the parser and ``main`` in :mod:`.main`.

Exit codes: 0 success, 1 a stitching failure (:class:`StitchError`: the message names the failing
images and what to try), 2 bad usage.
"""

from __future__ import annotations

from .main import build_parser, main

__all__ = ["main", "build_parser"]

"""Shared fixtures: the real photo sets folder from $STITCHER_REAL_DATA (skip when unset), and
rendered synthetic sets (and their default stitch) made once a session, whichever test asks."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from datasets_synth.render import RotatingSpec, render_rotating


@pytest.fixture(scope="session")
def real_data() -> Path:
    root = os.environ.get("STITCHER_REAL_DATA")
    if not root:
        pytest.skip("STITCHER_REAL_DATA is not set; point it at shared/data/real to run real-photo tests")
    p = Path(root)
    if not p.is_dir():
        pytest.skip(f"STITCHER_REAL_DATA={root} is not a folder")
    return p


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """``rendered(**spec)`` → ``(folder, files, truth)`` of the rotating set of
    ``RotatingSpec(**spec)``, rendered once a session (tests must not write into the folder)."""
    cache: dict = {}

    def make(**spec):
        key = tuple(sorted(spec.items()))
        if key not in cache:
            d = tmp_path_factory.mktemp("rendered")
            truth = render_rotating(d, RotatingSpec(**spec))
            cache[key] = (d, sorted(d.glob("*.png")), truth)
        return cache[key]

    return make


#: The small set most tests use: four 640 × 480 views 18° apart.
FOUR_VIEWS = dict(views=4, step_deg=18.0, seed=3)


@pytest.fixture(scope="session")
def stitched(rendered):
    """``stitched(**spec)`` → ``(files, truth, panorama)``: :func:`stitcher.stitch` of a rendered
    set at the default settings, once a session."""
    from stitcher import stitch

    cache: dict = {}

    def make(**spec):
        key = tuple(sorted(spec.items()))
        if key not in cache:
            _, files, truth = rendered(**spec)
            cache[key] = (files, truth, stitch(files))
        return cache[key]

    return make

"""Shared fixtures: the real photo sets folder from $STITCHER_REAL_DATA (skip when unset), and
rendered synthetic sets (and their default stitch) made once a session, whichever test asks."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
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


def shared_render(tmp_path_factory, name: str, make) -> Path:
    """The folder ``name`` filled by ``make(folder)`` once a test run: with pytest-xdist the
    workers share it (the first to ask renders it while the others wait), so a rendered set
    costs its time once, not once per worker.  Tests must not write into it."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared-renders"
    root.mkdir(exist_ok=True)
    folder, done = root / name, root / f"{name}.done"
    try:
        import fcntl
    except ImportError:  # no file locks: each worker renders its own
        folder = tmp_path_factory.mktemp(name)
        make(folder)
        return folder
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            make(folder)
            done.write_text("")
    return folder


def spec_name(prefix: str, spec: dict) -> str:
    """A folder name for a rendered set's spec (the same spec, the same name)."""
    return f"{prefix}-{hashlib.sha1(repr(sorted(spec.items())).encode()).hexdigest()[:12]}"


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """``rendered(**spec)`` → ``(folder, files, truth)`` of the rotating set of
    ``RotatingSpec(**spec)``, rendered once a test run (:func:`shared_render`; tests must not
    write into the folder)."""
    cache: dict = {}

    def make(**spec):
        key = tuple(sorted(spec.items()))
        if key not in cache:
            d = shared_render(tmp_path_factory, spec_name("rotating", spec),
                              lambda folder: render_rotating(folder, RotatingSpec(**spec)))
            truth = json.loads((d / "truth.json").read_text())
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

"""Random photo sets for end-to-end robustness runs: what users actually give a stitcher.

A :class:`FuzzSpec` is a synthetic set drawn from :data:`RANGES`: one or two rows of a rotating
camera at any step (overlapping or not), any lens and distortion, jitter, exposure differences,
repeated content, and odd inputs mixed in — blank views, an unrelated distractor, slivers,
thumbnails, thin strips, copies.  :func:`render_case` writes it and returns the inputs to give
``stitch()`` (file paths and arrays).  The test suite draws specs with Hypothesis from the same
ranges; ``python -m benchmarks fuzz`` draws many with :func:`random_spec`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .render import RotatingSpec, render_rotating

__all__ = ["FuzzSpec", "RANGES", "random_spec", "render_case"]

#: The space drawn from: (low, high) for numbers (inclusive), a tuple of choices otherwise.
RANGES = {
    "rows": (1, 2),
    "views": (2, 6),
    "step_deg": (5.0, 70.0),
    "focal": (150.0, 900.0),
    "jitter_deg": (0.0, 6.0),
    "gain_low": (0.5, 1.0),
    "k1": (-0.15, 0.05),
    "noise": (0.0, 6.0),
    "full_turn": (False, True),
    "repeat": (0, 2, 3),
    "pattern": ("", "floor", "facades"),
    "blank": (0, 1),
    "distractor": (False, True),
    "odd": ((), ("sliver",), ("thumbnail",), ("strip",), ("copy",), ("sliver", "thumbnail", "strip")),
    "seed": (0, 10_000),
}


@dataclass(frozen=True)
class FuzzSpec:
    """One random set (see :data:`RANGES`).  Views are 320 × 240 px; ``odd`` lists extra inputs:
    ``sliver`` (300 × 1), ``thumbnail`` (9 × 6), ``strip`` (a 320 × 12 band cut from a view),
    ``copy`` (one view given twice)."""

    rows: int = 1
    views: int = 3
    step_deg: float = 20.0
    focal: float = 300.0
    jitter_deg: float = 1.0
    gain_low: float = 0.9
    k1: float = 0.0
    noise: float = 2.0
    full_turn: bool = False
    repeat: int = 0
    pattern: str = ""
    blank: int = 0
    distractor: bool = False
    odd: tuple = ()
    seed: int = 0


def random_spec(rng: np.random.Generator) -> FuzzSpec:
    """A spec drawn uniformly from :data:`RANGES`."""
    kw = {}
    for name, r in RANGES.items():
        if name in ("rows", "views", "seed", "blank"):
            kw[name] = int(rng.integers(r[0], r[1] + 1))
        elif isinstance(r[0], float):
            kw[name] = float(rng.uniform(*r))
        else:
            kw[name] = r[int(rng.integers(len(r)))]
    return FuzzSpec(**kw)


def render_case(spec: FuzzSpec, out: str | Path) -> list:
    """Render ``spec`` into ``out``; the inputs to stitch, in a shuffled order: the rendered
    files, blank arrays and the odd inputs."""
    out = Path(out)
    rng = np.random.default_rng(spec.seed)
    size = (320, 240)
    rows_pitch = min(60.0, 0.8 * np.degrees(2 * np.arctan(size[1] / 2 / spec.focal)))
    render_rotating(out, RotatingSpec(
        views=spec.views, step_deg=spec.step_deg, size=size, focal=spec.focal, noise=spec.noise,
        gain_range=(spec.gain_low, 2 - spec.gain_low), jitter_deg=spec.jitter_deg, k1=spec.k1,
        distractor=spec.distractor, seed=spec.seed, full_turn=spec.full_turn, rows=spec.rows,
        row_pitch_deg=float(rows_pitch), repeat=spec.repeat, pattern=spec.pattern))
    files = sorted(out.glob("*.png"))
    inputs: list = list(files)
    if spec.blank:
        inputs.append(np.full((size[1], size[0], 3), 128, np.uint8))
    import imageio.v3 as iio

    first = iio.imread(files[0])
    for kind in spec.odd:
        if kind == "sliver":
            inputs.append(rng.integers(0, 255, (1, 300, 3), dtype=np.uint8))
        elif kind == "thumbnail":
            inputs.append(rng.integers(0, 255, (6, 9, 3), dtype=np.uint8))
        elif kind == "strip":
            inputs.append(np.ascontiguousarray(first[100:112]))
        elif kind == "copy":
            inputs.append(files[0])
    order = rng.permutation(len(inputs))
    return [inputs[k] for k in order]


def describe(spec: FuzzSpec) -> str:
    """The spec as keyword arguments, to paste into a test."""
    return "FuzzSpec(" + ", ".join(f"{k}={v!r}" for k, v in asdict(spec).items()) + ")"

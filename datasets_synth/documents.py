"""Flat documents photographed or scanned in overlapping views, with exact truth.

:func:`render_planar` cuts views out of one flat textured document on a grid of ``rows × views``
with a given overlap.  Each view's map onto the document is its grid place, turned by up to
``turn_deg`` and scaled by 1 ± up to ``zoom`` (a page moved by hand on a scanner, a camera on a
copy stand raised or lowered), and its corners moved by up to ``slant`` of the view's size (a
camera held over the page at a slant: a general homography).  ``slant=0`` with no turn or zoom
is a copy stand moved parallel to the page (translation); with a turn or zoom a similarity.
``truth.json`` gives each view's ``homography_to_reference`` (view pixels → the reference view's
pixels; the reference is the middle view), and ``model``: the fewest-parameter map that holds
("translation", "similarity" or "homography").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .correspondences import _homography_from_corners
from .render import _finish_view, _names, _write_distractor, world_texture

__all__ = ["PlanarSpec", "render_planar"]


@dataclass(frozen=True)
class PlanarSpec:
    """Parameters of :func:`render_planar` (``views`` per row)."""

    views: int = 3
    size: tuple[int, int] = (640, 480)
    overlap: float = 0.5
    noise: float = 2.0
    distractor: bool = False
    seed: int = 0
    rows: int = 1
    slant: float = 0.06
    turn_deg: float = 0.0
    zoom: float = 0.0


def render_planar(out: str | Path, spec: PlanarSpec = PlanarSpec()) -> dict:
    """Render the views of ``spec`` into ``out`` (8-bit RGB PNG) with ``truth.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    step, vstep = w * (1 - spec.overlap), h * (1 - spec.overlap)
    W = int(w + step * (spec.views - 1) + 2 * w)
    H = int(h + vstep * (spec.rows - 1) + h)
    world = world_texture(W, H if spec.rows > 1 else 2 * h, spec.seed)
    n = spec.views * spec.rows
    ref = (spec.rows // 2) * spec.views + spec.views // 2
    names = _names(rng, n, "scan")
    model = "homography" if spec.slant else "similarity" if spec.turn_deg or spec.zoom else "translation"
    truth = {"kind": "planar", "reference": names[ref], "size": [w, h], "model": model, "images": {}}
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], float)
    centre = corners.mean(axis=0)
    to_doc = []
    for k in range(n):
        r, c = divmod(k, spec.views)
        # where view k's corners land on the document (document pixels)
        base = corners - centre
        if k != ref and (spec.turn_deg or spec.zoom):
            th = np.radians(rng.uniform(-spec.turn_deg, spec.turn_deg))
            s = 1 + rng.uniform(-spec.zoom, spec.zoom)
            base = base @ (s * np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]]))
        base = base + centre + [w + c * step, h / 2 + r * vstep]
        jit = rng.uniform(-spec.slant, spec.slant, (4, 2)) * [w, h] if k != ref and spec.slant else np.zeros((4, 2))
        to_doc.append(_homography_from_corners(corners, base + jit))
    for k in range(n):
        img = cv2.warpPerspective(world, to_doc[k], (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_REFLECT)
        img = _finish_view(img, rng, spec.noise, float(rng.uniform(0.9, 1.1)), 0.0)
        cv2.imwrite(str(out / names[k]), img[..., ::-1])
        Hk = np.linalg.inv(to_doc[ref]) @ to_doc[k]
        truth["images"][names[k]] = {"homography_to_reference": (Hk / Hk[2, 2]).tolist()}
    if spec.distractor:
        _write_distractor(out, rng, (w, h), truth)
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth

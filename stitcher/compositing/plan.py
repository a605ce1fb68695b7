"""A panorama's plan before any pixel: its projection (the one asked for, or the automatic
choice), the images that projection can hold, the canvas and each image's native scale."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from ..config import StitchConfig
from ..errors import CanvasTooLargeError
from ..geometry.projections import canvas_scale, choose_projection, native_scales
from ..types import Alignment, Exclusion, Reason
from .warping import plan_canvas

__all__ = ["plan", "fit_projection", "FLAT_CANVAS_SLACK"]

#: A flat mosaic (translation, similarity, affine) may take a canvas up to this many times its
#: tiles' own pixels, whatever ``max_canvas_megapix`` says (a 30 x 30 grid of 1024^2 tiles: 771 MP).
FLAT_CANVAS_SLACK = 1.25

def plan(alignment: Alignment, shapes: Mapping[int, tuple], labels: Mapping[int, str], cfg: StitchConfig,
         excluded: dict[int, Exclusion] | None = None, layout: tuple | None = None):
    """The projection for ``alignment`` (``cfg.projection`` or the automatic choice), the part of
    the alignment it can hold (the rest goes into ``excluded``), its canvas and each image's
    native scale: ``(rendered alignment, projection, canvas, native scales)``.

    ``layout`` — a (projection, canvas) given (a Hugin project's panorama) — is used as it is:
    every image is rendered where it falls on that canvas, and a canvas over
    ``cfg.max_canvas_megapix`` is refused.
    """
    if layout is not None:
        projection, canvas = layout
        if canvas.megapixels > cfg.max_canvas_megapix:
            raise CanvasTooLargeError(
                f"the panorama would be {canvas.width}x{canvas.height} pixels ({canvas.megapixels:.0f} MP), more than "
                f"the limit of {cfg.max_canvas_megapix:g} MP; raise --max-canvas-megapix if you have the disk space "
                "(a TIFF output is written tile by tile), or make the canvas smaller in the project")
        rendered = replace(alignment, projection=projection.name)
        return rendered, projection, canvas, native_scales(rendered, projection, shapes)
    projection, why = choose_projection(alignment, shapes, cfg)
    rendered = fit_projection(alignment, shapes, labels, projection, {} if excluded is None else excluded)
    rendered = replace(rendered, projection=projection.name,
                       note="; ".join(x for x in (rendered.note, why) if x))
    scale = canvas_scale(rendered, projection, cfg)
    limit = cfg.max_canvas_megapix
    if rendered.model in ("translation", "similarity", "affine"):
        # a flat mosaic's canvas is bounded by its tiles (nothing on it is stretched without
        # bound): the limit guards against a runaway canvas, not a large grid's own size
        limit = max(limit, FLAT_CANVAS_SLACK * scale ** 2 * sum(h * w for h, w in
                                                                (shapes[k][:2] for k in rendered.members)) / 1e6)
    canvas = plan_canvas(rendered.transforms, shapes, labels, limit, scale, projection, setting=cfg.scale)
    return rendered, projection, canvas, native_scales(rendered, projection, shapes)


def fit_projection(main: Alignment, shapes, labels, projection, excluded: dict[int, Exclusion]) -> Alignment:
    """The part of ``main`` that the projection can hold; the rest goes into ``excluded``.

    Raises CanvasTooLargeError when it leaves out all images but one.
    """
    kept, dropped = projection.fit(main.transforms, shapes)
    if dropped and len(kept) < 2:
        worst = max(dropped, key=dropped.get)
        raise CanvasTooLargeError(
            f"{labels[worst]} lies too far from the reference image {labels[main.reference]} for a flat "
            f"(planar) panorama, and so do all others but {len(kept)}: the images span too wide a field of "
            "view; stitch a narrower subset" + (", or use --projection cylindrical or spherical"
                                                if main.model == "rotation" else
                                                ", or use a rotating-camera projection (--model rotation)")
        )
    for k, st in dropped.items():
        how = "lies beyond the horizon of" if not np.isfinite(st) else f"would be stretched {st:.0f}x on"
        excluded[k] = Exclusion(Reason.TOO_WIDE, (
            f"{labels[k]} {how} the reference image's plane ({labels[main.reference]}): the set spans too wide a "
            f"view for a flat panorama (limit {projection.max_stretch:g}x); a rotating-camera (cylindrical/"
            "spherical) projection is needed to include it"))
    if not dropped:
        return main
    return replace(main, members=tuple(sorted(kept)), transforms=kept)

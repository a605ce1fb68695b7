"""Hugin's masks (``k`` lines) as keep and remove regions, and back.

A ``k`` line is one polygon on one image: ``k i<image> t<type> p"x0 y0 x1 y1 …"`` in the
image's pixels (x right, y down; a polygon may reach beyond the image).  The types:

- ``t0`` exclude region, ``t2`` exclude region from the whole stack: the image must not show it
  (stitcher's *remove*);
- ``t1`` include region, ``t3`` include region from the whole stack: the image shows it
  (stitcher's *keep*);
- ``t4`` exclude region from all images of the same lens: *remove*, on every image whose lens is
  linked to this image's (``v=`` links).

Stacks are refused on import (:mod:`.hugin_import`), so the stack-aware types act on their own
image.  Written back, each region becomes polygons traced around it (``t1`` keep, ``t0`` remove).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from ...errors import InputError

__all__ = ["MaskPolygon", "parse_masks", "project_masks", "mask_lines"]

#: ``k`` line types: what each means for the image (keep or remove) and whether it spreads to the lens.
TYPES = {0: ("remove", False), 1: ("keep", False), 2: ("remove", False), 3: ("keep", False), 4: ("remove", True)}


class MaskPolygon:
    """One ``k`` line: ``image``, ``kind`` (its t), ``points`` (n, 2) float64 (x, y)."""

    def __init__(self, image: int, kind: int, points: np.ndarray) -> None:
        self.image, self.kind, self.points = image, kind, points


def parse_masks(lines: Sequence[str], n_images: int) -> list[MaskPolygon]:
    """The polygons of a project's ``k`` lines (as :class:`~.hugin.Project` keeps them)."""
    out = []
    for line in lines:
        i = re.search(r"\bi(\d+)", line)
        t = re.search(r"\bt(\d+)", line)
        p = re.search(r'\bp"([^"]*)"', line)
        if not (i and t and p):
            raise InputError(f"the project's mask line {line[:60]!r} needs i (image), t (type) and p\"…\" (points)")
        image, kind = int(i[1]), int(t[1])
        if not 0 <= image < n_images:
            raise InputError(f"the project's mask line {line[:60]!r} is on image {image}, but the project has "
                             f"{n_images} images")
        if kind not in TYPES:
            raise InputError(f"the project's mask line {line[:60]!r} has type t{kind}; Hugin's are t0 to t4")
        try:
            values = [float(v) for v in p[1].split()]
        except ValueError:
            raise InputError(f"the project's mask line {line[:60]!r}: its points are not numbers") from None
        if len(values) < 6 or len(values) % 2:
            raise InputError(f"the project's mask line {line[:60]!r}: a polygon needs 3 or more x y pairs")
        out.append(MaskPolygon(image, kind, np.asarray(values, float).reshape(-1, 2)))
    return out


def _fill(shape: tuple[int, int], polygons: list[np.ndarray]) -> np.ndarray:
    """(h, w) bool: the pixels whose centres lie inside any of the polygons (even-odd per polygon)."""
    m = np.zeros(shape, np.uint8)
    shift = 4  # sixteenths of a pixel
    for pts in polygons:
        cv2.fillPoly(m, [np.rint(pts * (1 << shift)).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=shift)
    return m.astype(bool)


def project_masks(polygons: Sequence[MaskPolygon], sizes: Sequence[tuple[int, int]],
                  lenses: Sequence[int]) -> tuple[dict, dict]:
    """Per image (by index) its keep and its remove region ((h, w) bool each), for the images
    that have one.  ``sizes``: each image's (width, height); ``lenses``: each image's lens (the
    image its lens is linked to), which ``t4`` spreads over."""
    keep: dict[int, list] = {}
    remove: dict[int, list] = {}
    for poly in polygons:
        what, spread = TYPES[poly.kind]
        targets = [k for k, lens in enumerate(lenses) if lens == lenses[poly.image]] if spread else [poly.image]
        for k in targets:
            (keep if what == "keep" else remove).setdefault(k, []).append(poly.points)

    def filled(regions):
        return {k: _fill((sizes[k][1], sizes[k][0]), ps) for k, ps in regions.items()}

    return filled(keep), filled(remove)


def mask_lines(keep: Mapping[int, np.ndarray], remove: Mapping[int, np.ndarray], tolerance: float = 0.5) -> list[str]:
    """``k`` lines for keep (``t1``) and remove (``t0``) regions ((h, w) bool per image index):
    each region's outlines traced (holes as polygons of their own are not written: a region's
    outer outline stands for it), simplified within ``tolerance`` pixels."""
    lines = []
    for kind, regions in ((1, keep), (0, remove)):
        for k in sorted(regions):
            m = np.ascontiguousarray(regions[k], np.uint8)
            if not m.any():
                continue
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for c in contours:
                # through the edge pixels' centres, which filling the polygon again includes
                c = cv2.approxPolyDP(c, tolerance, True).reshape(-1, 2).astype(float)
                if len(c) < 3:
                    continue
                lines.append(f'k i{k} t{kind} p"' + " ".join(f"{x:g} {y:g}" for x, y in c) + '"')
    return lines

"""Seams: which image shows each part of the panorama, decided on the overview.

In every overlap the cut runs along a path of low colour and gradient difference between the
images (OpenCV's graph-cut seam finder, or its dynamic-programming one, on the exposure-corrected
overview: a few megapixels whatever the output's size), so that a person or a car that moved
between shots comes from one image, whole, and edges that do not line up are not doubled.  The
result is a label map over the overview — the image each pixel comes from — read at full
resolution for every tile: as masks for the multi-band blender, or softened for feathering.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .objects import whole_objects
from .overview import Overview

__all__ = ["SEAM_FINDERS", "Seams", "OpenCVSeamFinder", "NoSeams", "find_seams"]

#: Pixels of all views together that the seam finder works on at most.
SEAM_PIXELS = 4_000_000


def _label_boxes(labels: np.ndarray, keys) -> dict:
    """Each label's bounding box (row slice, column slice) on the label map, for the labels
    present.  Many labels: SciPy's one pass over the map (comparing the whole map with each of a
    thousand labels took seconds); a few: one comparison each (no SciPy import for a small set)."""
    keys = list(keys)
    if len(keys) > 64:
        from scipy import ndimage

        found = ndimage.find_objects(labels + 1)
        return {k: found[k] for k in keys if 0 <= k < len(found) and found[k] is not None}
    out = {}
    for k in keys:
        ind = labels == k
        rows, cols = np.flatnonzero(ind.any(axis=1)), np.flatnonzero(ind.any(axis=0))
        if len(rows):
            out[k] = (slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1))
    return out


class Seams:
    """The label map (overview pixels: image index, −1 where none) and how to read it at full
    resolution."""

    def __init__(self, labels: np.ndarray, factor: float, keys, soften: float = 1.5) -> None:
        self.labels = labels
        self.factor = factor
        self._labels_f = labels.astype(np.float32)  # cv2.remap reads float32; converted once
        # softened indicators per image (for feathering along the seam): Gaussian of σ overview
        # px, each kept only over its label's box plus the kernel's reach (a whole overview per
        # image was 1.1 GB for 90 images): beyond that the softened value is exactly 0
        reach = int(np.ceil(4 * soften)) + 2
        H, W = labels.shape
        self.soft: dict[int, tuple[int, int, np.ndarray]] = {}
        for k, (ys, xs) in _label_boxes(labels, keys).items():
            y0, y1 = max(0, ys.start - reach), min(H, ys.stop + reach)
            x0, x1 = max(0, xs.start - reach), min(W, xs.stop + reach)
            part = (labels[y0:y1, x0:x1] == k).astype(np.float32)
            self.soft[k] = (int(x0), int(y0), cv2.GaussianBlur(part, (0, 0), soften, borderType=cv2.BORDER_REPLICATE))

    def __getstate__(self) -> dict:
        # sent to a cluster's workers: the float copy of the labels is remade there, not sent
        state = dict(self.__dict__)
        del state["_labels_f"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._labels_f = self.labels.astype(np.float32)

    def _coords(self, box):
        c0, r0, c1, r1 = box
        f = self.factor
        xs = ((np.arange(c0, c1) + 0.5) * f - 0.5).astype(np.float32)
        ys = ((np.arange(r0, r1) + 0.5) * f - 0.5).astype(np.float32)
        return np.broadcast_to(xs[None, :], (r1 - r0, c1 - c0)), np.broadcast_to(ys[:, None], (r1 - r0, c1 - c0))

    def extent(self, k: int, box, pad: int) -> tuple[int, int, int, int] | None:
        """The part of canvas box ``box`` within ``pad`` canvas pixels of image k's label (plus
        two overview pixels for the nearest-pixel reading and the unlabelled rim), or None
        where k has no label near it: an image need not be warped beyond that."""
        c0, r0, c1, r1 = box
        f = self.factor
        slack = pad * f + 2
        H, W = self.labels.shape
        x0, y0 = max(0, int(np.floor(c0 * f - slack))), max(0, int(np.floor(r0 * f - slack)))
        x1, y1 = min(W, int(np.ceil(c1 * f + slack)) + 1), min(H, int(np.ceil(r1 * f + slack)) + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        win = self.labels[y0:y1, x0:x1] == k
        rows, cols = np.flatnonzero(win.any(axis=1)), np.flatnonzero(win.any(axis=0))
        if not len(rows):
            return None
        e0 = int(np.floor((x0 + cols[0] - slack) / f))
        e1 = int(np.ceil((x0 + cols[-1] + 1 + slack) / f))
        f0 = int(np.floor((y0 + rows[0] - slack) / f))
        f1 = int(np.ceil((y0 + rows[-1] + 1 + slack) / f))
        e0, f0, e1, f1 = max(e0, c0), max(f0, r0), min(e1, c1), min(f1, r1)
        return (e0, f0, e1, f1) if e0 < e1 and f0 < f1 else None

    def mask(self, k: int, box) -> np.ndarray:
        """(h, w) bool: the full-resolution canvas pixels of ``box`` whose label is image k
        (nearest overview pixel)."""
        mx, my = self._coords(box)
        lab = cv2.remap(self._labels_f, np.ascontiguousarray(mx), np.ascontiguousarray(my),
                        cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        return lab == k

    def softness(self, k: int, box) -> np.ndarray:
        """(h, w) float32 in [0, 1]: image k's softened share of the pixels of ``box``."""
        if k not in self.soft:
            return np.zeros((box[3] - box[1], box[2] - box[0]), np.float32)
        x0, y0, soft = self.soft[k]
        mx, my = self._coords(box)
        # replicating the part's border is exact: at the canvas's edges as before, and where the
        # part ends inside the canvas its values are 0
        return cv2.remap(soft, np.ascontiguousarray(mx - np.float32(x0)), np.ascontiguousarray(my - np.float32(y0)),
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@dataclass(frozen=True)
class OpenCVSeamFinder:
    """Seams by one of OpenCV's finders on the exposure-corrected overview: ``dp`` (dynamic
    programming on colour and gradient differences, the default: 0.27 s on halfdome's 14-image
    overview) or ``graphcut`` (a min-cut on colour differences: better on odd overlaps, 3–6 s
    there, its cost growing faster than the overview's size)."""

    name: str

    def _finder(self):
        if self.name == "graphcut":
            return cv2.detail_GraphCutSeamFinder("COST_COLOR")
        return cv2.detail_DpSeamFinder("COLOR_GRAD")

    def find(self, ov: Overview, gains=None, max_pixels: int = SEAM_PIXELS, grow: int = 0) -> Seams | None:
        """The seams of the overview's images (None for fewer than two).

        ``gains`` (:class:`~stitcher.compositing.exposure.Gains`) are applied to the overview
        first, so that an exposure difference is not taken for a difference of content.  Past
        ``max_pixels`` of views the views are shrunk onto a coarser grid, exactly registered.
        Where the photos disagree (a person who moved), each place goes whole to one photo,
        grown by ``grow`` overview pixels (the blender's reach) (:mod:`~stitcher.compositing.objects`).
        """
        if len(ov.views) < 2:
            return None
        pieces = [(k, v) for k in sorted(ov.views) for v in ov.views[k]]
        # OpenCV's finders cost grows with every overlap's pixels: a large set's views are shrunk
        # (90 views of 0.1 MP: 3.0 s at full overview resolution)
        total = sum(v.weight.size for _, v in pieces)
        d = max(1, int(np.ceil(np.sqrt(total / max_pixels))))
        imgs, corners, masks = [], [], []
        for k, v in pieces:
            p = v.pixels * (gains.channel[k].astype(np.float32) if gains is not None else np.float32(1))
            if p.shape[2] == 1:
                p = np.repeat(p, 3, axis=2)
            m = np.where(v.weight > 0, np.uint8(255), np.uint8(0))
            if d > 1:
                # each view padded onto the shrunk grid (d x d blocks of the overview), so that
                # the views stay registered to each other exactly
                c0, r0, c1, r1 = v.box
                pad = ((r0 % d, -r1 % d), (c0 % d, -c1 % d))
                p = np.pad(p, pad + ((0, 0),))
                m = np.pad(m, pad)
                size = (p.shape[1] // d, p.shape[0] // d)
                p = cv2.resize(p, size, interpolation=cv2.INTER_AREA)
                m = cv2.resize(m, size, interpolation=cv2.INTER_NEAREST)
            imgs.append(cv2.UMat(np.ascontiguousarray(p * 255.0, dtype=np.float32)))
            corners.append((int(v.box[0]) // d, int(v.box[1]) // d))
            masks.append(cv2.UMat(m))
        out = self._finder().find(imgs, corners, masks)
        H, W = ov.canvas.height, ov.canvas.width
        labels = np.full((H, W), -1, np.int32)
        best = np.zeros((H, W), np.float32)  # a pixel no seam mask claims goes to the image deepest inside
        claimed = np.zeros((H, W), bool)
        for (k, v), m in zip(pieces, out):
            m = m.get() if isinstance(m, cv2.UMat) else np.asarray(m)
            c0, r0, c1, r1 = v.box
            if d > 1:
                m = np.repeat(np.repeat(m, d, axis=0), d, axis=1)[r0 % d:r0 % d + r1 - r0, c0 % d:c0 % d + c1 - c0]
            m = m > 0
            lab = labels[r0:r1, c0:c1]
            cl = claimed[r0:r1, c0:c1]
            bw = best[r0:r1, c0:c1]
            take = m & (v.weight > 0)
            lab[take] = k
            cl |= take
            spare = (v.weight > bw) & ~cl
            lab[spare] = k
            np.maximum(bw, v.weight, out=bw)
        return Seams(whole_objects(labels, ov, gains, grow), ov.factor, sorted(ov.views))


@dataclass(frozen=True)
class NoSeams:
    """No seams: the blender weighs the images by their coverage alone."""

    name: str = "none"

    def find(self, ov: Overview, gains=None, max_pixels: int = SEAM_PIXELS, grow: int = 0) -> None:
        return None


#: The seam finders by their ``seams`` setting.
SEAM_FINDERS = {"dp": OpenCVSeamFinder("dp"), "graphcut": OpenCVSeamFinder("graphcut"), "none": NoSeams()}


def find_seams(ov: Overview, method: str, gains=None) -> Seams | None:
    """The seams of the overview's images by the finder of ``method`` (:data:`SEAM_FINDERS`)."""
    if method not in SEAM_FINDERS:
        raise ValueError(f"unknown seam method {method!r}; use one of {', '.join(SEAM_FINDERS)}")
    return SEAM_FINDERS[method].find(ov, gains)

"""Whole objects: where overlapping photos disagree, one photo shows the place.

A person who walked between two shots stands in one photo where the other shows the empty
scene.  A seam chosen from colour differences alone may run through such a place (the person
cut in half), or give the two places where the person stood in the two photos to different
photos (the person shown twice).  This stage finds, on the exposure-corrected overview, the
places where the photos covering them disagree beyond noise — blobs of at least an object's
size, where neither photo shows anything like the other's pixel within a pixel of it (so the
thin lines a slight misregistration leaves along edges are not marked) once the smooth part of
their ratio (glare, vignetting, a sky's gradient the gains leave) is taken out — grows each by
the blender's reach, so that no transition band runs into it, and gives each whole to one photo:

- covered by three or more photos, to the photo that agrees best with the others (the person
  seen by one photo is outvoted by the empty scene the others show);
- covered by two, every blob that pair of photos disagrees on goes to the same photo — the one
  the seam finder gave most of them — so that the person stands once, where that photo saw him,
  or not at all;
- at the edge of one photo's frame, where another photo goes on and shows something else just
  past the edge (the object may go on there), to the other photo, which may show it whole.

A blob that no photo covers whole is left to the seam finder.
"""

from __future__ import annotations

import cv2
import numpy as np

from .overview import Overview, meeting

__all__ = ["Disagreement", "find_disagreement", "whole_objects", "DIFFERENCE", "OPENING", "MIN_AREA", "BLOCK",
           "SHIFT"]

#: Exposure-corrected difference (0–1 scale, largest channel) beyond which two photos disagree.
DIFFERENCE = 0.1
#: The opening and closing (overview pixels, square) of the marks; 1: none (the forgiven
#: misregistration, :data:`SHIFT`, already drops the thin lines of edges a little off).
OPENING = 1
#: A blob's least area, as a share of the median view's area (smaller: noise, not an object).
MIN_AREA = 0.002
#: The block (a share of the median view's shorter side) over which the smooth part of two
#: photos' ratio (glare, vignetting, a sky's gradient) is taken out before they are compared; 0:
#: not taken out.
BLOCK = 0.25
#: The misregistration (overview pixels) a difference is forgiven for: a pixel disagrees only
#: where the other photo shows nothing like it within this distance; 0: compared in place.
SHIFT = 1


class Disagreement:
    """Where photos disagree: ``mask`` (H, W) bool over the overview, ``blobs`` (H, W) int32 its
    connected blobs (1 … ``count``, 0 elsewhere), ``boxes`` (count, 4) each blob's (x, y, w, h)."""

    def __init__(self, mask: np.ndarray, blobs: np.ndarray, count: int, boxes: np.ndarray) -> None:
        self.mask, self.blobs, self.count, self.boxes = mask, blobs, count, boxes


def _pair_views(ov: Overview):
    """(i, vi, j, vj, intersection box) for each pair of views whose boxes meet."""
    for i, j in meeting(ov.views):
        for vi in ov.views[i]:
            for vj in ov.views[j]:
                c0, r0 = max(vi.box[0], vj.box[0]), max(vi.box[1], vj.box[1])
                c1, r1 = min(vi.box[2], vj.box[2]), min(vi.box[3], vj.box[3])
                if c0 < c1 and r0 < r1:
                    yield i, vi, j, vj, (c0, r0, c1, r1)


def _crop(v, box):
    c0, r0, c1, r1 = box
    ys, xs = slice(r0 - v.box[1], r1 - v.box[1]), slice(c0 - v.box[0], c1 - v.box[0])
    return v.pixels[ys, xs], v.weight[ys, xs]


def _smooth_ratio(a: np.ndarray, b: np.ndarray, both: np.ndarray, block: int) -> np.ndarray:
    """(h, w, C) float32: the smooth part of the ratio a / b of two photos' pixels ((h, w, C)
    each, over ``both`` (h, w) bool) — the per-channel median of the ratio over blocks of
    ``block`` pixels, spread over blocks neither covers and smoothed over neighbouring blocks,
    then carried to every pixel.  A median over a block is not moved by an object covering less
    than half of it; glare, vignetting and a sky's gradient, which the photos' single gains
    leave, vary smoothly and are."""
    h, w, C = a.shape
    # the medians over every second pixel each way (a block's median is the same, at a quarter of the sort)
    step = 2 if block >= 16 else 1
    sb = block // step
    block = sb * step
    a, b, both = a[::step, ::step], b[::step, ::step], both[::step, ::step]
    hs, ws = both.shape
    by, bx = -(-hs // sb), -(-ws // sb)
    r = np.where(both[..., None], np.log(np.maximum(a, 1e-3)) - np.log(np.maximum(b, 1e-3)), np.nan)
    r = np.pad(r, ((0, by * sb - hs), (0, bx * sb - ws), (0, 0)), constant_values=np.nan)
    r = r.reshape(by, sb, bx, sb, C).transpose(0, 2, 1, 3, 4).reshape(by, bx, sb * sb, C)
    n = (~np.isnan(r[..., 0])).sum(axis=2)
    seen = n >= sb * sb // 8  # enough pixels for a median
    med = np.zeros((by, bx, C), np.float32)
    if seen.any():
        # each block's median over its pixels (the NaNs, where one photo does not reach, sort last)
        vals = np.sort(r[seen], axis=1)
        cnt = n[seen][:, None, None]
        lo = np.take_along_axis(vals, (cnt - 1) // 2, axis=1)[:, 0]
        hi = np.take_along_axis(vals, cnt // 2, axis=1)[:, 0]
        med[seen] = 0.5 * (lo + hi)
    # blocks with too few pixels take their neighbours' (normalised convolution), then smoothed
    wgt = cv2.GaussianBlur(seen.astype(np.float32), (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE)
    med = cv2.GaussianBlur(med * seen[..., None], (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE).reshape(by, bx, C)
    med = med / np.maximum(wgt, 1e-6)[..., None]
    full = cv2.resize(med, (bx * block, by * block), interpolation=cv2.INTER_LINEAR).reshape(by * block, bx * block, C)
    return np.exp(full[:h, :w])


def _largest(e: np.ndarray) -> np.ndarray:
    """(h, w): the largest channel of (h, w, C) ``e`` (faster than ``e.max(axis=2)``)."""
    if e.ndim == 2:
        return e
    out = e[..., 0].copy()
    for c in range(1, e.shape[2]):
        np.maximum(out, e[..., c], out=out)
    return out


def _unexplained(a: np.ndarray, b: np.ndarray, shift: int) -> np.ndarray:
    """(h, w) float32: how far (largest channel) each pixel of a lies outside the range of b's
    pixels within ``shift`` pixels of it, or b's outside a's, whichever is more — what no
    misregistration of up to ``shift`` pixels explains."""
    k = np.ones((2 * shift + 1, 2 * shift + 1), np.uint8)
    d = np.zeros(a.shape[:2], np.float32)
    for x, y in ((a, b), (b, a)):
        x = x if x.ndim == 3 else x[..., None]
        lo, hi = cv2.erode(y, k).reshape(x.shape), cv2.dilate(y, k).reshape(x.shape)  # OpenCV drops a lone channel
        for c in range(x.shape[2]):
            np.maximum(d, lo[..., c] - x[..., c], out=d)
            np.maximum(d, x[..., c] - hi[..., c], out=d)
    return d


def find_disagreement(ov: Overview, gains=None, difference: float = DIFFERENCE, opening: int = OPENING,
                      min_area: float = MIN_AREA, block: float = BLOCK, shift: int = SHIFT) -> Disagreement:
    """The blobs where overlapping photos disagree (see the module's text), before growing.
    ``block`` (a share of the median view's shorter side; 0: none): the block over which the
    smooth part of two photos' ratio is taken out first; ``shift`` (overview pixels; 0: none):
    the misregistration a difference is forgiven for."""
    H, W = ov.canvas.height, ov.canvas.width
    mask = np.zeros((H, W), bool)
    kernel = np.ones((opening, opening), np.uint8) if opening > 1 else None
    areas = [v.weight.size for vs in ov.views.values() for v in vs]
    least = max(4.0, min_area * float(np.median(areas))) if areas else 4.0
    side = float(np.median([min(v.weight.shape) for vs in ov.views.values() for v in vs])) if areas else 0.0
    size = max(8, int(round(block * side))) if block > 0 else 0
    diff = (lambda a, b: _unexplained(a, b, shift)) if shift > 0 else (lambda a, b: _largest(np.abs(a - b)))
    for i, vi, j, vj, box in _pair_views(ov):
        pi, wi = _crop(vi, box)
        pj, wj = _crop(vj, box)
        both = (wi > 0) & (wj > 0)
        if not both.any():
            continue
        gi = gains.channel[i].astype(np.float32) if gains is not None else np.float32(1)
        gj = gains.channel[j].astype(np.float32) if gains is not None else np.float32(1)
        a, b = pi * gi, pj * gj
        d = diff(a, b)
        if size and ((d > difference) & both).any():
            # where the smooth ratio explains the difference, no disagreement (a field thrown off by
            # misregistered edges adds none)
            d = np.minimum(d, diff(a, b * _smooth_ratio(a, b, both, size)))
        bad = ((d > difference) & both).astype(np.uint8)
        if not bad.any():
            continue
        if shift > 0:
            # an object's outline, which the forgiveness took off, back from the plain difference
            plain = _largest(np.abs(a - b)) > difference
            bad = (cv2.dilate(bad, np.ones((2 * shift + 1,) * 2, np.uint8)).astype(bool) & plain & both).astype(np.uint8)
        # thin lines (misregistered edges) dropped, an object's gaps (where it happens to match
        # the scene behind it) closed and its holes filled
        if kernel is not None:
            bad = cv2.morphologyEx(cv2.morphologyEx(bad, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
        bad = _fill_holes(bad)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(bad, connectivity=8)
        keep = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= least) + 1
        if not len(keep):
            continue
        c0, r0, c1, r1 = box
        mask[r0:r1, c0:c1] |= np.isin(lab, keep)
    count, blobs, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return Disagreement(mask, blobs, count - 1, stats[1:, :4].copy())


def _fill_holes(m: np.ndarray) -> np.ndarray:
    """(h, w) uint8 0/1 with the holes of its blobs (what the outside cannot reach) set to 1."""
    h, w = m.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = m
    cv2.floodFill(pad, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return (pad[1:-1, 1:-1] != 2).astype(np.uint8)


def _parts(ov: Overview, k: int, ys: slice, xs: slice):
    """For each of image k's views meeting the box ys, xs: (the box's part, the view's part),
    each a pair of slices (rows, columns)."""
    for v in ov.views.get(k, ()):
        c0, r0, c1, r1 = v.box
        y0, y1 = max(ys.start, r0), min(ys.stop, r1)
        x0, x1 = max(xs.start, c0), min(xs.stop, c1)
        if y0 < y1 and x0 < x1:
            yield v, (slice(y0 - ys.start, y1 - ys.start), slice(x0 - xs.start, x1 - xs.start)), \
                (slice(y0 - r0, y1 - r0), slice(x0 - c0, x1 - c0))


def _coverage(ov: Overview, k: int, ys: slice, xs: slice) -> np.ndarray:
    """(h, w) bool over the box ys, xs: where image k's views reach."""
    cov = np.zeros((ys.stop - ys.start, xs.stop - xs.start), bool)
    for v, box, own in _parts(ov, k, ys, xs):
        cov[box] |= v.weight[own] > 0
    return cov


def _image(ov: Overview, k: int, ys: slice, xs: slice, gains) -> np.ndarray:
    """(h, w, C) float32 over the box ys, xs: image k's exposure-corrected pixels (0 where it
    does not reach)."""
    out = np.zeros((ys.stop - ys.start, xs.stop - xs.start, ov.channels), np.float32)
    g = gains.channel[k].astype(np.float32) if gains is not None else np.float32(1)
    for v, box, own in _parts(ov, k, ys, xs):
        w = v.weight[own] > 0
        out[box][w] = (v.pixels[own] * g)[w]
    return out


def _values(ov: Overview, k: int, ys: slice, xs: slice, inside: np.ndarray, gains) -> np.ndarray:
    """Image k's exposure-corrected pixels at ``inside`` ((n, C) float32; k covers them all)."""
    return _image(ov, k, ys, xs, gains)[inside]


def _goes_on(ov: Overview, k: int, ys: slice, xs: slice, beyond: np.ndarray, cover: dict, gains) -> bool:
    """Whether the other photos show something other than the scene k shows at its frame's
    edge, at ``beyond`` ((h, w) bool over the box: pixels just past k's edge that others cover)
    — the object may go on past the edge.  Each pixel past the edge is read against k's pixel
    nearest it within k's frame; where most of them agree with it (the scene runs on across the
    edge), the object ends at the edge and k may show the place."""
    inside = cover[k]
    if not inside.any():
        return True
    _, nearest = cv2.distanceTransformWithLabels((~inside).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    own = _image(ov, k, ys, xs, gains).reshape(-1, ov.channels)[np.flatnonzero(inside)[nearest[beyond] - 1]]
    seen = np.zeros((int(beyond.sum()), ov.channels), np.float32)
    for u, c in cover.items():
        at = c[beyond]
        if u != k and at.any():
            seen[at] = _image(ov, u, ys, xs, gains)[beyond][at]
    return float((np.abs(seen - own).max(axis=1) > DIFFERENCE).mean()) >= 0.5


def whole_objects(labels: np.ndarray, ov: Overview, gains=None, grow: int = 0,
                  found: Disagreement | None = None) -> np.ndarray:
    """The seam labels (H, W) int32 with every disagreement blob, grown by ``grow`` overview
    pixels, given whole to one image (see the module's text); a new array."""
    found = found if found is not None else find_disagreement(ov, gains)
    if found.count == 0:
        return labels
    out = labels.copy()
    territory = found.blobs
    if grow > 0:
        # every pixel within ``grow`` of a blob belongs to the nearest blob
        dist, comp = cv2.distanceTransformWithLabels(np.where(found.mask, 0, 255).astype(np.uint8), cv2.DIST_L2, 5,
                                                     labelType=cv2.DIST_LABEL_CCOMP)
        to_blob = np.zeros(int(comp.max()) + 1, np.int32)
        to_blob[comp[found.mask]] = found.blobs[found.mask]
        territory = np.where(dist <= grow, to_blob[comp], 0)
    H, W = labels.shape
    pad = max(grow, 3)
    ring = np.ones((5, 5), np.uint8)
    decided: dict[int, tuple] = {}
    for b, (x, y, w, h) in enumerate(found.boxes, start=1):
        # the blob's territory lies within its box grown by ``grow``
        ys = slice(max(0, y - pad), min(H, y + h + pad))
        xs = slice(max(0, x - pad), min(W, x + w + pad))
        blob = found.blobs[ys, xs] == b
        # the images that cover the blob whole (of those whose boxes meet it)
        near = [k for k in sorted(ov.views) if any(v.box[0] < xs.stop and v.box[2] > xs.start and v.box[1] < ys.stop
                                                   and v.box[3] > ys.start for v in ov.views[k])]
        cover = {k: _coverage(ov, k, ys, xs) for k in near}
        cand = [k for k, c in cover.items() if c[blob].all()]
        if not cand:
            continue
        # a blob at the edge of a photo's frame, where another photo goes on: the object may go on
        # beyond that edge, in the other photo alone, which must then show it whole (unless the
        # scene runs on across the edge: the object ends there)
        beside = cv2.dilate(blob.astype(np.uint8), ring).astype(bool)
        anyone = np.logical_or.reduce(list(cover.values()))
        safe = [k for k in cand if not ((beyond := beside & ~cover[k] & anyone).any()
                                        and _goes_on(ov, k, ys, xs, beyond, cover, gains))]
        decided[b] = (ys, xs, blob, cand, safe or cand, cover)
    choice: dict[int, int] = {}
    by_pair: dict[tuple[int, int], list[int]] = {}
    votes: dict[tuple[int, int], dict[int, int]] = {}  # per pair: the blobs only one of them may show
    for b, (ys, xs, blob, cand, safe, _) in decided.items():
        if len(safe) >= 3:
            vals = {k: _values(ov, k, ys, xs, blob, gains) for k in safe}
            cost = {k: sum(float(np.abs(vals[k] - vals[u]).mean()) for u in safe if u != k) for k in safe}
            choice[b] = min(safe, key=lambda k: (cost[k], k))
        elif len(safe) == 2:
            by_pair.setdefault((safe[0], safe[1]), []).append(b)
        else:
            choice[b] = safe[0]
            if len(cand) == 2:
                tally = votes.setdefault((cand[0], cand[1]), {})
                tally[safe[0]] = tally.get(safe[0], 0) + 1
    for pair, bs in by_pair.items():
        # the pair's blobs all to one photo: the one its edge blobs had to go to, else the seam's
        tally = votes.get(pair, {})
        area = {k: sum(int((labels[decided[b][0], decided[b][1]][decided[b][2]] == k).sum()) for b in bs) for k in pair}
        k = max(pair, key=lambda k: (tally.get(k, 0), area[k], -k))
        for b in bs:
            choice[b] = k
    for b, k in choice.items():
        ys, xs, blob, _, _, cover = decided[b]
        out[ys, xs][(territory[ys, xs] == b) & cover[k]] = k
    return out

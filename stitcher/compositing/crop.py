"""The crop: the largest axis-aligned rectangle inside the panorama's covered area that keeps the
sweep and keeps a picture.

A panorama that is a sweep — a strip much wider than tall (or taller than wide) — keeps at least
``SWEEP_SHARE`` of its longest covered span along the sweep: a pan that tilts at its end would
otherwise trade most of the sweep for height (the largest rectangle of a strip that bends is a
tall piece of its middle).  But not at any price across it: where that leaves less than
``PICTURE_SHARE`` of the strip's thickness (the median covered extent across the sweep), span is
given up in steps until the thickness is kept (a canyon pan that tilted far down had kept 91 of
its strip's ~230 rows for 90 % of its span); where even ``MIN_SWEEP_SHARE`` of the span cannot
keep it, there is no crop, and :func:`crop_rectangle` says why.  Found on a shrunken mask (at most ``SEARCH_PIXELS``; a shrunken pixel
counts as covered only when every pixel it stands for is, so the rectangle found there lies inside
the full mask), then each side is pushed outwards at full resolution while its row or column stays
covered.  Never raises: an empty mask has no crop; holes and several pieces are fine.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["overview_crop", "largest_rectangle", "crop_rectangle", "sweep", "thickness", "SEARCH_PIXELS",
           "SWEEP_ASPECT", "SWEEP_SHARE", "PICTURE_SHARE", "MIN_SWEEP_SHARE"]

#: Pixels of the mask the exhaustive search runs on.
SEARCH_PIXELS = 250_000
#: A covered area this many times wider than tall (or taller than wide) is a sweep.
SWEEP_ASPECT = 1.5
#: The crop of a sweep keeps at least this share of its longest covered span along the sweep ...
SWEEP_SHARE = 0.9
#: ... unless that leaves less than this share of the strip's thickness across it: then span is
#: given up, in steps of SWEEP_STEP ...
PICTURE_SHARE = 0.6
SWEEP_STEP = 0.05
#: ... down to this share of the span; below it there is no crop (a sliver is not a picture).
MIN_SWEEP_SHARE = 0.5


def _largest_in_histograms(mask: np.ndarray, min_width: int = 0) -> tuple[int, int, int, int] | None:
    """The largest all-True rectangle (x, y, w, h) of a small boolean mask (exact), at least
    ``min_width`` wide.

    Row by row, each column keeps the height of its True run ending on this row and the widest
    span [left, right) around it that run's height allows (the maximal-rectangle recurrence);
    every step is a NumPy operation over a row, so the cost is a few calls per row rather than
    Python work per cell.  The best rectangle at least ``min_width`` wide is one of those maximal
    rectangles (widening or heightening a rectangle never shrinks it), so the constraint only
    leaves the narrower ones out.
    """
    H, W = mask.shape
    idx = np.arange(W)
    height = np.zeros(W, np.int64)
    left = np.zeros(W, np.int64)
    right = np.full(W, W, np.int64)
    best, best_area = None, 0
    for y in range(H):
        row = mask[y]
        height = np.where(row, height + 1, 0)
        run_left = np.maximum.accumulate(np.where(row, 0, idx + 1))  # start of the run holding x
        run_right = np.minimum.accumulate(np.where(row, W, idx)[::-1])[::-1]  # its exclusive end
        left = np.where(row, np.maximum(left, run_left), 0)
        right = np.where(row, np.minimum(right, run_right), W)
        area = np.where(right - left >= min_width, (right - left) * height, 0)
        k = int(np.argmax(area))
        if area[k] > best_area:
            best_area = int(area[k])
            best = (int(left[k]), y - int(height[k]) + 1, int(right[k] - left[k]), int(height[k]))
    return best


def _runs(mask: np.ndarray) -> tuple[int, int, int]:
    """The longest run of True along the rows of ``mask``: (row, first column, length)."""
    H, W = mask.shape
    m = np.zeros((H, W + 2), np.int8)
    m[:, 1:-1] = mask
    d = np.diff(m, axis=1)
    r0, c0 = np.nonzero(d == 1)
    r1, c1 = np.nonzero(d == -1)  # ends pair with starts in the same (row-major) order
    n = np.argmax(c1 - c0)
    return int(r0[n]), int(c0[n]), int(c1[n] - c0[n])


def _longest_run(mask: np.ndarray) -> tuple[int, int, int, int]:
    """The longest covered row or column segment, as a rectangle one pixel thick."""
    r, c, n = _runs(mask)
    cc, rr, m = _runs(mask.T)
    return (c, r, n, 1) if n >= m else (cc, rr, 1, m)


def sweep(mask: np.ndarray) -> tuple[str, int]:
    """Whether the covered area of ``mask`` (H, W) is a sweep, and its longest covered span along
    it: ``("horizontal" | "vertical" | "", pixels)`` (``""``: no sweep, span 0)."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return "", 0
    w, h = int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)
    if w >= SWEEP_ASPECT * h:
        return "horizontal", _runs(mask)[2]
    if h >= SWEEP_ASPECT * w:
        return "vertical", _runs(mask.T)[2]
    return "", 0


def thickness(mask: np.ndarray, direction: str) -> int:
    """The median, over the columns (a horizontal sweep) or rows (vertical) that hold any covered
    pixel, of the longest covered run across the sweep: how thick the strip is."""
    m = mask if direction == "horizontal" else mask.T
    m = m[:, m.any(axis=0)]
    if not m.size:
        return 0
    padded = np.zeros((m.shape[0] + 2, m.shape[1]), np.int8)
    padded[1:-1] = m
    d = np.diff(padded, axis=0).T  # (columns, rows + 1): +1 where a run starts, -1 past its end
    col, start = np.nonzero(d == 1)  # column by column, in order: starts and ends pair up
    _, end = np.nonzero(d == -1)
    runs = np.zeros(m.shape[1], np.int64)
    np.maximum.at(runs, col, end - start)
    return int(np.median(runs))


def crop_rectangle(mask: np.ndarray) -> tuple[tuple[int, int, int, int] | None, str]:
    """The crop of ``mask`` (H, W): the rectangle (x, y, w, h) of :func:`largest_rectangle`, or
    None with the reason when no rectangle keeps a picture of a sweep (see the module's text)."""
    return _rectangle(np.asarray(mask, bool), True)


def largest_rectangle(mask: np.ndarray, keep_sweep: bool = True) -> tuple[int, int, int, int] | None:
    """The largest axis-aligned rectangle (x, y, w, h) of covered pixels of ``mask`` (H, W),
    approximately (exact up to the shrink's quantisation, then grown at full resolution); None
    when nothing is covered.  With ``keep_sweep``, a sweep's rectangle keeps its span and the
    strip's thickness (see the module's text; None when no rectangle keeps a picture)."""
    return _rectangle(np.asarray(mask, bool), keep_sweep)[0]


def _rectangle(mask: np.ndarray, keep_sweep: bool) -> tuple[tuple[int, int, int, int] | None, str]:
    H, W = mask.shape
    if not mask.any():
        return None, ""
    f = max(1, int(np.ceil(np.sqrt(H * W / SEARCH_PIXELS))))
    if f > 1:
        h, w = H // f, W // f
        small = mask[: h * f, : w * f].reshape(h, f, w, f).all(axis=(1, 3))
    else:
        small = mask
    direction, span = sweep(small) if keep_sweep and small.any() else ("", 0)
    oriented = small.T if direction == "vertical" else small
    rect = None
    if direction:
        # the sweep's span first, then the strip's thickness: span is given up in steps while the
        # largest rectangle spanning that much keeps less than PICTURE_SHARE of the thickness
        thick = max(1, thickness(small, direction))
        kept = 0.0
        for share in np.arange(SWEEP_SHARE, MIN_SWEEP_SHARE - 1e-9, -SWEEP_STEP):
            r = _largest_in_histograms(oriented, int(np.floor(share * span)))
            if r is not None and share == SWEEP_SHARE:
                kept = r[3] / thick
            if r is not None and r[3] >= PICTURE_SHARE * thick:
                rect = r
                break
        if rect is None:
            return None, (f"no crop: the {direction} sweep bends too far for a rectangle to keep "
                          f"{100 * MIN_SWEEP_SHARE:.0f}% of its span and {100 * PICTURE_SHARE:.0f}% of the "
                          f"strip's thickness (at {100 * SWEEP_SHARE:.0f}% of the span, {100 * kept:.0f}% of "
                          f"it); the panorama is left uncropped")
        if direction == "vertical":
            rect = (rect[1], rect[0], rect[3], rect[2])
    else:
        rect = _largest_in_histograms(small, 0)
    if rect is None:  # the covered area is thinner than a shrunken pixel everywhere
        x, y, w, h = _longest_run(mask)
    else:
        x, y, w, h = (v * f for v in rect)
    x0, y0, x1, y1 = x, y, x + w, y + h  # exclusive ends
    # grow each side while the next row or column is covered along the rectangle
    grew = True
    while grew:
        grew = False
        if x0 > 0 and mask[y0:y1, x0 - 1].all():
            x0 -= 1
            grew = True
        if x1 < W and mask[y0:y1, x1].all():
            x1 += 1
            grew = True
        if y0 > 0 and mask[y0 - 1, x0:x1].all():
            y0 -= 1
            grew = True
        if y1 < H and mask[y1, x0:x1].all():
            y1 += 1
            grew = True
    return (int(x0), int(y0), int(x1 - x0), int(y1 - y0)), ""


def overview_crop(ov, canvas, covered: Callable) -> tuple[tuple[int, int, int, int] | None, str]:
    """The largest covered rectangle (x, y, w, h) in canvas pixels that keeps a sweep's span
    and keeps a picture (:func:`~stitcher.compositing.crop.crop_rectangle`), and a note of what it
    kept (or why there is none): found on
    the overview, one overview pixel inside its coverage, then each side moved at full resolution
    to the last row or column that is wholly covered (``covered(box)``), so the crop does not
    depend on the overview's resolution."""
    coverage = ov.coverage()
    rect, why = crop_rectangle(coverage)
    if rect is None:
        return None, why
    x, y, w, h = rect
    fx = ov.canvas.width / canvas.width
    fy = ov.canvas.height / canvas.height
    x0, y0 = int(np.ceil((x + 1) / fx)), int(np.ceil((y + 1) / fy))
    x1, y1 = int(np.floor((x + w - 1) / fx)), int(np.floor((y + h - 1) / fy))
    x0, y0 = min(max(x0, 0), canvas.width - 1), min(max(y0, 0), canvas.height - 1)
    x1, y1 = max(min(x1, canvas.width), x0 + 1), max(min(y1, canvas.height), y0 + 1)
    reach = int(np.ceil(2 / min(fx, fy))) + 2  # the overview's uncertainty, in canvas pixels
    r = [x0, y0, x1, y1]
    limits = (0, 0, canvas.width, canvas.height)
    for _ in range(2):  # a side that moved can let its neighbours move again
        for side in range(4):
            r[side] = _move_side(r, side, reach, limits[side], covered)
    x0, y0, x1, y1 = r
    if x1 <= x0 or y1 <= y0:
        return None, ""
    return (x0, y0, x1 - x0, y1 - y0), _crop_note(coverage, (x0 * fx, y0 * fy, (x1 - x0) * fx, (y1 - y0) * fy))


def _crop_note(coverage: np.ndarray, rect) -> str:
    """What a crop ``rect`` (x, y, w, h, in pixels of ``coverage``) keeps of the covered area: of a
    sweep, its share of the longest covered span along the sweep and of the strip's thickness
    across it; of anything else, its share of the covered area."""
    direction, span = sweep(coverage)
    x, y, w, h = rect
    ys, xs = np.nonzero(coverage)
    if not len(xs):
        return ""
    if direction:
        along, across = (w, h) if direction == "horizontal" else (h, w)
        thick = thickness(coverage, direction)
        return (f"a {direction} sweep: the crop keeps {100 * min(1.0, along / max(span, 1)):.0f}% of its longest covered "
                f"span and {100 * min(1.0, across / max(thick, 1)):.0f}% of the strip's thickness across it")
    return f"the crop keeps {100 * min(1.0, w * h / len(xs)):.0f}% of the covered area"


def _move_side(r: list, side: int, reach: int, limit: int, covered: Callable) -> int:
    """Side ``side`` (0 left, 1 top, 2 right, 3 bottom) of rectangle ``r`` (x0, y0, x1, y1, exclusive
    ends) moved outwards as far as the strip it adds stays covered (bisection over ``reach``
    pixels: a wider strip holds a narrower one), or inwards until its edge line is covered."""
    outward = -1 if side < 2 else 1

    def strip(d: int):  # the box between the side's position now and d pixels further out (d < 0: in)
        x0, y0, x1, y1 = r
        p = r[side]
        q = p + outward * d
        if side == 0:
            return (min(p, q), y0, max(p, q), y1) if d > 0 else (q, y0, q + 1, y1)
        if side == 1:
            return (x0, min(p, q), x1, max(p, q)) if d > 0 else (x0, q, x1, q + 1)
        if side == 2:
            return (min(p, q), y0, max(p, q), y1) if d > 0 else (q - 1, y0, q, y1)
        return (x0, min(p, q), x1, max(p, q)) if d > 0 else (x0, q - 1, x1, q)

    p = r[side]
    room = abs(limit - p)
    if room == 0 or not covered(strip(1)):
        # not even one more line: check the edge itself and move in while it is uncovered
        extent = (r[2] - r[0]) if side in (0, 2) else (r[3] - r[1])
        d = 0
        while d < min(reach, extent - 1) and not covered(strip(-d)):
            d += 1
        return p - outward * d
    lo, hi = 1, min(reach, room)  # strip(lo) covered; find the widest covered strip up to hi
    if covered(strip(hi)):
        return p + outward * hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if covered(strip(mid)):
            lo = mid
        else:
            hi = mid
    return p + outward * lo

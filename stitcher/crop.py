"""The crop: the largest axis-aligned rectangle inside the panorama's covered area.

Found on a shrunken mask (at most ``SEARCH_PIXELS``; a shrunken pixel counts as covered only when
every pixel it stands for is, so the rectangle found there lies inside the full mask), then each
side is pushed outwards at full resolution while its row or column stays covered.  Never raises:
an empty mask has no crop; holes and several pieces are fine.
"""

from __future__ import annotations

import numpy as np

__all__ = ["largest_rectangle", "SEARCH_PIXELS"]

#: Pixels of the mask the exhaustive search runs on.
SEARCH_PIXELS = 250_000


def _largest_in_histograms(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """The largest all-True rectangle (x, y, w, h) of a small boolean mask: for each row, the
    histogram of True runs above it and the largest rectangle under it (a stack, O(cells))."""
    H, W = mask.shape
    heights = np.zeros(W, np.int64)
    best, best_area = None, 0
    for y in range(H):
        heights = np.where(mask[y], heights + 1, 0)
        if heights.max(initial=0) * W <= best_area:
            continue  # no rectangle ending on this row can beat the best
        stack: list[int] = []
        hs = heights.tolist() + [0]
        for x, h in enumerate(hs):
            while stack and hs[stack[-1]] >= h:
                top = stack.pop()
                left = stack[-1] + 1 if stack else 0
                area = hs[top] * (x - left)
                if area > best_area:
                    best_area, best = area, (left, y - hs[top] + 1, x - left, hs[top])
            stack.append(x)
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


def largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """The largest axis-aligned rectangle (x, y, w, h) of covered pixels of ``mask`` (H, W),
    approximately (exact up to the shrink's quantisation, then grown at full resolution); None
    when nothing is covered."""
    mask = np.asarray(mask, bool)
    H, W = mask.shape
    if not mask.any():
        return None
    f = max(1, int(np.ceil(np.sqrt(H * W / SEARCH_PIXELS))))
    if f > 1:
        h, w = H // f, W // f
        small = mask[: h * f, : w * f].reshape(h, f, w, f).all(axis=(1, 3))
    else:
        small = mask
    rect = _largest_in_histograms(small)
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
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)

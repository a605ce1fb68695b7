"""The detection cascade: every image detected first at a lower resolution, and again at the
work resolution only where that first pass leaves its pairs in doubt.

SIFT's cost grows with the pixels it is given (its scale space starts at twice the image's
size): at ``StitchConfig.first_megapix`` (0.3 MP) an image takes about 40 % of the time and
memory it takes at the work resolution (0.6 MP), and most pairs of a photo set are verified by
a wide margin at either.  An image is detected again at ``work_megapix`` when the first pass
leaves it *weak* — no verified pair with :data:`STRONG_INLIERS` inliers — or when one of its pairs
found a consensus of ``min_inliers`` or more that the verification tests then rejected (a hard
pair: the full detection decides it); so is every image it was matched with, and every pair of
an image detected again is matched and verified again.  A small set matches all its pairs, so one doubtful image there
means the whole set at the work resolution (what one pass costs, plus the first); a large set
redoes the neighbourhood.  The rule was chosen on the labelled verification corpus
(``python -m benchmarks verification``, which runs it), the Adobe ground truth and the fidelity
benchmark (see docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Sequence

from ..types import PairGeometry, Reason

__all__ = ["STRONG_INLIERS", "doubtful_images"]

#: A verified pair with at least this many inliers leaves no doubt about its images.
STRONG_INLIERS = 50
#: Rejections by the verification tests, which a consensus of ``min_inliers`` or more may have
#: failed for want of detail (the loop checks come later, on every pair alike).
_TESTED = (Reason.FEW_INLIERS, Reason.REPEATED_PATTERN, Reason.IMPLAUSIBLE)


def doubtful_images(n: int, pairs: Sequence[PairGeometry], min_inliers: int, strong: int = STRONG_INLIERS
                    ) -> list[int]:
    """The images (of ``0 … n − 1``) to detect again: those the first pass leaves in doubt —
    without a verified pair of at least ``strong`` inliers, or in a pair whose consensus of at
    least ``min_inliers`` inliers the verification tests rejected — and every image they were
    matched with (``pairs``: all the pairs tried)."""
    strong_ok = [False] * n
    doubt = set()
    for p in pairs:
        if p.verified and len(p.pairs) >= strong:
            strong_ok[p.i] = strong_ok[p.j] = True
        elif not p.verified and p.code in _TESTED and len(p.pairs) >= min_inliers:
            doubt.update((p.i, p.j))
    doubt |= {k for k in range(n) if not strong_ok[k]}
    # their pairs are verified again with both images at the work resolution: a doubtful image's
    # full features against a partner's first-pass ones found a chance consensus on sea waves
    # (diamondhead-04 against -05: placed 27 px off, where one pass leaves it out)
    partners = {q for p in pairs for a, q in ((p.i, p.j), (p.j, p.i)) if a in doubt}
    return sorted(doubt | partners)

"""The detection cascade: every image detected first at a lower resolution, and again at the
work resolution only where that first pass leaves its pairs in doubt.

SIFT's cost grows with the pixels it is given (its scale space starts at twice the image's
size): at ``StitchConfig.first_megapix`` (0.3 MP) an image takes about half the time and memory
it takes at the work resolution (0.6 MP), and most pairs of a photo set are verified by a wide
margin at either.  An image is detected again at ``work_megapix`` when the first pass leaves it
in doubt (:func:`doubtful_images`): *weak* — no verified pair with :data:`STRONG_INLIERS`
inliers — or in a pair whose consensus of ``min_inliers`` or more the verification tests
rejected (a hard pair: the full detection decides it).  Where its pairs, verified again, link
it to any image, every image it was matched with (:func:`partners`) is detected again too, and
their pairs verified again: a doubtful image's pairs are decided with both images at the work
resolution.  A small set matches all its pairs, so a doubtful image that links to anything means
the whole set at the work resolution (what one pass costs, plus the first); a large set redoes
the neighbourhood; a photo of something else costs its own detection.  Photos of under about
0.47 MP are detected at the work resolution at once (:data:`MIN_SAVING`).  The rule was chosen
on the labelled verification corpus (``python -m benchmarks verification --first-megapix 0.3``,
which runs it), the Adobe ground truth and the fidelity benchmark (see docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from ..types import PairGeometry, Reason
from .features import work_scale_for

__all__ = ["STRONG_INLIERS", "MIN_SAVING", "detection_megapix", "doubtful_images", "partners", "second_pass"]

#: An image whose first-pass scale would be above this share of its work scale (under about a
#: third fewer pixels: a 640 x 480 photo, whose 0.31 MP are about the first pass's 0.3) is
#: detected at the work resolution at once: a first pass would save it nothing.
MIN_SAVING = 0.8
#: A verified pair with at least this many inliers leaves no doubt about its images.
STRONG_INLIERS = 50
#: Rejections by the verification tests, which a consensus of ``min_inliers`` or more may have
#: failed for want of detail (the loop checks come later, on every pair alike).
_TESTED = (Reason.FEW_INLIERS, Reason.REPEATED_PATTERN, Reason.IMPLAUSIBLE)


def detection_megapix(shape: tuple[int, ...], first_megapix: float, work_megapix: float) -> float:
    """The resolution an image of ``shape`` is first detected at: ``first_megapix``, or
    ``work_megapix`` where the first pass would save little (:data:`MIN_SAVING`)."""
    first, work = work_scale_for(shape, first_megapix), work_scale_for(shape, work_megapix)
    return work_megapix if first > MIN_SAVING * work else first_megapix


def _signal(p: PairGeometry, min_inliers: int) -> bool:
    """The pair was verified, or found a consensus of ``min_inliers`` that the tests rejected."""
    return p.verified or (p.code in _TESTED and len(p.pairs) >= min_inliers)


def doubtful_images(pairs: Sequence[PairGeometry], min_inliers: int, strong: int = STRONG_INLIERS) -> list[int]:
    """The images of ``pairs`` (every pair tried) the first pass leaves in doubt: those without a
    verified pair of at least ``strong`` inliers, and both images of a pair whose consensus of at
    least ``min_inliers`` inliers the verification tests rejected."""
    tried, held, doubt = set(), set(), set()
    for p in pairs:
        tried.update((p.i, p.j))
        if p.verified and len(p.pairs) >= strong:
            held.update((p.i, p.j))
        elif not p.verified and _signal(p, min_inliers):
            doubt.update((p.i, p.j))
    return sorted(doubt | (tried - held))


def partners(pairs: Sequence[PairGeometry], doubtful: set[int]) -> list[int]:
    """The images a doubtful image was matched with (``pairs``: every pair tried), not doubtful
    themselves.  Detected again with it, so that each of its pairs is decided with both images
    at the work resolution: one doubtful image's full features against a partner's first-pass
    ones found a chance consensus on sea waves (diamondhead-04 against -05, placed 27 px off,
    where one pass leaves it out); and verifying again only the pairs that still link it (its
    verified ones and rejected consensus) lost 4 of diamondhead's 57 true pairs on the labelled
    corpus."""
    return sorted({b for p in pairs for a, b in ((p.i, p.j), (p.j, p.i)) if a in doubtful and b not in doubtful})


def second_pass(pairs: Sequence[PairGeometry], min_inliers: int, redetect: Callable[[list[int]], None],
                reverify: Callable[[list[tuple[int, int]]], list[PairGeometry]], full: set[int] = frozenset(),
                strong: int = STRONG_INLIERS, everything: bool = False) -> tuple[list[PairGeometry], list[int]]:
    """The cascade's second pass over the first pass's ``pairs`` (every pair tried; the images
    ``full`` were detected at the work resolution already).  The doubtful images
    (:func:`doubtful_images`) are detected again (``redetect(images)``, which replaces their
    features) and every pair touching them verified again (``reverify(pairs) → PairGeometry``
    each, on the features as they stand).  A doubtful image that then links to any image (a
    verified pair, or a consensus of ``min_inliers`` the tests rejected) has its
    :func:`partners` detected again too, and their pairs verified again, so its pairs are
    decided with both images at the work resolution; one that links to none (a photo of
    something else) costs its own detection only.

    With ``everything``, every image of ``pairs`` is detected at the work resolution (see
    :func:`stitcher.run.pipeline.stitch`: a planar model's choice).

    Returns the pairs (in their order) and the images detected again."""
    current = {(p.i, p.j): p for p in pairs}
    done = set(full)

    def again(todo: list[int]) -> None:
        if todo:
            redetect(todo)
            done.update(todo)
            touching = [q for q in current if q[0] in todo or q[1] in todo]
            current.update(zip(touching, reverify(touching)))

    doubtful = {k for p in pairs for k in (p.i, p.j)} if everything else set(doubtful_images(pairs, min_inliers, strong))
    again(sorted(doubtful - done))
    linked = {k for p in current.values() if _signal(p, min_inliers) for k in (p.i, p.j) if k in doubtful}
    again(sorted(set(partners(pairs, linked)) - done))
    return [current[(p.i, p.j)] for p in pairs], sorted(done - set(full))

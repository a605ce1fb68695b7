"""What is known of the pairs before any matching, from how the images were taken: keyframes of one
video whose motion track says they overlap, and photos taken one after the other (consecutive
EXIF times, or consecutive numbers in their file names).  Pair verification weighs these priors
with the geometry's own evidence (:mod:`stitcher.registration.evidence`); candidate pairs of a
large set always include them."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from .evidence import PairPrior

__all__ = ["pair_priors", "TRACK_OVERLAP", "SEQUENCE_SECONDS"]

#: Keyframes of one video are a prior pair when their motion track says they overlap by this
#: share of the frame (both ways multiplied) or more.
TRACK_OVERLAP = 0.1
#: Photos taken at most this many seconds apart, one after the other, are a prior pair.
SEQUENCE_SECONDS = 60.0

_NUMBERED = re.compile(r"^(.*?)(\d+)(\D*)$")


def pair_priors(images: Sequence) -> dict[tuple[int, int], PairPrior]:
    """``{(i, j): PairPrior}`` (``i < j``, positions in ``images``) for the pairs with a prior.

    ``images`` are :class:`stitcher.io.Image` records (anything with ``name``, ``path``, ``shape``,
    ``frame``, ``track`` and ``taken``).
    """
    out: dict[tuple[int, int], PairPrior] = {}
    videos: dict[str, list[int]] = {}
    photos = []
    for k, im in enumerate(images):
        if im.frame is not None:
            videos.setdefault(str(im.path), []).append(k)
        else:
            photos.append(k)
    for ks in videos.values():
        ks = sorted(ks, key=lambda k: images[k].frame)
        for n, a in enumerate(ks):
            for b in ks[n + 1:]:
                ta, tb = images[a].track, images[b].track
                if ta is None or tb is None:
                    if b == ks[n + 1]:  # without a track, keyframes next to each other
                        out[_key(a, b)] = PairPrior("video")
                    continue
                h, w = images[a].shape[:2]
                d = np.subtract(tb, ta)
                if max(0.0, 1 - abs(d[0]) / w) * max(0.0, 1 - abs(d[1]) / h) < TRACK_OVERLAP:
                    break  # the pan has moved on: later keyframes are further still
                i, j = _key(a, b)
                out[i, j] = PairPrior("video", tuple(float(v) for v in (d if (i, j) == (a, b) else -d)))
    for a, b in _sequence(images, photos):
        out[_key(a, b)] = PairPrior("sequence")
    return out


def _key(a: int, b: int) -> tuple[int, int]:
    return (a, b) if a < b else (b, a)


def _sequence(images: Sequence, photos: list[int]) -> set[tuple[int, int]]:
    """Photos taken one after the other: neighbours in the order of their EXIF times at most
    ``SEQUENCE_SECONDS`` apart, and files of one folder whose names differ only in a number that
    differs by one (IMG_0041.JPG, IMG_0042.JPG)."""
    out = set()
    timed = sorted((images[k].taken, k) for k in photos if images[k].taken is not None)
    for (ta, a), (tb, b) in zip(timed, timed[1:]):
        if tb - ta <= SEQUENCE_SECONDS:
            out.add((a, b))
    numbered: dict[tuple, dict[int, int]] = {}
    for k in photos:
        path = images[k].path
        m = _NUMBERED.match(path.stem if path is not None else "")
        if m:
            numbered.setdefault((str(path.parent), m.group(1), m.group(3), path.suffix.lower()), {})[int(m.group(2))] = k
    for by_number in numbered.values():
        for number, k in by_number.items():
            if number + 1 in by_number:
                out.add((k, by_number[number + 1]))
    return out

"""Any input order gives the very same panorama: images are processed in an order fixed by their
pixels' digests, copies of an image are found and left out, and indices are mapped back to the
caller's at the end."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np

from ..errors import InputError
from ..io import Image
from ..registration.features import MIN_SIDE, too_small
from ..types import Alignment, Panorama

__all__ = ["digest", "canonical_order", "duplicates", "distinct", "to_caller_order"]

def digest(img: Image) -> bytes:
    """A digest of an image's pixels and shape (fixes the processing order)."""
    a = np.ascontiguousarray(img.pixels)
    h = hashlib.blake2b(digest_size=16)
    h.update(a.data)  # the buffer itself: no copy of the pixels
    h.update(str(a.shape).encode())
    return h.digest()


def canonical_order(imgs: list[Image], digests: list[bytes]) -> list[int]:
    """Caller positions sorted by the digest of each image's pixels (ties: caller order)."""
    return sorted(range(len(imgs)), key=lambda k: (digests[k], k))


def duplicates(imgs: list[Image], digests: list[bytes]) -> dict[int, int]:
    """``{copy: original}`` for images whose pixels equal those of an image earlier in the
    processing order (where, for equal pixels, the caller's first comes first)."""
    seen: dict[bytes, int] = {}
    out = {}
    for k, d in enumerate(digests):
        first = seen.setdefault(d, k)
        if first != k and np.array_equal(imgs[k].pixels, imgs[first].pixels):  # not a digest collision
            out[k] = first
    return out


def distinct(imgs: list[Image], copies: dict[int, int]) -> list[int]:
    """The images worth matching, in processing order: not a copy of another, and large enough
    to hold features (a sliver or a thumbnail among good photos is left out, not fatal)."""
    usable = [k for k in range(len(imgs)) if not too_small(imgs[k].shape)]
    distinct = [k for k in usable if k not in copies]
    if len(usable) < 2:
        small = [im for im in imgs if too_small(im.shape)]
        raise InputError(f"only {len(usable)} of the {len(imgs)} images {'is' if len(usable) == 1 else 'are'} large "
                         f"enough to stitch ({', '.join(f'{im.label} is {im.shape[1]}x{im.shape[0]}' for im in small[:3])}"
                         f"{', ...' if len(small) > 3 else ''}); an image needs at least {MIN_SIDE} pixels each way, "
                         "and a panorama at least 2 images")
    if len(distinct) < 2:
        raise InputError(f"all {len(usable)} images have the same pixels ({', '.join(imgs[k].label for k in usable)}); "
                         "need at least 2 different overlapping images")
    return distinct


def to_caller_order(pano: Panorama, order: list[int]) -> Panorama:
    """Rename processing positions to the caller's indices everywhere in a Panorama."""
    def align(a: Alignment) -> Alignment:
        return replace(a, reference=order[a.reference], members=tuple(sorted(order[m] for m in a.members)),
                       transforms={order[k]: t for k, t in a.transforms.items()},
                       pair_heldout={tuple(sorted((order[i], order[j]))): v for (i, j), v in a.pair_heldout.items()})

    pairs = []
    for p in pano.pairs:
        i, j = order[p.i], order[p.j]
        if i < j:
            pairs.append(replace(p, i=i, j=j))
        else:  # keep i < j: the map and the index columns turn round
            H = None if p.H is None else np.linalg.inv(p.H) / np.linalg.inv(p.H)[2, 2]
            pairs.append(replace(p, i=j, j=i, H=H, pairs=p.pairs[:, ::-1].copy(),
                                 local_pairs=None if p.local_pairs is None else p.local_pairs[:, ::-1].copy()))
    inverse = np.argsort(order)
    return replace(
        pano,
        alignment=align(pano.alignment),
        panoramas=tuple(align(a) for a in pano.panoramas),
        exclusions={order[k]: why for k, why in pano.exclusions.items()},
        native_scales={order[k]: s for k, s in pano.native_scales.items()},
        gains={order[k]: g for k, g in pano.gains.items()},
        fidelity={order[k]: f for k, f in pano.fidelity.items()},
        pairs=tuple(sorted(pairs, key=lambda p: (p.i, p.j))),
        names=tuple(pano.names[k] for k in inverse),
        paths=tuple(pano.paths[k] for k in inverse) if pano.paths else (),
        frames=tuple(pano.frames[k] for k in inverse) if pano.frames else (),
        notes=tuple(pano.notes[k] for k in inverse) if pano.notes else (),
        sizes=tuple(pano.sizes[k] for k in inverse) if pano.sizes else (),
        features=tuple(replace(pano.features[k], index=order[k]) for k in inverse),
    )

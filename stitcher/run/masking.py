"""Compositing masks given with the input (:mod:`stitcher.compositing.masks`): read, checked
against their images and made one grey mask per image.

Three ways to give them, one mask (a path, an array, or None) per input image in its order:

- ``keep``: white (any non-zero pixel) where the photo is to show that place;
- ``remove``: white where the photo must not show anything;
- ``masks``: one grey mask, white = keep, black = remove, grey = neutral (Hugin's and
  PTGui's include and exclude masks in one picture).

``keep`` and ``remove`` may be given together (where both mark a pixel, remove wins); ``masks``
stands alone.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..compositing.masks import combine, split
from ..errors import InputError
from ..io import Image, as_image
from ..registration.features import to_gray8
from .parallel import mask_pixels

__all__ = ["compose_masks", "mask_files", "mask_regions"]


def _grey(pixels: np.ndarray) -> np.ndarray:
    """A mask's pixels as (h, w) uint8 grey; where it has an alpha channel, transparent is neutral."""
    if pixels.ndim == 3 and pixels.shape[2] in (2, 4):
        alpha = pixels[..., -1] > 0
        grey = to_gray8(pixels[..., :-1] if pixels.shape[2] == 4 else pixels[..., 0])
        return np.where(alpha, grey, np.uint8(128))
    return to_gray8(pixels)


def _checked(items, n: int, what: str):
    if items is None:
        return None
    items = list(items)
    if len(items) != n:
        raise InputError(f"got {len(items)} {what} masks for {n} images; give one mask per image, in the images' "
                         "order (none, or None in Python, for an image without one)")
    return items


def _given(n: int, keep, remove, masks) -> tuple:
    """The three groups as lists (None where not given), checked: one mask per image, and the
    grey form not mixed with keep and remove."""
    keep, remove, masks = _checked(keep, n, "keep"), _checked(remove, n, "remove"), _checked(masks, n, "compositing")
    if masks is not None and (keep is not None or remove is not None):
        raise InputError("give compositing masks either as keep and remove masks or as one grey mask per image "
                         "(white keep, black remove), not both")
    return keep, remove, masks


def _regions(k: int, keep, remove, masks, read) -> tuple | None:
    """Image k's keep and remove regions ((h, w) bool or None each), or None without a mask;
    ``read(item, kind)`` gives a mask's grey pixels."""
    if masks is not None:
        return None if masks[k] is None else split(read(masks[k], "compositing"))
    kept = read(keep[k], "keep") if keep is not None and keep[k] is not None else None
    removed = read(remove[k], "remove") if remove is not None and remove[k] is not None else None
    if kept is None and removed is None:
        return None
    return None if kept is None else kept > 0, None if removed is None else removed > 0


def compose_masks(images: Mapping[int, Image], n: int, keep=None, remove=None, masks=None) -> dict:
    """Per image of ``images`` (by its position among the ``n`` the caller gave) its compositing
    mask ((h, w) uint8: 255 keep, 0 remove, 128 neutral), where it has one."""
    groups = _given(n, keep, remove, masks)
    out = {}
    for k, img in images.items():
        regions = _regions(k, *groups, lambda item, kind: _grey(mask_pixels(item, img, kind)))
        if regions is not None:
            out[k] = combine(*regions, img.shape)
    return out


def mask_files(*groups) -> tuple:
    """The paths among mask groups (for the outputs to protect)."""
    return tuple(Path(m) for g in groups for m in (g or []) if isinstance(m, (str, os.PathLike)))


def mask_regions(n: int, keep=None, remove=None, compose_masks=None) -> dict:
    """Per image position (of ``n``) its keep and remove regions ((h, w) bool or None each), from
    masks :func:`compose_masks` has checked already (a Hugin project's ``k`` lines are written
    from them: :func:`stitcher.io.projects.hugin_masks.mask_lines`)."""
    groups = _given(n, keep, remove, compose_masks)
    out = {}
    for k in range(n):
        regions = _regions(k, *groups, lambda item, kind, k=k: _grey(as_image(item, k).pixels))
        if regions is not None:
            out[k] = regions
    return out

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

__all__ = ["compose_masks", "mask_files", "mask_regions"]


def _read(item, img: Image, what: str) -> np.ndarray | None:
    """A mask (h, w) uint8 grey from a path or array, checked against its image; None stays None."""
    if item is None:
        return None
    try:
        pixels = as_image(item, img.index).pixels
    except InputError as exc:  # its message would name the mask as if it were the image
        name = Path(item).name if isinstance(item, (str, os.PathLike)) else "array"
        raise InputError(f"{what} mask {name} of {img.label}: {str(exc).split(': ', 1)[-1]}") from None
    if pixels.shape[:2] != img.shape:
        raise InputError(f"{what} mask of {img.label} is {pixels.shape[1]}x{pixels.shape[0]}, but the image is "
                         f"{img.shape[1]}x{img.shape[0]}; a mask must have its image's size")
    if pixels.ndim == 3 and pixels.shape[2] in (2, 4):  # an alpha channel: transparent is neutral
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


def compose_masks(images: Mapping[int, Image], n: int, keep=None, remove=None, masks=None) -> dict:
    """Per image of ``images`` (by its position among the ``n`` the caller gave) its compositing
    mask ((h, w) uint8: 255 keep, 0 remove, 128 neutral), where it has one."""
    keep, remove, masks = _checked(keep, n, "keep"), _checked(remove, n, "remove"), _checked(masks, n, "compositing")
    if masks is not None and (keep is not None or remove is not None):
        raise InputError("give compositing masks either as keep and remove masks or as one grey mask per image "
                         "(white keep, black remove), not both")
    out = {}
    for k, img in images.items():
        if masks is not None:
            grey = _read(masks[k], img, "compositing")
            if grey is not None:
                out[k] = combine(*split(grey), img.shape)
            continue
        kept = _read(keep[k], img, "keep") if keep is not None else None
        removed = _read(remove[k], img, "remove") if remove is not None else None
        if kept is not None or removed is not None:
            out[k] = combine(None if kept is None else kept > 0, None if removed is None else removed > 0, img.shape)
    return out


def mask_files(*groups) -> tuple:
    """The paths among mask groups (for the outputs to protect)."""
    return tuple(Path(m) for g in groups for m in (g or []) if isinstance(m, (str, os.PathLike)))


def mask_regions(n: int, keep=None, remove=None, compose_masks=None) -> dict:
    """Per image position (of ``n``) its keep and remove regions ((h, w) bool or None each), from
    masks :func:`compose_masks` has checked already (a Hugin project's ``k`` lines are written
    from them: :func:`stitcher.io.projects.hugin_masks.mask_lines`)."""
    keep, remove = _checked(keep, n, "keep"), _checked(remove, n, "remove")
    masks = _checked(compose_masks, n, "compositing")
    out = {}
    for k in range(n):
        def grey(items):
            return None if items is None or items[k] is None else to_gray8(as_image(items[k], k).pixels)
        if masks is not None:
            g = grey(masks)
            if g is not None:
                out[k] = split(g)
            continue
        kept, removed = grey(keep), grey(remove)
        if kept is not None or removed is not None:
            out[k] = (None if kept is None else kept > 0, None if removed is None else removed > 0)
    return out

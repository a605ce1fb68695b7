"""stitch() of bracketed shots: stacks found, fused or merged to radiance, then one panorama.

1. The inputs' EXIF (exposure, capture time, camera) proposes stacks
   (:func:`stitcher.registration.brackets.exif_groups`); each is read, confirmed and aligned by its
   images (:func:`~stitcher.registration.brackets.align_stack`), one stack at a time, so memory
   holds one stack's brackets besides the fused results.
2. The camera's response is estimated from the stacks (Debevec–Malik; linear for float inputs).
3. Each stack becomes one image on its reference shot's grid: the Mertens fusion of its brackets
   (the default, for 8- and 16-bit outputs), or its radiance (``--hdr radiance``, and for
   ``.exr``/``.hdr`` outputs); where a bracket disagrees with the reference shot (a person who
   moved), the reference decides.
4. The stacks' fused images (and the shots in no stack) are registered and composited as photos
   are: one pose per stack; a radiance panorama is composed with that geometry from the stacks'
   radiance, with a tone-mapped preview beside it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..compositing.hdr import (Response, deghost, estimate_response, fuse, ghost_masks, linear_response,
                              merge_radiance,
                              sample_stack, tone_map)
from ..config import StitchConfig
from ..io import Image, as_image, write_image
from ..io.read.image import unit_rgb
from ..io.read.readers import read_thumbnail
from ..io.write.files import RADIANCE_SUFFIXES, write_flat
from ..io.read.exif import exif_exposure
from ..registration.brackets import Stack, align_stack, exif_groups, looks_alike

__all__ = ["BracketPlan", "plan_brackets", "stack_images", "stitch_brackets"]


@dataclass(frozen=True)
class BracketPlan:
    """The stacks of a set: ``stacks`` (indices into the caller's list per stack, darkest first,
    with each stack's reference and maps), ``singles`` (shots in no stack), the camera's
    ``response`` estimated from the stacks, and a ``note`` for the report."""

    stacks: tuple[Stack, ...]
    singles: tuple[int, ...]
    response: Response
    note: str


class _Meta:
    """What grouping needs of a shot before its pixels are read: EXIF exposure, time, camera, shape."""

    def __init__(self, item) -> None:
        self.exposure, self.taken, self.camera, self.shape = exif_exposure(item)


def plan_brackets(items: list, cfg: StitchConfig) -> BracketPlan | None:
    """The stacks of ``items`` (paths), confirmed by their images; None when there are none."""
    if len(items) < 2 or not all(isinstance(it, (str, os.PathLike)) for it in items):
        return None
    metas = [_Meta(p) for p in items]
    groups = exif_groups(metas)
    if not groups:
        return None
    stacks, singles, samples, linear = [], set(range(len(items))), [], False
    per = max(20, 400 // len(groups))  # response samples per stack
    for group in groups:
        thumbs = [read_thumbnail(items[k]) for k in group]
        if all(t is not None for t in thumbs) and not looks_alike(thumbs, [metas[k].exposure.value for k in group]):
            continue  # not one view (a turn shot at changing exposures): no image decoded whole
        imgs = [as_image(items[k], k, cfg.read_options) for k in group]
        stack, _ = align_stack(imgs, list(range(len(group))))
        if stack is None:
            continue
        by_pos = dict(enumerate(imgs))
        shots, _ = _warped(by_pos, stack)
        samples.append(sample_stack(shots, per, cfg.seed))
        linear = linear or imgs[0].pixels.dtype == np.float32
        stacks.append(replace(stack, members=tuple(group[j] for j in stack.members), reference=group[stack.reference]))
        singles -= set(stacks[-1].members)
    if not stacks:
        return None
    response = linear_response() if linear else estimate_response(samples, [s.log_exposures for s in stacks])
    sizes = "/".join(map(str, sorted({len(s.members) for s in stacks})))
    spans = sorted({round(s.span_ev, 2) for s in stacks})
    span = f"{spans[0]:g} EV" if len(spans) == 1 else f"{spans[0]:g}-{spans[-1]:g} EV"
    note = f"{len(stacks)} bracketed stack{'s' if len(stacks) != 1 else ''} of {sizes} exposures ({span})"
    return BracketPlan(tuple(stacks), tuple(sorted(singles)), response, note)


def _warped(imgs: dict, stack: Stack) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """Each bracket on the reference's grid (0–1 float) and where it has pixels (None: all)."""
    ref = imgs[stack.reference]
    h, w = ref.shape
    shots, valid = [], []
    for k, H in zip(stack.members, stack.maps):
        u = unit_rgb(imgs[k].pixels)
        if np.allclose(H, np.eye(3)):
            shots.append(u)
            valid.append(None)
            continue
        shots.append(cv2.warpPerspective(u, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        inside = cv2.warpPerspective(np.ones(imgs[k].shape, np.uint8), H, (w, h), flags=cv2.INTER_NEAREST) > 0
        valid.append(cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    return shots, valid


def stack_images(items: list, plan: BracketPlan, cfg: StitchConfig, radiance: bool
                 ) -> tuple[list[Image], list[Image] | None]:
    """The images registration sees — each stack fused on its reference's grid, then the single
    shots — and, when ``radiance``, the natural log of the radiance of each in the same order (a
    single shot's through the response).  One stack's brackets are in memory at a time.

    Radiance is composed as its logarithm: a multi-band blend of linear radiance rings below zero
    beside a window 16 times brighter than the wall; in log units the bands blend ratios."""
    response = plan.response
    # radiance on a scale where mid-grey at the reference shots' median exposure is 1
    offset = float(np.median([s.log_exposures[s.members.index(s.reference)] for s in plan.stacks]))
    fused, rads = [], ([] if radiance else None)
    for stack in plan.stacks:
        imgs = {k: as_image(items[k], k, cfg.read_options) for k in stack.members}
        shots, inside = _warped(imgs, stack)
        ref_pos = stack.members.index(stack.reference)
        # where a bracket disagrees with the reference shot (a person moved), the reference decides
        ghosts = ghost_masks(shots, stack.log_exposures, response, ref_pos)
        shots = deghost(shots, stack.log_exposures, response, ref_pos, ghosts)
        ref = imgs[stack.reference]
        f = fuse(shots, inside)
        depth = 65535.0 if ref.pixels.dtype == np.uint16 else 255.0
        pixels = np.clip(np.rint(f * depth), 0, depth).astype(np.uint16 if depth > 255 else np.uint8)
        names = ", ".join(imgs[k].name for k in stack.members)
        note = f"a stack of {len(stack.members)} exposures ({names}), fused"
        fused.append(replace(ref, pixels=pixels, note=note))
        if radiance:
            times = [t - offset for t in stack.log_exposures]
            rad = merge_radiance(shots, times, response, inside)
            rads.append(replace(ref, pixels=np.log(np.maximum(rad, 1e-8)).astype(np.float32),
                                note=note.replace("fused", "merged to radiance")))
    for k in plan.singles:
        im = as_image(items[k], k, cfg.read_options)
        fused.append(im)
        if radiance:
            lt = (math.log(im.exposure.value) if im.exposure is not None and im.exposure.value else offset) - offset
            rads.append(replace(im, pixels=(response.exposure(unit_rgb(im.pixels)) - np.float32(lt)).astype(np.float32)))
    return fused, rads


def stitch_brackets(items: list, cfg: StitchConfig, *, progress, output: Path | None, protect: tuple,
                    stitch, compose):
    """The panorama of a bracketed set (see the module's docstring), or None when ``items``
    hold no stacks.  ``stitch`` and ``compose`` are :mod:`stitcher.run.pipeline`'s, called with
    ``hdr="none"`` on one image per stack."""
    plan = plan_brackets(items, cfg)
    if plan is None:
        return None
    suffix = Path(output).suffix.lower() if output is not None else ""
    mode = cfg.hdr if cfg.hdr != "auto" else ("radiance" if suffix in RADIANCE_SUFFIXES else "fused")
    fused, rads = stack_images(items, plan, cfg, mode == "radiance")
    one = replace(cfg, hdr="none")
    stacks = tuple(tuple(Path(items[k]).name for k in s.members) for s in plan.stacks)
    if mode == "fused":
        pano = stitch(fused, one, progress=progress, output=output, protect=protect)
        note = f"{plan.note}, fused"
    else:
        # the geometry from the fused stacks (a small picture of them), the radiance composed on it
        geometry = stitch(fused, replace(one, scale=min(cfg.scale, 0.25)), progress=progress, protect=protect)
        logs = compose(rads, geometry.alignment, replace(one, exposure="none"), progress=progress)
        image = np.where(logs.mask[..., None], np.exp(logs.image[..., :3]), 0).astype(np.float32)
        if logs.image.shape[2] > 3:  # an alpha channel stays as it is
            image = np.concatenate([image, logs.image[..., 3:]], axis=2)
        if output is not None:
            write_image(output, image, protect=protect)
        pano = replace(logs, image=image, output=None if output is None else str(output), pairs=geometry.pairs,
                       features=geometry.features, panoramas=geometry.panoramas,
                       exclusions={**geometry.exclusions, **logs.exclusions},
                       timings=dict(geometry.timings) | {f"{k} (radiance)": v for k, v in logs.timings.items()})
        note = f"{plan.note}, merged to radiance"
        if output is not None:  # a tone-mapped preview beside the radiance file
            preview = Path(output).with_name(Path(output).stem + "_preview.jpg")
            mapped = tone_map(image[..., :3])  # black where nothing is covered
            write_flat(preview, np.clip(np.rint(mapped * 255), 0, 255).astype(np.uint8), protect=protect)
            note += f" (a tone-mapped preview in {preview.name})"
    alignment = replace(pano.alignment, note="; ".join(x for x in (pano.alignment.note, note) if x))
    return replace(pano, alignment=alignment, panoramas=(alignment,) + tuple(pano.panoramas[1:]), stacks=stacks)

"""``stitch()``: the pipeline as one readable list of calls.

Images → features → candidate pairs → putative matches → verified pair geometry (RANSAC, ML,
guided matching) → match graph, consensus and global alignment (registration) → local warps where
parallax asks for them → projection,
canvas, exposure, seams, multi-band blending, tile by tile (compositing).  The CLI and the batch
job call :func:`stitch` (through :func:`stitch_to_files`); nothing else knows the stage order.
Where the stages run — which thread, how early — is :mod:`stitcher.run.parallel`'s business.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..compositing.budget import budget
from ..compositing.flatfield import flatten
from ..compositing.plan import plan
from ..compositing.render import Settings, compose_panorama
from ..config import StitchConfig
from ..errors import InputError, RegistrationError
from ..fidelity import PanoramaIndex, placed_fidelity
from ..io import Image, SourceCache, as_image, checked_output, write_image
from ..io.read.stacks import pixel_size_of
from ..io.read.video import FrameRef, expand_videos, frame_entry, with_pixels
from ..registration.align import CameraPriors, register
from ..registration.exclusions import exclusions, no_pair_message
from ..registration.graph import components
from ..registration.matching import all_pairs, candidate_pairs
from ..registration.planar import PLANAR_MODELS
from ..registration.priors import pair_priors
from ..registration.stage import correlate_neighbours, neighbours, place_on_stage, stage_error, stage_positions
from ..registration.warps import local_warps
from ..types import Alignment, Exclusion, Panorama, Reason
from ..io.sinks.output import write_stack
from .channels import ChannelPlan, channel_plan, stack_planes
from .masking import compose_masks as read_compose_masks
from .ordering import canonical_order, distinct, duplicates, to_caller_order
from .parallel import (
    Progress,
    detect_and_match,
    detect_doubtful,
    detection_pool,
    match_pairs,
    noop,
    ordered,
    pool_threads_only,
    read_all,
    return_freed_memory,
)
from .videos import bridge_video_gaps

__all__ = ["stitch", "compose"]


def stitch(
    images: Sequence[object],
    config: StitchConfig | None = None,
    *,
    masks: Sequence[object | None] | None = None,
    progress: Progress | None = None,
    output: str | os.PathLike | None = None,
    protect: Sequence[object] = (),
    client: object | None = None,
    positions: Mapping[str, tuple[float, float]] | None = None,
    keep: Sequence[object | None] | None = None,
    remove: Sequence[object | None] | None = None,
    compose_masks: Sequence[object | None] | None = None,
) -> Panorama:
    """Stitch overlapping photos into a panorama: cameras or homographies found from the images,
    then composited on the plane, a cylinder, the sphere or a stereographic plane.

    Parameters
    ----------
    images : sequence of paths or ndarrays
        At least two images; order does not matter.
    config : StitchConfig, optional
    masks : sequence of (path, ndarray or None), optional
        Per-image feature masks (non-zero where features may be detected), same size as the image.
    progress : callable(stage, done, total), optional
        Called as work advances (the CLI draws a progress bar with it).
    output : path, optional
        A file to write the panorama to (atomically: it appears complete or not at all).  A TIFF
        (``.tif``/``.tiff``) is written as it is rendered, tile by tile (compressed; BigTIFF past
        4 GB), so memory stays within ``config.memory_limit`` whatever the panorama's size;
        ``Panorama.image`` and ``mask`` are then None (``preview`` holds a small copy).  Other
        formats are written from memory, and a panorama too large for the format is refused
        before compositing.
    protect : paths, optional
        Files that ``output`` must not be (the inputs are always protected).
    positions : mapping of file name to (x, y), optional
        Stage positions of tiles (top-left corners in pixels; e.g.
        :func:`stitcher.io.projects.positions.read_positions` of a Fiji TileConfiguration or a
        CSV), matched to the images by file name: only neighbours are registered (features, or
        phase correlation), a tile that matches nothing keeps its position, and
        ``model="auto"`` means ``translation`` (:mod:`stitcher.registration.stage`).
    keep, remove : sequence of (path, ndarray or None), optional
        Per image, where it is to show the place (``keep``: it wins the seam) or must not
        (``remove``: another photo shows the place, or there is a hole): white marks the region.
    compose_masks : sequence of (path, ndarray or None), optional
        Both in one grey mask per image instead: white keep, black remove, grey neutral
        (:mod:`stitcher.compositing.masks`).
    client : distributed.Client, optional
        A Dask cluster to work on (:mod:`stitcher.run.cluster`): every image's features, the
        candidate pairs' verification (a set large enough to choose its pairs) and the
        panorama's strips are made by its workers, which read the images from their paths (so
        those must be on storage every worker sees; images given as arrays are sent to it).  The
        same features, geometry and pixels as without it.

    Returns
    -------
    Panorama
        The mosaic, its coverage mask, the geometry of every image, which images were excluded and
        why, and timings.

    Raises
    ------
    InputError
        Unreadable input, fewer than two usable images, masks that do not fit, an output that is
        one of the inputs or cannot be written (:class:`~stitcher.errors.OutputError`).
    MemoryLimitError
        The panorama would not fit in ``config.memory_limit`` (before compositing).
    RegistrationError
        No pair of images could be verified.
    CanvasTooLargeError
        The panorama would exceed ``config.max_canvas_megapix`` or cross the plane's horizon.
    """
    cfg = config or StitchConfig()
    if positions is not None and cfg.model == "auto":
        cfg = replace(cfg, model="translation")
    progress = progress or noop
    output, protect = checked_output(output, tuple(protect) + tuple(p for p in images if isinstance(p, (str, os.PathLike))),
                                     cfg.alpha)
    composing = not (keep is None and remove is None and compose_masks is None)
    if composing and client is not None:
        raise InputError("compositing masks (keep, remove) cannot be used with a cluster yet; stitch on this machine")
    given = "stage positions" if positions is not None else "feature masks" if masks is not None else \
        "a cluster" if client is not None else "compositing masks" if composing else None  # no stacks with these (yet)
    if given is not None and cfg.hdr in ("fused", "radiance"):
        raise InputError(f"bracketed stacks (hdr={cfg.hdr}) cannot be stitched with {given} yet; stitch without "
                         f"them, or with hdr none to treat every shot as a photo")
    if given is None and cfg.hdr != "none":
        from .brackets import stitch_brackets  # bracketed stacks: fused or merged, then one panorama

        bracketed = stitch_brackets(list(images), cfg, progress=progress, output=output, protect=protect,
                                    stitch=stitch, compose=compose)
        if bracketed is not None:
            return bracketed
    plan = channel_plan(list(images), cfg.register_channel, cfg.pixel_size, output)
    if plan is not None:  # registered on one channel, composed on all (a stack's) or in colour (photos')
        if composing:
            raise InputError("compositing masks (keep, remove) cannot be used with multi-channel images yet")
        return _stitch_channels(plan, list(images), replace(cfg, pixel_size=plan.pixel_size), masks, progress,
                                output, protect, client, positions)
    if cfg.pixel_size is None and images and (size := pixel_size_of(images[0])):
        cfg = replace(cfg, pixel_size=size)
    timings: dict[str, float] = {}
    clock = time.perf_counter()
    # a video stands for its keyframes, chosen in one streamed pass
    images, videos = expand_videos(images, cfg.frame_overlap, cfg.frame_step, cfg.max_frames)
    if videos:
        if masks is not None or composing:
            raise InputError("masks cannot be given with a video input; stitch the video without them")
        timings["frames"] = round(time.perf_counter() - clock, 4)
        clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(now - clock, 4)
        clock = now

    # the decoded images may take half the memory limit; the rest are memory-mapped from a cache
    with ThreadPoolExecutor(max_workers=cfg.workers) as pool, SourceCache(cfg.memory_bytes // 2) as cache:
        with pool_threads_only(cfg.workers), detection_pool() as detector:
            # each image is read, hashed and its detection queued as soon as it is read
            detect_on = None
            if client is not None:  # features detected on the cluster's workers
                from .cluster import cluster_detector

                detect_on = cluster_detector(client, cfg, lambda im: _worker_source(im, im))
            given, given_masks, digests, detecting, read_end = read_all(images, masks, cfg, pool, progress, cache,
                                                                        detector, detect_on)
            # processing in an order fixed by the pixels: any input order gives the same panorama
            order = canonical_order(given, digests)
            imgs = [replace(given[p], index=k, input_index=p) for k, p in enumerate(order)]
            by_input = read_compose_masks(dict(enumerate(given)), len(given), keep, remove, compose_masks)
            shown = {k: by_input[p] for k, p in enumerate(order) if p in by_input}
            copies = duplicates(imgs, [digests[p] for p in order])
            matched = distinct(imgs, copies)  # neither copies nor slivers are matched
            priors = pair_priors(imgs)  # how the images were taken: video keyframes, photo sequences
            # a small set matches all its pairs, each as soon as both images' features are ready;
            # a grid of tiles its neighbours
            stage = stage_positions(imgs, cfg, positions)
            early = all_pairs(matched, cfg.candidate_pairs)
            if stage is not None:
                keep = set(matched)
                early = [(i, j) for i, j in neighbours(stage, {k: im.shape for k, im in enumerate(imgs)}, 0.0)
                         if i in keep and j in keep]
            # a grid's neighbours on a cluster are verified by its workers, as a large set's pairs are
            remote = stage is not None and client is not None
            feats, pairs, features_end = detect_and_match([detecting[p] for p in order], imgs,
                                                          [] if remote else early or [], cfg, pool, progress, priors)
        return_freed_memory()  # the detections' scale spaces, before matching and compositing
        timings["read"] = round(read_end - clock, 4)  # until the last image was read
        timings["features"] = round(features_end - read_end, 4)  # until the last detection ended
        clock = features_end
        if early is None or remote:  # a larger set chooses its pairs from all the features
            cands = early if remote else _candidates(feats, matched, cfg, priors)  # one big product: all BLAS threads
            if client is not None:  # verified on the cluster's workers
                from .cluster import match_pairs_on

                pairs = match_pairs_on(client, feats, imgs, cands, cfg, progress, priors)
            else:
                with pool_threads_only(cfg.workers):
                    pairs = match_pairs(feats, imgs, cands, cfg, pool, progress, priors)
        # the cascade: images the first detection leaves in doubt detected again at the work resolution
        second = time.perf_counter()
        masks_in_order = [given_masks[p] for p in order]
        feats, pairs, redetected = detect_doubtful(feats, imgs, masks_in_order, pairs, cfg, pool, progress, priors)
        if redetected:
            timings["features"] = round(timings["features"] + time.perf_counter() - second, 4)
            clock += time.perf_counter() - second  # the pairs verified again count as features too
        if videos:  # a video is a sequence: where neighbouring keyframes do not match, frames between them
            imgs, feats, pairs, videos = bridge_video_gaps(imgs, feats, pairs, videos, cfg, pool, cache, progress)
            order = order + list(range(len(order), len(imgs)))  # added frames keep their processing positions
        flat_note = ""
        if (cfg.flatfield or "none") != "none":
            imgs, flat_note = flatten(imgs, cfg.flatfield)
        if stage is not None:  # neighbours that features left unverified: phase correlation
            feats, pairs, _ = correlate_neighbours(imgs, feats, pairs, stage, stage_error(imgs, cfg, stage))
        lap("matching")  # the pairs matched while features were detected count as "features"

        shapes = {k: im.shape for k, im in enumerate(imgs)}
        groups = [g for g in components(len(imgs), pairs) if len(g) > 1]
        if not groups:
            raise RegistrationError(no_pair_message(imgs, feats, pairs, cfg))
        by_index = dict(enumerate(feats))
        tried = pairs
        alignments, pairs = register(groups, pairs, by_index, shapes, cfg, _camera_priors(imgs, cfg))
        if cfg.cascade and cfg.model == "auto" and stage is None and not videos and \
                any(a.model in PLANAR_MODELS for a in alignments):
            # auto's planar rule was chosen on features at the work resolution (benchmarks models):
            # fits on coarser keypoints move toward a planar map (budapest: affine at 0.3 MP,
            # homography at 0.6), so a planar choice is made again there
            feats, tried, again = detect_doubtful(feats, imgs, masks_in_order, tried, cfg, pool, progress, priors,
                                                  everything=True)
            regrouped = [g for g in components(len(imgs), tried) if len(g) > 1]
            if again and regrouped:
                by_index = dict(enumerate(feats))
                alignments, pairs = register(regrouped, tried, by_index, shapes, cfg, _camera_priors(imgs, cfg))
        if stage is not None:  # a tile no pair reaches: at its stage position
            alignments = place_on_stage(alignments, stage, imgs)
        if flat_note:
            alignments[0] = replace(alignments[0], note="; ".join(x for x in (alignments[0].note, flat_note) if x))
        excluded = exclusions(imgs, feats, pairs, alignments[0], alignments, cfg)
        for k, first in copies.items():
            excluded[k] = Exclusion(Reason.COPY, f"{imgs[k].label} is a copy of {imgs[first].label} (the same pixels)")
        lap("alignment")
        # parallax: local warps on top of the global transforms, where the held-out error asks for them
        alignments = [local_warps(a, pairs, by_index, shapes, cfg) for a in alignments]
        lap("warps")

        with pool_threads_only(cfg.workers):
            view = _compose(imgs, alignments[0], cfg, excluded, pool, progress, output, protect, client=client,
                            masks=shown,
                            sources=None if client is None else {k: _worker_source(im, im) for k, im in enumerate(imgs)})
        lap("blending")
        timings["overview"] = round(view.overview_seconds, 4)  # gains, seams and crop: its own line
        timings["blending"] = round(timings["blending"] - view.overview_seconds, 4)
        if view.fidelity:  # measured after the blend (stitcher.fidelity): its own line
            timings["fidelity"] = round(view.fidelity_seconds, 4)
            timings["blending"] = round(timings["blending"] - view.fidelity_seconds, 4)

    pano = _panorama(view, cfg, tuple(im.name for im in imgs), tuple(None if im.path is None else str(im.path)
                                                                      for im in imgs),
                     panoramas=tuple(alignments), exclusions=excluded, pairs=tuple(pairs), features=tuple(feats),
                     timings=timings, videos=videos, frames=tuple(map(frame_entry, imgs)) if videos else (),
                     notes=_notes(imgs), sizes=tuple((im.shape[1], im.shape[0]) for im in imgs))
    return to_caller_order(pano, order)


def compose(
    images: Sequence[object],
    alignment: Alignment,
    config: StitchConfig | None = None,
    *,
    progress: Progress | None = None,
    output: str | os.PathLike | None = None,
    protect: Sequence[object] = (),
    tuning: Mapping[str, object] | None = None,
    layout: tuple | None = None,
    client: object | None = None,
    keep: Sequence[object | None] | None = None,
    remove: Sequence[object | None] | None = None,
    compose_masks: Sequence[object | None] | None = None,
) -> Panorama:
    """Render a panorama from geometry found before, without features or matching.

    Parameters
    ----------
    images : sequence of paths or ndarrays
        The images the alignment's indices refer to (e.g. the same list given to
        :func:`stitch`); only its members are read.
    alignment : Alignment
        E.g. one of ``stitch(...).panoramas``: every connected set of images that
        :func:`stitch` found renders this way; or the first of
        :func:`~stitcher.report.from_report`'s results.
    config : StitchConfig, optional
        Rendering settings: projection, scale, exposure, seams, blend, crop, canvas and memory
        limits, alpha, threads.
    output : path, optional
        A file to write the panorama to (a TIFF as it is rendered; see :func:`stitch`).
    protect : paths, optional
        Files that ``output`` must not be.
    tuning : mapping, optional
        The compositor's own sizes, for experiments and tests: fields of
        :class:`~stitcher.compositing.render.Settings` (``tile``, ``strip_pixels``,
        ``seam_pixels``, ``prefilter``, ``bands``) to use instead of their defaults.
    layout : (Projection, Canvas), optional
        The projection and canvas to render on, instead of those planned from the alignment and
        ``config`` (a Hugin project's panorama: :func:`stitcher.io.projects.hugin_import.layout_from_project`).
    client : distributed.Client, optional
        A Dask cluster to composite on (see :func:`stitch`).
    keep, remove, compose_masks : sequences of (path, ndarray or None), optional
        Compositing masks, one per image of ``images`` (see :func:`stitch`).

    Returns
    -------
    Panorama
        With no pairs or features; ``exclusions`` holds the members the projection could not hold.
    """
    cfg = config or StitchConfig()
    items = list(images)
    sources = tuple(getattr(p, "path", p) for p in items)  # a video's frame, a project's image: its file
    output, protect = checked_output(output, tuple(protect) + tuple(p for p in sources if isinstance(p, (str, os.PathLike))),
                                     cfg.alpha)
    composing = not (keep is None and remove is None and compose_masks is None)
    if composing and client is not None:
        raise InputError("compositing masks (keep, remove) cannot be used with a cluster yet; compose on this machine")
    plan = channel_plan(items, None, cfg.pixel_size, output)
    if plan is not None and composing:
        raise InputError("compositing masks (keep, remove) cannot be used with multi-channel images yet")
    if plan is not None:  # multi-channel tiles: every channel composed with the geometry, stacked
        views = [compose(channel, alignment, cfg, progress=progress, tuning=tuning, layout=layout, client=client)
                 for channel in plan.compose]
        stack = stack_planes([v.image for v in views])
        if output is not None:
            write_stack(output, stack, plan.info.names, protect=tuple(protect),
                        pixel_size=None if plan.pixel_size is None else plan.pixel_size / cfg.scale)
        return replace(views[0], image=stack, output=None if output is None else str(output))
    bad = [k for k in alignment.members if not 0 <= k < len(items)]
    if bad:
        raise InputError(f"the alignment refers to image {bad[0]}, but {len(items)} images were given")
    if layout is None and cfg.projection not in ("auto", "plane") and alignment.model != "rotation":
        raise InputError(f"a {cfg.projection} panorama needs cameras, but this one was aligned by homographies; "
                         "stitch it again with the rotation model (--model rotation)")
    t0 = time.perf_counter()
    items = with_pixels(items, alignment.members)  # a video's keyframes, decoded in one pass
    excluded: dict[int, Exclusion] = {}
    with SourceCache(cfg.memory_bytes // 2) as cache:
        imgs = {k: cache.keep(as_image(items[k], k, cfg.read_options)) for k in alignment.members}
        if (cfg.flatfield or "none") != "none":  # as stitch() divided it out
            imgs = dict(zip(imgs, flatten(list(imgs.values()), cfg.flatfield)[0]))
        shown = read_compose_masks(imgs, len(items), keep, remove, compose_masks)
        with ThreadPoolExecutor(max_workers=cfg.workers) as pool, pool_threads_only(cfg.workers):
            view = _compose(imgs, alignment, cfg, excluded, pool, progress or noop, output, protect, tuning, layout,
                            client=client,
                            sources=None if client is None else {k: _worker_source(items[k], imgs[k]) for k in imgs},
                            masks=shown)
    names = tuple(imgs[k].name if k in imgs else f"image {k}" for k in range(len(items)))
    paths = tuple(str(p) if isinstance(p, (str, os.PathLike)) else None for p in sources)
    return _panorama(view, cfg, names, paths, panoramas=(alignment,), exclusions=excluded, pairs=(),
                     timings={"overview": round(view.overview_seconds, 4),
                              "blending": round(time.perf_counter() - t0 - view.overview_seconds, 4)},
                     frames=tuple(map(frame_entry, items)) if any(isinstance(it, FrameRef) for it in items) else (),
                     notes=_notes([imgs.get(k) for k in range(len(items))]),
                     sizes=tuple((imgs[k].shape[1], imgs[k].shape[0]) if k in imgs else None for k in range(len(items))))


# --------------------------------------------------------------------------------------------
# Helpers of stitch() and compose()


def _stitch_channels(plan: ChannelPlan, images: list, cfg: StitchConfig, masks, progress: Progress, output, protect,
                     client, positions) -> Panorama:
    """stitch() of :mod:`.channels`' plan: registration (and its channel's panorama) on
    ``plan.register``, then every other channel composed with the geometry found, stacked."""
    one = replace(cfg, register_channel=None)
    pano = stitch(plan.register, one, masks=masks, progress=progress, protect=protect, client=client,
                  positions=positions)
    note = "; ".join(x for x in (pano.alignment.note, plan.note) if x)
    alignment = replace(pano.alignment, note=note)
    if plan.info is None:  # photos: the colour panorama of the geometry found on one channel
        full = compose(images, alignment, one, progress=progress, output=output, protect=protect, client=client)
        return replace(full, alignment=alignment, panoramas=(alignment,) + tuple(pano.panoramas[1:]), pairs=pano.pairs,
                       features=pano.features, exclusions={**pano.exclusions, **full.exclusions},
                       timings=dict(pano.timings) | {f"{k} (colour)": v for k, v in full.timings.items()})
    planes = [pano.image if c == plan.channel else compose(sources, alignment, one, progress=progress,
                                                           client=client).image
              for c, sources in enumerate(plan.compose)]
    stack = stack_planes(planes)
    if output is not None:
        write_stack(output, stack, plan.info.names, protect=tuple(protect),
                    pixel_size=None if cfg.pixel_size is None else cfg.pixel_size / cfg.scale)
    return replace(pano, image=stack, alignment=alignment, panoramas=(alignment,) + tuple(pano.panoramas[1:]),
                   output=None if output is None else str(output))
# --------------------------------------------------------------------------------------------
def _notes(imgs) -> tuple:
    """What the readers said of each image (None for none; empty when none said anything)."""
    notes = tuple(None if im is None else im.note for im in imgs)
    return notes if any(notes) else ()


def _camera_priors(imgs: list[Image], cfg: StitchConfig) -> CameraPriors:
    """What EXIF and the settings say of the cameras: focal lengths, one camera for all, the lens."""
    focals = {k: im.focal for k, im in enumerate(imgs) if im.focal}
    ids = {im.camera for im in imgs}
    shared = len(focals) == len(imgs) and len(ids) == 1 and None not in ids
    return CameraPriors(focals, shared, cfg.lens, cfg.estimate_distortion)



def _candidates(feats, matched: list[int], cfg: StitchConfig, priors: dict) -> list[tuple[int, int]]:
    """Candidate pairs among the images worth matching (copies and slivers are left out): those
    the features choose, and every pair with a prior (a video's overlapping keyframes, photos
    taken one after the other)."""
    pairs = [(matched[a], matched[b]) for a, b in candidate_pairs([feats[k] for k in matched], cfg.candidate_pairs,
                                                                  cfg.seed)]
    keep = set(matched)
    return sorted(set(pairs) | {q for q in priors if q[0] in keep and q[1] in keep})


@dataclass(frozen=True)
class _View:
    """A rendered panorama: its pixels and how they relate to the images."""

    image: np.ndarray
    mask: np.ndarray
    alignment: Alignment  # the images rendered
    projection: object
    canvas: object
    native_scales: dict
    crop: tuple | None = None
    gains: dict | None = None
    vignetting: tuple | None = None
    shape: tuple = ()
    preview: np.ndarray | None = None
    output: str | None = None
    crop_note: str = ""
    fidelity: dict | None = None
    fidelity_seconds: float = 0.0
    overview_seconds: float = 0.0


def _panorama(view: _View, cfg: StitchConfig, names: tuple, paths: tuple, **parts) -> Panorama:
    """The :class:`Panorama` of a rendered view, the images' names and paths, and the stages'
    other results (``parts``)."""
    return Panorama(
        image=view.image, mask=view.mask, alignment=view.alignment, names=names, paths=paths,
        offset=np.array(view.canvas.offset), scale=view.canvas.scale, native_scales=view.native_scales,
        projection=view.projection, wrap=view.canvas.wrap, crop=view.crop, gains=view.gains or {},
        vignetting=view.vignetting, shape=view.shape, preview=view.preview, output=view.output, config=cfg,
        crop_note=view.crop_note, fidelity=view.fidelity or {}, **parts)


def _worker_source(item, image: Image):
    """What a cluster's worker reads for an image: its file, or a source that reads itself (a
    Hugin project's image), or else (an array, a video's frame) its pixels."""
    if isinstance(item, (str, os.PathLike)) and image.frame is None:
        return str(item)
    if callable(getattr(item, "read", None)) and not isinstance(item, np.ndarray):
        return item
    if isinstance(item, Image) and item.path is not None and item.frame is None:
        return str(item.path)
    return image.pixels


def _compose(imgs, alignment: Alignment, cfg: StitchConfig, excluded: dict[int, Exclusion],
             pool: ThreadPoolExecutor, progress: Progress, output: Path | None = None,
             protect: Sequence[Path] = (), tuning: Mapping[str, object] | None = None,
             layout: tuple | None = None, *, client=None, sources: Mapping | None = None,
             masks: Mapping[int, np.ndarray] | None = None) -> _View:
    """Choose the projection, leave out what it cannot hold, plan the canvas (or take
    ``layout``'s), render (into memory, or into ``output`` as it is rendered when that is a TIFF;
    on ``client``'s workers, which read ``sources``, when a cluster is given); ``masks``: the
    images' compositing masks (:mod:`stitcher.compositing.masks`)."""
    shapes = {k: imgs[k].shape for k in alignment.members}
    labels = {k: imgs[k].label for k in alignment.members}
    rendered, projection, canvas, native = plan(alignment, shapes, labels, cfg, excluded, layout)
    pixels = {k: imgs[k].pixels for k in rendered.members}
    tile, sink_factory = budget(pixels, canvas, cfg, output, protect, projection.name)

    def run(tile, tiles):  # the tiles of a row cover disjoint pixels: threads cannot collide
        ordered(pool, [(lambda t=t: tile(*t)) for t in tiles], "blending", progress)

    crop = cfg.crop if cfg.crop is not None else not canvas.wrap
    tuned = dict(tuning or {})
    unknown = sorted(set(tuned) - {"tile", "strip_pixels", "seam_pixels", "prefilter", "bands"})
    if unknown:
        raise InputError(f"unknown compositing tuning {', '.join(unknown)}")
    settings = Settings(exposure=cfg.exposure, seams=cfg.seams, blend=cfg.blend, crop=crop, alpha=cfg.alpha,
                        remove_moving=cfg.remove_moving,
                        **({"tile": tile} | tuned))
    farm = None
    if client is not None:
        from .cluster import strip_farm

        farm = strip_farm(client, {k: sources[k] for k in rendered.members}, cfg.read_options,
                          lambda done, total: progress("blending", done, total))
    c = compose_panorama(pixels, rendered.transforms, projection, canvas, settings, native,
                         sink_factory=sink_factory, run=run, farm=farm,
                         masks={k: m for k, m in (masks or {}).items() if k in pixels})
    if output is not None and c.image is not None:
        write_image(output, c.image, protect=tuple(protect), xmp=_sphere_xmp(projection, canvas, c),
                    pixel_size=None if cfg.pixel_size is None else cfg.pixel_size / cfg.scale)
    gains = None if c.gains is None else {k: [float(v) for v in g] for k, g in c.gains.channel.items()}
    t0 = time.perf_counter()
    shown = None if c.image is None else _fidelity(pixels, rendered, projection, canvas, c, pool)
    return _View(c.image, c.mask, rendered, projection, canvas, native, c.crop, gains,
                 None if c.gains is None else c.gains.vignetting, c.shape, c.preview,
                 None if output is None else str(output), c.crop_note, shown, time.perf_counter() - t0,
                 c.overview_seconds)


def _sphere_xmp(projection, canvas, c) -> bytes | None:
    """The photo-sphere XMP of a spherical panorama (where its image sits in the full sphere), or None."""
    from ..io.read.xmp import canvas_sphere, gpano_xmp

    origin = (c.crop[0], c.crop[1]) if c.crop is not None else (0, 0)
    sphere = canvas_sphere(projection.name, canvas, origin, (c.image.shape[1], c.image.shape[0]))
    return None if sphere is None else gpano_xmp(sphere)


def _fidelity(pixels: Mapping[int, np.ndarray], rendered: Alignment, projection, canvas, c,
              pool: ThreadPoolExecutor) -> dict:
    """Each rendered image's fidelity in the composite (:func:`stitcher.fidelity.placed_fidelity`),
    the image's place in it given by the transforms it was rendered with; the images on the
    pool's threads (OpenCV's remaps and blurs release the GIL)."""
    index = PanoramaIndex(c.image, c.mask)
    origin = np.array(c.region[:2], np.float64)
    offset = np.asarray(canvas.offset, np.float64)

    def placed(t):
        return lambda p: (projection.image_points(t, p) - offset) * canvas.scale - origin

    wrap = canvas.width if canvas.wrap and c.crop is None else None
    members = sorted(rendered.members)
    scores = pool.map(lambda k: placed_fidelity(pixels[k], placed(rendered.transforms[k]), index, wrap), members)
    return dict(zip(members, scores))


# --------------------------------------------------------------------------------------------
# Files: every panorama of a set written, with its report

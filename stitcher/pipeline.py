"""``stitch()``: the pipeline as one readable list of calls, and the JSON report.

Images → features → candidate pairs → putative matches → verified pair geometry (RANSAC, ML,
guided matching) → match graph components → global alignment → canvas → feather blending.
The CLI and the batch job call :func:`stitch`; nothing else knows the stage order.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, as_completed, wait
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import ThreadpoolController

from .compositing.render import Settings, compose_panorama, output_format
from .config import StitchConfig
from .geometry.projections import canvas_scale, choose_projection, native_scales
from .errors import CanvasTooLargeError, InputError, MemoryLimitError, RegistrationError
from .registration.features import MIN_SIDE, detect, to_gray8
from .registration.graph import components
from .io import Image, SourceCache, as_image
from .registration.matching import all_pairs, candidate_pairs, putative
from .registration.pairs import pair_geometry
from .registration.align import CameraPriors, register
from .types import Alignment, Exclusion, Features, Panorama, PairGeometry, Reason
from .compositing.warping import plan_canvas

__all__ = ["stitch", "compose", "report", "stitch_to_files", "check_output", "Written"]

Progress = Callable[[str, int, int], None]


def _noop(stage: str, done: int, total: int) -> None:
    pass


def stitch(
    images: Sequence[object],
    config: StitchConfig | None = None,
    *,
    masks: Sequence[object | None] | None = None,
    progress: Progress | None = None,
    output: str | os.PathLike | None = None,
    protect: Sequence[object] = (),
) -> Panorama:
    """Stitch overlapping photos into a panorama: cameras or homographies found from the images,
    then composited on the plane, a cylinder or the sphere.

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

    Returns
    -------
    Panorama
        The mosaic, its coverage mask, the geometry of every image, which images were excluded and
        why, and timings.

    Raises
    ------
    InputError
        Unreadable input, fewer than two images, masks that do not fit, an output that is not a
        TIFF or is one of the inputs.
    MemoryLimitError
        The panorama would not fit in ``config.memory_limit`` (before compositing).
    RegistrationError
        No pair of images could be verified.
    CanvasTooLargeError
        The panorama would exceed ``config.max_canvas_megapix`` or cross the plane's horizon.
    """
    cfg = config or StitchConfig()
    report_progress = progress or _noop
    output, protect = _output(output, tuple(protect) + tuple(p for p in images if isinstance(p, (str, os.PathLike))),
                              cfg.alpha)
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[stage] = round(now - clock, 4)
        clock = now

    workers = cfg.workers
    # the decoded images may take half the memory limit; the rest are memory-mapped from a cache
    with ThreadPoolExecutor(max_workers=workers) as pool, SourceCache(cfg.memory_bytes // 2) as cache:
        # Decoding, hashing, OpenCV and NumPy release the GIL in their heavy parts, so threads
        # use every core; each task is independent and seeded, so the result does not depend on
        # the scheduling.
        with _pool_threads_only(workers):
            # One task per image reads it, checks its mask and hashes its pixels; its detection
            # is queued as soon as it is read, behind the remaining reads.
            given, digests, detecting, read_end = _read_all(images, masks, cfg, pool, report_progress, cache)
            # Work in an order fixed by content, not by the caller's list, so that any input
            # order gives the very same panorama; indices are mapped back to the caller's at
            # the end.  The digests are known once everything is read, long before the last
            # detection ends.
            order = _canonical_order(given, digests)
            imgs = [replace(given[p], index=k, input_index=p) for k, p in enumerate(order)]
            # The same picture given twice adds nothing and would pair with itself perfectly;
            # it is left out (and named), and only distinct images are matched.
            copies = _duplicates(imgs, [digests[p] for p in order])
            distinct = _distinct(imgs, copies)
            # A small set matches all pairs, known now: each is matched as soon as both its
            # images' features are ready, so matching fills the cores that the last
            # detections leave idle.  A larger set chooses its pairs from all the features.
            early = all_pairs(distinct, cfg.candidate_pairs)
            feats, pairs, features_end = _detect_and_match([detecting[p] for p in order], imgs, early or [],
                                                           cfg, pool, report_progress)
        timings["read"] = round(read_end - clock, 4)  # until the last image was read
        timings["features"] = round(features_end - read_end, 4)  # until the last detection ended
        clock = features_end
        if early is None:
            cands = _candidates(feats, distinct, cfg)  # one big product: all BLAS threads
            with _pool_threads_only(workers):
                pairs = _match_pairs(feats, imgs, cands, cfg, pool, report_progress)
        lap("matching")  # the pairs matched while features were detected count as "features"

        shapes = {k: im.shape for k, im in enumerate(imgs)}
        by_index = dict(enumerate(feats))
        groups = [g for g in components(len(imgs), pairs) if len(g) > 1]
        if not groups:
            raise RegistrationError(_no_pair_message(imgs, feats, pairs, cfg))
        alignments, pairs = register(groups, pairs, by_index, shapes, cfg, _camera_priors(imgs, cfg))
        main = alignments[0]
        excluded = _exclusions(imgs, feats, pairs, main, alignments, cfg)
        for k, first in copies.items():
            excluded[k] = Exclusion(Reason.COPY, f"{imgs[k].label} is a copy of {imgs[first].label} (the same pixels)")
        lap("alignment")

        with _pool_threads_only(workers):
            view = _compose(imgs, main, cfg, excluded, pool, report_progress, output, protect)
        lap("blending")

    return _to_caller_order(Panorama(
        image=view.image,
        mask=view.mask,
        alignment=view.alignment,
        panoramas=tuple(alignments),
        exclusions=excluded,
        pairs=tuple(pairs),
        names=tuple(im.name for im in imgs),
        offset=np.array(view.canvas.offset),
        timings=timings,
        features=tuple(feats),
        scale=view.canvas.scale,
        native_scales=view.native_scales,
        projection=view.projection,
        wrap=view.canvas.wrap,
        crop=view.crop,
        gains=view.gains or {},
        vignetting=view.vignetting,
        shape=view.shape,
        preview=view.preview,
        output=view.output,
        config=cfg,
    ), order)


def compose(
    images: Sequence[object],
    alignment: Alignment,
    config: StitchConfig | None = None,
    *,
    progress: Progress | None = None,
    output: str | os.PathLike | None = None,
    protect: Sequence[object] = (),
) -> Panorama:
    """Render a panorama from geometry found before, without features or matching.

    Parameters
    ----------
    images : sequence of paths or ndarrays
        The images the alignment's indices refer to (e.g. the same list given to
        :func:`stitch`); only its members are read.
    alignment : Alignment
        E.g. one of ``stitch(...).panoramas``: every connected set of images that
        :func:`stitch` found renders this way.
    config : StitchConfig, optional
        Rendering settings: projection, scale, exposure, seams, blend, crop, canvas and memory
        limits, alpha, threads.
    output : path, optional
        A file to write the panorama to (a TIFF as it is rendered; see :func:`stitch`).
    protect : paths, optional
        Files that ``output`` must not be.

    Returns
    -------
    Panorama
        With no pairs or features; ``exclusions`` holds the members the projection could not hold.
    """
    cfg = config or StitchConfig()
    report_progress = progress or _noop
    items = list(images)
    output, protect = _output(output, tuple(protect) + tuple(p for p in items if isinstance(p, (str, os.PathLike))),
                              cfg.alpha)
    bad = [k for k in alignment.members if not 0 <= k < len(items)]
    if bad:
        raise InputError(f"the alignment refers to image {bad[0]}, but {len(items)} images were given")
    if cfg.projection not in ("auto", "plane") and alignment.model != "rotation":
        raise InputError(f"a {cfg.projection} panorama needs cameras, but this one was aligned by homographies; "
                         "stitch it again with the rotation model (--model rotation)")
    t0 = time.perf_counter()
    excluded: dict[int, Exclusion] = {}
    workers = cfg.workers
    with SourceCache(cfg.memory_bytes // 2) as cache:
        imgs = {k: cache.keep(as_image(items[k], k)) for k in alignment.members}
        with ThreadPoolExecutor(max_workers=workers) as pool, _pool_threads_only(workers):
            view = _compose(imgs, alignment, cfg, excluded, pool, report_progress, output, protect)
    names = tuple(imgs[k].name if k in imgs else f"image {k}" for k in range(len(items)))
    return Panorama(image=view.image, mask=view.mask, alignment=view.alignment, panoramas=(alignment,),
                    exclusions=excluded, pairs=(), names=names, offset=np.array(view.canvas.offset),
                    timings={"blending": round(time.perf_counter() - t0, 4)}, scale=view.canvas.scale,
                    native_scales=view.native_scales, projection=view.projection, wrap=view.canvas.wrap,
                    crop=view.crop, gains=view.gains or {}, vignetting=view.vignetting, shape=view.shape,
                    preview=view.preview, output=view.output, config=cfg)


# --------------------------------------------------------------------------------------------
# Helpers of stitch()
# --------------------------------------------------------------------------------------------
def _output(output, protect, alpha: bool = False) -> tuple[Path | None, tuple[Path, ...]]:
    """The output's path, checked before any work, and the files it must not be."""
    protect = tuple(Path(p) for p in protect if isinstance(p, (str, os.PathLike)))
    if output is None:
        return None, protect
    out = Path(output)
    check_output(out, protect, alpha)
    return out, protect


@contextlib.contextmanager
def _pool_threads_only(workers: int):
    """While our pool runs tasks in parallel, let each task's BLAS and OpenCV calls run in its
    own thread, without their own worker threads.

    Otherwise every pool thread starts a full set of BLAS and OpenCV threads on the same cores.
    Measured on 2 cores (adobe_halfdome): the matching stage 1.07 s → 0.72 s with one BLAS thread
    each, the 14 SIFT detections 1.30–1.60 s → 1.07–1.09 s with OpenCV's threading off
    (``cv2.setNumThreads(0)``), the strip blending 0.23 s → 0.19 s.  Both settings are
    process-wide while they hold and are restored afterwards.
    """
    if workers <= 1:
        yield
        return
    # Overlapping stitch() calls (a program's own threads) take turns here: they would share the
    # cores anyway, and with OpenBLAS's own threading only the thread that set a limit can set
    # it back (threadpoolctl ignores the others), so setting and restoring must stay together.
    with _pool_lock:
        cv_threads = cv2.getNumThreads()
        cv2.setNumThreads(0)
        try:
            with _blas_controller().limit(limits=1, user_api="blas"):
                yield
        finally:
            cv2.setNumThreads(cv_threads)


_pool_lock = threading.Lock()


@functools.lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    """The process's thread pools, found once (the search reads /proc/self/maps: ~5 ms a time)."""
    return ThreadpoolController()


def _camera_priors(imgs: list[Image], cfg: StitchConfig) -> CameraPriors:
    """What EXIF and the settings say of the cameras: focal lengths, one camera for all, the lens."""
    focals = {k: im.focal for k, im in enumerate(imgs) if im.focal}
    ids = {im.camera for im in imgs}
    shared = len(focals) == len(imgs) and len(ids) == 1 and None not in ids
    return CameraPriors(focals, shared, cfg.lens, cfg.estimate_distortion)


def _digest(img: Image) -> bytes:
    """A digest of an image's pixels and shape (fixes the processing order)."""
    a = np.ascontiguousarray(img.pixels)
    h = hashlib.blake2b(digest_size=16)
    h.update(a.data)  # the buffer itself: no copy of the pixels
    h.update(str(a.shape).encode())
    return h.digest()


def _too_small(im: Image) -> bool:
    return min(im.shape[:2]) < MIN_SIDE


def _distinct(imgs: list[Image], copies: dict[int, int]) -> list[int]:
    """The images worth matching, in processing order: not a copy of another, and large enough
    to hold features (a sliver or a thumbnail among good photos is left out, not fatal)."""
    usable = [k for k in range(len(imgs)) if not _too_small(imgs[k])]
    distinct = [k for k in usable if k not in copies]
    if len(usable) < 2:
        small = [im for im in imgs if _too_small(im)]
        raise InputError(f"only {len(usable)} of the {len(imgs)} images {'is' if len(usable) == 1 else 'are'} large "
                         f"enough to stitch ({', '.join(f'{im.label} is {im.shape[1]}x{im.shape[0]}' for im in small[:3])}"
                         f"{', ...' if len(small) > 3 else ''}); an image needs at least {MIN_SIDE} pixels each way, "
                         "and a panorama at least 2 images")
    if len(distinct) < 2:
        raise InputError(f"all {len(usable)} images have the same pixels ({', '.join(imgs[k].label for k in usable)}); "
                         "need at least 2 different overlapping images")
    return distinct


def _candidates(feats, distinct: list[int], cfg: StitchConfig) -> list[tuple[int, int]]:
    """Candidate pairs among the distinct images (copies are left out)."""
    return [(distinct[a], distinct[b])
            for a, b in candidate_pairs([feats[k] for k in distinct], cfg.candidate_pairs, cfg.seed)]


def _match_pairs(feats, imgs, cands: list[tuple[int, int]], cfg: StitchConfig, pool: ThreadPoolExecutor,
                 report_progress: Progress) -> list[PairGeometry]:
    """Putative matches and verified pair geometry of the candidate pairs.

    Putative matching (BLAS, long reductions: the GIL released) runs on the pool while this
    thread verifies each pair as soon as its matches are ready.  Pair geometry is many small
    NumPy calls that hold the GIL: two threads ran it slower than one (0.30-0.42 s vs 0.24 s on
    halfdome), so it stays in one thread, in pair order.
    """
    futures = [pool.submit(putative, feats[i], feats[j], ratio=cfg.ratio) for i, j in cands]
    pairs: list[PairGeometry] = []
    for (i, j), fut in zip(cands, futures):
        pairs.append(pair_geometry(feats[i], feats[j], fut.result(), imgs[i].shape, cfg, imgs[j].shape))
        report_progress("matching", len(pairs), len(cands))
    return pairs


def _duplicates(imgs: list[Image], digests: list[bytes]) -> dict[int, int]:
    """``{copy: original}`` for images whose pixels equal those of an image earlier in the
    processing order (where, for equal pixels, the caller's first comes first)."""
    seen: dict[bytes, int] = {}
    out = {}
    for k, d in enumerate(digests):
        first = seen.setdefault(d, k)
        if first != k and np.array_equal(imgs[k].pixels, imgs[first].pixels):  # not a digest collision
            out[k] = first
    return out


def _canonical_order(imgs: list[Image], digests: list[bytes]) -> list[int]:
    """Caller positions sorted by the digest of each image's pixels (ties: caller order)."""
    return sorted(range(len(imgs)), key=lambda k: (digests[k], k))


def _to_caller_order(pano: Panorama, order: list[int]) -> Panorama:
    """Rename processing positions to the caller's indices everywhere in a Panorama."""
    def align(a: Alignment) -> Alignment:
        return replace(a, reference=order[a.reference], members=tuple(sorted(order[m] for m in a.members)),
                       transforms={order[k]: t for k, t in a.transforms.items()})

    pairs = []
    for p in pano.pairs:
        i, j = order[p.i], order[p.j]
        if i < j:
            pairs.append(replace(p, i=i, j=j))
        else:  # keep i < j: the map and the index columns turn round
            H = None if p.H is None else np.linalg.inv(p.H) / np.linalg.inv(p.H)[2, 2]
            pairs.append(replace(p, i=j, j=i, H=H, pairs=p.pairs[:, ::-1].copy()))
    inverse = np.argsort(order)
    return replace(
        pano,
        alignment=align(pano.alignment),
        panoramas=tuple(align(a) for a in pano.panoramas),
        exclusions={order[k]: why for k, why in pano.exclusions.items()},
        native_scales={order[k]: s for k, s in pano.native_scales.items()},
        gains={order[k]: g for k, g in pano.gains.items()},
        pairs=tuple(sorted(pairs, key=lambda p: (p.i, p.j))),
        names=tuple(pano.names[k] for k in inverse),
        features=tuple(replace(pano.features[k], index=order[k]) for k in inverse),
    )


def _ordered(pool: ThreadPoolExecutor, tasks: list, stage: str, report_progress: Progress) -> list:
    """Run ``tasks`` (callables) on ``pool``; results in task order, progress as they finish."""
    futures = [pool.submit(t) for t in tasks]
    for done, _ in enumerate(as_completed(futures), 1):
        report_progress(stage, done, len(futures))
    return [f.result() for f in futures]


def _read_all(images, masks, cfg: StitchConfig, pool: ThreadPoolExecutor, report_progress: Progress,
              cache: SourceCache | None = None):
    """Read every image (and mask) on the pool, one task per image, and queue each image's
    feature detection as soon as it is read; ``cache`` memory-maps the images beyond its budget.

    Returns ``(images, digests, detecting, read_end)`` in the caller's order: ``detecting``
    holds the detection futures (:class:`Features` indexed by caller position), ``read_end`` is
    when the last image had been read.  When several inputs are bad, the first in the caller's
    list is the one reported, and no detection is left running.
    """
    if isinstance(images, (str, Path, np.ndarray)):
        raise InputError("stitch() takes a list of images (paths or arrays), not a single image")
    items = list(images)
    if len(items) < 2:
        raise InputError(f"need at least 2 images to stitch, got {len(items)}")
    mask_items = [None] * len(items) if masks is None else list(masks)
    if len(mask_items) != len(items):
        raise InputError(f"got {len(mask_items)} masks for {len(items)} images; give one mask (or None) per image")

    def read(k: int) -> tuple[Image, np.ndarray | None, bytes, float]:
        img = as_image(items[k], k)
        mask = _load_mask(mask_items[k], img)
        digest = _digest(img)
        return (img if cache is None else cache.keep(img)), mask, digest, time.perf_counter()

    def detection(img: Image, mask: np.ndarray | None) -> Features:
        return detect(img.pixels, img.index, detector=cfg.detector, work_megapix=cfg.work_megapix, mask=mask,
                      max_features=cfg.max_features)

    reads = [pool.submit(read, k) for k in range(len(items))]
    position = {f: k for k, f in enumerate(reads)}
    detecting: dict[int, Future] = {}
    try:
        for fut in as_completed(reads):
            if fut.exception() is not None:
                break  # the run stops: no point reading or detecting the rest
            k = position[fut]
            img, mask, _, _ = fut.result()
            detecting[k] = pool.submit(detection, img, mask)
    finally:
        failed = len(detecting) < len(reads)  # a read failed, or an interrupt
        if failed:
            # Tasks start in list order, so every image before the failing one has started and
            # is waited for, and the error raised below is the first in the caller's list,
            # whatever the timing.
            for f in [*reads, *detecting.values()]:
                f.cancel()
            wait([*reads, *detecting.values()])
    results = [f.result() for f in reads]  # the first failure (before any cancelled task) raises
    return ([r[0] for r in results], [r[2] for r in results], [detecting[k] for k in range(len(reads))],
            max(r[3] for r in results))


def _detect_and_match(detecting: list[Future], imgs: list[Image], early: list[tuple[int, int]], cfg: StitchConfig,
                      pool: ThreadPoolExecutor, report_progress: Progress):
    """Collect the detections (futures, in processing order) and, meanwhile, match and verify the
    pairs ``early`` as soon as both their images' features are ready.

    Putative matching runs on the pool (behind the detections still queued); verification runs
    in this thread, as each pair's matches arrive (see :func:`_match_pairs`).

    Returns ``(features, pairs, features_end)``: features in processing order, the verified
    geometry of ``early`` in its order, and when the last detection ended.
    """
    n = len(detecting)
    feats: list[Features | None] = [None] * n
    image_of = {f: k for k, f in enumerate(detecting)}
    matching: dict[Future, tuple[int, int]] = {}
    todo = list(early)
    found: dict[tuple[int, int], PairGeometry] = {}
    features_end = None
    pending = set(detecting)
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            # detections first: their pairs are queued before this thread verifies others
            for fut in sorted(done, key=lambda f: f not in image_of):
                if fut in image_of:
                    k = image_of[fut]
                    feats[k] = replace(fut.result(), index=k)
                    ready = [(i, j) for i, j in todo if feats[i] is not None and feats[j] is not None]
                    todo = [q for q in todo if q not in ready]
                    for i, j in ready:
                        f = pool.submit(putative, feats[i], feats[j], ratio=cfg.ratio)
                        matching[f] = (i, j)
                        pending.add(f)
                    got = n - sum(f is None for f in feats)
                    report_progress("features", got, n)
                    if got == n:
                        features_end = time.perf_counter()
                else:
                    i, j = matching.pop(fut)
                    found[i, j] = pair_geometry(feats[i], feats[j], fut.result(), imgs[i].shape, cfg, imgs[j].shape)
                    if features_end is not None:
                        report_progress("matching", len(found), len(early))
    finally:
        for f in pending:  # after a failure: drop what has not started
            f.cancel()
    return feats, [found[q] for q in early], features_end


def _load_mask(item: object | None, img: Image) -> np.ndarray | None:
    """A feature mask (bool, the image's size) from a path or array; ``None`` stays ``None``."""
    if item is None:
        return None
    try:
        mi = as_image(item, img.index).pixels
    except InputError as exc:  # its message would name the mask as if it were the image
        what = Path(item).name if isinstance(item, (str, os.PathLike)) else "array"
        raise InputError(f"mask {what} of {img.label}: {str(exc).split(': ', 1)[-1]}") from None
    if mi.shape[:2] != img.shape:
        raise InputError(
            f"mask of {img.label} is {mi.shape[1]}x{mi.shape[0]}, but the image is "
            f"{img.shape[1]}x{img.shape[0]}; a mask must have its image's size"
        )
    return to_gray8(mi) > 0


def _best_pair_of(k: int, pairs: list[PairGeometry]) -> PairGeometry | None:
    mine = [p for p in pairs if k in (p.i, p.j)]
    return max(mine, key=lambda p: (p.inliers, p.matches)) if mine else None


#: Fewer features than this: an image is named as featureless rather than as unmatched.
_FEW_FEATURES = 15


def _featureless(f: Features) -> bool:
    return len(f.keypoints) < _FEW_FEATURES


def _no_pair_message(imgs: list[Image], feats, pairs: list[PairGeometry], cfg: StitchConfig) -> str:
    best = max(pairs, key=lambda p: (p.inliers, p.matches), default=None)
    names = ", ".join(im.label for im in imgs)
    blank = [im.label for im, f in zip(imgs, feats) if _featureless(f)]
    detail = f"; {', '.join(blank)} {'has' if len(blank) == 1 else 'have'} (almost) no features" if blank else ""
    if best is not None:
        detail += (f"; the best pair, {imgs[best.i].label} and {imgs[best.j].label}, had "
                  f"{best.matches} putative matches and was rejected: {best.reason}")
    return (f"no two images share a verified overlap ({names}){detail}. Check that the photos overlap "
            f"by at least ~20%, try --detector akaze or a higher --work-megapix (now {cfg.work_megapix:g})")


def _exclusions(imgs, feats, pairs, main: Alignment, alignments: list[Alignment],
                cfg: StitchConfig) -> dict[int, Exclusion]:
    out = {}
    for k, im in enumerate(imgs):
        if k in main.members:
            continue
        if _too_small(im):
            out[k] = Exclusion(Reason.TOO_SMALL, (
                f"{im.label} is only {im.shape[1]}x{im.shape[0]} pixels: too small to match (an image needs at least "
                f"{MIN_SIDE} pixels each way)"))
            continue
        if _featureless(feats[k]):  # no match could be verified: say why first
            out[k] = Exclusion(Reason.FEATURELESS, (
                f"{im.label} has only {len(feats[k].keypoints)} {cfg.detector.upper()} features (a blank, "
                "blurred or featureless image, or its mask leaves too little); it cannot be matched"))
            continue
        other = next((a for a in alignments[1:] if k in a.members), None)
        if other is not None:
            mates = ", ".join(imgs[m].label for m in other.members if m != k)
            out[k] = Exclusion(Reason.SEPARATE, f"{im.label} forms a separate panorama with {mates}, with no "
                                                "verified match to the main panorama")
            continue
        best = _best_pair_of(k, pairs)
        if best is None:
            out[k] = Exclusion(Reason.NO_OVERLAP, f"{im.label} was not matched with any image")
        else:
            partner = best.j if best.i == k else best.i
            out[k] = Exclusion(Reason.NO_OVERLAP, f"{im.label} shares no verified match with any other image; best "
                                                  f"candidate {imgs[partner].label}: {best.reason}")
    return out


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


def _compose(imgs, alignment: Alignment, cfg: StitchConfig, excluded: dict[int, Exclusion],
             pool: ThreadPoolExecutor, report_progress: Progress, output: Path | None = None,
             protect: Sequence[Path] = ()) -> _View:
    """Choose the projection, leave out what it cannot hold, plan the canvas, render (into
    memory, or into ``output`` as it is rendered when that is a TIFF)."""
    shapes = {k: imgs[k].shape for k in alignment.members}
    labels = {k: imgs[k].label for k in alignment.members}
    rendered, projection, canvas, native = plan(alignment, shapes, labels, cfg, excluded)
    pixels = {k: imgs[k].pixels for k in rendered.members}
    tile, sink_factory = _budget(pixels, canvas, cfg, output, protect)

    def run(tile, tiles):  # the tiles of a row cover disjoint pixels: threads cannot collide
        _ordered(pool, [(lambda t=t: tile(*t)) for t in tiles], "blending", report_progress)

    crop = cfg.crop if cfg.crop is not None else not canvas.wrap
    settings = Settings(exposure=cfg.exposure, seams=cfg.seams, blend=cfg.blend, crop=crop, alpha=cfg.alpha, tile=tile)
    c = compose_panorama(pixels, rendered.transforms, projection, canvas, settings, native,
                         sink_factory=sink_factory, run=run)
    if output is not None and c.image is not None:
        from .io import write_image

        write_image(output, c.image, protect=tuple(protect))
    gains = None if c.gains is None else {k: [float(v) for v in g] for k, g in c.gains.channel.items()}
    return _View(c.image, c.mask, rendered, projection, canvas, native, c.crop, gains,
                 None if c.gains is None else c.gains.vignetting, c.shape, c.preview,
                 None if output is None else str(output))


#: A streamed panorama's strips (a row of tiles) are kept below this when tiles of 256 rows or
#: more allow it: up to four are alive at once (rendered, queued, being encoded).  Smaller tiles
#: cost time (the margin is a larger part of them): 300 MP of boat, 1024-px tiles 18.9 s and
#: 1.05 GB peak, 512-px tiles 21.2 s and 0.67 GB.
_STRIP_BYTES = 64 * 2**20
#: Bytes a rendering thread works in per multi-band tile pixel (with its margin): the tile's
#: float pixels, two pyramids and the band sums, about six float planes per channel.
_TILE_BYTES_PER_PIXEL = 6 * 4


def _budget(pixels: Mapping[int, np.ndarray], canvas, cfg: StitchConfig, output: Path | None,
            protect: Sequence[Path]):
    """The multi-band tile side and the sink for a panorama of (at most) ``canvas``'s size
    within ``cfg.memory_bytes``, or a MemoryLimitError saying what to change.

    A TIFF output is written as it is rendered, four strips of tiles in memory at most: the
    tiles shrink (1024 → 256 pixels) until a strip is at most 64 MB and everything fits.  Any other output is held whole, so it
    must fit beside the images; its format's size limit is checked too.
    """
    from .compositing.output import ArraySink, TiffSink, check_size, streams

    limit = cfg.memory_bytes
    channels, dtype, _ = output_format(list(pixels.values()))
    channels += 1 if cfg.alpha else 0
    item = np.dtype(dtype).itemsize
    sources = sum(p.nbytes for p in pixels.values() if not isinstance(p, np.memmap))  # mapped ones can be paged out
    threads = cfg.workers

    def working(tile: int) -> int:
        margin = 4 * 2**5
        return threads * (tile + 2 * margin) ** 2 * channels * _TILE_BYTES_PER_PIXEL

    def gb(n: float) -> str:
        return f"{n / 1e9:.2g} GB" if n < 1e9 else f"{n / 1e9:.1f} GB"

    if output is not None and streams(output):
        for tile in (1024, 512, 256):
            strip = tile * canvas.width * channels * item
            need = sources + 4 * strip + working(tile)
            if need <= limit and (strip <= _STRIP_BYTES or tile == 256):
                break
        else:
            raise MemoryLimitError(
                f"composing the {canvas.width}x{canvas.height} panorama tile by tile needs about {gb(need)} "
                f"(the images {gb(sources)}, strips of 256 rows), more than --memory-limit "
                f"{limit / 1e9:g} GB; raise --memory-limit, or lower --scale")

        def tiff(height, width, c, dt):
            check_size(output, width, height)
            return TiffSink(output, height, width, c, dt, protect)

        return tile, tiff

    def in_memory(height, width, c, dt):
        if output is not None:
            check_size(output, width, height)
        need = sources + height * width * (c * np.dtype(dt).itemsize + 1) + working(1024)
        if need > limit:
            where = f"-o {Path(output).with_suffix('.tif').name}" if output is not None else "output= a .tif path"
            raise MemoryLimitError(
                f"the {width}x{height} panorama would need about {gb(need)} in memory (the image "
                f"{gb(height * width * c * np.dtype(dt).itemsize)}, the source images {gb(sources)}), "
                f"more than --memory-limit {limit / 1e9:g} GB; write a TIFF ({where}), which is composed tile by tile "
                "in bounded memory, or lower --scale, or raise --memory-limit")
        return ArraySink(height, width, c, dt)

    return 1024, in_memory


def plan(alignment: Alignment, shapes: Mapping[int, tuple], labels: Mapping[int, str], cfg: StitchConfig,
         excluded: dict[int, Exclusion] | None = None):
    """The projection for ``alignment`` (``cfg.projection`` or the automatic choice), the part of
    the alignment it can hold (the rest goes into ``excluded``), its canvas and each image's
    native scale: ``(rendered alignment, projection, canvas, native scales)``."""
    projection, why = choose_projection(alignment, shapes, cfg)
    rendered = _fit_projection(alignment, shapes, labels, projection, {} if excluded is None else excluded)
    rendered = replace(rendered, projection=projection.name,
                       note="; ".join(x for x in (rendered.note, why) if x))
    canvas = plan_canvas(rendered.transforms, shapes, labels, cfg.max_canvas_megapix,
                         canvas_scale(rendered, projection, cfg), projection, setting=cfg.scale)
    return rendered, projection, canvas, native_scales(rendered, projection, shapes)


def _fit_projection(main: Alignment, shapes, labels, projection, excluded: dict[int, Exclusion]) -> Alignment:
    """The part of ``main`` that the projection can hold; the rest goes into ``excluded``.

    Raises CanvasTooLargeError when it leaves out all images but one.
    """
    kept, dropped = projection.fit(main.transforms, shapes)
    if dropped and len(kept) < 2:
        worst = max(dropped, key=dropped.get)
        raise CanvasTooLargeError(
            f"{labels[worst]} lies too far from the reference image {labels[main.reference]} for a flat "
            f"(planar) panorama, and so do all others but {len(kept)}: the images span too wide a field of "
            "view; stitch a narrower subset" + (", or use --projection cylindrical or spherical"
                                                if main.model == "rotation" else
                                                ", or use a rotating-camera projection (--model rotation)")
        )
    for k, st in dropped.items():
        how = "lies beyond the horizon of" if not np.isfinite(st) else f"would be stretched {st:.0f}x on"
        excluded[k] = Exclusion(Reason.TOO_WIDE, (
            f"{labels[k]} {how} the reference image's plane ({labels[main.reference]}): the set spans too wide a "
            f"view for a flat panorama (limit {projection.max_stretch:g}x); a rotating-camera (cylindrical/"
            "spherical) projection is needed to include it"))
    if not dropped:
        return main
    return replace(main, members=tuple(sorted(kept)), transforms=kept)


# --------------------------------------------------------------------------------------------
# Files: every panorama of a set written, with its report
# --------------------------------------------------------------------------------------------
def check_output(out: Path, inputs: Sequence[Path], alpha: bool = False) -> None:
    """Refuse an output path before any work: one of the inputs, a missing folder, an unknown
    format, or a format without transparency for ``alpha``."""
    from .io import IMAGE_SUFFIXES

    out = Path(out)
    if any(out.resolve() == Path(p).resolve() for p in inputs):
        raise InputError(f"output {out} is one of the input files; choose another output path")
    if not out.parent.exists():
        raise InputError(f"output {out}: folder {out.parent} does not exist")
    if out.suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(f"output {out}: unknown image format {out.suffix!r}; use one of {', '.join(IMAGE_SUFFIXES)}")
    if alpha and out.suffix.lower() not in (".png", ".tif", ".tiff", ".webp"):
        raise InputError(f"--alpha needs an output format with transparency (PNG, TIFF, WebP), not {out.suffix}")


@dataclass(frozen=True)
class Written:
    """What :func:`stitch_to_files` wrote: the main panorama, every panorama with its file (the
    main one first), and the report (a dict) when one was written."""

    panorama: Panorama
    outputs: tuple
    report: dict | None


def stitch_to_files(
    files: Sequence[Path],
    out: Path,
    config: StitchConfig | None = None,
    *,
    report_path: Path | None = None,
    masks: Sequence[object | None] | None = None,
    largest_only: bool = False,
    progress: Progress | None = None,
) -> Written:
    """Stitch ``files`` and write every panorama found: the largest to ``out``, the others to
    ``out_2``, ``out_3``, … (unless ``largest_only``), and the report to ``report_path``.

    Every file is written atomically; inputs (and masks) are never written over.
    """
    cfg = config or StitchConfig()
    from .io import write_json

    out = Path(out)
    protect = tuple(Path(f) for f in files) + tuple(Path(m) for m in (masks or []) if isinstance(m, (str, Path)))
    check_output(out, protect, cfg.alpha)
    pano = stitch(files, cfg, masks=masks, progress=progress, output=out, protect=protect)
    written = [(out, pano)]
    outputs: list[str | None] = [str(out)]
    for n, alignment in enumerate(pano.panoramas[1:], 2):
        if largest_only or len(alignment.members) < 2:
            outputs.append(None)
            continue
        extra = out.with_name(f"{out.stem}_{n}{out.suffix}")
        other = compose(files, alignment, cfg, output=extra, protect=protect)
        outputs.append(str(extra))
        written.append((extra, other))
    rep = None
    if report_path is not None:
        rep = report(pano, str(out), files, outputs)
        write_json(report_path, rep, protect=protect + tuple(p for p, _ in written))
    return Written(pano, tuple(written), rep)


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------
def _settings(cfg: StitchConfig) -> dict:
    """The settings as plain JSON values (tuples as lists)."""
    return {n: list(v) if isinstance(v, tuple) else v for n in StitchConfig.names() for v in [getattr(cfg, n)]}


def from_report(rep: dict, panorama: int = 0, base: Path | None = None) -> tuple[Alignment, list[Path], StitchConfig]:
    """What :func:`compose` needs to render a panorama of a report again: its alignment (the
    ``panorama``-th set of :func:`report`'s ``panoramas``, 0 the main one), the image paths (as
    the report gives them; relative paths that do not exist from here are looked for beside
    the report, in ``base``) and the settings it was made with.

    Raises
    ------
    InputError
        A report without the geometry (not written by ``stitcher stitch --report``), or with a
        panorama index it does not have.
    """
    try:
        sets = rep["panoramas"]
        images = rep["images"]
        entry = sets[panorama]
        members = tuple(int(m) for m in entry["members"])
        reference = int(entry["reference"])
        model = entry.get("model", "homography")
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the report lacks the geometry to compose from ({exc}); use a report written by "
                         "stitcher stitch --report") from None
    except IndexError:
        raise InputError(f"the report has {len(rep.get('panoramas', []))} panorama(s); there is no panorama "
                         f"{panorama + 1}") from None
    if model == "rotation":
        from .geometry.cameras import Camera

        cams = entry.get("cameras") or {}
        transforms = {k: Camera(np.array(cams[str(k)]["K"]), np.array(cams[str(k)]["R"]),
                                cams[str(k)].get("distortion")) for k in members}
    else:
        hs = entry.get("homographies_to_reference") or {}
        transforms = {k: np.array(hs[str(k)]) for k in members}
    alignment = Alignment(reference, members, transforms, rep.get("projection", "plane"),
                          float(entry.get("rms_px") or float("nan")), model, entry.get("note") or "")
    paths = []
    for item in images:
        p = Path(item["path"])
        if not p.is_absolute() and not p.exists() and base is not None and (Path(base) / p).exists():
            p = Path(base) / p
        elif not p.exists() and base is not None and (Path(base) / p.name).exists():
            p = Path(base) / p.name
        paths.append(p)
    missing = [str(paths[k]) for k in members if not paths[k].exists()]
    if missing:
        raise InputError(f"image {missing[0]} of the report was not found (looked from here and beside the report)"
                         + (f", nor {len(missing) - 1} more" if len(missing) > 1 else ""))
    settings = {k: v for k, v in (rep.get("settings") or {}).items() if k in StitchConfig.names()}
    try:
        cfg = StitchConfig(**settings)
    except InputError as exc:
        raise InputError(f"the report's settings are not valid: {exc}") from None
    return alignment, paths, cfg


def report(pano: Panorama, output: str | None = None, paths: Sequence[object] | None = None,
           outputs: Sequence[str | None] | None = None) -> dict:
    """The JSON report (a plain dict): see README, "Report".

    ``homography_to_reference`` maps full-resolution pixels (x, y) of an image (pixel centres
    at integers) to full-resolution pixels of the reference image, where a homography does;
    null otherwise.  ``camera`` is the image's camera under the rotation model.  A verified
    pair's ``homography`` is its own fit (image i pixels → image j pixels, before the global
    alignment); null for pairs that were not verified.  ``outputs`` names the file written for
    each of ``pano.panoramas`` (the first is ``output``).
    """
    def mat(H):
        return None if H is None else [[float(v) for v in row] for row in np.asarray(H)]

    def camera(t):
        if not hasattr(t, "R"):
            return None
        out = {"K": mat(t.K), "R": mat(t.R)}
        if t.distortion:
            out["distortion"] = [float(v) for v in t.distortion]
        return out

    names = [str(p) for p in paths] if paths is not None else list(pano.names)
    main = pano.alignment
    where = {m: n for n, a in enumerate(pano.panoramas) for m in a.members if len(a.members) > 1}
    files = list(outputs) if outputs is not None else [output] + [None] * (len(pano.panoramas) - 1)
    images = []
    homographies = main.homographies
    for k, name in enumerate(names):
        ex = pano.exclusions.get(k)
        t = main.transforms.get(k) if k in main.members else None
        images.append({
            "path": name,
            "included": k in main.members,
            "panorama": where.get(k),
            "reason": None if ex is None else ex.message,
            "code": None if ex is None else ex.code.value,
            "homography_to_reference": mat(homographies.get(k)) if k in main.members else None,
            "camera": None if t is None else camera(t),
            "native_scale": pano.native_scales.get(k),
            "gains": pano.gains.get(k),
        })
    return {
        "output": output,
        "reference": main.reference,
        "model": main.model,
        "projection": pano.projection.name,
        "full_turn": bool(pano.wrap),
        "size": list(pano.size),
        "offset": [float(pano.offset[0]), float(pano.offset[1])],
        "scale": float(pano.scale),
        "alignment_rms_px": main.rms,
        "note": main.note or None,
        "images": images,
        "pairs": [
            {"i": p.i, "j": p.j, "matches": p.matches, "inliers": p.inliers, "rounds": list(p.rounds),
             "verified": p.verified, "reason": p.reason or None, "code": None if p.code is None else p.code.value,
             "homography": mat(p.H) if p.verified else None}
            for p in pano.pairs
        ],
        "panoramas": [
            {"reference": a.reference, "members": list(a.members), "output": files[n] if n < len(files) else None,
             "model": a.model, "rms_px": a.rms, "note": a.note or None,
             "homographies_to_reference": {str(k): mat(H) for k, H in a.homographies.items()},
             "cameras": ({str(k): camera(t) for k, t in a.transforms.items()} if a.model == "rotation" else None)}
            for n, a in enumerate(pano.panoramas)
        ],
        "crop": None if pano.crop is None else [int(v) for v in pano.crop],
        "settings": None if pano.config is None else _settings(pano.config),
        "vignetting": None if pano.vignetting is None else [float(v) for v in pano.vignetting],
        "timings": dict(pano.timings),
    }

"""The thread pool a stitch runs on: each image read and its features detected as soon as it can
be, pairs matched as soon as both images' features are ready, rendering tiles side by side; and
the BLAS and OpenCV thread settings that keep nested pools off the same cores.

Decoding, hashing, OpenCV and NumPy release the GIL in their heavy parts, so threads use every
core; each task is independent and seeded, so no result depends on the scheduling.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, as_completed, wait
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import ThreadpoolController, threadpool_limits

from ..config import StitchConfig
from ..errors import InputError
from ..io import Image, SourceCache, as_image
from .ordering import digest
from ..registration.cascade import detection_megapix, second_pass
from ..registration.features import detect, to_gray8, work_scale_for
from ..registration.matching import putative
from ..registration.pairs import pair_geometry
from ..types import Features, PairGeometry

__all__ = ["Progress", "noop", "pool_threads_only", "detection_pool", "return_freed_memory", "ordered", "read_all",
           "detect_and_match", "match_pairs", "load_mask", "mask_pixels"]

Progress = Callable[[str, int, int], None]


def noop(stage: str, done: int, total: int) -> None:
    pass


@contextlib.contextmanager
def pool_threads_only(workers: int):
    """While our pool runs tasks in parallel, let each task's BLAS and OpenCV calls run in its
    own thread, without their own worker threads.

    Otherwise every pool thread starts a full set of BLAS and OpenCV threads on the same cores.
    Measured on 2 cores (adobe_halfdome): the matching stage 1.07 s → 0.72 s with one BLAS thread
    each, the strip blending 0.23 s → 0.19 s with OpenCV's threading off
    (``cv2.setNumThreads(0)``).  Both settings are process-wide while they hold and are restored
    afterwards.  Feature detection is the exception (:func:`detection_pool`).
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


def detection_pool() -> ThreadPoolExecutor:
    """The one thread every feature detection of a stitch runs on, with OpenCV's own threads.

    SIFT's scale space of a 0.6 MP image (upscaled 2x) takes ~120 MB; two detections side by side
    hold two, and so does each pool thread that ever ran one (glibc keeps a freed arena per
    thread).  One thread detecting on all of OpenCV's threads is about as fast on 2 cores
    (goldengate's six images: 0.66-0.73 s against 0.60-0.67 s for two single-threaded detections
    side by side) at a peak of 172 MB instead of 405 MB; the pool reads and matches beside it.
    The keypoints and descriptors are the same for any thread count.
    """
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="stitcher-detect")


def return_freed_memory() -> None:
    """Give the memory freed so far back to the system (glibc's ``malloc_trim``; elsewhere nothing).

    The detections' scale spaces are freed when they end, but glibc keeps the freed heap for
    reuse, so the process's size would stay ~70-120 MB above what it holds through the
    compositing that follows (goldengate: peak 361 MB without, 285 MB with).  One call, ~1 ms.
    """
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


@functools.lru_cache(maxsize=1)
def _libc():
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc if hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


@functools.lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    """The process's thread pools, found once (the search reads /proc/self/maps: ~5 ms a time)."""
    return ThreadpoolController()


def ordered(pool: ThreadPoolExecutor, tasks: list, stage: str, report_progress: Progress) -> list:
    """Run ``tasks`` (callables) on ``pool``; results in task order, progress as they finish."""
    futures = [pool.submit(t) for t in tasks]
    for done, _ in enumerate(as_completed(futures), 1):
        report_progress(stage, done, len(futures))
    return [f.result() for f in futures]


def read_all(images, masks, cfg: StitchConfig, pool: ThreadPoolExecutor, report_progress: Progress,
              cache: SourceCache | None = None, detector: ThreadPoolExecutor | None = None,
              detect_on: Callable | None = None):
    """Read every image (and mask) on the pool, one task per image, and queue each image's
    feature detection as soon as it is read, on ``detector`` (:func:`detection_pool`; default the
    pool), or by ``detect_on(image, mask) → Future`` (a cluster's workers:
    :func:`stitcher.run.cluster.cluster_detector`); ``cache`` memory-maps the images beyond its budget.

    The detections are the cascade's first pass (``cfg.first_pass_megapix``; see
    :func:`detect_doubtful`).

    Returns ``(images, masks, digests, detecting, read_end)`` in the caller's order: ``masks``
    the feature masks (or None), ``detecting`` the detection futures (:class:`Features` indexed
    by caller position), ``read_end`` when the last image had been read.  When several inputs are bad, the first in the caller's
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
        img = as_image(items[k], k, cfg.read_options)
        mask = load_mask(mask_items[k], img)
        return (img if cache is None else cache.keep(img)), mask, digest(img), time.perf_counter()

    def detection(img: Image, mask: np.ndarray | None) -> Features:
        before = cv2.getNumThreads()
        cv2.setNumThreads(cfg.workers)  # the pool's tasks run without OpenCV threads; this one has them all
        try:
            megapix = detection_megapix(img.shape, cfg.first_pass_megapix, cfg.work_megapix)
            return detect(img.pixels, img.index, detector=cfg.detector, work_megapix=megapix, mask=mask,
                          max_features=cfg.max_features)
        finally:
            cv2.setNumThreads(before)

    reads = [pool.submit(read, k) for k in range(len(items))]
    position = {f: k for k, f in enumerate(reads)}
    detecting: dict[int, Future] = {}
    try:
        for fut in as_completed(reads):
            if fut.exception() is not None:
                break  # the run stops: no point reading or detecting the rest
            k = position[fut]
            img, mask, _, _ = fut.result()
            detecting[k] = detect_on(img, mask) if detect_on is not None else \
                (detector or pool).submit(detection, img, mask)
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
    return ([r[0] for r in results], [r[1] for r in results], [r[2] for r in results],
            [detecting[k] for k in range(len(reads))], max(r[3] for r in results))


def detect_and_match(detecting: list[Future], imgs: list[Image], early: list[tuple[int, int]], cfg: StitchConfig,
                      pool: ThreadPoolExecutor, report_progress: Progress, priors: dict | None = None):
    """Collect the detections (futures, in processing order) and, meanwhile, match and verify the
    pairs ``early`` as soon as both their images' features are ready.

    Putative matching runs on the pool (behind the detections still queued); verification runs
    in this thread, as each pair's matches arrive (see :func:`match_pairs`).

    ``priors`` maps pairs to what is known of them before matching
    (:func:`stitcher.registration.priors.pair_priors`).

    Returns ``(features, pairs, features_end)``: features in processing order, the verified
    geometry of ``early`` in its order, and when the last detection ended.
    """
    priors = priors or {}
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
                    found[i, j] = pair_geometry(feats[i], feats[j], fut.result(), imgs[i].shape, cfg, imgs[j].shape,
                                                priors.get((i, j)))
                    if features_end is not None:
                        report_progress("matching", len(found), len(early))
    finally:
        for f in pending:  # after a failure: drop what has not started
            f.cancel()
    return feats, [found[q] for q in early], features_end


def match_pairs(feats, imgs, cands: list[tuple[int, int]], cfg: StitchConfig, pool: ThreadPoolExecutor,
                 report_progress: Progress, priors: dict | None = None) -> list[PairGeometry]:
    """Putative matches and verified pair geometry of the candidate pairs.

    Putative matching (BLAS, long reductions: the GIL released) runs on the pool while this
    thread verifies each pair as soon as its matches are ready.  Pair geometry is many small
    NumPy calls that hold the GIL: two threads ran it slower than one (0.30-0.42 s vs 0.24 s on
    halfdome), so it stays in one thread, in pair order.
    """
    priors = priors or {}
    futures = [pool.submit(putative, feats[i], feats[j], ratio=cfg.ratio) for i, j in cands]
    pairs: list[PairGeometry] = []
    for (i, j), fut in zip(cands, futures):
        pairs.append(pair_geometry(feats[i], feats[j], fut.result(), imgs[i].shape, cfg, imgs[j].shape,
                                   priors.get((i, j))))
        report_progress("matching", len(pairs), len(cands))
    return pairs


def detect_doubtful(feats: list[Features], imgs: list[Image], masks: list, pairs: list[PairGeometry],
                    cfg: StitchConfig, pool: ThreadPoolExecutor, report_progress: Progress,
                    priors: dict | None = None, everything: bool = False
                    ) -> tuple[list[Features], list[PairGeometry], list[int]]:
    """The detection cascade's second pass (:func:`stitcher.registration.cascade.second_pass`):
    the images the first pass leaves in doubt detected again at ``cfg.work_megapix`` (one at a
    time, on all of OpenCV's threads: one scale space in memory), and their pairs verified again
    (putative matching on the pool, verification here, as :func:`match_pairs`).

    With ``everything``, every image still at the first pass's resolution is detected again.

    Returns ``(features, pairs, redetected)``: ``pairs`` in their order."""
    if not cfg.cascade:
        return feats, pairs, []
    priors = priors or {}
    feats = list(feats)

    def redetect(images: list[int]) -> None:
        before = cv2.getNumThreads()
        cv2.setNumThreads(cfg.workers)
        try:
            for n, k in enumerate(images, 1):
                feats[k] = detect(imgs[k].pixels, k, detector=cfg.detector, work_megapix=cfg.work_megapix,
                                  mask=masks[k], max_features=cfg.max_features)
                report_progress("features", n, len(images))
        finally:
            cv2.setNumThreads(before)

    def reverify(todo: list[tuple[int, int]]) -> list[PairGeometry]:
        with pool_threads_only(cfg.workers):
            return match_pairs(feats, imgs, todo, cfg, pool, report_progress, priors)

    # the images at the work resolution already (at once, or by an earlier second pass)
    full = {k for k, f in enumerate(feats) if f.work_scale == work_scale_for(imgs[k].shape, cfg.work_megapix)}
    pairs, redone = second_pass(pairs, cfg.min_inliers, redetect, reverify, full, everything=everything)
    return feats, pairs, redone


def mask_pixels(item: object, img: Image, kind: str = "") -> np.ndarray:
    """A mask's pixels from a path or array, checked to have its image's size; errors name it
    as the ``kind`` mask of its image (a feature mask: no kind; ``"keep"``, …)."""
    what = f"{kind} mask" if kind else "mask"
    try:
        mi = as_image(item, img.index).pixels
    except InputError as exc:  # its message would name the mask as if it were the image
        name = Path(item).name if isinstance(item, (str, os.PathLike)) else "array"
        raise InputError(f"{what} {name} of {img.label}: {str(exc).split(': ', 1)[-1]}") from None
    if mi.shape[:2] != img.shape:
        raise InputError(
            f"{what} of {img.label} is {mi.shape[1]}x{mi.shape[0]}, but the image is "
            f"{img.shape[1]}x{img.shape[0]}; a mask must have its image's size"
        )
    return mi


def load_mask(item: object | None, img: Image) -> np.ndarray | None:
    """A feature mask (bool, the image's size) from a path or array; ``None`` stays ``None``."""
    return None if item is None else to_gray8(mask_pixels(item, img)) > 0


#: glibc's mallopt parameters, and what a job sets them to (see :func:`arrays_from_the_heap`).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_JOB_TRIM_THRESHOLD, _JOB_MMAP_THRESHOLD = 64 << 20, 32 << 20


@contextlib.contextmanager
def arrays_from_the_heap():
    """Arrays up to 32 MiB from malloc's heap, kept for reuse, for the job's duration (a batch
    job, a strip of one panorama on a cluster's worker: :mod:`stitcher.run.cluster`).

    glibc raises its mmap threshold by itself as big blocks are freed, but not once any MALLOC_*
    tunable is set, and Dask's nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` on every worker it
    starts: every array over 128 KiB then costs a fresh mmap and its page faults (a job of six
    VGA views took 2.8 s in such a process against 1.7 s). With these settings a Dask worker
    runs jobs as fast as the local pool, whose workers gain a little too (8 folders on 2 workers:
    8.0-8.5 s -> 7.8 s). After the job the environment's trim threshold (or glibc's default) and
    the 128 KiB mmap threshold are set again, so a worker returns memory as its owner asked.
    """
    env = os.environ
    mallopt = None
    if "MALLOC_MMAP_THRESHOLD_" not in env:  # a threshold the user chose is left alone
        try:
            import ctypes

            mallopt = ctypes.CDLL(None).mallopt
        except (OSError, AttributeError):  # not glibc
            mallopt = None
    if mallopt is None:
        yield
        return
    try:
        trim = int(env.get("MALLOC_TRIM_THRESHOLD_", 128 << 10))
    except ValueError:
        trim = 128 << 10
    mallopt(_M_MMAP_THRESHOLD, _JOB_MMAP_THRESHOLD)
    mallopt(_M_TRIM_THRESHOLD, max(trim, _JOB_TRIM_THRESHOLD))
    try:
        yield
    finally:
        mallopt(_M_MMAP_THRESHOLD, 128 << 10)
        mallopt(_M_TRIM_THRESHOLD, trim)


@contextlib.contextmanager
def one_thread():
    """OpenCV and BLAS on one thread for the job's duration (restored after; a batch job, a task
    on a cluster's worker): jobs side by side fill the cores, and their libraries' own thread
    pools would only contend for them (8 jobs on 2 cores: 2 workers were no faster than 1 with
    each library using both cores)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        cv2.setNumThreads(before)

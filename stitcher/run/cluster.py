"""One panorama on a Dask cluster: feature detection and the compositing's strips as tasks on
the workers.

Each image's features are detected on a worker, which reads the image itself
(:func:`cluster_detector`), and a large set's candidate pairs are verified there in batches
(:func:`match_pairs_on`); choosing the pairs, the bundle adjustment and the overview stay on the
driver.

The driver solves what needs every overlap — exposure, seams, crop, on the low-resolution
overview — into a :class:`~stitcher.compositing.render.StripPlan`, sends it to every worker
once, and cuts each strip (a row of tiles) into parts of whole tiles, one task each.  A task
reads only the images its part reaches (from paths every worker sees; images given as arrays
are sent once), keeps them ready to warp for the parts that follow, renders exactly as one
process would (the same tiles, the same order of images in each pixel's sums) and returns its
pixels; the driver writes the strips in order to the sink (a TIFF, a Deep Zoom pyramid, the
array).  A worker that dies loses only its
tasks: Dask runs them again elsewhere, and the output is the same.

``--scheduler`` takes a scheduler's address (``tcp://host:port``) or ``local:N`` (a cluster of
N single-threaded worker processes started on this machine for the run).
"""

from __future__ import annotations

import threading
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager

import numpy as np

from ..errors import ClusterError, InputError, StitchError

__all__ = ["connect", "strip_farm", "cluster_detector", "match_pairs_on", "CACHE_BYTES", "TASK_PIXELS",
           "IN_FLIGHT_PER_WORKER", "PAIRS_PER_TASK"]

#: Images ready to warp that a worker keeps between its tasks (strips go top to bottom, so
#: neighbouring strips share most of their images).
CACHE_BYTES = 512 * 2**20
#: Pixels of one task: a strip is cut into parts of whole tiles about this large, so that a
#: panorama of a few strips still keeps every worker busy.
TASK_PIXELS = 4_000_000
#: Strips submitted ahead per worker: enough to keep every worker busy while the driver writes,
#: few enough that finished strips waiting to be written stay a few tens of megabytes.
IN_FLIGHT_PER_WORKER = 3


@contextmanager
def connect(scheduler: str):
    """A ``distributed.Client`` for ``scheduler``: an address, or ``local:N`` for a LocalCluster
    of N single-threaded worker processes (closed on exit).  Raises InputError when the package
    is missing or the scheduler cannot be reached, ClusterError when local workers cannot start."""
    try:
        import distributed
    except ImportError:
        raise InputError('--scheduler needs the distributed package: pip install "stitcher[distributed]"') from None
    cluster = None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise InputError(f"--scheduler {scheduler}: give local:N with N ≥ 1 worker processes, e.g. local:2")
        try:
            cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               dashboard_address=None, silence_logs=40)
        except Exception as exc:  # worker processes that cannot start (a script read from stdin, no memory)
            raise ClusterError(f"--scheduler {scheduler}: could not start {n} local Dask workers ({exc}); run "
                               "from a script file or the stitcher command, or without --scheduler") from None
        address = cluster
    else:
        address = scheduler
    try:
        try:
            client = distributed.Client(address, timeout=10)
        except Exception as exc:  # refused, timed out, or something else answering there (garbage frames)
            raise InputError(f"--scheduler {scheduler}: cannot reach the Dask scheduler "
                             f"({type(exc).__name__}: {exc}"[:300] + "); check the address and that the scheduler "
                             "runs, or stitch without --scheduler") from None
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------------------------
# On a worker
# --------------------------------------------------------------------------------------------
_sources_lock = threading.Lock()


def _pixels(spec, read_options) -> np.ndarray:
    """An image's pixels on a worker: read from its source (a path, a Hugin project's image), or
    the array sent."""
    if isinstance(spec, np.ndarray):
        return spec
    from ..io import as_image

    return as_image(spec, 0, read_options).pixels


_sources: OrderedDict = OrderedDict()


def _source(plan, run: str, k: int, spec, read_options):
    """Image k ready to warp for this run's plan, made once per worker (its box on the canvas
    and any prefiltering are the same for every part it reaches)."""
    key = (run, k)
    with _sources_lock:
        if key in _sources:
            _sources.move_to_end(key)
            return _sources[key]
    src = plan.source(k, _pixels(spec, read_options))
    with _sources_lock:
        _sources[key] = src
        while len(_sources) > 1 and sum(s.pixels.nbytes for s in _sources.values() if s is not None) > CACHE_BYTES:
            _sources.popitem(last=False)
    return src


def _render_part(plan, run: str, y0: int, y1: int, columns: tuple[int, int], specs: Mapping,
                 read_options) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``y0``–``y1``, ``columns`` of the plan's region, from the images ``specs`` names."""
    from ..compositing.render import render_rows
    from .parallel import arrays_from_the_heap, one_thread

    # a worker runs one task per thread: the libraries' own threads would only contend with the
    # others; and Dask's malloc settings would give every blending buffer fresh pages (2x slower)
    with one_thread(), arrays_from_the_heap():
        sources = {}
        for k, spec in specs.items():
            src = _source(plan, run, k, spec, read_options)
            if src is not None:
                sources[k] = src
        return render_rows(plan, sources, y0, y1, columns=columns)


# --------------------------------------------------------------------------------------------
# On the driver
# --------------------------------------------------------------------------------------------
def strip_farm(client, images: Mapping[int, object], read_options=None, progress=None):
    """The ``farm`` of :func:`~stitcher.compositing.render.compose_panorama` that renders strips
    on ``client``'s workers: ``images`` gives each image as a source the workers can read (a
    path on storage they all see, a Hugin project's image) or as pixels (sent to the cluster
    once, when a strip first needs them); ``progress(done, total)`` is called as strips come back."""

    def farm(plan, strips) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
        # every failure of the cluster's own (a scheduler gone mid-run, a connection dropped) is
        # said as a ClusterError; a stitch error raised on a worker stays itself
        inner = rendered(plan, strips)
        try:
            while True:
                try:
                    item = next(inner)
                except StopIteration:
                    return
                except StitchError:
                    raise
                except Exception as exc:
                    raise ClusterError(
                        f"the Dask cluster failed while compositing ({type(exc).__name__}: {exc}"[:400] + "); check "
                        "that the scheduler runs, that every worker can read the images and has memory to spare, or "
                        "compose without --scheduler") from None
                yield item
        finally:
            inner.close()

    def rendered(plan, strips) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
        [plan_f] = client.scatter([plan], broadcast=True, hash=False)
        sent: dict[int, object] = {}

        def spec(k):
            v = images[k]
            if isinstance(v, np.ndarray):
                if k not in sent:
                    [sent[k]] = client.scatter([v], hash=False)
                return sent[k]
            return v

        workers = max(1, len(client.scheduler_info().get("workers", {})))
        window = IN_FLIGHT_PER_WORKER * workers
        pending: deque = deque()
        todo = iter(enumerate(strips))
        done = 0
        run = uuid.uuid4().hex[:12]

        def submit_next() -> bool:
            item = next(todo, None)
            if item is None:
                return False
            n, (y0, y1) = item
            parts = []
            for x0, x1 in _columns(plan, y1 - y0):
                specs = {k: spec(k) for k in plan.needs(y0, y1, (x0, x1))}
                # earlier strips first: the driver writes them in order
                parts.append(((x0, x1), client.submit(
                    _render_part, plan_f, run, y0, y1, (x0, x1), specs, read_options, pure=False, priority=-n, retries=2,
                    key=f"stitcher-strip-{run}-{n}-{x0}")))
            pending.append((y0, y1, parts))
            return True

        def gathered(y0, y1, parts):
            out = np.empty((y1 - y0, plan.width, plan.out_channels), plan.dtype)
            mask = np.empty((y1 - y0, plan.width), np.uint8)
            for (x0, x1), fut in parts:
                out[:, x0:x1], mask[:, x0:x1] = fut.result()
                fut.release()
            return out, mask

        try:
            while len(pending) < window and submit_next():
                pass
            while pending:
                y0, y1, parts = pending.popleft()
                out, mask = gathered(y0, y1, parts)
                submit_next()
                done += 1
                if progress is not None:
                    progress(done, len(strips))
                yield y0, y1, out, mask
        finally:
            for *_, parts in pending:
                for _, fut in parts:
                    fut.cancel()
            plan_f.release()
            for f in sent.values():
                f.release()

    return farm


def _columns(plan, rows: int) -> list[tuple[int, int]]:
    """A strip's parts (x0, x1): whole tiles, about :data:`TASK_PIXELS` each."""
    step = max(1, TASK_PIXELS // max(1, rows * plan.tile)) * plan.tile
    return [(x0, min(plan.width, x0 + step)) for x0 in range(0, plan.width, step)]


def _detect(spec, index: int, mask, cfg):
    """One image's features on a worker (the detection cascade's first pass), from its source
    (read there) or the pixels sent."""
    from ..registration.cascade import detection_megapix
    from ..registration.features import detect

    pixels = _pixels(spec, cfg.read_options)
    return detect(pixels, index, detector=cfg.detector, mask=mask, max_features=cfg.max_features,
                  work_megapix=detection_megapix(pixels.shape, cfg.first_pass_megapix, cfg.work_megapix))


def cluster_detector(client, cfg, sources: Callable) -> Callable:
    """A ``detect_on(image, mask)`` for :func:`stitcher.run.parallel.read_all` that detects each
    image's features on ``client``'s workers: ``sources(image)`` is what a worker reads for it
    (a path, or the pixels).  Returns concurrent futures; the cluster's own failures become a
    :class:`~stitcher.errors.ClusterError`, a stitch error stays itself."""
    from concurrent.futures import Future

    def failure(image, exc) -> ClusterError:
        return ClusterError(f"the Dask cluster could not detect the features of image {image.index} ({image.name}): "
                            f"{type(exc).__name__}: {exc}"[:400] + "; check that the scheduler runs and every worker "
                            "can read the images, or stitch without --scheduler")

    def detect_on(image, mask) -> Future:
        out: Future = Future()
        try:
            fut = client.submit(_detect, sources(image), image.index, mask, cfg, pure=False, retries=2,
                                key=f"stitcher-features-{uuid.uuid4().hex[:12]}-{image.index}")
        except Exception as exc:  # the scheduler gone
            out.set_exception(failure(image, exc))
            return out

        def done(f) -> None:
            try:
                out.set_result(f.result())
            except StitchError as exc:
                out.set_exception(exc)
            except BaseException as exc:  # noqa: BLE001 - the cluster's failure, said as a stitch error
                out.set_exception(failure(image, exc))
            finally:
                f.release()

        fut.add_done_callback(done)
        return out

    return detect_on


#: Candidate pairs verified in one task (a pair takes ~20 ms: one task each would be mostly overhead).
PAIRS_PER_TASK = 32


def _verify(batch, features: Mapping, shapes: Mapping, cfg, priors: Mapping) -> list:
    """Putative matches and verified geometry of a batch of pairs, on a worker."""
    from .parallel import one_thread
    from ..registration.matching import putative
    from ..registration.pairs import pair_geometry

    with one_thread():
        return [pair_geometry(features[i], features[j], putative(features[i], features[j], ratio=cfg.ratio),
                              shapes[i], cfg, shapes[j], priors.get((i, j))) for i, j in batch]


def match_pairs_on(client, feats, imgs, cands: list, cfg, report_progress, priors: Mapping | None = None) -> list:
    """:func:`stitcher.run.parallel.match_pairs` on ``client``'s workers: every image's features sent
    to the cluster once, the pairs verified in batches of :data:`PAIRS_PER_TASK`, the results in
    the candidates' order (the same geometry as on one machine: each pair's verification depends
    on its two images' features, its prior and the settings alone)."""
    priors = priors or {}
    needed = sorted({k for q in cands for k in q})
    try:
        scattered = dict(zip(needed, client.scatter([feats[k] for k in needed], hash=False)))
        futures = []
        for b in range(0, len(cands), PAIRS_PER_TASK):
            batch = cands[b:b + PAIRS_PER_TASK]
            ks = sorted({k for q in batch for k in q})
            futures.append((batch, client.submit(
                _verify, batch, {k: scattered[k] for k in ks}, {k: imgs[k].shape for k in ks}, cfg,
                {q: priors[q] for q in batch if q in priors}, pure=False, retries=2,
                key=f"stitcher-pairs-{uuid.uuid4().hex[:12]}-{b}")))
        pairs: list = []
        for batch, fut in futures:
            pairs.extend(fut.result())
            fut.release()
            report_progress("matching", len(pairs), len(cands))
        for f in scattered.values():
            f.release()
        return pairs
    except StitchError:
        raise
    except Exception as exc:  # the cluster's own failure
        raise ClusterError(f"the Dask cluster failed while verifying pairs ({type(exc).__name__}: {exc}"[:400]
                           + "); check that the scheduler runs and its workers have memory to spare, or stitch "
                           "without --scheduler") from None

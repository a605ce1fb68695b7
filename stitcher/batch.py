"""Batch stitching: every image folder under a root, as independent jobs on an executor.

Every folder under ROOT that holds at least two images is a job.  Each job runs the same
:func:`stitcher.run.files.stitch_to_files` as the ``stitch`` command and writes, under OUTDIR at the
folder's relative path, ``panorama.<ext>`` (and ``panorama_2.<ext>``, … for further panoramas),
``panorama.json`` (the report) and small ``*.thumb.jpg`` previews, every file atomically.

One execution path: jobs go to a :class:`concurrent.futures.Executor` — by default a local process
pool (each job single-threaded: more throughput than threads inside one job), or an existing Dask
cluster's executor (``distributed.Client(address).get_executor()``).  The coordinator keeps a
manifest (``OUTDIR/manifest.json``, rewritten atomically after every job) with each job's inputs'
fingerprint, settings and outcome, so a rerun skips finished jobs whose inputs and settings are
unchanged; a lock file keeps two batches off one OUTDIR.  A job that crashes its worker process is
run again alone, and recorded as failed if it crashes again.  At the end: ``summary.json`` and a
static results page, ``index.html``.
"""

from __future__ import annotations

import dataclasses
import fcntl
import fnmatch
import hashlib
import json
import os
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from ._version import __version__
from .config import StitchConfig, available_cores
from .errors import CANNOT_WRITE_MORE, InputError, OutputError, StitchError
from .io import IMAGE_SUFFIXES, OUTPUT_SUFFIXES, TEMP_MARK, write_error, write_json
from .io.read.readers import VIDEO_SUFFIXES

__all__ = ["Job", "JobResult", "BatchSummary", "discover", "stitch_batch", "run_job", "BatchLockedError"]

MANIFEST = "manifest.json"
SUMMARY = "summary.json"
INDEX = "index.html"
LOCK = ".stitcher-batch.lock"
#: A thumbnail's longer side, pixels.
THUMB_SIDE = 480


class BatchLockedError(StitchError):
    """Another batch is writing to the same output folder."""

    code = "batch_locked"


@dataclass(frozen=True)
class Job:
    """One folder to stitch.

    Attributes
    ----------
    rel : str
        The folder's path relative to the root (``"."`` for the root itself), also its outputs'
        path under OUTDIR.
    files : tuple of str
        Its images, sorted by name.
    fingerprint : str
        A digest of the images' names, sizes and modification times and of the settings.
    input_bytes : int
        The images' decoded size (height × width × channels × bytes per sample), an estimate
        of the job's memory.
    """

    rel: str
    files: tuple
    fingerprint: str
    input_bytes: int


@dataclass(frozen=True)
class JobResult:
    """What became of a job: ``status`` is ``"done"``, ``"failed"`` or ``"skipped"`` (done before,
    inputs and settings unchanged).  ``panoramas`` lists, per panorama written, its files
    (relative to OUTDIR), size, the images included and those left out with reasons."""

    rel: str
    status: str
    message: str = ""
    seconds: float = 0.0
    panoramas: tuple = ()
    fingerprint: str = ""
    code: str = ""  #: a failure's reason code (that of the StitchError, or "internal")

    def to_json(self) -> dict:
        return dataclasses.asdict(self) | {"panoramas": [dict(p) for p in self.panoramas]}


@dataclass(frozen=True)
class BatchSummary:
    """The outcome of :func:`stitch_batch`: every job's result, the counts and the wall time."""

    out_dir: Path
    results: tuple = ()
    seconds: float = 0.0
    counts: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.counts.get("failed", 0)

    def to_json(self) -> dict:
        return {"out_dir": str(self.out_dir), "seconds": round(self.seconds, 3), "counts": dict(self.counts),
                "failures": [{"folder": r.rel, "message": r.message} for r in self.results if r.status == "failed"],
                "jobs": [r.to_json() for r in self.results]}


# --------------------------------------------------------------------------------------------
# Discovery
# --------------------------------------------------------------------------------------------
def _images_in(folder: Path, pattern: str | None) -> list[Path]:
    out = []
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.name.startswith("."):
            continue
        if pattern is not None:
            if fnmatch.fnmatch(p.name.lower(), pattern.lower()):
                out.append(p)
        elif p.suffix.lower() in IMAGE_SUFFIXES + VIDEO_SUFFIXES:
            out.append(p)
    return out


def _decoded_bytes(path: Path) -> int:
    """Height × width × channels × bytes per sample of an image, from its header (0 when unknown)."""
    try:
        from PIL import Image as PILImage

        with PILImage.open(path) as im:
            w, h = im.size
            bands = len(im.getbands())
            depth = 2 if im.mode in ("I;16", "I;16B", "I;16L", "I") else 1
            return w * h * bands * depth
    except Exception:
        return 0


def fingerprint(files: list[Path], settings: dict) -> str:
    """A digest of the images (names, sizes, modification times) and the settings of a job."""
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        h.update(f"{f.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return h.hexdigest()


def discover(root: Path, out_dir: Path | None = None, *, pattern: str | None = None,
             settings: dict | None = None) -> list[Job]:
    """Every folder under ``root`` (``root`` included) holding at least two images, as jobs in
    path order; folders inside ``out_dir`` and hidden ones are passed over."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    skip = Path(out_dir).resolve() if out_dir is not None else None
    jobs = []
    for folder, dirs, _ in os.walk(root):
        here = Path(folder)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and (skip is None or (here / d).resolve() != skip))
        files = _images_in(here, pattern)
        if len(files) < 2 and not any(f.suffix.lower() in VIDEO_SUFFIXES for f in files):  # a video: its frames
            continue
        rel = here.relative_to(root).as_posix()
        jobs.append(Job(rel, tuple(str(f) for f in files), fingerprint(files, settings or {}),
                        sum(_decoded_bytes(f) for f in files)))
    return jobs


# --------------------------------------------------------------------------------------------
# One job (runs in a worker process)
# --------------------------------------------------------------------------------------------
def _fidelity_card(pano, names) -> dict | None:
    """The panorama's mean fidelity and its worst photo by name (see :mod:`stitcher.fidelity`)."""
    from .fidelity import overall

    o = overall(pano.fidelity)
    if o is None:
        return None
    return {"mean_ssim": round(o.mean_ssim, 3), "worst": names[o.worst], "worst_ssim": round(o.worst_ssim, 3)}


def _viewer_card(path: Path, out_root) -> dict:
    """A Deep Zoom output's viewer page (written beside the pyramid), relative to the results."""
    from .io.sinks.tiling import viewer_page

    page = viewer_page(path)
    if path.suffix.lower() != ".dzi" or not page.is_file():
        return {}
    return {"viewer": page.relative_to(out_root).as_posix()}


def _thumbnail(path: Path, image) -> Path:
    import cv2
    import numpy as np

    from .io import write_image

    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = (img >> 8).astype(np.uint8) if img.dtype == np.uint16 else np.clip(img * 255, 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    h, w = img.shape[:2]
    s = min(1.0, THUMB_SIDE / max(h, w))
    small = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA) if s < 1 else img
    return write_image(path, np.ascontiguousarray(small))


def run_job(job: Job, out_root: str, config: StitchConfig, ext: str = ".jpg") -> JobResult:
    """Stitch one folder's images into ``out_root/<job.rel>/`` and say what became of it.

    Never raises for a failure of the job itself (a :class:`StitchError` or any other exception
    becomes a ``"failed"`` result with the message), so one bad folder cannot stop the others.
    """
    from .run.parallel import arrays_from_the_heap, one_thread
    from .run.files import stitch_to_files

    t0 = time.perf_counter()
    out_dir = Path(out_root) / job.rel
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        out = out_dir / f"panorama{ext}"
        with one_thread(), arrays_from_the_heap():
            written = stitch_to_files([Path(f) for f in job.files], out, config, report_path=out_dir / "panorama.json")
        panoramas = []
        for path, pano in written.outputs:
            thumb = _thumbnail(path.with_name(f"{path.stem}.thumb.jpg"), pano.preview)
            names = list(pano.names)  # a video's keyframes are named video#frame
            w, h = pano.size
            panoramas.append({
                "image": path.relative_to(out_root).as_posix(),
                "thumbnail": thumb.relative_to(out_root).as_posix(),
                "report": (out_dir / "panorama.json").relative_to(out_root).as_posix(),
                "size": [int(w), int(h)],
                "projection": pano.projection.name,
                "full_turn": bool(pano.wrap),
                "included": [names[k] for k in pano.alignment.members],
                "left_out": [{"image": names[k], "reason": ex.message, "code": ex.code.value}
                             for k, ex in sorted(pano.exclusions.items())],
                "fidelity": _fidelity_card(pano, names),
                **_viewer_card(path, out_root),
            })
        return JobResult(job.rel, "done", "", time.perf_counter() - t0, tuple(panoramas), job.fingerprint)
    except StitchError as exc:
        message, code = str(exc), exc.code
    except OSError as exc:  # the job's folder or a thumbnail could not be written
        err = write_error(out_dir, exc)
        message, code = str(err), err.code
    except Exception as exc:  # a bug or an unexpected failure: recorded, the batch goes on
        message, code = f"internal error: {type(exc).__name__}: {exc}", "internal"
    try:
        out_dir.rmdir()  # only when empty: a folder that failed leaves no empty output folder
    except OSError:
        pass
    return JobResult(job.rel, "failed", message, time.perf_counter() - t0, (), job.fingerprint, code)


# --------------------------------------------------------------------------------------------
# The batch
# --------------------------------------------------------------------------------------------
class _Lock:
    """An exclusive lock on OUTDIR (``fcntl.flock``: released by the system even when the
    process is killed), holding the owner's process id."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / LOCK
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "another process"
            os.close(self.fd)
            raise BatchLockedError(f"another batch (process {owner}) is writing to {out_dir}; wait for it to finish "
                                   "or give another output folder") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, str(os.getpid()).encode(), 0)

    def release(self) -> None:
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def _remove_leftovers(out_dir: Path) -> None:
    """Temporary files an interrupted (killed) batch left behind; no other batch is writing."""
    for folder, _, names in os.walk(out_dir):
        for n in names:
            if n.startswith(".") and TEMP_MARK in n:
                Path(folder, n).unlink(missing_ok=True)


def _settings(config: StitchConfig, ext: str) -> dict:
    """The settings that decide a job's outputs (threads do not), as reports write them."""
    from .report import settings_to_json

    d = settings_to_json(config)
    d.pop("threads", None)
    return d | {"format": ext, "version": __version__}


def _memory_budget() -> int:
    """Bytes the batch may plan for: 80 % of the memory available now."""
    try:
        with open("/proc/meminfo") as f:
            info = {line.split(":")[0]: int(line.split()[1]) * 1024 for line in f}
        return int(0.8 * info.get("MemAvailable", info.get("MemFree", 0)))
    except OSError:
        return int(0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


#: A job's expected peak memory: a base, plus this many times its images' decoded size (features,
#: the rendered panorama, strips; measured ≤ 8× on the real sets).
_JOB_BASE = 300 * 2**20
_JOB_FACTOR = 8


def job_memory(job: Job) -> int:
    return _JOB_BASE + _JOB_FACTOR * job.input_bytes


def _load_manifest(out_dir: Path) -> dict:
    try:
        data = json.loads((out_dir / MANIFEST).read_text())
        return data.get("jobs", {}) if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _outputs_exist(out_dir: Path, entry: dict) -> bool:
    return all((out_dir / p[k]).is_file() for p in entry.get("panoramas", []) for k in ("image", "thumbnail", "report"))


def stitch_batch(
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    config: StitchConfig | None = None,
    *,
    executor: Executor | None = None,
    progress: Callable[[JobResult, int, int], None] | None = None,
    workers: int | None = None,
    pattern: str | None = None,
    force: bool = False,
    ext: str = ".jpg",
    memory_budget: int | None = None,
) -> BatchSummary:
    """Stitch every image folder under ``root`` into ``out_dir``.

    Parameters
    ----------
    config : StitchConfig, optional
        The settings of every job (each job runs single-threaded: its ``threads`` is ignored).
    executor : concurrent.futures.Executor, optional
        Where jobs run, e.g. a Dask cluster's ``Client(...).get_executor()`` (workers must see the
        same paths); default a local process pool of ``workers`` processes.
    progress : callable(result, finished, total), optional
        Called as each job finishes (skipped jobs too).
    workers : int, optional
        Jobs run at once (default: the number of cores; with an executor given, as many as it
        takes).  A local pool also keeps the jobs' expected memory within what the machine has.
    pattern : str, optional
        Which files are images (a glob on names, e.g. ``"*.jpg"``; default every image suffix).
    force : bool
        Redo jobs that the manifest says are done.
    ext : str
        Output format of the panoramas (``".jpg"``, ``".png"``, ``".tif"``, …).
    memory_budget : int, optional
        Bytes the jobs running at once may be expected to use (see :func:`job_memory`); default,
        for the local pool, 80 % of the memory available; with an executor given, no limit.

    Returns
    -------
    BatchSummary
        Also written to ``out_dir/summary.json``, with the results page ``out_dir/index.html``.

    Raises
    ------
    BatchLockedError
        Another batch is writing to ``out_dir``.
    InputError
        ``root`` is not a folder.
    OutputError
        ``out_dir`` took no more output (a full or read-only file system: code ``no_space`` or
        ``read_only``): no job is started after the first that could not write, the manifest
        keeps the last state it could write (every write is atomic), and the same command run
        again once there is room resumes with the folders not done.
    """
    t0 = time.perf_counter()
    root, out_dir = Path(root), Path(out_dir)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    ext = ext if ext.startswith(".") else f".{ext}"
    if ext.lower() not in OUTPUT_SUFFIXES:
        raise InputError(f"output format {ext!r}: use one of {', '.join(OUTPUT_SUFFIXES)}")
    cfg = config or StitchConfig()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        lock = _Lock(out_dir)
    except OSError as exc:
        raise write_error(out_dir, exc) from None
    try:
        _remove_leftovers(out_dir)
        local = executor is None
        n_workers = max(1, workers or available_cores())
        # each job single-threaded: jobs side by side use the cores better than threads inside one
        job_cfg = dataclasses.replace(cfg, threads=1)
        jobs = discover(root, out_dir, pattern=pattern, settings=_settings(cfg, ext))
        manifest = _load_manifest(out_dir)
        results: dict[str, JobResult] = {}
        todo: deque[Job] = deque()
        for job in jobs:
            entry = manifest.get(job.rel)
            if (not force and entry and entry.get("status") in ("done", "skipped")
                    and entry.get("fingerprint") == job.fingerprint and _outputs_exist(out_dir, entry)):
                results[job.rel] = JobResult(job.rel, "skipped", "", 0.0, tuple(entry.get("panoramas", [])),
                                             job.fingerprint)
            else:
                todo.append(job)
        total = len(jobs)

        unwritable: list[OutputError] = []  # why OUTDIR takes no more output, once it does not

        def record(result: JobResult) -> None:
            old = manifest.get(result.rel, {})
            results[result.rel] = result
            manifest[result.rel] = result.to_json() | {"finished": time.time()}
            if result.status == "done":  # outputs a previous run wrote and this one did not
                now = {p["image"] for p in result.panoramas} | {p["thumbnail"] for p in result.panoramas}
                for p in old.get("panoramas", []):
                    for k in ("image", "thumbnail"):
                        if p[k] not in now:
                            (out_dir / p[k]).unlink(missing_ok=True)
            if result.code in CANNOT_WRITE_MORE and not unwritable:
                unwritable.append(OutputError(result.message, code=result.code))
            try:
                write_json(out_dir / MANIFEST, {"version": 1, "root": str(root.resolve()), "jobs": manifest})
            except OutputError as exc:  # the manifest written last survives whole (atomic writes)
                unwritable.append(exc)
            if progress is not None:
                progress(result, len(results), total)

        def stopped() -> str:
            """Why no more jobs start (empty while OUTDIR takes output)."""
            return str(unwritable[0]) if unwritable else ""

        if progress is not None:
            for k, r in enumerate(list(results.values()), 1):
                progress(r, k, total)
        if todo:
            budget = memory_budget if memory_budget is not None else (_memory_budget() if local else None)
            _run(todo, out_dir, job_cfg, ext, executor, n_workers if (local or workers) else None, budget, record,
                 stopped)
        for job in jobs:  # the jobs a full output folder kept from starting
            if job.rel not in results:
                results[job.rel] = JobResult(job.rel, "failed", f"not started: {stopped()}", 0.0, (), job.fingerprint,
                                             unwritable[0].code)
        ordered = tuple(results[j.rel] for j in jobs)
        counts = {s: sum(r.status == s for r in ordered) for s in ("done", "failed", "skipped")}
        summary = BatchSummary(out_dir, ordered, time.perf_counter() - t0, counts)
        if not unwritable:
            try:
                write_json(out_dir / SUMMARY, summary.to_json())
                from .results_page import write_index

                write_index(out_dir, summary)
            except OutputError as exc:
                unwritable.append(exc)
        if unwritable:
            first = unwritable[0]
            raise OutputError(
                f"the batch could not write to {out_dir} ({first}); {counts['done']} of {total} folders were stitched "
                f"({counts['skipped']} unchanged), {counts['failed']} failed or were not started. Free space there "
                "(or give another output folder) and run the same command again: the folders done are kept",
                code=first.code)
        return summary
    finally:
        lock.release()


def _worker_context():
    """Worker processes forked from a fresh server process, not from this one: a process that has
    run OpenBLAS or OpenCV thread pools cannot be forked safely (a forked child that set its
    thread limits hung), and the server, with stitcher imported once, starts workers quickly."""
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["stitcher.batch", "stitcher.run.pipeline"])
    return ctx


def _job_entry():
    """The function the workers run (looked up at call time, so tests can replace it)."""
    return run_job


def _run(todo: deque, out_dir: Path, cfg: StitchConfig, ext: str, executor: Executor | None,
         limit: int | None, budget: int | None, record: Callable[[JobResult], None],
         stopped: Callable[[], str] = lambda: "") -> None:
    """Run the jobs on ``executor`` (default: local process pools), at most ``limit`` at once and
    with their expected memory within ``budget`` (a job larger than it runs alone); a job whose
    worker process died is run again alone.  Once ``stopped()`` says why (the output folder takes
    no more), no further job starts: those running finish, the rest stay in ``todo``."""
    suspects: deque[Job] = deque()  # jobs running when a worker died
    while (todo or suspects) and not stopped():
        alone = bool(suspects)
        queue = suspects if alone else todo
        pool = executor or ProcessPoolExecutor(max_workers=1 if alone else (limit or available_cores()),
                                               mp_context=_worker_context())
        running: dict[Future, Job] = {}
        try:
            while (queue and not stopped()) or running:
                cap = 1 if alone else (limit or 10**9)
                while queue and len(running) < cap and not stopped() and (
                        budget is None or not running
                        or sum(job_memory(j) for j in running.values()) + job_memory(queue[0]) <= budget):
                    job = queue.popleft()
                    running[pool.submit(_job_entry(), job, str(out_dir), cfg, ext)] = job
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for fut in done:
                    job = running.pop(fut)
                    try:
                        record(fut.result())
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            record(JobResult(job.rel, "failed", "the worker process crashed while stitching this "
                                             "folder (killed, out of memory, or a fault in a library); it crashed "
                                             "again when run alone", 0.0, (), job.fingerprint))
                        else:
                            suspects.append(job)
                    except Exception as exc:  # the executor lost the job (a Dask worker that died, …)
                        record(JobResult(job.rel, "failed", f"the job was lost: {type(exc).__name__}: {exc}", 0.0, (),
                                         job.fingerprint))
                if broken:
                    # every job still running on the broken pool is a suspect too
                    suspects.extend(running.values())
                    running.clear()
                    break
        finally:
            if executor is None:
                pool.shutdown(wait=True, cancel_futures=True)

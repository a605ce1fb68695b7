"""What the benchmarks share: where the real sets are, running a method in a fresh process with its
peak memory, and small statistics."""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["real_data_dir", "need_real_data", "set_files", "run_isolated", "Process", "run_process", "run_command",
           "pipeline_worker",
           "rotation_error", "geo", "median_err"]


#: The folder that holds ``benchmarks/`` (a source checkout).
CHECKOUT = Path(__file__).resolve().parents[1]


def real_data_dir(explicit: str | None = None) -> Path | None:
    """The real photo sets folder: ``explicit`` (``--real-data``), else ``$STITCHER_REAL_DATA``;
    None when neither is given."""
    for cand in (explicit, os.environ.get("STITCHER_REAL_DATA")):
        if cand:
            return Path(cand)
    return None


def need_real_data(explicit: str | None, set_name: str | None = None) -> Path | None:
    """The real sets folder, or None after saying on stderr how to give it."""
    root = real_data_dir(explicit)
    if root is None or not root.is_dir() or (set_name and not (root / set_name).is_dir()):
        print("real data not found: set STITCHER_REAL_DATA or pass --real-data", file=sys.stderr)
        return None
    return root


def set_files(root: Path, name: str) -> list[Path]:
    """The images of a set (its feature masks left out)."""
    from stitcher.io import list_images

    return [p for p in list_images(root / name) if not p.name.startswith("mask")]


def pipeline_worker(method: str, folder: str) -> dict:
    """Run one method on one set in this process; returns what the parent prints."""
    import cv2

    from stitcher.errors import StitchError
    from stitcher.run.pipeline import stitch

    files = set_files(Path(folder).parent, Path(folder).name)
    if method == "stitcher":
        # Libraries are imported before the clock starts, for both methods: cv2 (imported above)
        # brings its image reader with it, while stitcher reads JPEG and PNG through Pillow,
        # imported on first use (about 50 ms with its common format modules): import time, not
        # stitching, which a long-running program pays once.  `pipeline --cli` counts it.
        from PIL import Image

        Image.preinit()  # imports Pillow's JPEG, PNG, BMP, GIF and PPM modules
    t0 = time.perf_counter()
    if method == "stitcher":
        try:
            pano = stitch(files)
            out = {"included": len(pano.alignment.members), "ok": True, "size": list(pano.image.shape[:2]),
                   "rotation_error_deg": rotation_error(pano, Path(folder), files)}
        except StitchError as exc:
            out = {"included": 0, "ok": False, "error": str(exc)[:100]}
    else:
        imgs = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in files]
        st = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
        status, pano = st.stitch(imgs)
        if status == cv2.Stitcher_OK:
            out = {"included": len(st.component()), "ok": True, "size": list(pano.shape[:2])}
        else:
            out = {"included": 0, "ok": False, "error": f"status {status}"}
    out["seconds"] = time.perf_counter() - t0
    return out


def rotation_error(pano, folder: Path, files) -> float | None:
    """Median error (degrees) of the relative rotations between included views against a
    rendered set's truth; None for a set without one (or under the homography model)."""
    import json

    truth_file = folder / "truth.json"
    if not truth_file.is_file() or pano.alignment.model != "rotation":
        return None
    T = json.loads(truth_file.read_text())["images"]
    al = pano.alignment
    names = [f.name for f in files]
    R = {k: np.asarray(al.transforms[k].R) for k in al.members if names[k] in T}
    errs = []
    for a in R:
        for b in R:
            if a < b:
                D = (R[b] @ R[a].T) @ (np.array(T[names[b]]["R"]) @ np.array(T[names[a]]["R"]).T).T
                errs.append(np.degrees(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1))))
    return float(np.median(errs)) if errs else None


def run_isolated(method: str, folder: Path, peer_python: str | None = None, time_limit: float | None = None) -> dict:
    """Run the worker in a fresh process, so peak memory (max RSS) is that run's alone; a run
    longer than ``time_limit`` seconds is killed and reported as timed out."""
    if method == "stitching":
        files = set_files(folder.parent, folder.name)
        cmd = [peer_python, str(Path(__file__).parent / "peers" / "stitching_worker.py"), *map(str, files)]
    else:
        cmd = [sys.executable, "-m", "benchmarks", "_pipeline_worker", method, str(folder)]
    return run_command(cmd, time_limit)


@dataclass(frozen=True)
class Process:
    """One finished fresh process: wall seconds from start to exit, peak memory (max RSS, MB), exit
    code, what it printed, and whether ``time_limit`` stopped it."""

    wall: float
    peak_mb: float
    code: int
    stdout: str
    expired: bool = False


def run_process(cmd: list[str], env: dict | None = None, time_limit: float | None = None,
                address_space: int | None = None, cwd: str | Path | None = None) -> Process:
    """Run ``cmd`` as a fresh process and wait for it.  A run longer than ``time_limit`` seconds is
    killed; with ``address_space`` (bytes) its allocations beyond that fail (as on a machine that
    small).  Its max RSS starts from this process's size at the fork (Linux), so callers keep small."""
    import resource
    import signal
    import subprocess
    import threading

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            preexec_fn=limit if address_space else None, env=env, cwd=cwd)
    expired = threading.Event()
    timer = None
    if time_limit:
        def kill():
            expired.set()
            proc.send_signal(signal.SIGKILL)

        timer = threading.Timer(time_limit, kill)
        timer.start()
    out_text = proc.stdout.read().decode()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if timer is not None:
        timer.cancel()
    proc.returncode = os.waitstatus_to_exitcode(status)
    return Process(wall, usage.ru_maxrss / 1024.0, proc.returncode, out_text, expired.is_set())  # Linux: KB


def run_command(cmd: list[str], time_limit: float | None = None, address_space: int | None = None) -> dict:
    """Run a worker command in a fresh process (:func:`run_process`) and read the JSON line it
    prints last; with its peak memory (``peak_mb``, max RSS)."""
    import json

    # the workers run `python -m benchmarks ...`: they find this folder whatever the caller's
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(CHECKOUT), os.environ.get("PYTHONPATH")])))
    run = run_process(cmd, env, time_limit, address_space)
    if run.expired:
        res = {"included": 0, "ok": False, "error": f"timed out after {time_limit:g} s", "seconds": float(time_limit)}
    else:
        try:
            res = json.loads(run.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            res = {"included": 0, "ok": False, "error": f"crashed (exit {run.code})", "seconds": math.nan}
    res["peak_mb"] = run.peak_mb
    return res


def median_err(errs) -> float:
    e = np.asarray(errs, float)
    e = e[np.isfinite(e)]  # failed runs (no H) are counted in nf, not in the error
    return float(np.median(e)) if len(e) else math.nan


def geo(x) -> float:
    x = np.asarray(x, float)
    return float(np.exp(np.mean(np.log(x)))) if len(x) else math.nan

"""stitch_batch's throughput: the local pool with 1 and 2 workers, and a Dask cluster."""

from __future__ import annotations

import math
import time
from pathlib import Path


def bench_batch(args) -> int:
    """``stitch_batch`` over synthetic folders: 1 and 2 local workers, and a Dask LocalCluster of
    2 single-threaded worker processes against the local pool of 2."""
    import shutil
    import tempfile

    from datasets_synth.render import RotatingSpec, render_rotating
    from stitcher.batch import stitch_batch

    root = Path(args.data) if args.data else Path(tempfile.mkdtemp(prefix="stitcher-batch-"))
    for k in range(args.folders):
        d = root / "sets" / f"set_{k:02d}"
        if not (d / "truth.json").is_file():
            render_rotating(d, RotatingSpec(views=args.views, step_deg=16.0, seed=100 + k))
    print(f"# python -m benchmarks batch: {args.folders} folders of {args.views} synthetic 640x480 views; wall seconds of "
          "stitch_batch (fresh output folder each run), best of 2")

    def timed(**kw) -> float:
        best = math.inf
        for _ in range(2):
            out = root / "out"
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            s = stitch_batch(root / "sets", out, **kw)
            best = min(best, time.perf_counter() - t0)
            assert s.counts["done"] == args.folders, s.counts
        return best

    one = timed(workers=1)
    two = timed(workers=2)
    print(f"local pool, 1 worker : {one:7.2f} s  ({one / args.folders:.2f} s a folder)")
    print(f"local pool, 2 workers: {two:7.2f} s  throughput x{one / two:.2f} of 1 worker (target >= 1.7)")
    try:
        import distributed
    except ImportError:
        print('dask: not installed (pip install "stitcher[distributed]")')
        return 0
    import logging

    import dask

    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # its shutdown chatter is no result
    for label, settings in (("defaults", {}), ("quiet", DASK_QUIET)):
        with dask.config.set(settings), distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            took = timed(executor=client.get_executor())
        print(f"dask ({label}), 2 worker processes: {took:7.2f} s  overhead {100 * (took / two - 1):+.0f} % against "
              "the local pool (target <= 10 %)")
    return 0


#: Dask settings that keep a worker from slowing the stitching it runs: the nanny's
#: MALLOC_TRIM_THRESHOLD_ of 64 KiB returns freed memory to the system at once, so every large
#: temporary costs fresh page faults again (setting it at all also freezes glibc's mmap
#: threshold, which each batch job raises for itself); the profiler, memory monitor and ticks
#: take the GIL.
#: As environment variables for ``dask worker``: DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__
#: MALLOC_TRIM_THRESHOLD_=1073741824, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False, …
DASK_QUIET = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 2**30,
              "distributed.worker.profile.enabled": False,
              "distributed.worker.memory.monitor-interval": "2s",
              "distributed.admin.tick.interval": "200ms"}

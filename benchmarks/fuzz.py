"""stitch() on random synthetic sets: a panorama or a StitchError, never anything else."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def bench_fuzz(args) -> int:
    """Draw ``--runs`` random sets (datasets_synth.fuzz) and stitch each: count the panoramas,
    the StitchErrors by code and the defects (any other exception), which are listed with
    their specs.  Exit 1 when there is a defect."""
    import shutil
    import tempfile
    import time
    import traceback
    from collections import Counter

    from datasets_synth.fuzz import describe, random_spec, render_case
    from stitcher.errors import StitchError
    from stitcher.run.pipeline import stitch

    rng = np.random.default_rng(args.seed)
    counts: Counter = Counter()
    defects, included, seconds = [], [], []
    print(f"# python -m benchmarks fuzz: {args.runs} random sets (seed {args.seed}), datasets_synth.fuzz.RANGES")
    for n in range(args.runs):
        spec = random_spec(rng)
        folder = Path(tempfile.mkdtemp(prefix="stitcher-fuzz-"))
        try:
            inputs = render_case(spec, folder)
            t0 = time.perf_counter()
            try:
                pano = stitch(inputs)
                counts["panorama"] += 1
                included.append(len(pano.alignment.members) / len(inputs))
            except StitchError as exc:
                counts[f"StitchError {exc.code}"] += 1
            except Exception as exc:  # a defect
                counts["defect"] += 1
                defects.append((spec, f"{type(exc).__name__}: {exc}", traceback.format_exc(limit=-3)))
                if args.keep:
                    shutil.copytree(folder, Path(args.keep) / f"case_{n}", dirs_exist_ok=True)
            seconds.append(time.perf_counter() - t0)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        if (n + 1) % 25 == 0:
            print(f"  {n + 1} sets: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), flush=True)
    print(f"sets {args.runs}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    if included:
        print(f"panoramas include a median {100 * float(np.median(included)):.0f}% of their inputs; "
              f"stitch() took a median {float(np.median(seconds)):.2f} s (max {max(seconds):.1f} s)")
    for spec, what, tb in defects:
        print(f"DEFECT {what}\n  {describe(spec)}\n{tb}")
    return 1 if defects else 0

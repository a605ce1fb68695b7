"""Pair verification's RANSAC: the 4-point homography against the 2-point rotation."""

from __future__ import annotations

import math
import time

import numpy as np

from stitcher.geometry.homography import find_homography

from .common import need_real_data, set_files


def bench_rotation(args) -> int:
    """Both RANSAC estimators on every examined pair of real rotating sets, as pair verification
    runs them (Lowe ratios as scores, Brown & Lowe's need as the least support), the rotation
    with the focal lengths stitch() found; single-threaded, best of 3 calls each."""
    import cv2

    from stitcher.config import StitchConfig
    from stitcher.geometry.cameras import find_rotation, intrinsics
    from stitcher.io import read_image
    from stitcher.run.pipeline import stitch
    from stitcher.registration.matching import putative

    cv2.setNumThreads(1)
    root = need_real_data(args.real_data)
    if root is None:
        return 2
    print("# python -m benchmarks rotation: find_homography (4 points) vs find_rotation (2 points, focal lengths from the "
          "stitched cameras) on every examined pair, as pair verification calls them; best of 3, one thread")
    print(f"{'set':<20s} {'pairs':>5s} {'same verdict':>12s} | {'homography ms':>13s} {'samples':>8s} | "
          f"{'rotation ms':>11s} {'samples':>8s} | ratio")
    for name in args.sets or ["adobe_halfdome", "adobe_diamondhead", "parrington", "boat"]:
        files = set_files(root, name)
        pano = stitch(files, StitchConfig(model="rotation", threads=1))
        al, F = pano.alignment, pano.features
        shapes = {k: read_image(f).shape for k, f in enumerate(files)}
        th = tr = 0.0
        ih = ir = same = total = 0
        for p in pano.pairs:
            i, j = p.i, p.j
            if i not in al.members or j not in al.members:
                continue
            m = putative(F[i], F[j])
            if len(m) < 4:
                continue
            src, dst = m.points(F[i], F[j])
            need = max(15, int(np.floor(8 + 0.3 * len(m))) + 1)
            sigma = 1.0 / min(F[i].work_scale, F[j].work_scale)
            Ki, Kj = intrinsics(al.transforms[i].focal, shapes[i]), intrinsics(al.transforms[j].focal, shapes[j])
            dh = dr = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                fh = find_homography(src, dst, sigma=sigma, scores=m.scores, seed=0, min_support=need)
                dh = min(dh, time.perf_counter() - t0)
                t0 = time.perf_counter()
                fr = find_rotation(src, dst, Ki, Kj, sigma=sigma, scores=m.scores, seed=0, min_support=need)
                dr = min(dr, time.perf_counter() - t0)
            th, tr, ih, ir = th + dh, tr + dr, ih + fh.iterations, ir + fr.iterations
            total += 1
            same += (fh.success and fh.num_inliers >= need) == (fr.success and fr.num_inliers >= need)
        print(f"{name:<20s} {total:>5d} {same:>12d} | {1e3 * th:>13.0f} {ih:>8d} | {1e3 * tr:>11.0f} {ir:>8d} | "
              f"{tr / th:5.2f}", flush=True)
    return 0

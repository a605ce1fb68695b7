"""The Adobe Panoramas Data Set's ground truth (``adobe_*`` folders of the real sets): its pair
homographies, SIFT correspondences on its pairs, the error of estimated maps over each pair's
overlap, and cameras fitted to the ground truth itself (what pinhole cameras can reach)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .metrics import grid_distance

__all__ = ["adobe_pairs", "adobe_image", "adobe_correspondences", "adobe_errors", "ground_truth_cameras",
           "overlap_error"]


def adobe_pairs(set_dir: Path) -> list[tuple[int, int, np.ndarray]]:
    """``(nn, mm, H)`` for every ``homographies/HNNtoMM.txt``: H maps pixels of image NN to MM.

    The dataset's matrices use pixel centres at integers, like this project (checked: the SIFT
    fits agree best without a half-pixel shift).
    """
    out = []
    for f in sorted((set_dir / "homographies").glob("H*to*.txt")):
        m = re.fullmatch(r"H(\d+)to(\d+)\.txt", f.name)
        if m:
            out.append((int(m.group(1)), int(m.group(2)), np.loadtxt(f).reshape(3, 3)))
    return out


def adobe_image(set_dir: Path, k: int) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(set_dir / f"{set_dir.name.removeprefix('adobe_')}-{k:02d}.png")


def adobe_correspondences(set_dir: Path, detector: str = "sift"):
    """Putative SIFT matches for every ground-truth pair of an Adobe set.

    Yields ``(name, src, dst, scores, H_true, src_shape, dst_shape)``.
    """
    from stitcher.registration.features import detect
    from stitcher.registration.matching import putative

    pairs = adobe_pairs(set_dir)
    images = {k: adobe_image(set_dir, k) for k in sorted({p[0] for p in pairs} | {p[1] for p in pairs})}
    feats = {k: detect(img, k, detector=detector, work_megapix=0) for k, img in images.items()}
    for nn, mm, H in pairs:
        m = putative(feats[nn], feats[mm])
        src, dst = m.points(feats[nn], feats[mm])
        yield (f"{set_dir.name}:{nn:02d}->{mm:02d}", src, dst, m.scores, H, images[nn].shape, images[mm].shape)


def adobe_errors(set_dir: Path, maps, shapes, n: int = 20) -> list[float]:
    """For every ground-truth pair (nn, mm) of an Adobe set, the mean distance (px) over the
    pair's overlap between the true map and ``maps(nn, mm)`` — a (3, 3) homography or a function
    of points (N, 2), e.g. ``lambda p: alignment.transfer(nn, mm, p)``; pairs it gives None for
    are skipped.  ``shapes`` (h, w) by image number."""
    out = []
    for nn, mm, H in adobe_pairs(set_dir):
        est = maps(nn, mm)
        if est is not None:
            out.append(overlap_error(est, H, shapes[nn], shapes[mm], n))
    return out


def ground_truth_cameras(set_dir: Path, shape: tuple[int, int], n: int = 25):
    """Cameras fitted to an Adobe set's ground truth itself: correspondences on an n×n grid over
    the overlap of every ground-truth pair, under each pair's true homography, aligned by the
    rotation model as stitch() aligns features.  The dataset's pair maps were fitted pair by pair
    and are not exactly consistent, so no cameras reproduce them all: these show what cameras
    can reach.  Returns the Alignment (indices are the set's image numbers)."""
    from stitcher.registration.align import CameraPriors, RotationModel, align_component
    from stitcher.registration.graph import components
    from stitcher.types import Features, PairGeometry

    pairs = adobe_pairs(set_dir)
    count = max(max(a, b) for a, b, _ in pairs) + 1
    pts: dict[int, list] = {k: [] for k in range(count)}
    edges = []
    h, w = shape
    g = np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(-1, 2)
    for a, b, H in pairs:
        t = np.c_[g, np.ones(len(g))] @ H.T
        t = t[:, :2] / t[:, 2:]
        inside = (t[:, 0] >= 0) & (t[:, 0] <= w - 1) & (t[:, 1] >= 0) & (t[:, 1] <= h - 1)
        m = int(inside.sum())
        if m < 8:
            continue
        ia = np.arange(len(pts[a]), len(pts[a]) + m)
        ib = np.arange(len(pts[b]), len(pts[b]) + m)
        pts[a].extend(g[inside])
        pts[b].extend(t[inside])
        i, j, pi, pj, Hij = (a, b, ia, ib, H) if a < b else (b, a, ib, ia, np.linalg.inv(H))
        edges.append(PairGeometry(i, j, Hij / Hij[2, 2], np.stack([pi, pj], 1), m, (), True))
    feats = {k: Features(k, np.array(v, float).reshape(-1, 2), np.zeros((len(v), 1), np.float32))
             for k, v in pts.items()}
    shapes = {k: shape for k in range(count)}
    return align_component(components(count, edges)[0], edges, feats, shapes, RotationModel(CameraPriors(), feats))


def overlap_error(H_est, H_true, src_shape, dst_shape, n: int = 20) -> float:
    """Mean distance (px) between ``H_est`` (a homography, or a function of points) and
    ``H_true`` over the n×n grid points of the source image (``src_shape`` (h, w)) that the true
    map sends inside the destination image (the overlap); ``inf`` when ``H_est`` is missing."""
    return grid_distance(H_est, H_true, src_shape[1::-1], n, within=dst_shape[1::-1])

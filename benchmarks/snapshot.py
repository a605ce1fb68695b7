"""Geometry snapshots: are two versions' results the same?  A refactoring's check."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from datasets_synth.metrics import grid_distance

from .common import need_real_data, set_files

#: Maps of two snapshots agree when they are this close (mean distance over an image grid, px).
SNAPSHOT_TOLERANCE_PX = 0.01


def geometry_snapshot(root: Path, name: str) -> dict:
    """What ``stitch()`` finds on one real set, by file name: the images included, every pair's
    verdict and inliers, each panorama's maps to its reference, and a digest of the pixels."""
    import hashlib

    from stitcher.run.pipeline import stitch

    files = set_files(root, name)
    pano = stitch(files)
    names = [f.name for f in files]
    from stitcher.io import read_image

    sizes = {n: list(read_image(f).shape) for n, f in zip(names, files)}
    return {
        "included": sorted(names[k] for k in pano.alignment.members),
        "pairs": sorted([names[p.i], names[p.j], bool(p.verified), int(p.inliers)] for p in pano.pairs),
        "panoramas": [
            {"reference": names[a.reference],
             "maps": {names[k]: np.asarray(H).tolist() for k, H in a.homographies.items()}}
            for a in pano.panoramas
        ],
        "sizes": sizes,
        "image": {"shape": list(pano.image.shape), "sha256": hashlib.sha256(np.ascontiguousarray(pano.image)).hexdigest()},
    }


def compare_snapshots(old: dict, new: dict, tolerance: float = SNAPSHOT_TOLERANCE_PX) -> list[str]:
    """Differences between two :func:`geometry_snapshot` results of one set (empty: the same).

    Maps are compared by their mean distance over a grid of the image (never entry by entry)."""
    diffs = []
    for key in ("included", "pairs"):
        if old[key] != new[key]:
            diffs.append(f"{key} differ: {old[key]} -> {new[key]}")
    if len(old["panoramas"]) != len(new["panoramas"]):
        return diffs + [f"{len(old['panoramas'])} panoramas -> {len(new['panoramas'])}"]
    worst = 0.0
    for a, b in zip(old["panoramas"], new["panoramas"]):
        if a["reference"] != b["reference"] or a["maps"].keys() != b["maps"].keys():
            diffs.append(f"panorama of {a['reference']}: reference or members differ")
            continue
        for k in a["maps"]:
            h, w = old["sizes"][k][:2]
            d = grid_distance(np.array(b["maps"][k]), np.array(a["maps"][k]), (w, h))
            worst = max(worst, d)
            if not d <= tolerance:
                diffs.append(f"map of {k} moved {d:.4f} px")
    if old["image"] != new["image"]:
        diffs.append(f"panorama pixels differ (shape {old['image']['shape']} -> {new['image']['shape']})")
    return diffs


def bench_snapshot(args) -> int:
    import json

    root = need_real_data(args.real_data)
    if root is None:
        return 2
    sets = args.sets or list(SNAPSHOT_SETS)
    snaps = {name: geometry_snapshot(root, name) for name in sets}
    if args.save:
        Path(args.save).write_text(json.dumps(snaps))
        print(f"wrote the geometry of {len(snaps)} sets to {args.save}")
    if args.compare:
        old = json.loads(Path(args.compare).read_text())
        failed = 0
        for name, snap in snaps.items():
            diffs = compare_snapshots(old[name], snap) if name in old else ["not in the old snapshot"]
            failed += bool(diffs)
            print(f"{name:<20s} " + ("same (included images, pairs, maps within "
                                     f"{SNAPSHOT_TOLERANCE_PX} px, pixels)" if not diffs else "; ".join(diffs)))
        return 1 if failed else 0
    return 0


#: The sets whose results a refactoring must keep.
SNAPSHOT_SETS = ("adobe_goldengate", "adobe_halfdome", "weir", "budapest", "parrington")

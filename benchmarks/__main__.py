"""Benchmarks and profiles of stitcher against OpenCV (and peers), measured in the same run.

Usage: ``python -m benchmarks NAME [options]`` from a source checkout (``stitcher bench NAME`` runs
the same there).  Real photo sets come from ``--real-data DIR`` or ``$STITCHER_REAL_DATA``.  Each
benchmark is one module of this folder; ``common`` holds what they share.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys


def _lazy(module: str, function: str):
    """The benchmark's function, imported only when it runs (``--help`` imports none)."""
    def run(args):
        return getattr(importlib.import_module(f"benchmarks.{module}"), function)(args)

    return run


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="bench", required=True)
    r = sub.add_parser("ransac", help="find_homography vs cv2.findHomography (RANSAC, USAC_MAGSAC)")
    r.add_argument("--quick", action="store_true", help="a small subset (a few seconds)")
    r.add_argument("--profile", action="store_true", help="print where stitcher's time goes (cProfile)")
    r.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    r.add_argument("--repeats", type=int, default=0, help="repeats per case (default 5, quick 3)")
    r.add_argument("--sigma", type=float, default=1.0, help="noise level that sets the threshold √5.99·σ")
    r.add_argument("-v", "--verbose", action="store_true", help="one line per case as well")
    r.set_defaults(func=_lazy("ransac", "bench_ransac"))
    q = sub.add_parser("pipeline", help="stitcher.stitch vs cv2.Stitcher on the real photo sets")
    q.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    q.add_argument("sets", nargs="*", help="set names (default: all)")
    q.add_argument("--repeats", type=int, default=3, help="runs per method and set (default 3)")
    q.add_argument("--peer-python", default=os.environ.get("STITCHER_PEER_PYTHON"),
                   help="a Python with the stitching package installed, to add it as a peer "
                        "(default $STITCHER_PEER_PYTHON; it needs opencv-python, so not this environment)")
    q.add_argument("--cli", action="store_true",
                   help="time what a user waits for: `stitcher stitch ... -o out.jpg` and a cv2.Stitcher script, "
                        "each a fresh process, with stitcher's time by stage")
    q.add_argument("--profile", metavar="SET",
                   help="with --cli: cProfile and import times of one `stitcher stitch` run on SET")
    q.add_argument("--small", action="store_true",
                   help="with --cli: also ten small hand-held sets (2-6 photos) cut from the real and parallax sets")
    q.add_argument("--before", metavar="DIR",
                   help="with --cli: also run the stitcher of another source checkout (e.g. a worktree of the "
                        "last release), interleaved in the same run, for before/after ratios")
    q.set_defaults(func=_lazy("pipeline", "bench_pipeline"))
    o = sub.add_parser("rotation", help="pair verification's RANSAC: 4-point homography vs 2-point rotation")
    o.add_argument("sets", nargs="*", help="set names (default: halfdome, diamondhead, parrington, boat)")
    o.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    o.set_defaults(func=_lazy("rotation", "bench_rotation"))
    b = sub.add_parser("batch", help="stitch_batch throughput: 1 vs 2 local workers, and a Dask cluster")
    b.add_argument("--folders", type=int, default=8, help="synthetic folders (default 8)")
    b.add_argument("--views", type=int, default=6, help="views per folder (default 6)")
    b.add_argument("--data", help="folder for the rendered sets (kept; default a temporary folder)")
    b.set_defaults(func=_lazy("batch", "bench_batch"))
    c = sub.add_parser("scale", help="stitch() on synthetic full-turn spheres of 30 to 90 views (time per image)")
    c.add_argument("--rows", type=int, nargs="+", default=[1, 2, 3], help="rows of the spheres (default 1 2 3)")
    c.add_argument("--views", type=int, default=30, help="views per row (default 30)")
    c.add_argument("--peer-rows", type=int, nargs="*", default=[3], help="sizes cv2.Stitcher also runs on (default 3)")
    c.add_argument("--peer-limit", type=float, default=300.0, help="seconds before cv2.Stitcher is stopped (default 300)")
    c.add_argument("--data", help="folder for the rendered spheres (kept; default a temporary folder)")
    c.add_argument("--no-repeated", dest="repeated", action="store_false",
                   help="skip the largest sphere in a scene that repeats itself (pictures and a tiled floor)")
    c.set_defaults(func=_lazy("scale", "bench_scale"))
    m = sub.add_parser("compose", help="compositing at any size: a set composed again into 300 MP and 1 GP TIFFs")
    m.add_argument("--set", default="boat", help="the real set (default boat)")
    m.add_argument("--targets", type=float, nargs="+", default=[300.0, 1000.0],
                   help="output sizes in megapixels (default 300 1000)")
    m.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    m.add_argument("--skip-cv2", action="store_true", help="do not run cv2.Stitcher")
    m.add_argument("--cv2-memory", type=float, default=20.0,
                   help="GB of address space cv2.Stitcher may allocate (default 20, below this machine's memory)")
    m.add_argument("--limit", type=float, default=900.0, help="seconds before a run is stopped (default 900)")
    m.set_defaults(func=_lazy("compose", "bench_compose"))
    g = sub.add_parser("snapshot", help="save or compare what stitch() finds on real sets (a refactoring's check)")
    g.add_argument("sets", nargs="*", help="set names (default: goldengate, halfdome, weir, budapest, parrington)")
    g.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    g.add_argument("--save", metavar="FILE", help="write the snapshot to FILE (JSON)")
    g.add_argument("--compare", metavar="FILE", help="compare with a snapshot saved earlier; exit 1 on a difference")
    g.set_defaults(func=_lazy("snapshot", "bench_snapshot"))
    z = sub.add_parser("fuzz", help="stitch() on random synthetic sets: a panorama or a StitchError, never a traceback")
    z.add_argument("--runs", type=int, default=200, help="random sets (default 200)")
    z.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    z.add_argument("--keep", metavar="DIR", help="keep the sets that raised anything but a StitchError here")
    z.set_defaults(func=_lazy("fuzz", "bench_fuzz"))
    v = sub.add_parser("video", help="a panning video: keyframe selection, the stitch, and one frame a second")
    v.add_argument("--seconds", type=float, default=60.0, help="length of the rendered pan (default 60)")
    v.add_argument("--size", type=_size, default=(1920, 1080), help="WxH (default 1920x1080)")
    v.add_argument("--sweep-deg", type=float, default=180.0, help="yaw the pan turns through (default 180)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--data", help="folder for the rendered video (kept and reused; default a temporary folder)")
    v.set_defaults(func=_lazy("video", "bench_video"))
    x = sub.add_parser("parallax", help="local warps vs the global model: held-out error, warp and compose time")
    x.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    x.add_argument("sets", nargs="*", help="real set names (default: all)")
    x.add_argument("--no-real", action="store_true", help="only the parallax pairs and the synthetic hand-held walks")
    x.set_defaults(func=_lazy("parallax", "bench_parallax"))
    y = sub.add_parser("verification", help="pair verification's evidence and rule on a labelled corpus of true and "
                                            "chance pairs")
    y.add_argument("sets", nargs="*", help="set names or groups (default: all)")
    y.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    y.add_argument("--data", help="folder for the rendered sets (kept; default a temporary folder)")
    y.add_argument("--rows", metavar="FILE", help="keep the corpus's measured pairs in FILE (JSON) and read them from "
                                                  "there next time")
    y.add_argument("--refresh", action="store_true", help="measure again even when --rows FILE exists")
    y.add_argument("--fit", action="store_true", help="fit the rule's weights and the priors' log-odds on the corpus")
    y.add_argument("--work-megapix", type=float, default=None,
                   help="detection resolution to measure the corpus at (default stitcher's own)")
    y.add_argument("--first-megapix", type=float, default=None,
                   help="measure the detection cascade with this first pass (e.g. 0.3; default: one pass)")
    y.set_defaults(func=_lazy("verification", "bench_verification"))
    fd = sub.add_parser("fidelity", help="how faithfully each stitcher's panorama shows every photo (SSIM after "
                                          "finding the photo in it): stitcher, cv2.Stitcher, Hugin")
    fd.add_argument("sets", nargs="*", help="set names (default: every real and parallax set)")
    fd.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    fd.add_argument("--methods", nargs="+", choices=["stitcher", "cv2_stitcher", "hugin"],
                    help="methods to score (default all three)")
    fd.add_argument("-v", "--verbose", action="store_true", help="one line per photo as well")
    fd.add_argument("--warp-rule", action="store_true",
                    help="only --warp auto's rule: candidate rules scored on renders with depth by true-panorama fidelity")
    fd.set_defaults(func=_lazy("fidelity", "bench_fidelity"))
    ou = sub.add_parser("outputs", help="the Deep Zoom pyramid vs vips dzsave on the same TIFF (time, peak memory)")
    ou.add_argument("sizes", nargs="*", default=["16384x8192"], help="panorama sizes WxH (default 16384x8192)")
    ou.add_argument("--work", default=None, help="folder for the temporary files (default the system's)")
    ou.add_argument("--compose", action="store_true", help="also compose a rendered full turn to a TIFF and to a pyramid")
    ou.add_argument("--compose-scale", type=float, default=4.0,
                    help="the compose's --scale (default 4: about 240 MP; 8.5 makes about 1 GP)")
    ou.set_defaults(func=_lazy("outputs", "bench_outputs"))
    gp = sub.add_parser("gigapan", help="registration as a gigapan grid grows (100, 300, 1000 frames): time per frame, "
                                        "peak memory, rotation error; cv2.Stitcher on the smallest")
    gp.add_argument("frames", nargs="*", type=int, help="grid sizes in frames (default 100 300; 1000 is 25x40)")
    gp.add_argument("--data", default=None, help="folder for the rendered grids (kept; default a temporary folder)")
    gp.add_argument("--limit", type=float, default=3600.0, help="seconds before a run is stopped (default 3600)")
    gp.add_argument("--no-cv2", action="store_true", help="leave cv2.Stitcher out")
    gp.add_argument("--compose", action="store_true",
                    help="also composite the largest grid again in one process and on LocalClusters of 1 and 2 workers")
    gp.add_argument("--scale", type=float, default=1.0, help="the --scale of that compositing (default 1)")
    gp.set_defaults(func=_lazy("gigapan", "bench_gigapan"))
    hg = sub.add_parser("hugin", help="Hugin's scripted pipeline and nona+enblend vs stitcher; HEIC/raw read times")
    hg.add_argument("sets", nargs="*", help="sets of the pipeline part (default: goldengate, boat, budapest, "
                                            "halfdome and the synthetic 24-view courtyard)")
    hg.add_argument("--part", action="append", choices=["pipeline", "render", "read", "response"],
                    help="run only this part (repeatable; default pipeline, render and read)")
    hg.add_argument("--fits", type=int, default=2, help="projects fitted by Hugin for the response part (default 2)")
    hg.add_argument("--real-data", default=None, help="real photo sets folder (default $STITCHER_REAL_DATA)")
    hg.add_argument("--render-set", default="boat", help="the set whose Hugin project is rendered large (default boat)")
    hg.add_argument("--megapix", type=float, default=300.0, help="the rendered canvas's size (default 300 MP)")
    hg.add_argument("--repeats", type=int, default=5, help="reads per format (default 5)")
    hg.add_argument("--limit", type=float, default=1800.0, help="seconds before a step is stopped (default 1800)")
    hg.add_argument("--data", help="folder for the rendered courtyard (kept; default a temporary folder)")
    hg.set_defaults(func=_lazy("hugin", "bench_hugin"))
    gr = sub.add_parser("grids", help="flat work: stage grids and hand-laid scans against their truth (ASHLAR, "
                                      "m2stitch, multiview-stitcher beside it where installed)")
    gr.add_argument("--peer-python", default=os.environ.get("STITCHER_GRID_PEER_PYTHON"),
                    help="a Python with m2stitch and ASHLAR installed, to add them as peers (default $STITCHER_GRID_PEER_PYTHON)")
    gr.add_argument("--large", type=_grid, default=None, metavar="ROWSxCOLS",
                    help="instead: one grid of 1024^2 16-bit tiles this large (e.g. 30x30, 0.9 gigapixel), stitched "
                         "by a fresh process within --memory-limit 2GB: time, peak memory, errors")
    gr.add_argument("--data", default=None, help="with --large: folder for the rendered tiles (kept and reused)")
    gr.set_defaults(func=_lazy("grids", "bench_grids"))
    mo = sub.add_parser("models", help="model=auto's choice (planar or not, which map) on a labelled corpus, with "
                                       "the error rates of the rule and its neighbours")
    mo.add_argument("--real-data", default=None, help="the real sets folder (default $STITCHER_REAL_DATA)")
    mo.set_defaults(func=_lazy("models", "bench_models"))
    br = sub.add_parser("brackets", help="bracketed sets: stitcher's fused and radiance panoramas against their truth, "
                                         "beside Hugin's scripted pipeline")
    br.add_argument("sets", nargs="*", help="park, interior, sunset, warehouse (default: all)")
    br.add_argument("--data", default=None, help="folder for the rendered sets (kept and reused)")
    br.add_argument("--no-hugin", action="store_true", help="leave Hugin's pipeline out")
    br.add_argument("--time-limit", type=float, default=600.0, help="seconds a run may take (default 600)")
    br.add_argument("--json", default=None, help="also write the measurements to this JSON file")
    br.set_defaults(func=_lazy("brackets", "bench_brackets"))
    gh = sub.add_parser("ghosts", help="the ghost rule of bracketed stacks on a labelled corpus (ghosts pasted into "
                                       "the bracketed sets), with the error rates of the rule and its neighbours")
    gh.add_argument("sets", nargs="*", help="park, interior, sunset, warehouse (default: all)")
    gh.add_argument("--data", default=None, help="folder for the rendered sets (kept and reused)")
    gh.add_argument("--seed", type=int, default=0, help="where the ghosts go (default 0)")
    gh.add_argument("--json", default=None, help="also write the tallies to this JSON file")
    gh.set_defaults(func=_lazy("ghosts", "bench_ghosts"))
    pp = sub.add_parser("people", help="figures that move between shots (datasets_synth.people): ghosts, cut and "
                                       "doubled figures of stitcher's seams, Hugin's enblend beside them")
    pp.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3],
                    help="the rendered sets (default 0 1 2 3; none: only the pasted ones)")
    pp.add_argument("--data", default=None, help="folder for the rendered sets (kept and reused)")
    pp.add_argument("--no-hugin", action="store_true", help="leave Hugin's pipeline out")
    pp.add_argument("--time-limit", type=float, default=600.0, help="seconds a Hugin step may take (default 600)")
    pp.add_argument("--json", default=None, help="also write the measurements to this JSON file")
    pp.add_argument("--real", action="store_true", help="also the real and parallax sets with figures pasted in")
    pp.add_argument("--moving", action="store_true", help="also --remove-moving on turns shot with much overlap, "
                                                         "hugin_stacker --mode median beside it")
    pp.add_argument("--moving-seeds", type=int, nargs="+", default=[0, 1], help="those turns (default 0 1)")
    pp.add_argument("--paste-seed", type=int, default=0, help="where the pasted figures go (default 0)")
    pp.add_argument("--rules", action="store_true", help="also score the disagreement rule and its neighbours on the "
                                                        "rendered and pasted sets (missed and false shares)")
    pp.add_argument("--real-data", default=None, help="the real sets (default $STITCHER_REAL_DATA); its sibling "
                                                      "parallax/ is read too")
    pp.set_defaults(func=_lazy("people", "bench_people"))
    return p


def _grid(text: str) -> tuple[int, int]:
    rows, cols = text.lower().split("x")
    return int(rows), int(cols)


def _size(text: str) -> tuple[int, int]:
    w, _, h = text.lower().partition("x")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # internal: one isolated run of a benchmark's worker, in a fresh process
    if argv[:1] == ["_pipeline_worker"]:
        from .common import pipeline_worker

        print(json.dumps(pipeline_worker(argv[1], argv[2])))
        return 0
    if argv[:1] == ["_video_select_worker"]:
        from .video import _select_worker

        print(json.dumps(_select_worker(argv[1])))
        return 0
    if argv[:1] == ["_video_cut_worker"]:
        from .video import _cut_worker

        print(json.dumps(_cut_worker(argv[1], argv[2])))
        return 0
    if argv[:1] == ["_compose_worker"]:
        from .compose import _compose_worker

        print(json.dumps(_compose_worker(argv[1], argv[2], float(argv[3]))))
        return 0
    if argv[:1] == ["_cv2_compose_worker"]:
        from .compose import _cv2_compose_worker

        print(json.dumps(_cv2_compose_worker(argv[1], float(argv[2]), float(argv[3]))))
        return 0
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

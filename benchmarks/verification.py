"""``bench verification``: pair verification's evidence on a labelled corpus of true and chance pairs.

The corpus: rendered sets with their truth (turns whose scene repeats itself — the same poster on
several walls, identical façades, a tiled floor —, strips over foliage in the wind, water under a
bare sky, low texture, motion blur, low resolution, hand-held walks with depth, a blurred video
pan), the real photo sets (``$STITCHER_REAL_DATA``; labelled by the Adobe sets' ground-truth
homographies and by reference alignments of every set, ``benchmarks/labels/real_sets.json``),
the parallax pairs and the real videos beside them (``../parallax``, ``../video``; a video's pairs
are labelled by its own motion track, measured on every frame).  Every pair of every set is
verified as ``stitch()`` verifies it; a pair is *true* when its homography maps the overlap within
max(3 px, 1 % of the width) of the truth (2 % for real sets and 12 % of the width for videos,
whose truth is coarser), *chance* when it is 5 % of the width or more off (or the views do not
overlap at all), and left out in between.

Printed: per set, the pairs by label and verdict; each measure's distribution for both labels;
the rule's errors (true pairs rejected, chance pairs admitted) by pair verification alone and
after the match graph (``stitch()``'s registration: the consensus and loop checks); with
``--fit``, the logistic model's weights fitted on the corpus and the priors' measured log-odds
(what :mod:`stitcher.registration.evidence` holds).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .common import CHECKOUT, real_data_dir

LABELS = CHECKOUT / "benchmarks" / "labels" / "real_sets.json"


@dataclass(frozen=True)
class Case:
    """One set of the corpus: its name, group (what kind of content), inputs (paths) and its
    truth: ``truth(images, i, j) -> (map, share)``, where ``map`` sends points (N, 2) of image i
    to where image j truly shows them (nan where it does not), or None when unknown, and
    ``share`` is the share of image i that image j truly shows; and the tolerance (pixels, as a
    share of the width) within which a correspondence is true."""

    name: str
    group: str
    inputs: tuple
    truth: object
    tolerance: float = 0.01


# --------------------------------------------------------------------------------------------
# Labels: a pair is true when its inliers are true correspondences
# --------------------------------------------------------------------------------------------
def _grid(shape, n: int = 20) -> np.ndarray:
    h, w = shape[:2]
    return np.stack(np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n)), -1).reshape(-1, 2)


def _map(H, p):
    q = np.c_[p, np.ones(len(p))] @ np.asarray(H, float).T
    with np.errstate(all="ignore"):
        return q[:, :2] / q[:, 2:], q[:, 2]


def label_pair(case: Case, images, feats, g) -> tuple[str, float | None, float | None]:
    """``(label, true share, median error px)`` of a verified-or-not pair ``g``: *true* when at
    least 70 % of its inliers land within the case's tolerance (at least 3 px) of where the truth
    puts their partners, *chance* when at most 30 % do (or the truth says the views do not
    overlap), unsure (``?``) between; ``none`` / ``missed`` for a pair without a consensus whose
    views do not / do overlap."""
    true_map, share = case.truth(images, g.i, g.j)
    if g.H is None or not len(g.pairs):
        return ("none" if not share else "missed"), share, None
    if true_map is None:
        return "?", share, None
    xi = feats[g.i].keypoints[g.pairs[:, 0]]
    xj = feats[g.j].keypoints[g.pairs[:, 1]]
    with np.errstate(all="ignore"):
        e = np.linalg.norm(true_map(xi) - xj, axis=1)
    e = np.where(np.isfinite(e), e, np.inf)  # a partner where the truth sees nothing is wrong
    tol = max(3.0, case.tolerance * images[g.i].shape[1])
    right = float(np.mean(e <= tol))
    err = float(np.median(e))
    if right >= 0.7:
        return "true", share, err
    if right <= 0.3 or not share:
        return "chance", share, err
    return "?", share, err


def _inside(q, z, shape) -> np.ndarray:
    h, w = shape[:2]
    return (z > 0) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)


def _homography_truth(H_true, shape_i, shape_j):
    def true_map(p):
        q, z = _map(H_true, p)
        return np.where(_inside(q, z, shape_j)[:, None], q, np.nan)

    q, z = _map(H_true, _grid(shape_i))
    return true_map, float(_inside(q, z, shape_j).mean())


def _camera_map(cam_i, cam_j) -> np.ndarray:
    Ki, Ri = np.array(cam_i["K"], float), np.array(cam_i["R"], float)
    Kj, Rj = np.array(cam_j["K"], float), np.array(cam_j["R"], float)
    return Kj @ Rj @ Ri.T @ np.linalg.inv(Ki)


def rotating_truth(truth: dict):
    T = truth["images"]

    def of(images, i, j):
        a, b = images[i], images[j]
        return _homography_truth(_camera_map(T[a.name], T[b.name]), a.shape, b.shape)

    return of


def depth_truth(folder: Path, truth: dict):
    """Every pixel's true partner, from the views' depth maps (occlusion included)."""
    from datasets_synth.depth import true_correspondence

    def of(images, i, j):
        a, b = images[i], images[j]

        def true_map(p):
            return true_correspondence(folder, truth, a.name, b.name, p)

        return true_map, float(np.isfinite(true_map(_grid(a.shape))).all(1).mean())

    return of


def reference_truth(entry: dict, adobe: list | None = None):
    """A real set's truth: the pair's ground-truth homography where the Adobe data set gives one,
    else the map its reference alignment (cameras or homographies to a reference) implies."""
    ims = entry["images"]
    known = {(a, b): H for a, b, H in (adobe or [])}

    def of(images, i, j):
        a, b = images[i], images[j]
        na, nb = a.name, b.name
        H_true = None
        if adobe is not None:
            ka, kb = int(Path(na).stem.split("-")[-1]), int(Path(nb).stem.split("-")[-1])
            if (ka, kb) in known:
                H_true = known[ka, kb]
            elif (kb, ka) in known:
                H_true = np.linalg.inv(known[kb, ka])
        if H_true is None and na in ims and nb in ims:
            if entry["model"] == "rotation":
                H_true = _camera_map(ims[na], ims[nb])
            else:
                H_true = np.linalg.inv(np.array(ims[nb]["H"], float)) @ np.array(ims[na]["H"], float)
        return (None, None) if H_true is None else _homography_truth(H_true, a.shape, b.shape)

    return of


def track_truth(track: np.ndarray):
    """A real video's truth, from its own motion track (every frame's content offset,
    full-resolution pixels): image j shows image i's point x near x + (track_j − track_i); the
    labels' tolerance is wide (the track is a translation, the views turn and the camera moves)."""

    def of(images, i, j):
        a, b = images[i], images[j]
        h, w = a.shape[:2]
        d = track[b.frame] - track[a.frame]

        def true_map(p):
            q = p + d
            return np.where(_inside(q, np.ones(len(q)), b.shape)[:, None], q, np.nan)

        return true_map, max(0.0, 1 - abs(d[0]) / w) * max(0.0, 1 - abs(d[1]) / h)

    return of


# --------------------------------------------------------------------------------------------
# The corpus
# --------------------------------------------------------------------------------------------
def _turn(**kw):
    from datasets_synth.render import RotatingSpec

    return RotatingSpec(views=12, full_turn=True, focal=361.7, jitter_deg=1.0, gain_range=(0.8, 1.2), **kw)


def _strip(**kw):
    from datasets_synth.render import RotatingSpec

    kw.setdefault("views", 6)
    kw.setdefault("step_deg", 22.0)
    return RotatingSpec(**kw)


#: Rendered rotating sets: (name, group, spec).  Turns whose scene repeats itself are where
#: chance pairs pass; the strips hold the true pairs that keep a small share of their overlap.
def rendered_specs():
    return [
        ("posters-1", "repeated", _turn(repeat=3, seed=1)),
        ("posters-4", "repeated", _turn(repeat=4, seed=4)),
        ("facades-2", "repeated", _turn(pattern="facades", seed=2)),
        ("facades-5", "repeated", _turn(pattern="facades", seed=5)),
        ("floor-2", "repeated", _turn(pattern="floor", seed=2)),
        ("floor-posters-3", "repeated", _turn(pattern="floor", repeat=3, seed=3)),
        ("foliage-3", "foliage", _strip(texture="foliage", wind_px=2.5, seed=3)),
        ("foliage-blur-8", "foliage", _strip(texture="foliage", wind_px=2.0, blur_px=8.0, seed=8)),
        ("water-4", "water", _strip(texture="water", seed=4)),
        ("water-9", "water", _strip(texture="water", step_deg=28.0, seed=9)),
        ("lowtex-5", "low texture", _strip(texture="lowtex", seed=5)),
        ("lowtex-10", "low texture", _strip(texture="lowtex", step_deg=26.0, seed=10)),
        ("blur-6", "blur", _strip(blur_px=24.0, seed=6)),
        ("blur-lowtex-11", "blur", _strip(texture="lowtex", blur_px=12.0, seed=11)),
        ("lowres-7", "low resolution", _strip(size=(320, 180), focal=230.0, seed=7)),
        ("lowres-foliage-12", "low resolution", _strip(size=(320, 240), focal=240.0, texture="foliage", wind_px=1.0,
                                                       seed=12)),
    ]


def rendered_cases(work: Path) -> list[Case]:
    from datasets_synth.render import CourtyardSpec, HandheldSpec, render_courtyard, render_handheld, render_rotating

    cases = []
    for name, group, spec in rendered_specs():
        folder = work / name
        truth = render_rotating(folder, spec)
        cases.append(Case(name, group, tuple(sorted(folder.glob("view_*.png"))), rotating_truth(truth)))
    for walk, seed, size in ((0.1, 0, (640, 480)), (0.25, 0, (640, 480)), (0.2, 5, (640, 480)), (0.25, 1, (640, 480)),
                             (0.1, 2, (640, 480)), (0.15, 7, (480, 360)), (0.3, 3, (640, 480))):
        name = f"handheld-{walk:g}m-{seed}"
        folder = work / name
        truth = render_handheld(folder, HandheldSpec(walk=walk, seed=seed, size=size, focal=520.0 * size[0] / 640))
        cases.append(Case(name, "depth", tuple(sorted(folder.glob("hand_*.png"))), depth_truth(folder, truth)))
    for offset, radius, seed in ((0.55, 4.5, 1), (0.3, 6.0, 4), (0.65, 4.5, 1), (0.55, 4.0, 1),
                                 (0.55, 4.5, 2)):  # hand-held turns at arm's length
        name = f"courtyard-{offset:g}m-{radius:g}m-{seed}"
        folder = work / name
        truth = render_courtyard(folder, CourtyardSpec(views=24, offset=offset, radius=radius, wobble=0.1, seed=seed,
                                                       depth=True))
        cases.append(Case(name, "depth", tuple(sorted(folder.glob("view_*.png"))), depth_truth(folder, truth)))
    return cases


def video_cases(work: Path, real: Path | None) -> list[Case]:
    """The rendered blurred pan (labels from its truth) and the real videos beside the real sets
    (labels from their motion tracks)."""
    from datasets_synth.video import VideoSpec, render_video

    cases = []
    path = work / "blurred_pan.mp4"
    truth = render_video(path, VideoSpec(seconds=5.0, size=(960, 540), focal=699.0, sweep_deg=200.0, exposure=0.8,
                                         jerk_share=0.15, seed=3))
    cases.append(Case("video-blurred-pan", "video", (path,), _video_truth(truth)))
    folder = None if real is None else real.parent / "video"
    if folder is not None and folder.is_dir():
        for p in sorted(folder.glob("*.mp4")):
            cases.append(Case(f"video-{p.stem}", "real video", (p,), "track", 0.12))
    return cases


def _video_truth(truth: dict):
    K = np.array(truth["K"], float)
    frames = truth["frames"]

    def of(images, i, j):
        a, b = images[i], images[j]
        Ra, Rb = np.array(frames[a.frame]["R"]), np.array(frames[b.frame]["R"])
        return _homography_truth(K @ Rb @ Ra.T @ np.linalg.inv(K), a.shape, b.shape)

    return of


def real_cases(real: Path | None) -> list[Case]:
    from datasets_synth.adobe import adobe_pairs
    from stitcher.io import list_images

    if real is None or not real.is_dir():
        return []
    labels = json.loads(LABELS.read_text())
    cases = []
    for name in sorted(labels):
        folder = real / name
        if not folder.is_dir():
            continue
        files = tuple(p for p in list_images(folder) if not p.name.startswith("mask"))
        adobe = adobe_pairs(folder) if name.startswith("adobe_") else None
        cases.append(Case(name, "real", files, reference_truth(labels[name], adobe), 0.02))
    par = real.parent / "parallax"
    for name in ("railtracks", "temple"):
        if (par / name).is_dir():  # the standard pairs of the parallax-stitching papers: one true pair each
            cases.append(Case(name, "parallax", tuple(list_images(par / name)), "consensus"))
    return cases


# --------------------------------------------------------------------------------------------
# Running pair verification on a case
# --------------------------------------------------------------------------------------------
def case_rows(case: Case, cfg) -> tuple[list[dict], dict]:
    """Every pair of ``case`` verified as :func:`stitcher.stitch` verifies it, with its label;
    and the set's registration (``{"admitted": chance pairs still verified after the match graph,
    "lost": true pairs not verified after it}``)."""
    from stitcher.io import as_image
    from stitcher.io.read.video import expand_videos
    from stitcher.run.pipeline import _camera_priors
    from stitcher.registration.align import register
    from stitcher.registration.cascade import detection_megapix, second_pass
    from stitcher.registration.features import detect
    from stitcher.registration.graph import components
    from stitcher.registration.matching import putative
    from stitcher.registration.pairs import pair_geometry
    from stitcher.registration.priors import pair_priors

    items, videos = expand_videos(list(case.inputs), cfg.frame_overlap)
    images = [as_image(it, k) for k, it in enumerate(items)]
    if case.truth == "track":
        case = replace(case, truth=track_truth(videos[0].track))
    megapix = [detection_megapix(im.shape, cfg.first_pass_megapix, cfg.work_megapix) for im in images]
    feats = [detect(im.pixels, k, detector=cfg.detector, work_megapix=megapix[k], max_features=cfg.max_features)
             for k, im in enumerate(images)]
    priors = pair_priors(images)
    n = len(images)
    everyone = [(i, j) for i in range(n) for j in range(i + 1, n)]

    def verify(i, j):
        return pair_geometry(feats[i], feats[j], putative(feats[i], feats[j], ratio=cfg.ratio), images[i].shape, cfg,
                             images[j].shape, priors.get((i, j)))

    found = {q: verify(*q) for q in everyone}
    redo = []
    if cfg.cascade:  # the cascade's second pass, as stitch() runs it
        def redetect(todo):
            for k in todo:
                feats[k] = detect(images[k].pixels, k, detector=cfg.detector, work_megapix=cfg.work_megapix,
                                  max_features=cfg.max_features)

        again, redo = second_pass([found[q] for q in everyone], cfg.min_inliers, redetect,
                                  lambda todo: [verify(*q) for q in todo],
                                  {k for k in range(n) if megapix[k] == cfg.work_megapix})
        found = dict(zip(everyone, again))
    rows, pairs = [], []
    for i, j in everyone:
        g = found[i, j]
        pairs.append(g)
        if case.truth == "consensus":
            lab, share, err = ("true" if g.H is not None else "missed"), None, None
        else:
            lab, share, err = label_pair(case, images, feats, g)
        row = {"set": case.name, "group": case.group, "i": i, "j": j, "names": [images[i].name, images[j].name],
               "label": lab, "share": share, "err": err, "verified": g.verified,
               "code": None if g.code is None else g.code.value, "inliers": g.inliers,
               "H": None if g.H is None else np.asarray(g.H).tolist(), "shapes": [images[i].shape, images[j].shape],
               "redetected": [i in redo, j in redo]}
        if g.evidence is not None:
            ev = g.evidence
            row.update(support=ev.support, inlier_support=ev.inliers / max(ev.overlap_features, 1),
                       coverage=ev.coverage, photometric=ev.photometric, agreement=ev.agreement, prior=ev.prior,
                       motion=ev.motion, score=ev.score, parallax=ev.parallax)
        rows.append(row)
    groups = [g for g in components(n, pairs) if len(g) > 1]
    after = {}
    if groups:
        try:
            _, final = register(groups, pairs, dict(enumerate(feats)), {k: im.shape for k, im in enumerate(images)}, cfg,
                                _camera_priors(images, cfg))
            after = {(p.i, p.j): p.verified for p in final}
        except Exception as exc:  # noqa: BLE001 - a StitchError ends that set's graph stage, reported
            print(f"  {case.name}: registration failed ({type(exc).__name__}: {exc})", file=sys.stderr)
    for r in rows:
        r["after_graph"] = bool(after.get((r["i"], r["j"]), False))
    return rows, {}


def collect(work: Path, real: Path | None, cfg, only: list[str] | None = None) -> list[dict]:
    cases = rendered_cases(work) + video_cases(work, real) + real_cases(real)
    rows = []
    for case in cases:
        if only and case.name not in only and case.group not in only:
            continue
        t0 = time.perf_counter()
        got, _ = case_rows(case, cfg)
        rows += got
        print(f"  {case.name}: {len(got)} pairs in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return rows


# --------------------------------------------------------------------------------------------
# Fitting and reporting
# --------------------------------------------------------------------------------------------
#: Rejected true pairs listed in full (the rest are counted by set).
SHOW = 12

FEATURES = ("log_support", "strong_support", "photometric", "agreement", "coverage", "parallax")


def design(rows: list[dict]) -> np.ndarray:
    from stitcher.registration.evidence import features_of

    return np.array([[features_of(r["support"], r["photometric"], r.get("agreement"), r["coverage"],
                                  r.get("parallax", 0.0))[k] for k in FEATURES] for r in rows])


def fit_logistic(X: np.ndarray, y: np.ndarray, weight: np.ndarray, l2: float = 1.0, rounds: int = 100) -> np.ndarray:
    """Weights (bias first) of an L2-regularised logistic regression by Newton's method (IRLS),
    each row weighted by ``weight``."""
    A = np.c_[np.ones(len(X)), X]
    w = np.zeros(A.shape[1])
    reg = l2 * np.eye(A.shape[1])
    reg[0, 0] = 0.0
    for _ in range(rounds):
        p = 1 / (1 + np.exp(-A @ w))
        g = A.T @ (weight * (p - y)) + reg @ w
        Hm = (A * (weight * p * (1 - p))[:, None]).T @ A + reg
        step = np.linalg.solve(Hm, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def balanced(rows: list[dict]) -> np.ndarray:
    """Row weights under which each kind of content (``group``) weighs the same within each label,
    and the two labels the same: no kind the corpus happens to hold many pairs of (a 24-view
    hand-held turn has 276) sets the rule, and the fit gives the likelihood ratio (even prior
    odds)."""
    from collections import Counter

    count = Counter((r["group"], r["label"]) for r in rows)
    w = np.array([1.0 / count[(r["group"], r["label"])] for r in rows])
    true = np.array([r["label"] == "true" for r in rows])
    for side in (true, ~true):
        w[side] *= 0.5 * len(rows) / w[side].sum()
    return w


def passes_bar(r: dict, bar: float = 0.2) -> bool:
    """Whether a row's pair passes the overlap-support bar (SIFT's fifth of the overlap's features,
    or the local model's allowance for parallax: the bar with 1.15 times H's inliers)."""
    return r["inlier_support"] >= bar or (r["support"] >= bar and r["support"] >= 1.15 * r["inlier_support"])


def _quantiles(v) -> str:
    v = np.asarray([x for x in v if x is not None and math.isfinite(x)], float)
    if not len(v):
        return "—"
    q = np.quantile(v, [0, 0.1, 0.5, 0.9, 1])
    return " ".join(f"{x:6.2f}" for x in q) + f"  (n={len(v)})"


def report_rows(rows: list[dict], fit: bool) -> int:
    from stitcher.registration import evidence as E

    labelled = [r for r in rows if r["label"] in ("true", "chance")]
    scored = [r for r in labelled if "support" in r]
    print("\n## Pairs by set (true / chance among those with a consensus; verified by pair verification, "
          "after the match graph)")
    print(f"{'set':28} {'group':15} {'true':>5} {'ok':>4} {'graph':>5} {'chance':>6} {'adm':>4} {'graph':>5}")
    for name in dict.fromkeys(r["set"] for r in rows):
        rs = [r for r in labelled if r["set"] == name and r["code"] not in ("few_matches", "no_consensus")]
        t = [r for r in rs if r["label"] == "true"]
        c = [r for r in rs if r["label"] == "chance" and "support" in r]
        print(f"{name:28} {rs[0]['group'] if rs else '':15} {len(t):5d} {sum(r['verified'] for r in t):4d} "
              f"{sum(r['after_graph'] for r in t):5d} {len(c):6d} {sum(r['verified'] for r in c):4d} "
              f"{sum(r['after_graph'] for r in c):5d}")
    print("\n## Each measure, by label (min, 10 %, median, 90 %, max) over the pairs that reached the rule")
    for key in ("support", "inlier_support", "coverage", "photometric", "agreement", "parallax", "motion", "score"):
        for lab in ("true", "chance"):
            print(f"{key:15} {lab:7} {_quantiles([r.get(key) for r in scored if r['label'] == lab])}")
    print("\n## The rule's errors")
    t = [r for r in labelled if r["label"] == "true" and r["code"] not in ("few_matches", "no_consensus")]
    t8 = [r for r in t if r.get("support", 0) >= 0.08]
    c = [r for r in scored if r["label"] == "chance"]
    rep = [r for r in c if r["group"] == "repeated"]
    print(f"true pairs verified: {sum(r['verified'] for r in t)}/{len(t)} (support >= 8 %: "
          f"{sum(r['verified'] for r in t8)}/{len(t8)}); after the match graph {sum(r['after_graph'] for r in t)}/{len(t)}")
    print(f"chance pairs admitted by pair verification: {sum(r['verified'] for r in c)}/{len(c)} "
          f"(repeated-content scenes {sum(r['verified'] for r in rep)}/{len(rep)}); after the match graph "
          f"{sum(r['after_graph'] for r in c)}/{len(c)} (repeated {sum(r['after_graph'] for r in rep)}/{len(rep)})")
    seen = {}
    for r in rows:
        if "redetected" in r:
            seen[(r["set"], r["i"])], seen[(r["set"], r["j"])] = r["redetected"]
    if seen:
        print(f"detection cascade: {sum(seen.values())}/{len(seen)} images detected again at the work resolution "
              f"(the rest only at the first pass's)")
    below = [r for r in scored if not passes_bar(r)]
    bt = [r for r in below if r["label"] == "true"]
    bc = [r for r in below if r["label"] == "chance"]
    print(f"below the overlap-support bar (a fifth of the overlap's features), where the evidence decides: "
          f"{sum(r['verified'] for r in bt)}/{len(bt)} true pairs verified, {sum(r['verified'] for r in bc)}/{len(bc)} "
          f"chance pairs admitted; above it, {sum(passes_bar(r) for r in c)} chance pairs pass and are the match "
          "graph's to take out")
    missed = [r for r in t8 if not r["verified"]]
    if missed:
        from collections import Counter

        print("  true pairs of 8 % support or more rejected, by set: " + ", ".join(
            f"{name} {n}" for name, n in Counter(r["set"] for r in missed).most_common()))
    for r in missed[:SHOW]:
        print(f"  rejected true  {r['set']}:{r['names'][0]}-{r['names'][1]} support {r['support']:.2f} coverage "
              f"{r['coverage']:.2f} photometric {r['photometric']:.2f} agreement {r.get('agreement', math.nan):.2f} "
              f"prior {r.get('prior') or '-'} score {r['score']:+.1f}" if "support" in r else
              f"  rejected true  {r['set']}:{r['names'][0]}-{r['names'][1]} ({r['code']})")
    # the chance pairs the evidence admitted below the bar, and any the match graph kept
    for r in c:
        if (r["verified"] and not passes_bar(r)) or r["after_graph"]:
            print(f"  admitted chance {r['set']}:{r['names'][0]}-{r['names'][1]} support {r['support']:.2f} coverage "
                  f"{r['coverage']:.2f} photometric {r['photometric']:.2f} agreement {r.get('agreement', math.nan):.2f} "
                  f"score {r['score']:+.1f}" + (" (below the bar)" if not passes_bar(r) else "")
                  + (" (still verified after the match graph)" if r["after_graph"] else " (taken out by the match graph)"))
    if fit:
        y = np.array([r["label"] == "true" for r in scored], float)
        missing = {k: round(float(np.mean([np.median([r[k] for r in scored if r["label"] == lab and r[k] is not None
                                                      and math.isfinite(r[k])]) for lab in ("true", "chance")])), 2)
                   for k in ("photometric", "agreement", "coverage")}
        print(f"\nMISSING = {missing}  (the midpoint of the two labels' medians)")
        print(f"the chance pairs' 90th percentile of support: {np.quantile([r['support'] for r in c], 0.9):.2f} "
              f"(STRONG_SUPPORT = {E.STRONG_SUPPORT})")
        E.MISSING.update(missing)
        w = fit_logistic(design(scored), y, balanced(scored))
        print("\n## Fitted logistic model of the local evidence (paste into stitcher/registration/evidence.py WEIGHTS)")
        print("WEIGHTS = {" + ", ".join(f'"{k}": {v:.3f}' for k, v in zip(("bias",) + FEATURES, w)) + "}")
        s = np.c_[np.ones(len(scored)), design(scored)] @ w
        bar = np.array([passes_bar(r) for r in scored])
        print(f"on the corpus, the model alone at 0: true rejected {int(((s < 0) & (y == 1)).sum())}/{int(y.sum())}, "
              f"chance admitted {int(((s >= 0) & (y == 0)).sum())}/{int((1 - y).sum())}; below the bar it verifies "
              f"{int(((s >= 0) & (y == 1) & ~bar).sum())}/{int(((y == 1) & ~bar).sum())} true and "
              f"{int(((s >= 0) & (y == 0) & ~bar).sum())}/{int(((y == 0) & ~bar).sum())} chance pairs")
        for kind in ("sequence", "video"):
            k = [r for r in scored if r.get("prior") == kind and (kind != "video" or (r.get("motion") or 0) <= E.MOTION_TOLERANCE)]
            nt, nc = sum(r["label"] == "true" for r in k), sum(r["label"] == "chance" for r in k)
            print(f"prior {kind}: {nt} true, {nc} chance pairs; log-odds log(({nt}+1)/({nc}+1)) = "
                  f"{math.log((nt + 1) / (nc + 1)):.2f}")
    chance_admitted = sum(r["after_graph"] for r in c if r["group"] == "repeated")
    return 1 if chance_admitted else 0


def bench_verification(args) -> int:
    from stitcher.config import StitchConfig

    real = real_data_dir(args.real_data)
    cfg = StitchConfig(**{k: v for k, v in (("work_megapix", args.work_megapix), ("first_megapix", args.first_megapix))
                          if v is not None})
    if args.rows and Path(args.rows).is_file() and not args.refresh:
        rows = json.loads(Path(args.rows).read_text())
    else:
        with tempfile.TemporaryDirectory(prefix="bench_verification_") as tmp:
            work = Path(args.data) if args.data else Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            print(f"# python -m benchmarks verification: the labelled corpus (renders in {work}; real sets "
                  f"{real or 'not given: set STITCHER_REAL_DATA'})", flush=True)
            rows = collect(work, real, cfg, args.sets)
        if args.rows:
            Path(args.rows).write_text(json.dumps(rows))
    return report_rows(rows, args.fit)

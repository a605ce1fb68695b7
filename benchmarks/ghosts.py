"""The ghost rule of bracketed stacks on a labelled corpus, with its error rates and its neighbours'.

The corpus is the four bracketed sets of :mod:`benchmarks.brackets` (rendered with their truth),
each stack's brackets aligned as ``stitch`` aligns them.  Into one bracket of each stack (not the
reference shot, chosen at random) two person-sized boxes are pasted: a flat colour of a random
radiance (log-uniform over 2⁻⁶…2⁴ times mid-grey), shown through the set's true response at that
bracket's exposure, with the render's noise, and the shot re-encoded as a JPEG (quality 95).

For each rule (:func:`stitcher.compositing.hdr.ghost_masks` with its parameters):

- **missed**: the share of the ghost pixels the rule lets through (pixels of a box whose value
  differs from the clean shot's by more than 8 levels; the rule must flag them);
- **false**: the share of the clean pixels (non-reference brackets, outside the boxes grown by
  8 px) that the rule flags; each costs the bracket there, in a set with no ghost at all;
- **residue**: the fused stack's mean difference from the clean render's fused stack inside the
  boxes, in 8-bit levels (a ghost left is tens of levels);
- **radiance**: the clean stacks' radiance (no boxes), log2-luminance RMSE against the truth on
  each stack's own pixels, after one global scale (the rule's false alarms cost this).
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import cv2
import numpy as np

#: The rules compared: name → ghost_masks keyword arguments (None: the truth).  The first is the one in use.
RULES = {
    "noise 0.35, smallest 5 (the rule)": dict(noise=0.35, smallest=5),
    "noise 0.35, no size test (before)": dict(noise=0.35, smallest=0),
    "noise 0.5, no size test": dict(noise=0.5, smallest=0),
    "noise 0.35, smallest 3": dict(noise=0.35, smallest=3),
    "noise 0.35, smallest 9": dict(noise=0.35, smallest=9),
    "noise 0.25, smallest 5": dict(noise=0.25, smallest=5),
    "noise 0.5, smallest 5": dict(noise=0.5, smallest=5),
    "noise 0.35, smallest 5, bound 2": dict(noise=0.35, smallest=5, bound_factor=2.0),
    "the boxes themselves (truth)": None,
}


def _stacks(data: Path, names: list[str]):
    """(set name, truth, plan, stack, shots, inside, reference position) of every stack."""
    from stitcher import StitchConfig
    from stitcher.io import as_image
    from stitcher.run.brackets import _warped, plan_brackets

    from .brackets import _render, _sets

    sets = _sets()
    cfg = StitchConfig()
    for name in names:
        files, truth = _render(name, sets[name], data)
        plan = plan_brackets(files, cfg)
        for stack in plan.stacks:
            imgs = {k: as_image(files[k], k, cfg.read_options) for k in stack.members}
            shots, inside = _warped(imgs, stack)
            yield name, truth, plan, stack, files, shots, inside, stack.members.index(stack.reference)


def _paste(shot: np.ndarray, truth: dict, exposure: float, rng) -> tuple[np.ndarray, list[tuple]]:
    from datasets_synth.brackets import response

    h, w = shot.shape[:2]
    u8 = np.clip(np.rint(shot * 255), 0, 255).astype(np.uint8)
    boxes = []
    for _ in range(2):
        bw, bh = w // 8, h // 3
        x0, y0 = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        colour = rng.uniform(0.2, 1.0, 3) * 0.18 * 2.0 ** rng.uniform(-6, 4)
        v = response(colour * exposure, truth["curve"]) * 255 + rng.normal(0, 1.0, (bh, bw, 3))
        u8[y0:y0 + bh, x0:x0 + bw] = np.clip(np.rint(v), 0, 255)
        boxes.append((x0, y0, bw, bh))
    ok, enc = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return cv2.imdecode(enc, cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0, boxes


def _true_luminance(truth: dict, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The true log2 luminance (H, W) of photo ``name``'s pixels, and where the brackets record it."""
    from datasets_synth.brackets import recordable, true_radiance, view_rays

    true = true_radiance(truth, view_rays(truth, name), name)
    return np.log2(true.mean(2)), recordable(true, truth)


def _stack_rmse(rad: np.ndarray, true: tuple[np.ndarray, np.ndarray]) -> tuple[float, int]:
    log_lum, ok = true
    d = np.log2(np.maximum(rad.mean(2)[ok], 1e-9)) - log_lum[ok]
    return float(np.sum((d - np.median(d)) ** 2)), int(ok.sum())


def bench_ghosts(args) -> int:
    from stitcher.compositing.hdr import TRUSTED, deghost, fuse, ghost_masks, merge_radiance

    data = Path(args.data or Path(tempfile.gettempdir()) / "stitcher_bench_brackets")
    data.mkdir(parents=True, exist_ok=True)
    names = args.sets or ["park", "interior", "sunset", "warehouse"]
    rng = np.random.default_rng(args.seed)
    tally = {r: dict(missed=0, ghost=0, false=0, clean=0, residue=[], sq=0.0, n=0, unjudged=0) for r in RULES}
    stacks = 0
    for name, truth, plan, stack, files, shots, inside, ref in _stacks(data, names):
        stacks += 1
        k = int(rng.choice([i for i in range(len(shots)) if i != ref]))
        exposure = truth["images"][Path(files[stack.members[k]]).name]["exposure"]
        pasted, boxes = _paste(shots[k], truth, exposure, rng)
        ghosted = list(shots)
        ghosted[k] = pasted
        h, w = shots[0].shape[:2]
        in_box, near = np.zeros((h, w), bool), np.zeros((h, w), bool)
        for x0, y0, bw, bh in boxes:
            in_box[y0:y0 + bh, x0:x0 + bw] = True
            near[max(0, y0 - 8):y0 + bh + 8, max(0, x0 - 8):x0 + bw + 8] = True
        differs = in_box & (np.abs(pasted - shots[k]).max(2) > 8 / 255)
        true = _true_luminance(truth, Path(files[stack.reference]).name)
        # pixels no rule of this kind can judge: the ghost's bracket untrusted there in every channel
        lo, hi = TRUSTED
        judged = ((pasted > lo) & (pasted < hi)).any(2)
        for rule, kw in RULES.items():
            t = tally[rule]
            # the pasted stack: ghosts caught, and what the fused stack shows in the boxes
            if kw is None:  # the truth: the pasted boxes themselves
                agree = [np.ones((h, w), bool) if i != k else ~near for i in range(len(shots))]
            else:
                agree = ghost_masks(ghosted, stack.log_exposures, plan.response, ref, **kw)
            t["missed"] += int((differs & agree[k]).sum())
            t["ghost"] += int(differs.sum())
            t["unjudged"] += int((differs & ~judged).sum())
            fixed = deghost(ghosted, stack.log_exposures, plan.response, ref, agree)
            clean_agree = [np.ones((h, w), bool)] * len(shots) if kw is None else \
                ghost_masks(shots, stack.log_exposures, plan.response, ref, **kw)
            clean_fixed = deghost(shots, stack.log_exposures, plan.response, ref, clean_agree)
            got, want = fuse(fixed, inside), fuse(clean_fixed, inside)
            t["residue"].append(float(np.abs(got - want)[in_box].mean() * 255))
            # the clean stack: false alarms, and its radiance against the truth
            for i, a in enumerate(clean_agree):
                if i != ref:
                    t["false"] += int((~a & ~near).sum())
                    t["clean"] += int((~near).sum())
            sq, n = _stack_rmse(merge_radiance(clean_fixed, stack.log_exposures, plan.response, inside), true)
            t["sq"] += sq
            t["n"] += n
    print(f"# python -m benchmarks ghosts: {stacks} stacks of {', '.join(names)}, one bracket of each with two "
          "pasted ghosts (seed %d)" % args.seed)
    t0 = next(iter(tally.values()))
    print(f"{100 * t0['unjudged'] / max(t0['ghost'], 1):.2f} % of the ghost pixels are where the ghost's bracket is "
          f"near black or white in every channel (no rule here can judge them; they count as missed)")
    print(f"{'rule':38s} {'missed %':>9s} {'false %':>8s} {'residue':>8s} {'radiance':>9s}")
    for rule, t in tally.items():
        print(f"{rule:38s} {100 * t['missed'] / max(t['ghost'], 1):9.2f} {100 * t['false'] / max(t['clean'], 1):8.2f} "
              f"{np.mean(t['residue']):8.2f} {math.sqrt(t['sq'] / max(t['n'], 1)):9.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps({r: {k: v for k, v in t.items()} for r, t in tally.items()}, indent=1))
    return 0

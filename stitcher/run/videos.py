"""A video's keyframes that do not match their neighbours: frames between them, decoded, detected
and matched until the video holds together or is found to cut (:func:`bridge_video_gaps`)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

from ..config import StitchConfig
from ..io import Image, SourceCache, as_image
from ..io.read.video import FrameRef, with_pixels
from ..registration.features import detect
from ..registration.graph import components
from ..registration.priors import pair_priors
from .parallel import Progress, match_pairs, ordered, pool_threads_only

__all__ = ["bridge_video_gaps", "BRIDGING_ROUNDS"]


#: Rounds of frames taken between keyframes that do not match (each round halves the gaps left,
#: so a cut in a gap of up to 64 frames is found to the frame).
BRIDGING_ROUNDS = 6


def bridge_video_gaps(imgs: list[Image], feats: list, pairs: list, videos: tuple, cfg: StitchConfig,
                       pool: ThreadPoolExecutor, cache: SourceCache, progress: Progress):
    """Where two keyframes next to each other in a video do not belong to one set of verified
    pairs, the frame midway between them (:func:`~stitcher.io.read.video.between`) is decoded, detected and
    matched with the keyframes around it, up to ``BRIDGING_ROUNDS`` times; frames next to each
    other that still do not match are a cut (the video gives several panoramas).  Each round
    decodes the video again up to the last frame it wants.  Returns the
    images, features and pairs with the added frames after the others, and the videos' summaries
    with what was added and why (``VideoSummary.added``)."""
    from ..io.read.video import between

    added: dict[str, list[dict]] = {v.path: list(v.added) for v in videos}
    by_path = {v.path: v for v in videos}
    for _ in range(BRIDGING_ROUNDS):
        group = {m: g for g, members in enumerate(components(len(imgs), pairs)) for m in members}
        verdict = {(p.i, p.j): p for p in pairs}
        wanted: list[tuple[FrameRef, dict]] = []
        for path, summary in by_path.items():
            keys = sorted((im.frame, k) for k, im in enumerate(imgs) if im.frame is not None and str(im.path) == path)
            for (fa, a), (fb, b) in zip(keys, keys[1:]):
                if group[a] == group[b]:
                    continue
                p = verdict.get((min(a, b), max(a, b)))
                why = (p.reason or "not matched") if p is not None else "not matched"
                ref = between(summary, fa, fb)
                if ref is None:
                    if not any(e.get("cut") == [fa, fb] for e in added[path]):
                        added[path].append({"cut": [fa, fb], "why": f"frames {fa} and {fb} do not match ({why}): "
                                                                     "the video cuts there"})
                    continue
                wanted.append((ref, {"frame": ref.frame, "between": [fa, fb],
                                     "why": f"keyframes {fa} and {fb} do not match ({why})"}))
        if not wanted:
            break
        refs = with_pixels([ref for ref, _ in wanted], range(len(wanted)))
        first = len(imgs)
        new = [cache.keep(as_image(ref, first + n)) for n, ref in enumerate(refs)]
        found = ordered(pool, [(lambda im=im: detect(im.pixels, im.index, detector=cfg.detector,
                                                      work_megapix=cfg.work_megapix, max_features=cfg.max_features))
                               for im in new], "features", progress)
        imgs, feats = imgs + new, feats + found
        priors = pair_priors(imgs)
        cands = sorted(q for q in priors if q[1] >= first)  # each added frame with the keyframes around it
        with pool_threads_only(cfg.workers):
            pairs = pairs + match_pairs(feats, imgs, cands, cfg, pool, progress, priors)
        for ref, entry in wanted:
            added[str(ref.path)].append(entry)
    return imgs, feats, pairs, tuple(replace(v, added=tuple(added[v.path])) for v in videos)

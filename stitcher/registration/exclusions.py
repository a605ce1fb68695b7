"""Why images are left out of a panorama, in words that say what to try, with a code each."""

from __future__ import annotations

from ..config import StitchConfig
from ..io import Image
from ..types import Alignment, Exclusion, Features, PairGeometry, Reason
from .features import MIN_SIDE, too_small

__all__ = ["exclusions", "no_pair_message", "featureless", "FEW_FEATURES"]

def best_pair_of(k: int, pairs: list[PairGeometry]) -> PairGeometry | None:
    mine = [p for p in pairs if k in (p.i, p.j)]
    return max(mine, key=lambda p: (p.inliers, p.matches)) if mine else None


#: Fewer features than this: an image is named as featureless rather than as unmatched.
FEW_FEATURES = 15


def featureless(f: Features) -> bool:
    return len(f.keypoints) < FEW_FEATURES


def no_pair_message(imgs: list[Image], feats, pairs: list[PairGeometry], cfg: StitchConfig) -> str:
    best = max(pairs, key=lambda p: (p.inliers, p.matches), default=None)
    names = ", ".join(im.label for im in imgs)
    blank = [im.label for im, f in zip(imgs, feats) if featureless(f)]
    detail = f"; {', '.join(blank)} {'has' if len(blank) == 1 else 'have'} (almost) no features" if blank else ""
    if best is not None:
        detail += (f"; the best pair, {imgs[best.i].label} and {imgs[best.j].label}, had "
                  f"{best.matches} putative matches and was rejected: {best.reason}")
    return (f"no two images share a verified overlap ({names}){detail}. Check that the photos overlap "
            f"by at least ~20%, try --detector akaze or a higher --work-megapix (now {cfg.work_megapix:g})")


def exclusions(imgs, feats, pairs, main: Alignment, alignments: list[Alignment],
                cfg: StitchConfig) -> dict[int, Exclusion]:
    out = {}
    for k, im in enumerate(imgs):
        if k in main.members:
            continue
        if too_small(im.shape):
            out[k] = Exclusion(Reason.TOO_SMALL, (
                f"{im.label} is only {im.shape[1]}x{im.shape[0]} pixels: too small to match (an image needs at least "
                f"{MIN_SIDE} pixels each way)"))
            continue
        if featureless(feats[k]):  # no match could be verified: say why first
            out[k] = Exclusion(Reason.FEATURELESS, (
                f"{im.label} has only {len(feats[k].keypoints)} {cfg.detector.upper()} features (a blank, "
                "blurred or featureless image, or its mask leaves too little); it cannot be matched"))
            continue
        other = next((a for a in alignments[1:] if k in a.members), None)
        if other is not None:
            mates = ", ".join(imgs[m].label for m in other.members if m != k)
            out[k] = Exclusion(Reason.SEPARATE, f"{im.label} forms a separate panorama with {mates}, with no "
                                                "verified match to the main panorama")
            continue
        best = best_pair_of(k, pairs)
        if best is None:
            out[k] = Exclusion(Reason.NO_OVERLAP, f"{im.label} was not matched with any image")
        else:
            partner = best.j if best.i == k else best.i
            out[k] = Exclusion(Reason.NO_OVERLAP, f"{im.label} shares no verified match with any other image; best "
                                                  f"candidate {imgs[partner].label}: {best.reason}")
    return out

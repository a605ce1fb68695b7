"""Why images are left out of a panorama, in words that say what to try, with a code each."""

from __future__ import annotations

from ..config import StitchConfig
from ..io import Image
from ..types import Alignment, Exclusion, Features, PairGeometry, Reason
from .features import MIN_SIDE, too_small

__all__ = ["exclusions", "no_pair_message", "featureless", "FEW_FEATURES", "listed"]


def best_pair_of(k: int, pairs: list[PairGeometry]) -> PairGeometry | None:
    mine = [p for p in pairs if k in (p.i, p.j)]
    return max(mine, key=lambda p: (p.inliers, p.matches)) if mine else None


#: Fewer features than this: an image is named as featureless rather than as unmatched.
FEW_FEATURES = 15


def featureless(f: Features) -> bool:
    return len(f.keypoints) < FEW_FEATURES


#: Names a message lists at most before it says how many more.
LISTED = 10


def listed(labels: list[str], most: int = LISTED) -> str:
    """``labels`` joined by commas, the first ``most`` of them and then how many more."""
    if len(labels) <= most:
        return ", ".join(labels)
    return ", ".join(labels[:most]) + f" and {len(labels) - most} more"


def no_pair_message(imgs: list[Image], feats, pairs: list[PairGeometry], cfg: StitchConfig) -> str:
    """Why no panorama came out, naming every image once: the best pair and why it was
    rejected, the other images with features, those with (almost) none."""
    # the best pair among images with features (a pair with a blank image says nothing more)
    best = max((p for p in pairs if not featureless(feats[p.i]) and not featureless(feats[p.j])),
               key=lambda p: (p.inliers, p.matches), default=None)
    named = set() if best is None else {best.i, best.j}
    parts = []
    if best is not None:
        parts.append(f"the best pair, {imgs[best.i].label} and {imgs[best.j].label}, had {best.matches} putative "
                     f"matches and was rejected: {best.reason}")
    order = sorted((k for k in range(len(imgs)) if k not in named), key=lambda k: imgs[k].index)
    others = [imgs[k].label for k in order if not featureless(feats[k])]
    blank = [imgs[k].label for k in order if featureless(feats[k])]
    if others:
        parts.append(f"{listed(others)} matched no better" if best is not None else listed(others))
    if blank:
        parts.append(f"{listed(blank)} {'has' if len(blank) == 1 else 'have'} (almost) no features")
    return (f"no two images share a verified overlap: {'; '.join(parts)}. Check that the photos overlap "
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

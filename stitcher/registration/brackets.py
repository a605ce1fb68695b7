"""Bracketed stacks: the shots of one camera position at different exposures, found and aligned.

A photographer who brackets shoots each position 3–5 times, 1–2 EV apart, in quick succession;
the stacks are found as Hugin's and PTGui's are:

1. **From EXIF** (:func:`exif_groups`): in capture order, a shot joins the stack before it when
   it comes from the same camera within a few seconds of the previous shot's end and its exposure
   (ExposureTime × ISO / FNumber², with the ExposureBiasValue where the time is missing) differs
   from every exposure already in the stack by at least a third of a stop; a repeated exposure or
   a pause starts a new stack.
2. **Confirmed by the images** (:func:`align_stack`): each shot is compared with the stack's
   reference shot (the best exposed: most pixels neither dark nor clipped), first by the phase
   correlation of their thumbnails (another view is rejected there), then by features at a low
   resolution; it
   stays in the stack only when a homography with enough inliers maps it close to the identity
   (a tripod: the identity itself; hand-held: the map, as ``align_image_stack`` finds it) and its
   brightness against the reference's goes the way its exposure says.  A shot that fails is a
   photo of its own.

Registration then sees one image per stack, matched between stacks and given one pose
(:mod:`stitcher.run.brackets`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..io.read.image import Image
from .features import detect, to_gray8
from .matching import putative

__all__ = ["Stack", "exif_groups", "looks_alike", "align_stack", "well_exposed", "MAX_GAP_S", "MIN_STEP_EV"]

#: Seconds a bracket may follow the end of the shot before it (continuous drive, long exposures).
MAX_GAP_S = 3.0
#: Exposures of one stack differ by at least this many stops.
MIN_STEP_EV = 1 / 3
#: A shot's map to its reference moves no corner further than this share of the diagonal.
MAX_MOVE = 0.08
#: Inliers a hand-held shot's map to its reference needs.
MIN_INLIERS = 25
#: Phase correlation of a shot's thumbnail with its reference's (log-brightness gradients) below
#: this: not the same view, rejected before features are detected.  Measured: true brackets
#: (tripod and hand-held to 1°, 2 EV apart, 18 shots) 0.56–0.97; the two stacks EXIF proposes in
#: the hand-held palace turn (auto exposure, 7 shots) 0.02–0.14.
MIN_CORRELATION = 0.3


@dataclass(frozen=True)
class Stack:
    """One camera position's brackets.

    Attributes
    ----------
    members : tuple of int
        Indices of the shots (as given to :func:`align_stack`), darkest first.
    reference : int
        The best-exposed shot (one of ``members``): the stack's pixels are on its grid.
    log_exposures : tuple of float
        ln relative exposure of each member (EXIF), in ``members``' order.
    maps : tuple of (3, 3) ndarray
        Each member's full-resolution pixels (x, y) → the reference's (identity on a tripod).
    """

    members: tuple[int, ...]
    reference: int
    log_exposures: tuple[float, ...]
    maps: tuple[np.ndarray, ...]

    @property
    def span_ev(self) -> float:
        """Stops between the darkest and the brightest shot."""
        return (max(self.log_exposures) - min(self.log_exposures)) / math.log(2)


def exif_groups(images: Sequence[Image]) -> list[list[int]]:
    """Candidate stacks (lists of indices into ``images``, of two or more shots each) from the
    EXIF exposure and capture time; images without both are in none."""
    timed = [k for k, im in enumerate(images) if im.taken is not None and im.exposure is not None
             and im.exposure.value is not None]
    timed.sort(key=lambda k: (images[k].taken, k))
    groups: list[list[int]] = []
    current: list[int] = []
    for k in timed:
        im = images[k]
        if current:
            prev = images[current[-1]]
            gap = im.taken - prev.taken - (prev.exposure.time_s or 0.0)
            stops = [abs(math.log2(im.exposure.value / images[j].exposure.value)) for j in current]
            joins = (im.camera == prev.camera and gap <= MAX_GAP_S and min(stops) >= MIN_STEP_EV - 1e-6
                     and im.shape == prev.shape)
            if not joins:
                if len(current) > 1:
                    groups.append(current)
                current = []
        current.append(k)
    if len(current) > 1:
        groups.append(current)
    return groups


def well_exposed(pixels: np.ndarray) -> float:
    """Share of an image's pixels (grey, 0–1 scaled) that are neither near black nor clipped."""
    a = np.asarray(pixels)
    if a.ndim == 3:
        a = a[..., :3].mean(2)
    scale = 255.0 if a.dtype == np.uint8 else (65535.0 if a.dtype == np.uint16 else 1.0)
    v = a / scale
    return float(((v > 0.04) & (v < 0.96)).mean())


def _corner_move(H: np.ndarray, shape: tuple[int, int]) -> float:
    """Largest move of the image's corners under H, as a share of its diagonal."""
    h, w = shape
    c = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    p = np.c_[c, np.ones(4)] @ H.T
    p = p[:, :2] / p[:, 2:3]
    return float(np.linalg.norm(p - c, axis=1).max() / math.hypot(w, h))


def _brighter(a: np.ndarray, b: np.ndarray) -> float:
    """ln of the median brightness ratio of grey images ``a`` / ``b`` where both are mid-tones."""
    ok = (a > 12) & (a < 243) & (b > 12) & (b < 243)
    if ok.sum() < 100:
        ok = (a > 2) & (b > 2)
    if not ok.any():
        return 0.0
    return float(np.median(np.log(a[ok].astype(np.float64) + 1) - np.log(b[ok].astype(np.float64) + 1)))


def _correlation(a: np.ndarray, b: np.ndarray, side: int = 128) -> tuple[float, float]:
    """Phase correlation of two grey images' thumbnails (longest side ``side``), on the gradients
    of their log brightness (an exposure change scales brightness, so it shifts log brightness
    and leaves its gradients): (the shift's length as a share of the diagonal, the peak)."""
    scale = side / max(a.shape)

    def prep(g: np.ndarray) -> np.ndarray:
        t = np.log1p(cv2.resize(g, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32))
        return np.hypot(cv2.Sobel(t, cv2.CV_32F, 1, 0), cv2.Sobel(t, cv2.CV_32F, 0, 1))

    A, B = prep(a), prep(b)
    (dx, dy), peak = cv2.phaseCorrelate(A, B, cv2.createHanningWindow(A.shape[::-1], cv2.CV_32F))
    return float(math.hypot(dx, dy) / scale / math.hypot(*a.shape)), float(peak)


def looks_alike(thumbnails: Sequence[np.ndarray], exposures: Sequence[float]) -> bool:
    """Whether any shot of a candidate stack looks like the same view as the one next to it in
    exposure (grey thumbnails, e.g. a JPEG decoded at an eighth of its size): the phase
    correlation test of :func:`align_stack`, before any image is decoded whole.  A group EXIF
    proposes from a hand-held turn fails here at the cost of its thumbnails."""
    order = np.argsort(exposures)
    for a, b in zip(order, order[1:]):
        move, peak = _correlation(thumbnails[b], thumbnails[a])
        if peak >= MIN_CORRELATION and move <= MAX_MOVE:
            return True
    return False


def align_stack(images: Sequence[Image], group: Sequence[int], megapix: float = 0.3) -> tuple[Stack | None, list[int]]:
    """Confirm a candidate stack by its images and find each shot's map to the reference.

    The reference is the best exposed of the middle exposures (the one or two at the median).
    The other shots are confirmed in order of their distance in stops from it, each against the
    confirmed shot nearest to it in exposure (its map then composed with that shot's), so a
    bracket 4 EV from the reference is compared with one 2 EV from it, as alike as brackets get.

    Returns ``(stack, left)``: the stack (None when fewer than two shots confirm) and the shots
    that did not confirm (photos of their own)."""
    from ..geometry.homography.estimation import find_homography

    by_exposure = sorted(group, key=lambda k: images[k].exposure.value)
    n = len(by_exposure)
    middle = by_exposure[(n - 1) // 2:n // 2 + 1]
    ref = max(middle, key=lambda k: well_exposed(images[k].pixels))
    greys = {k: to_gray8(images[k].pixels) for k in group}
    feats = {ref: detect(greys[ref], ref, work_megapix=megapix)}
    kept, maps, left = [ref], {ref: np.eye(3)}, []

    def stops(a: int, b: int) -> float:
        return abs(math.log2(images[a].exposure.value / images[b].exposure.value))

    for k in sorted((k for k in group if k != ref), key=lambda k: stops(k, ref)):
        base = min(kept, key=lambda j: stops(k, j))  # the confirmed shot nearest in exposure
        grey, base_grey = greys[k], greys[base]
        ln_exp = math.log(images[k].exposure.value / images[base].exposure.value)
        # brightness must follow the exposure (a brighter exposure, a brighter image)
        bright = _brighter(grey, base_grey)
        if abs(ln_exp) > 0.3 and np.sign(bright) != np.sign(ln_exp):
            left.append(k)
            continue
        move, peak = _correlation(grey, base_grey)  # the same view at all? (cheap, before features)
        if peak < MIN_CORRELATION or move > MAX_MOVE:
            left.append(k)
            continue
        f = detect(grey, k, work_megapix=megapix)  # every confirmed shot's features are in feats
        m = putative(f, feats[base])
        H, move = None, math.inf
        if len(m.pairs) >= MIN_INLIERS:
            fit = find_homography(f.keypoints[m.pairs[:, 0]], feats[base].keypoints[m.pairs[:, 1]], sigma=1.5,
                                  scores=m.scores, seed=0)
            if fit.success and int(fit.inliers.sum()) >= MIN_INLIERS:
                H = maps[base] @ fit.H
                H = H / H[2, 2]
                move = _corner_move(H, images[k].shape)
        if H is None or move > MAX_MOVE:
            left.append(k)
            continue
        feats[k] = f
        # a tripod's shots: the identity when the map moves nothing by more than half a pixel
        if move * math.hypot(*images[k].shape) < 0.5:
            H = np.eye(3)
        kept.append(k)
        maps[k] = H
    if len(kept) < 2:
        return None, list(group)
    kept.sort(key=lambda k: images[k].exposure.value)
    log_exp = tuple(math.log(images[k].exposure.value) for k in kept)
    return Stack(tuple(kept), ref, log_exp, tuple(maps[k] for k in kept)), left

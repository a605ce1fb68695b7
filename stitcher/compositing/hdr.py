"""Bracketed exposures: the camera's response, radiance, exposure fusion and ghosts.

A stack is the brackets of one camera position (:mod:`stitcher.registration.brackets`), its shots
already warped onto its reference shot's pixels.  From the stacks come:

- **the response** (:func:`estimate_response`): Debevec & Malik's least-squares solve for the
  log inverse response ``g(z) = ln E + ln t`` of each channel, from pixels sampled across the
  stacks, with the exposures ``t`` the EXIF tags give (a raw's response is linear: no solve);
- **radiance** (:func:`merge_radiance`): each pixel's ``exp(g(z) − ln t)`` averaged over the
  brackets with a hat weight that trusts mid-tones and ignores clipped values;
- **an exposure-fused picture** (:func:`fuse`): Mertens, Kautz & Van Reeth's blend of the brackets
  weighted by contrast, saturation and well-exposedness, through the multi-band blender, so
  each part of the picture comes from the brackets that show it best, with no response at all;
- **ghosts** (:func:`ghost_masks`): where a bracket's radiance disagrees with the reference
  shot's by more than noise (a person moved between shots), that bracket is left out there, so
  one exposure decides, as hugin_hdrmerge's deghosting does.

Arrays are (H, W, 3) float32 scaled 0–1 unless said otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .blending import MultiBandBlender

__all__ = ["Response", "deghost", "sample_stack", "estimate_response", "linear_response", "merge_radiance", "fusion_weights", "fuse",
           "ghost_masks", "tone_map"]

#: Values within this of black or white (0–1) say nothing of the radiance.
CLIP = 0.02
#: The values a bracket is trusted over when brackets are compared (ghosts): a JPEG's values
#: near white ring around clipped areas (a clipped window comes out 0.93-0.98), and near black
#: they are noise.
TRUSTED = (0.05, 0.9)


@dataclass(frozen=True)
class Response:
    """A camera's log inverse response per channel: ``log_inverse[c, z]`` = ln exposure of value
    ``z`` (0–255 bins of the 0–1 range) in channel ``c`` (:func:`linear_response` for raws and
    float inputs)."""

    log_inverse: np.ndarray  # (channels, 256) float64

    def exposure(self, values: np.ndarray) -> np.ndarray:
        """ln exposure (H, W, C) of values (H, W, C) 0–1 (interpolated between the bins)."""
        z = np.clip(values, 0.0, 1.0) * 255.0
        lo = np.floor(z).astype(np.int64)
        hi = np.minimum(lo + 1, 255)
        t = (z - lo).astype(np.float32)
        out = np.empty(values.shape, np.float32)
        for c in range(values.shape[2]):
            g = self.log_inverse[min(c, len(self.log_inverse) - 1)].astype(np.float32)
            out[..., c] = g[lo[..., c]] * (1 - t[..., c]) + g[hi[..., c]] * t[..., c]
        return out

    def value(self, log_exposure: np.ndarray) -> np.ndarray:
        """Values 0–1 (H, W, C) of ln exposures (H, W, C): the response itself (clipped at its ends)."""
        out = np.empty(log_exposure.shape, np.float32)
        z = np.arange(256) / 255.0
        for c in range(log_exposure.shape[2]):
            g = self.log_inverse[min(c, len(self.log_inverse) - 1)]
            out[..., c] = np.interp(log_exposure[..., c], g, z)
        return out


def deghost(shots: Sequence[np.ndarray], log_times: Sequence[float], response: Response, reference: int,
            agree: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The brackets with their ghosts replaced: where bracket k disagrees with the reference
    (``agree[k]`` False, :func:`ghost_masks`), its pixels become what the reference shows there,
    taken to bracket k's exposure through the response, so the reference decides there (and no
    band of a blend carries the ghost)."""
    ref_ln = response.exposure(shots[reference]) - np.float32(log_times[reference])
    out = []
    for k, (s, lt) in enumerate(zip(shots, log_times)):
        if k == reference or agree[k].all():
            out.append(s)
            continue
        s = s.copy()
        bad = ~agree[k]
        s[bad] = response.value((ref_ln[bad] + np.float32(lt))[None])[0]
        out.append(s)
    return out


def linear_response(channels: int = 3) -> Response:
    """The response of linear data (raws): exposure = value."""
    z = np.maximum(np.arange(256) / 255.0, 1e-4)
    return Response(np.tile(np.log(z), (channels, 1)))


def _hat(values: np.ndarray) -> np.ndarray:
    """Debevec's weight of a value 0–1: 0 at black and white, 1 at mid-grey."""
    w = 1.0 - np.abs(2.0 * values - 1.0)
    return np.where((values <= CLIP) | (values >= 1 - CLIP), 0.0, w)


def sample_stack(shots: Sequence[np.ndarray], count: int = 100, seed: int = 0, reference: int | None = None) -> np.ndarray:
    """Values (P, count, C) of a stack's aligned brackets (P shots, each (H, W, C) 0–1) at
    ``count`` pixels for the response, smoothed over 5 × 5 (noise and edges count less): drawn
    evenly over the values of the ``reference`` shot (default the middle one), so that the dark
    and bright ends of the curve are sampled as well as the mid-tones, as Debevec & Malik advise,
    at pixels of smooth content (where a pixel's value is its neighbours')."""
    rng = np.random.default_rng(seed)
    h, w = shots[0].shape[:2]
    r = len(shots) // 2 if reference is None else reference
    n = count * 20
    ys = rng.integers(2, max(3, h - 2), n)
    xs = rng.integers(2, max(3, w - 2), n)
    smooth = [cv2.blur(s, (5, 5)) for s in shots]
    vals = np.stack([s[ys, xs] for s in smooth])  # (P, n, C)
    # how far a pixel is from its neighbourhood's mean: low where the content is smooth
    rough = np.abs(shots[r][ys, xs] - smooth[r][ys, xs]).max(1)
    level = np.clip((vals[r].mean(1) * 16).astype(int), 0, 15)
    take = []
    per = max(1, count // 16)
    for b in range(16):
        idx = np.flatnonzero(level == b)
        take.extend(idx[np.argsort(rough[idx], kind="stable")[:per]])
    return vals[:, np.asarray(take, int)]


def estimate_response(samples: Sequence[np.ndarray], log_times: Sequence[Sequence[float]],
                      smoothness: float = 50.0) -> Response:
    """Debevec & Malik's response from the stacks' samples.

    Parameters
    ----------
    samples : sequence of (P, N, C) float
        Each stack's values at N pixels in its P aligned brackets (:func:`sample_stack`), 0–1.
    log_times : sequence of sequences of float
        ln exposure of each bracket (relative: EXIF time × ISO / f-number², any common scale).
    smoothness : float
        λ of the second-difference penalty on g.

    Returns
    -------
    Response
        ``g`` per channel with g(128) = 0 (the scale of radiance is arbitrary).
    """
    channels = samples[0].shape[2]
    rows: list[tuple[np.ndarray, np.ndarray]] = []  # per sample point: values (P, C) and log times (P,)
    for vals, lt in zip(samples, log_times):
        if len(vals) < 2:
            continue
        for n in range(vals.shape[1]):
            rows.append((vals[:, n], np.asarray(lt, np.float64)))
    curves = []
    for c in range(channels):
        z_all, lt_all, pt = [], [], []
        for i, (v, lt) in enumerate(rows):
            z_all.append(np.clip(np.rint(v[:, c] * 255), 0, 255).astype(int))
            lt_all.append(lt)
            pt.append(np.full(len(lt), i))
        z = np.concatenate(z_all)
        lt = np.concatenate(lt_all)
        pi = np.concatenate(pt)
        n_pts = len(rows)
        wz = _hat(z / 255.0) + 1e-3
        n_eq = len(z) + 1 + 254
        A = np.zeros((n_eq, 256 + n_pts))
        b = np.zeros(n_eq)
        k = np.arange(len(z))
        A[k, z] = wz
        A[k, 256 + pi] = -wz
        b[k] = wz * lt
        A[len(z), 128] = 1.0  # g(128) = 0
        zz = np.arange(1, 255)
        wsm = smoothness * (_hat(zz / 255.0) + 0.05)
        r = len(z) + 1 + np.arange(254)
        A[r, zz - 1] = wsm
        A[r, zz] = -2 * wsm
        A[r, zz + 1] = wsm
        g = np.linalg.lstsq(A, b, rcond=None)[0][:256]
        g = np.maximum.accumulate(g)  # a response is monotonic
        curves.append(g)
    return Response(np.array(curves))


def merge_radiance(shots: Sequence[np.ndarray], log_times: Sequence[float], response: Response,
                   valid: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
    """A stack's radiance (H, W, C) float32 from its aligned brackets.

    Each bracket's exposure from the response, divided by its time, averaged with the hat
    weight; ``valid`` (per bracket, (H, W) bool or None) leaves a bracket out where it is False
    (outside its warped frame, or a ghost).  Where no bracket is trusted (clipped in all), the
    bracket that is least clipped there decides: the darkest for white, the brightest for black.
    """
    num = np.zeros(shots[0].shape, np.float32)
    den = np.zeros(shots[0].shape, np.float32)
    order = np.argsort(log_times)
    for k, (s, lt) in enumerate(zip(shots, log_times)):
        w = _hat(s).astype(np.float32)
        if valid is not None and valid[k] is not None:
            w *= valid[k][..., None]
        num += w * (response.exposure(s) - np.float32(lt))
        den += w
    out = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    hole = den <= 0
    if hole.any():
        darkest, brightest = shots[order[0]], shots[order[-1]]
        bright = darkest >= 0.5
        fill = np.where(bright, response.exposure(darkest) - np.float32(log_times[order[0]]),
                        response.exposure(brightest) - np.float32(log_times[order[-1]]))
        out[hole] = fill[hole]
    return np.exp(out).astype(np.float32)


def fusion_weights(img: np.ndarray, contrast: float = 0.0, saturation: float = 0.2, exposedness: float = 1.0,
                   sigma: float = 0.2) -> np.ndarray:
    """Mertens's weight (H, W) float32 of one bracket (H, W, C) 0–1: the absolute Laplacian of
    its grey, the standard deviation of its channels and a Gaussian around mid-grey per channel,
    each raised to its power and multiplied (the powers enfuse uses by default: exposure 1,
    saturation 0.2, contrast 0).  A pixel with a channel clipped at white or black weighs
    nothing (where every bracket is, :func:`fuse` weighs them alike)."""
    grey = img.mean(2) if img.ndim == 3 else img
    w = np.ones(grey.shape, np.float32)
    if contrast:
        w *= np.abs(cv2.Laplacian(grey.astype(np.float32), cv2.CV_32F)) ** contrast + 1e-4
    if saturation and img.ndim == 3:
        w *= img.std(2) ** saturation + 1e-4
    if exposedness:
        e = np.exp(-((img - 0.5) ** 2) / (2 * sigma**2))
        w *= (e.prod(2) if img.ndim == 3 else e) ** exposedness
    clipped = (img.max(2) >= 1 - CLIP) | (img.min(2) <= CLIP) if img.ndim == 3 else (img >= 1 - CLIP) | (img <= CLIP)
    w[clipped] = 0.0
    return w.astype(np.float32)


def fuse(shots: Sequence[np.ndarray], valid: Sequence[np.ndarray | None] | None = None,
         bands: int | None = None) -> np.ndarray:
    """Exposure fusion of a stack's aligned brackets (each (H, W, C) float32 0–1): the brackets'
    Laplacian pyramids blended with the Gaussian pyramids of their normalised Mertens weights
    (:class:`~stitcher.compositing.blending.MultiBandBlender`), as (H, W, C) float32 0–1.

    ``valid`` leaves a bracket out where it is False (outside its warped frame, a ghost)."""
    h, w = shots[0].shape[:2]
    c = shots[0].shape[2]
    weights = []
    for k, s in enumerate(shots):
        wk = fusion_weights(s)
        if valid is not None and valid[k] is not None:
            wk = wk * valid[k]
        weights.append(wk)
    total = np.sum(weights, axis=0)
    none = total <= 1e-12
    if none.any():  # every bracket clipped or black there: the brackets alike (the darkest alone
        # measured 1.58 % of interior's recordable pixels clipped against 1.47 %)
        for wk in weights:
            wk[none] = 1.0
        total = np.sum(weights, axis=0)
    if bands is None:
        bands = max(1, min(8, int(np.log2(min(h, w))) - 3))
    blender = MultiBandBlender(c, np.float32, 1.0, bands=bands)
    blender.prepare((0, 0, w, h))
    for s, wk in zip(shots, weights):
        blender.feed(np.ascontiguousarray(s, np.float32), (wk / total).astype(np.float32), (0, 0))
    out, _ = blender.blend()
    return np.clip(out, 0.0, 1.0)


def ghost_masks(shots: Sequence[np.ndarray], log_times: Sequence[float], response: Response, reference: int,
                noise: float = 0.35, smallest: int = 5, bound_factor: float = 3.0) -> list[np.ndarray]:
    """Per bracket, where it agrees with the reference shot (H, W) bool.

    The bracket's ln radiance is compared with the reference's where the bracket is trusted
    (:data:`TRUSTED`: neither near black nor near white): where the reference is trusted too, a
    difference beyond ``noise`` (ln units, averaged over 7 × 7 pixels) marks a ghost; where the
    reference is clipped white, its value is a lower bound on the radiance, and a bracket that
    says the place is darker than that by more than ``bound_factor`` times ``noise`` is a ghost
    (a person in front of a window); black, an upper bound.  Marks that do not fill a
    ``smallest`` × ``smallest`` square anywhere are dropped (a JPEG's ringing at an edge, not a
    person), the rest grown by 3 pixels.  The reference agrees with itself everywhere.

    The defaults were chosen on a labelled corpus (``python -m benchmarks ghosts``): without
    the size test, 4.3 % of a clean stack's pixels were marked (each mark costs that bracket
    there), against 0.5 % with it, for 1 point more of the ghosts' pixels missed."""
    lo, hi = TRUSTED
    ref = shots[reference]
    ref_ln = response.exposure(np.clip(ref, lo, hi)) - np.float32(log_times[reference])
    ref_ok = (ref > lo) & (ref < hi)
    ref_white, ref_black = ref >= hi, ref <= lo
    out = []
    for k, (s, lt) in enumerate(zip(shots, log_times)):
        if k == reference:
            out.append(np.ones(s.shape[:2], bool))
            continue
        ln = response.exposure(s) - np.float32(lt)
        trusted = (s > lo) & (s < hi)
        # the difference averaged over 7 x 7 where both are trusted (noise and a JPEG's artefacts
        # average out; a person does not), then the bounds where the reference is clipped: a
        # bound is only as good as the response's shoulder (a filmic curve compresses stops
        # there), so it counts past bound_factor times the noise
        diff = np.abs(_local_mean(ln - ref_ln, ref_ok & trusted))
        diff = np.maximum(diff, _local_mean(ref_ln - ln, ref_white & trusted) / bound_factor)  # darker than the bound
        diff = np.maximum(diff, _local_mean(ln - ref_ln, ref_black & trusted) / bound_factor)  # brighter than the bound
        bad = (diff.max(2) > noise).astype(np.uint8)
        if smallest > 1:
            bad = cv2.morphologyEx(bad, cv2.MORPH_OPEN, np.ones((smallest, smallest), np.uint8))
        bad = cv2.dilate(bad, np.ones((7, 7), np.uint8))
        out.append(bad == 0)
    return out


def _local_mean(values: np.ndarray, where: np.ndarray, side: int = 7) -> np.ndarray:
    """The mean of ``values`` (H, W, C) over the ``where`` (H, W, C) bool pixels of each
    side × side window; 0 where they are under 30 % of the window."""
    w = where.astype(np.float32)
    den = cv2.blur(w, (side, side))
    return np.where(den > 0.3, cv2.blur(values * w, (side, side)) / np.maximum(den, 1e-6), 0.0)


def tone_map(radiance: np.ndarray, key: float = 0.18) -> np.ndarray:
    """A preview of radiance (H, W, C) as 0–1: Reinhard's global operator at ``key`` of the
    log-average luminance, then the sRGB-like 1/2.2 power."""
    lum = radiance.mean(2) if radiance.ndim == 3 else radiance
    pos = lum[lum > 0]
    avg = float(np.exp(np.mean(np.log(pos + 1e-6)))) if pos.size else 1.0
    scaled = radiance * (key / avg)
    mapped = scaled / (1.0 + scaled)
    return np.clip(mapped, 0.0, 1.0) ** (1 / 2.2)

"""Blenders: warped pixels in, one blended region out (prepare → feed → blend).

A blender never warps: it is fed pixels already warped onto the canvas
(:func:`~stitcher.compositing.warping.warp`) with a weight mask and the canvas position of their
top-left pixel, as OpenCV's ``detail::Blender::feed(img, mask, tl)`` is.  It blends one region
at a time (a strip or tile of the canvas, :mod:`~stitcher.compositing.render` streams them), so
its memory is that region's accumulators, whatever the size of the panorama.

Every blender has the same interface (:class:`Blender`); the compositor picks one from
:data:`BLENDERS` by the ``blend`` setting, once, and asks it how an image's weight in a tile
comes from its coverage and the seams (:meth:`Blender.share`), how far beyond a tile its blend
reaches (``margin``) and whether it blends in tiles or whole-width strips (``tiled``).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

__all__ = ["Blender", "FeatherBlender", "HardCutBlender", "MultiBandBlender", "BLENDERS"]


class Blender(Protocol):
    """One blending method (see the module docstring)."""

    #: Pixels beyond a region that its blend depends on (0: none), and the grid (in canvas
    #: pixels) a region's origin must lie on so that regions blended apart agree.
    margin: int
    align: int
    #: Blends in square tiles (True) or in strips the canvas wide (False).
    tiled: bool
    #: Seams shape an image's weight softly (feathered across them) rather than as a hard cut.
    soft: bool

    def prepare(self, roi: tuple[int, int, int, int]) -> None:
        """Start the region ``roi`` = (c0, r0, c1, r1) of the canvas (exclusive ends)."""

    def feed(self, pixels: np.ndarray, weight: np.ndarray, tl: tuple[int, int], gain=1.0,
             support: np.ndarray | None = None) -> None:
        """Add warped pixels (h, w[, c]) with their weight (h, w) at canvas position ``tl``;
        ``support`` (h, w) bool: where the pixels are the image's own (not filled in)."""

    def blend(self, out: np.ndarray | None = None, mask: np.ndarray | None = None,
              inner: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The blended region (or its ``inner`` canvas box) in the output dtype, and its coverage."""

    def share(self, cov: np.ndarray, seams, k: int, box) -> np.ndarray:
        """Image ``k``'s weight over canvas ``box`` from its coverage ``cov`` and the seams
        (None: no seams), before pixels no image was given are handed out (:meth:`orphan`)."""

    def orphan(self, share: np.ndarray, cov: np.ndarray, orphan: np.ndarray, deepest: np.ndarray) -> None:
        """Give image's share the covered pixels no image was given (in place)."""


class FeatherBlender:
    """Weighted average of the warped images, each weighted by its feather weight.

    Parameters
    ----------
    channels : {1, 3}
        Colour channels of the output; grey pixels fed into a colour output count in all three.
    dtype : numpy dtype
        Output dtype (uint8, uint16 or float32), with ``white`` its full-scale value.
    alpha : bool
        Append an alpha channel (``white`` where any image covers the pixel, else 0).
    """

    margin, align, tiled, soft = 0, 1, False, True

    def __init__(self, channels: int, dtype=np.uint8, white: float = 255.0, alpha: bool = False) -> None:
        self.channels = channels
        self.dtype = np.dtype(dtype)
        self.white = float(white)
        self.alpha = alpha
        self.roi: tuple[int, int, int, int] | None = None

    def prepare(self, roi: tuple[int, int, int, int]) -> None:
        """Start a region ``roi`` = (c0, r0, c1, r1) of the canvas (exclusive ends)."""
        c0, r0, c1, r1 = roi
        self.roi = roi
        self.acc = np.zeros((r1 - r0, c1 - c0, self.channels), np.float32)
        self.wsum = np.zeros((r1 - r0, c1 - c0), np.float32)

    def share(self, cov: np.ndarray, seams, k: int, box) -> np.ndarray:
        """Coverage times the image's softened share along the seams."""
        return cov if seams is None else cov * seams.softness(k, box)

    def orphan(self, share: np.ndarray, cov: np.ndarray, orphan: np.ndarray, deepest: np.ndarray) -> None:
        share[orphan] = cov[orphan]  # by weight

    def feed(self, pixels: np.ndarray, weight: np.ndarray, tl: tuple[int, int], gain=1.0,
             support: np.ndarray | None = None) -> None:
        """Add warped pixels (``support`` is not needed: every image's weight falls to 0 at its
        border).

        Parameters
        ----------
        pixels : (h, w) or (h, w, channels) ndarray
            Warped pixels, any dtype; grey into a colour output counts in every channel.
        weight : (h, w) float32 ndarray
            Feather weight, 0 where these pixels show nothing.
        tl : (c, r)
            Canvas position of ``pixels[0, 0]``; the pixels must lie inside the prepared region.
        gain : float or (channels,) array
            Multiplies the pixel values (their dtype's scale to the output's, exposure).
        """
        c0, r0 = self.roi[:2]
        x, y = tl[0] - c0, tl[1] - r0
        h, w = weight.shape
        part = self.acc[y : y + h, x : x + w]
        g = np.asarray(gain, np.float32)
        if g.ndim == 0:
            ws = weight * g
            if pixels.ndim == 2:  # a grey image: the same value in every output channel
                part += (pixels * ws)[..., None]
            else:
                part += pixels * ws[..., None]
        else:  # a gain per channel
            part += (pixels[..., None] if pixels.ndim == 2 else pixels) * (weight[..., None] * g)
        self.wsum[y : y + h, x : x + w] += weight

    def blend(self, out: np.ndarray | None = None, mask: np.ndarray | None = None,
              inner: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The blended region in the output dtype, and where any image covered it (``inner``, a
        region with no margin, is the region itself).

        ``out`` ((h, w, channels [+ 1 alpha]), output dtype) and ``mask`` ((h, w) bool) may be
        given to write into (e.g. views of the whole panorama); else they are allocated.
        """
        c0, r0, c1, r1 = self.roi
        if inner is not None and tuple(inner) != tuple(self.roi):
            raise ValueError(f"a feathered region has no margin: inner {inner} must be the region {self.roi}")
        shape = (r1 - r0, c1 - c0)
        if out is None:
            out = np.zeros(shape + (self.channels + (1 if self.alpha else 0),), self.dtype)
        if mask is None:
            mask = np.zeros(shape, bool)
        acc, wsum, c = self.acc, self.wsum, self.channels
        covered = wsum > 0
        np.divide(acc, wsum[..., None], out=acc, where=covered[..., None])
        target = out[..., :c]
        if self.dtype == np.float32:
            target[...] = acc
        else:
            np.clip(acc, 0, self.white, out=acc)
            np.rint(acc, out=acc)
            target[...] = acc  # exact: integral values within the dtype's range
        if self.alpha:
            out[..., c] = np.where(covered, self.dtype.type(self.white), 0)
        mask[...] = covered
        self.acc = self.wsum = None
        return out, mask


class HardCutBlender(FeatherBlender):
    """No blending: each pixel from the one image the seams give it (without seams, the image
    that reaches deepest inside its own border there)."""

    soft = False

    def share(self, cov: np.ndarray, seams, k: int, box) -> np.ndarray:
        return _hard_share(cov, seams, k, box, np.zeros_like(cov))

    def orphan(self, share: np.ndarray, cov: np.ndarray, orphan: np.ndarray, deepest: np.ndarray) -> None:
        share[orphan & (cov >= deepest)] = 1.0  # the deepest image


def _hard_share(cov: np.ndarray, seams, k: int, box, without: np.ndarray) -> np.ndarray:
    """The pixels the seams give image ``k`` where it reaches at least half a pixel inside its
    border (``without`` when there are no seams)."""
    if seams is None:
        return without
    return np.where(seams.mask(k, box) & (cov >= 1.0), np.float32(1), np.float32(0))


def _finish(acc: np.ndarray, covered: np.ndarray, dtype: np.dtype, white: float, alpha: bool, channels: int,
            out: np.ndarray | None, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Blended float values (h, w, C) → the output dtype (rounded, clipped), alpha appended."""
    shape = covered.shape
    if out is None:
        out = np.zeros(shape + (channels + (1 if alpha else 0),), dtype)
    if mask is None:
        mask = np.zeros(shape, bool)
    target = out[..., :channels]
    if dtype == np.float32:
        target[...] = np.where(covered[..., None], acc, 0)
    else:
        np.clip(acc, 0, white, out=acc)
        np.rint(acc, out=acc)
        acc[~covered] = 0
        target[...] = acc  # exact: integral values within the dtype's range
    if alpha:
        out[..., channels] = np.where(covered, dtype.type(white), 0)
    mask[...] = covered
    return out, mask


def _scaled(pixels: np.ndarray, gain, channels: int, out: np.ndarray | None = None) -> np.ndarray:
    """``pixels`` × ``gain`` (a number or one per channel) as float32 with ``channels`` channels
    (a grey image repeated into colour), in one pass of OpenCV's arithmetic; into ``out`` (a
    float32 view of the pixels' shape, e.g. the inside of a padded buffer) when given."""
    g = np.broadcast_to(np.asarray(gain, np.float64).reshape(-1), (channels,))
    if pixels.ndim == 2 and channels == 3:
        pixels = cv2.merge([pixels] * 3)
    scale = float(g[0]) if pixels.ndim == 2 else tuple(g) + (0.0,) * (4 - channels)
    if out is None:
        return cv2.multiply(pixels, scale, dtype=cv2.CV_32F)
    if pixels.ndim == 2:
        out = out[..., 0] if out.ndim == 3 else out
    cv2.multiply(pixels, scale, dst=out, dtype=cv2.CV_32F)
    return out


def _times_plane(a: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """``a`` (H, W, C) float32 times ``plane`` (H, W) float32, in place; returns ``a``.

    One OpenCV pass: NumPy broadcasting over a last axis of 3 runs its inner loop 3 elements at
    a time (10.5 ms against 5.3 ms on 1.4 MP); the products are the same IEEE multiplications.
    """
    if a.shape[2] == 1:
        np.multiply(a[..., 0], plane, out=a[..., 0])
    else:
        cv2.multiply(a, cv2.merge([plane] * a.shape[2]), dst=a)
    return a


class MultiBandBlender:
    """Multi-band blending (Burt & Adelson): each image's Laplacian pyramid weighted by the
    Gaussian pyramid of its mask, summed band by band and collapsed, so that coarse structure
    (exposure, sky) blends over wide transitions and fine detail over narrow ones.

    It blends one region at a time.  A region is prepared with a margin of :meth:`margin` pixels
    around the part that is kept (the pyramid of a pixel reaches that far) and with its origin on
    a multiple of ``2 ** bands`` of the canvas, so that every region decimates on the same grid:
    tiles blended separately then equal one whole-canvas blend, to rounding.

    Parameters
    ----------
    channels, dtype, white, alpha
        As :class:`FeatherBlender`.
    bands : int
        Pyramid levels below full resolution (5: the coarsest band 32 pixels).
    """

    tiled, soft = True, False

    def __init__(self, channels: int, dtype=np.uint8, white: float = 255.0, alpha: bool = False, bands: int = 5) -> None:
        self.channels = channels
        self.dtype = np.dtype(dtype)
        self.white = float(white)
        self.alpha = alpha
        self.bands = int(bands)
        self.roi = None

    @property
    def margin(self) -> int:
        """Pixels beyond a tile that its blend depends on (the pyramid's reach)."""
        return 4 * 2**self.bands

    @property
    def align(self) -> int:
        return 2**self.bands

    def share(self, cov: np.ndarray, seams, k: int, box) -> np.ndarray:
        """The pixels the seams give the image (without seams its coverage: the pyramid's
        weights then blend the images across their whole overlap)."""
        return _hard_share(cov, seams, k, box, cov)

    def orphan(self, share: np.ndarray, cov: np.ndarray, orphan: np.ndarray, deepest: np.ndarray) -> None:
        share[orphan & (cov >= deepest)] = 1.0  # the deepest image

    def prepare(self, roi: tuple[int, int, int, int]) -> None:
        c0, r0, c1, r1 = roi
        self.roi = roi
        self.shape = (r1 - r0, c1 - c0)
        self.lap: list[np.ndarray] | None = None
        self.wts: list[np.ndarray] | None = None
        self.covered = np.zeros(self.shape, bool)
        self._whole = None

    def _pyramid(self, a: np.ndarray) -> list[np.ndarray]:
        levels = [a]
        for _ in range(self.bands):
            d = cv2.pyrDown(levels[-1])
            levels.append(d[..., None] if a.ndim == 3 and d.ndim == 2 else d)  # OpenCV drops a single channel
        return levels

    def _levels(self) -> list[tuple[int, int]]:
        """(rows, columns) of every pyramid level of the region (pyrDown halves, rounding up)."""
        h, w = self.shape
        sizes = [(h, w)]
        for _ in range(self.bands):
            h, w = (h + 1) // 2, (w + 1) // 2
            sizes.append((h, w))
        return sizes

    def feed(self, pixels: np.ndarray, weight: np.ndarray, tl: tuple[int, int], gain=1.0,
             support: np.ndarray | None = None) -> None:
        """Add warped pixels with their mask (``weight`` > 0: this image shows the pixel; the
        masks of a region's images should partition it) at canvas position ``tl``.

        ``support`` (bool, the pixels' shape) says where the pixels are the image's own; beyond
        it the image's pyramid is filled in from its own coarser levels instead of black.  Without
        that, a seam near an image's edge blends the edge's drop to black into the neighbour's
        side: on parrington a step of 57 → 82 grey levels where the images differ by 65 → 70.

        The pyramids are built over the pixels' own box plus the blender's margin (its origin on
        the pyramid grid), not over the whole region: beyond the margin an image's bands are
        exactly zero, so the sums are the same as over the region, for a fraction of the work.
        """
        if self._whole is not None:  # a second image: the first one goes through the pyramids after all
            first, self._whole = self._whole, None
            self._add(*first)
        elif self.lap is None and tl == self.roi[:2] and weight.shape == self.shape and weight.min(initial=1) >= 1.0:
            # the first image covers the whole region: if no other comes, its blend is itself
            self._whole = (pixels, weight, tl, gain, support)
            return
        self._add(pixels, weight, tl, gain, support)

    def _filled_pyramid(self, img: np.ndarray, support: np.ndarray) -> list[np.ndarray]:
        """The Gaussian pyramid of ``img`` (H, W, C) over ``support`` (H, W) float32 0/1, each
        level normalised by the support's pyramid and, where no support reaches, taken from the
        coarser level up-sampled (push-pull): inside the support the levels are the image's own."""
        own = (support > 0).astype(np.uint8)
        np.multiply(img, support[..., None], out=img)  # img × support (0 or 1), in place: img is the caller's own copy
        num = self._pyramid(img)
        den = self._pyramid(support)
        levels: list[np.ndarray] = [None] * (self.bands + 1)
        for level in range(self.bands, -1, -1):
            if level == 0:
                # full resolution: the support is 0 or 1, so num / den is the image's own pixels
                g, inside = num[0], own
            else:
                d = den[level]
                inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > 1e-4)
                g = _times_plane(num[level], inv)
                inside = (d > 1e-4).astype(np.uint8)
            if level < self.bands:  # where no support reaches: the coarser level up-sampled
                up = cv2.pyrUp(levels[level + 1], dstsize=(g.shape[1], g.shape[0]))
                g = cv2.copyTo(g, inside, up if up.ndim == g.ndim else up[..., None])
                g = g if g.ndim == 3 else g[..., None]
            levels[level] = g
        return levels

    def _add(self, pixels: np.ndarray, weight: np.ndarray, tl: tuple[int, int], gain,
             support: np.ndarray | None = None) -> None:
        """Add an image's bands, weighted by its mask's pyramid, to the region's sums."""
        c0, r0 = self.roi[:2]
        H, W = self.shape
        x, y = tl[0] - c0, tl[1] - r0
        h, w = weight.shape
        m_, a = self.margin, self.align
        sx0, sy0 = max(0, (x - m_) // a * a), max(0, (y - m_) // a * a)
        sx1, sy1 = min(W, x + w + m_), min(H, y + h + m_)
        pad = (y - sy0, sy1 - y - h, x - sx0, sx1 - x - w)  # zeros around the pixels: top, bottom, left, right
        # the scaled pixels are written straight into the zero-padded buffer: one float32 copy, not two
        img = np.zeros((h + pad[0] + pad[1], w + pad[2] + pad[3], self.channels), np.float32)
        _scaled(pixels, gain, self.channels, out=img[pad[0]:pad[0] + h, pad[2]:pad[2] + w])
        m = cv2.copyMakeBorder(np.ascontiguousarray(weight, np.float32), *pad, cv2.BORDER_CONSTANT, value=0)
        self.covered[y:y + h, x:x + w] |= weight > 0
        gm = self._pyramid(m)
        sup = None
        if support is not None:
            sup = cv2.copyMakeBorder(np.ascontiguousarray(support, np.uint8), *pad, cv2.BORDER_CONSTANT, value=0)
            # it matters only where the mask's pyramid reaches beyond the image's own pixels (the
            # region's border is reflected, not black, for every image alike)
            rows, cols = np.flatnonzero((m > 0).any(axis=1)), np.flatnonzero((m > 0).any(axis=0))
            if not len(rows) or sup[max(0, rows[0] - m_):rows[-1] + 1 + m_, max(0, cols[0] - m_):cols[-1] + 1 + m_].all():
                sup = None
        gi = self._pyramid(img) if sup is None else self._filled_pyramid(img, sup.astype(np.float32))
        if self.lap is None:
            self.lap = [np.zeros(s + (self.channels,), np.float32) for s in self._levels()]
            self.wts = [np.zeros(s, np.float32) for s in self._levels()]
        for level in range(self.bands + 1):
            band = gi[level]
            if level < self.bands:  # this level minus the next one up-sampled, in place
                up = cv2.pyrUp(gi[level + 1], dstsize=(band.shape[1], band.shape[0]))
                np.subtract(band, up if up.ndim == 3 else up[..., None], out=band)
            oy, ox = sy0 >> level, sx0 >> level
            lh, lw = gm[level].shape
            _times_plane(band, gm[level])
            self.lap[level][oy:oy + lh, ox:ox + lw] += band
            self.wts[level][oy:oy + lh, ox:ox + lw] += gm[level]

    def blend(self, out: np.ndarray | None = None, mask: np.ndarray | None = None,
              inner: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The blended region, or its ``inner`` part (canvas box) when given, in the output dtype."""
        c0, r0 = self.roi[:2]
        if self._whole is not None:
            # one image over all of the region (every band's weight 1): collapsing its pyramid
            # gives back its pixels, to rounding
            pixels, weight, _, gain, _ = self._whole
            acc = _scaled(pixels, gain, self.channels)
            if acc.ndim == 2:
                acc = acc[..., None]
            self.covered[...] = True
            self._whole = None
        elif self.lap is None:
            acc = np.zeros(self.shape + (self.channels,), np.float32)
        else:
            for lap, w in zip(self.lap, self.wts):
                # 1/w where some weight arrived, 0 where none did (one pass over the channels)
                inv = np.divide(1.0, w, out=np.zeros_like(w), where=w > 1e-6)
                _times_plane(lap, inv)
            acc = self.lap[-1]
            for level in range(self.bands - 1, -1, -1):
                up = cv2.pyrUp(acc, dstsize=(self.lap[level].shape[1], self.lap[level].shape[0]))
                acc = self.lap[level] + (up if up.ndim == 3 else up[..., None])
        covered = self.covered
        if inner is not None:
            x0, y0, x1, y1 = inner
            acc = acc[y0 - r0:y1 - r0, x0 - c0:x1 - c0]
            covered = covered[y0 - r0:y1 - r0, x0 - c0:x1 - c0]
        self.lap = self.wts = None
        return _finish(np.ascontiguousarray(acc), covered, self.dtype, self.white, self.alpha, self.channels, out, mask)


#: The blending methods by their ``blend`` setting: multi-band (default), feathering, or none
#: (a hard cut, each pixel from one image).
BLENDERS = {"multiband": MultiBandBlender, "feather": FeatherBlender, "none": HardCutBlender}

"""World textures that look like what breaks pair verification on real photos: foliage (many
small leaves that look alike), water under a sky (a shore band between two nearly featureless
halves) and low texture (smooth walls with a few marks); and the per-view effects that come with
them: leaves moving in the wind, waves that never look the same twice, motion blur.

Every texture is a latitude–longitude RGB uint8 image like :func:`datasets_synth.render.world_texture`'s,
so the rotating renderer samples it the same way; the per-view effects act on a rendered view.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["TEXTURES", "foliage_texture", "water_texture", "lowtex_texture", "wind", "waves", "motion_blur"]

#: The textures a rotating set can be rendered over (``""``: the photo mosaic).
TEXTURES = ("", "foliage", "water", "lowtex")


def _noise(rng, h: int, w: int, scale: int, sd: float, channels: int = 3) -> np.ndarray:
    small = rng.normal(0, sd, (h // scale + 2, w // scale + 2, channels)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).reshape(h, w, channels)


def foliage_texture(width: int, height: int, seed: int = 0) -> np.ndarray:
    """Layers of small elliptical leaves in greens and browns over dark shade, with a few
    branches: texture everywhere, but every patch looks like many others (SIFT's ratio test
    keeps few of its matches, as on real trees and hedges)."""
    rng = np.random.default_rng(seed + 101)
    img = np.zeros((height, width, 3), np.float32)
    img[:] = (25, 45, 20)
    img += _noise(rng, height, width, 32, 12)
    # branches: dark curved strokes
    for _ in range(width * height // 60000):
        x, y = float(rng.uniform(0, width)), float(rng.uniform(0, height))
        ang = rng.uniform(0, np.pi)
        pts = []
        for _s in range(8):
            pts.append((int(x), int(y)))
            ang += rng.normal(0, 0.3)
            x += 18 * np.cos(ang)
            y += 18 * np.sin(ang)
        cv2.polylines(img, [np.array(pts, np.int32)], False, (40, 30, 20), int(rng.integers(2, 6)), cv2.LINE_AA)
    # leaves, back to front: darker first, lighter on top; each pixel belongs to the leaf whose
    # centre is nearest (one distance transform a layer) and shows it where inside its ellipse
    ys, xs = np.mgrid[0:height, 0:width]
    for layer in range(3):
        k = width * height // 80
        idx = np.unique(rng.integers(0, width * height, k))  # raster order: the labels' order
        k = len(idx)
        seeds = np.ones((height, width), np.uint8)
        seeds.flat[idx] = 0
        _, labels = cv2.distanceTransformWithLabels(seeds, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
        leaf = labels - 1
        a = rng.uniform(2.5, 7.0, k)[leaf]
        b = a * rng.uniform(0.35, 0.6, k)[leaf]
        ang = rng.uniform(0, np.pi, k)[leaf]
        dx, dy = xs - idx[leaf] % width, ys - idx[leaf] // width
        u = dx * np.cos(ang) + dy * np.sin(ang)
        v = -dx * np.sin(ang) + dy * np.cos(ang)
        r2 = (u / a) ** 2 + (v / b) ** 2
        inside = r2 < 1.0
        shade = (0.55 + 0.25 * layer + rng.uniform(-0.15, 0.15, k)[leaf]) * (1.0 - 0.35 * r2)
        hue = rng.uniform(0, 1, k)[leaf]
        colour = np.stack([shade * (60 + 60 * hue), shade * (110 + 70 * (1 - hue)), shade * (30 + 25 * hue)], -1)
        img[inside] = colour[inside]
    img += _noise(rng, height, width, 2, 6)
    return np.clip(img, 0, 255).astype(np.uint8)


def _photo_band(width: int, height: int, seed: int) -> np.ndarray:
    from .render import world_texture

    return world_texture(width, height, seed, tile=max(64, height // 2))


def water_texture(width: int, height: int, seed: int = 0, horizon: float = 0.5) -> np.ndarray:
    """A pale sky with soft clouds above, a band of shore (trees and buildings: the photo mosaic,
    an eighth of the height) at ``horizon`` (fraction of the height), and water below: ripples
    of many wavelengths with sparkles.  The sky has almost no features and the water's change
    from view to view (:func:`waves`), so true pairs share little but the shore."""
    rng = np.random.default_rng(seed + 202)
    h0 = int(horizon * height)
    band = max(8, height // 8)
    img = np.zeros((height, width, 3), np.float32)
    rows = np.linspace(0, 1, max(h0, 1))[:, None, None]
    img[:h0] = (150 + 40 * rows) * np.array([0.75, 0.85, 1.0], np.float32)
    img[:h0] += _noise(rng, h0, width, 64, 10)[:, :, :1]
    shore = _photo_band(width, band, seed)
    img[h0 - band // 2:h0 - band // 2 + band] = shore[:min(band, height - h0 + band // 2)]
    y0 = h0 + band - band // 2
    if y0 < height:
        img[y0:] = _ripples(rng, height - y0, width)
    return np.clip(img, 0, 255).astype(np.uint8)


def _ripples(rng, h: int, w: int) -> np.ndarray:
    """Blue-green water: stretched noise (waves are wider than tall) and sparkles."""
    base = np.zeros((h, w, 3), np.float32)
    base[:] = (40, 80, 95)
    for scale, sd in ((24, 14), (8, 10), (3, 8)):
        small = rng.normal(0, sd, (h // scale + 2, w // (3 * scale) + 2, 1)).astype(np.float32)
        base += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[..., None]
    spark = (rng.random((h, w)) < 0.002).astype(np.float32)
    spark = cv2.GaussianBlur(spark, (0, 0), 1.0) * 900
    base += spark[..., None]
    return base


def lowtex_texture(width: int, height: int, seed: int = 0) -> np.ndarray:
    """Smooth plaster walls and sky (slow gradients, faint noise) with a few marks — windows,
    stains, cables — here and there: most of a view holds no feature at all."""
    rng = np.random.default_rng(seed + 303)
    img = np.full((height, width, 3), 170.0, np.float32)
    img += _noise(rng, height, width, 256, 25)
    img += _noise(rng, height, width, 4, 1.5)
    for _ in range(width * height // 9000):
        x, y = int(rng.integers(width)), int(rng.integers(height))
        kind = rng.integers(3)
        colour = tuple(float(v) for v in rng.uniform(40, 230, 3))
        if kind == 0:  # a window
            ww, hh = int(rng.integers(8, 30)), int(rng.integers(10, 36))
            cv2.rectangle(img, (x, y), (x + ww, y + hh), colour, -1)
            cv2.rectangle(img, (x, y), (x + ww, y + hh), (60, 60, 60), 1)
        elif kind == 1:  # a stain
            cv2.circle(img, (x, y), int(rng.integers(3, 12)), colour, -1, cv2.LINE_AA)
        else:  # a cable
            cv2.line(img, (x, y), (x + int(rng.integers(-60, 60)), y + int(rng.integers(-20, 20))), (50, 50, 50), 1,
                     cv2.LINE_AA)
    return np.clip(img, 0, 255).astype(np.uint8)


def texture(kind: str, width: int, height: int, seed: int) -> np.ndarray:
    """The world texture ``kind`` (one of :data:`TEXTURES` but ``""``)."""
    if kind == "foliage":
        return foliage_texture(width, height, seed)
    if kind == "water":
        return water_texture(width, height, seed)
    if kind == "lowtex":
        return lowtex_texture(width, height, seed)
    raise ValueError(f"texture must be one of {TEXTURES}, not {kind!r}")


def wind(img: np.ndarray, rng, amplitude: float, scale: float = 24.0) -> np.ndarray:
    """``img`` (h, w, 3) displaced by a smooth random field of about ``amplitude`` pixels that
    varies over ``scale`` pixels: leaves that moved between two shots."""
    if amplitude <= 0:
        return img
    h, w = img.shape[:2]
    field = _noise(rng, h, w, max(2, int(scale)), 1.0, 2)
    field *= amplitude / max(float(np.sqrt((field ** 2).sum(2).mean())), 1e-6)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    return cv2.remap(img, xs + field[..., 0], ys + field[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def waves(img: np.ndarray, below: np.ndarray, rng, share: float = 0.7) -> np.ndarray:
    """``img`` with fresh ripples blended in (``share`` of them) where ``below`` (h, w) bool is
    water: waves move between shots, so the water never matches."""
    if not below.any():
        return img
    h, w = img.shape[:2]
    fresh = _ripples(rng, h, w)
    out = img.astype(np.float32)
    out[below] = (1 - share) * out[below] + share * fresh[below]
    return np.clip(out, 0, 255).astype(np.uint8)


def motion_blur(img: np.ndarray, length: float) -> np.ndarray:
    """Horizontal motion blur of ``length`` pixels (the camera turning while the shutter is open)."""
    if length < 1:
        return img
    k = int(np.ceil(length)) | 1
    kernel = np.zeros((1, k), np.float32)
    kernel[0, (k - int(round(length))) // 2:(k + int(round(length))) // 2 + 1] = 1.0
    return cv2.filter2D(img, -1, kernel / kernel.sum())

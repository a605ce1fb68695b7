"""Flat work with exact truth: microscope-stage tile grids and scans laid by hand.

:func:`render_grid` cuts tiles out of one flat specimen on a grid of ``rows × cols`` with a
given overlap, each tile's true position its nominal grid position plus the stage's error
(``jitter`` pixels, uniform), and for scans a small turn and scale (``rotation_deg``,
``scale``).  Content: a photographic ``texture``; ``tissue`` (nuclei: bright blobs of a few
sizes on a dim, smooth background, as a nuclear stain shows them); ``points`` (sparse point
sources on a dark background, as beads or stars).  Tiles may be 16-bit with the data in a low
range (``peak``: a 12-bit camera's 4095, or less), darkened towards their corners
(``vignetting``: the share lost at the corners) and noisy (shot noise ∝ √signal plus read
noise).  ``truth.json`` gives, per tile, ``to_world`` (tile pixels → specimen pixels, 3 × 3),
``homography_to_reference`` (tile pixels → the reference tile's pixels), its grid cell, and
the acquisition order; the reference is the first tile.  With ``channels`` > 1 each tile is a
multi-page TIFF (axes CYX): channel 0 shows ``content``, the others the other contents of the
same specimen (other stains), free of noise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .render import world_texture

__all__ = ["GridSpec", "render_grid", "render_large_grid", "tile_errors", "CONTENTS"]

CONTENTS = ("texture", "tissue", "points")


@dataclass(frozen=True)
class GridSpec:
    """Parameters of :func:`render_grid` (sizes in pixels)."""

    rows: int = 3
    cols: int = 4
    tile: tuple[int, int] = (256, 256)  # (w, h)
    overlap: float = 0.15
    jitter: float = 4.0
    rotation_deg: float = 0.0  # each tile turned by up to this, uniformly
    scale: float = 0.0  # each tile scaled by 1 ± up to this
    content: str = "texture"
    bits: int = 8  # 8 or 16
    peak: int = 255  # the data's brightest level (16-bit: e.g. 3000 of 65535)
    vignetting: float = 0.0
    noise: float = 1.0  # read noise, in levels of ``peak``'s scale over 255
    blur: float = 0.0  # Gaussian σ of the optics (pixels)
    blank: tuple = ()  # (row, col) cells that show only the background (no texture, no features)
    seed: int = 0
    channels: int = 1  # > 1: multi-page TIFF tiles (axes CYX), channel 0 ``content``, the others other stains


def _specimen(content: str, width: int, height: int, rng) -> np.ndarray:
    """(height, width) float32 in [0, 1]: the flat specimen."""
    if content == "texture":
        rgb = world_texture(width, height, int(rng.integers(1 << 30))).astype(np.float32)
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) / 255.0
    if content not in CONTENTS:
        raise ValueError(f"unknown content {content!r}; use one of {', '.join(CONTENTS)}")
    world = np.zeros((height, width), np.float32)
    if content == "tissue":
        small = rng.normal(0, 1, (height // 32 + 2, width // 32 + 2)).astype(np.float32)
        world += 0.08 + 0.04 * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
        n = width * height // 900
        for _ in range(n):
            c = (float(rng.uniform(0, width)), float(rng.uniform(0, height)))
            axes = (float(rng.uniform(3, 9)), float(rng.uniform(3, 9)))
            cv2.ellipse(world, (c, axes, float(rng.uniform(0, 180))), float(rng.uniform(0.3, 0.9)), -1, cv2.LINE_AA)
        world = cv2.GaussianBlur(world, (0, 0), 1.2)
    else:  # points
        world += 0.02
        n = width * height // 2500
        ys, xs = rng.uniform(0, height, n), rng.uniform(0, width, n)
        amp = rng.uniform(0.2, 1.0, n)
        spots = np.zeros_like(world)
        np.add.at(spots, (ys.astype(int), xs.astype(int)), amp)
        world += cv2.GaussianBlur(spots, (0, 0), 1.6) * 2 * np.pi * 1.6 ** 2
    return np.clip(world, 0, 1)


def render_grid(out: str | Path, spec: GridSpec = GridSpec()) -> dict:
    """Render the tiles of ``spec`` into ``out`` (PNG, 8- or 16-bit gray) with ``truth.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.tile
    sx, sy = w * (1 - spec.overlap), h * (1 - spec.overlap)
    margin = int(2 * spec.jitter + 0.1 * max(w, h) + 8)
    W = int(sx * (spec.cols - 1) + w + 2 * margin)
    H = int(sy * (spec.rows - 1) + h + 2 * margin)
    world = _specimen(spec.content, W, H, rng)
    # the other channels: other stains of the same specimen (their own content, drawn apart)
    others = [_specimen(CONTENTS[(CONTENTS.index(spec.content) + c) % len(CONTENTS)], W, H,
                        np.random.default_rng(spec.seed + 1000 * c)) for c in range(1, spec.channels)]
    if spec.blur:
        world = cv2.GaussianBlur(world, (0, 0), spec.blur)
        others = [cv2.GaussianBlur(o, (0, 0), spec.blur) for o in others]
    top = 65535 if spec.bits == 16 else 255
    truth = {"kind": "grid", "rows": spec.rows, "cols": spec.cols, "size": [w, h], "overlap": spec.overlap,
             "content": spec.content, "bits": spec.bits, "peak": spec.peak, "images": {}, "order": []}
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    shade = 1 - spec.vignetting * r2
    ref_to_world = None
    for r in range(spec.rows):
        for c in range(spec.cols):
            name = f"tile_r{r:02d}_c{c:02d}.{'tif' if spec.channels > 1 else 'png'}"
            cx = margin + c * sx + w / 2 + rng.uniform(-spec.jitter, spec.jitter)
            cy = margin + r * sy + h / 2 + rng.uniform(-spec.jitter, spec.jitter)
            th = np.radians(rng.uniform(-spec.rotation_deg, spec.rotation_deg))
            s = 1 + rng.uniform(-spec.scale, spec.scale)
            A = s * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            t = np.array([cx, cy]) - A @ np.array([(w - 1) / 2, (h - 1) / 2])
            M = np.eye(3)
            M[:2, :2], M[:2, 2] = A, t
            img = cv2.warpAffine(world, M[:2], (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REFLECT)
            if (r, c) in spec.blank:
                img = np.full_like(img, float(np.percentile(world, 5)))
            signal = img * shade * spec.peak
            noisy = signal + rng.normal(0, 1, signal.shape) * np.sqrt(np.maximum(signal, 0) * spec.peak / 255 * 0.05
                                                                       + (spec.noise * spec.peak / 255) ** 2)
            pixels = np.clip(np.rint(noisy), 0, top).astype(np.uint16 if spec.bits == 16 else np.uint8)
            if spec.channels > 1:
                import tifffile

                planes = [pixels] + [np.clip(np.rint(cv2.warpAffine(o, M[:2], (w, h), flags=cv2.INTER_LINEAR
                                                                    | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)
                                                     * shade * spec.peak), 0, top).astype(pixels.dtype) for o in others]
                tifffile.imwrite(out / name, np.stack(planes), photometric="minisblack", metadata={"axes": "CYX"})
            else:
                cv2.imwrite(str(out / name), pixels)
            if ref_to_world is None:
                ref_to_world = M
            to_ref = np.linalg.inv(ref_to_world) @ M
            truth["images"][name] = {"to_world": M.tolist(), "homography_to_reference": (to_ref / to_ref[2, 2]).tolist(),
                                     "cell": [r, c]}
            truth["order"].append(name)
    truth["reference"] = truth["order"][0]
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


def tile_errors(truth: dict, names: list[str], maps: dict, reference: str | None = None, n: int = 5) -> dict:
    """Each tile's placement error (pixels): the largest distance over an n × n grid of its
    points between where ``maps`` (name → 3 × 3, tile pixels → one mosaic's pixels) and the truth
    put it, relative to ``reference``'s tile (so one global offset does not count, drift and
    scale do)."""
    reference = reference or truth["reference"]
    w, h = truth["size"]
    gx, gy = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    pts = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    ref_est = np.linalg.inv(np.asarray(maps[reference], np.float64))
    ref_true = np.linalg.inv(np.asarray(truth["images"][reference]["to_world"], np.float64))
    out = {}
    for name in names:
        if name not in maps:
            continue
        est = ref_est @ np.asarray(maps[name], np.float64) @ pts
        tru = ref_true @ np.asarray(truth["images"][name]["to_world"], np.float64) @ pts
        est, tru = est[:2] / est[2], tru[:2] / tru[2]
        out[name] = float(np.max(np.hypot(*(est - tru))))
    return out


def render_large_grid(out: str | Path, rows: int = 30, cols: int = 30, tile: int = 1024, overlap: float = 0.1,
                      jitter: float = 4.0, peak: int = 4000, seed: int = 0) -> dict:
    """A stage grid too large to hold as one specimen (30 × 30 tiles of 1024² at 16 bits: 0.9
    gigapixel): a tissue section drawn tile by tile — nuclei (ellipses placed over the whole
    specimen by one seeded draw, each tile drawing those that reach it) on a smooth background
    sampled from one coarse field — with stage jitter and shot noise, written as 16-bit PNGs
    with ``truth.json`` as :func:`render_grid` writes it (translations only)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    step = tile * (1 - overlap)
    margin = int(2 * jitter + 16)
    W, H = int(step * (cols - 1) + tile + 2 * margin), int(step * (rows - 1) + tile + 2 * margin)
    n = W * H // 900
    cx, cy = rng.uniform(0, W, n), rng.uniform(0, H, n)
    ax, ay, ang, amp = rng.uniform(3, 9, n), rng.uniform(3, 9, n), rng.uniform(0, 180, n), rng.uniform(0.3, 0.9, n)
    order = np.argsort(cy)
    cx, cy, ax, ay, ang, amp = (v[order] for v in (cx, cy, ax, ay, ang, amp))
    coarse = rng.normal(0, 1, (H // 32 + 2, W // 32 + 2)).astype(np.float32)
    truth = {"kind": "grid", "rows": rows, "cols": cols, "size": [tile, tile], "overlap": overlap, "content": "tissue",
             "bits": 16, "peak": peak, "images": {}, "order": []}
    ys, xs = np.mgrid[0:tile, 0:tile].astype(np.float32)
    ref = None
    for r in range(rows):
        for c in range(cols):
            name = f"tile_r{r:02d}_c{c:02d}.png"
            x0 = margin + c * step + rng.uniform(-jitter, jitter)
            y0 = margin + r * step + rng.uniform(-jitter, jitter)
            # the background: the coarse field, bicubic, at this tile's specimen pixels
            bg = cv2.remap(coarse, (xs + np.float32(x0)) / 32, (ys + np.float32(y0)) / 32, cv2.INTER_CUBIC)
            img = 0.08 + 0.04 * bg
            lo, hi = np.searchsorted(cy, [y0 - 12, y0 + tile + 12])
            near = np.arange(lo, hi)[(cx[lo:hi] > x0 - 12) & (cx[lo:hi] < x0 + tile + 12)]
            for k in near:  # sub-pixel placement: cv2 draws on a grid 2^-4 fine (shift 4)
                centre = (int(round((cx[k] - x0) * 16)), int(round((cy[k] - y0) * 16)))
                axes = (int(round(ax[k] * 16)), int(round(ay[k] * 16)))
                cv2.ellipse(img, centre, axes, float(ang[k]), 0, 360, float(amp[k]), -1, cv2.LINE_AA, 4)
            img = cv2.GaussianBlur(np.clip(img, 0, 1), (0, 0), 1.2) * peak
            noisy = img + rng.normal(0, 1, img.shape) * np.sqrt(np.maximum(img, 0) * peak / 255 * 0.05
                                                               + (peak / 255) ** 2)
            cv2.imwrite(str(out / name), np.clip(np.rint(noisy), 0, 65535).astype(np.uint16))
            M = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
            ref = M if ref is None else ref
            to_ref = np.linalg.inv(ref) @ M
            truth["images"][name] = {"to_world": M.tolist(), "homography_to_reference": to_ref.tolist(), "cell": [r, c]}
            truth["order"].append(name)
    truth["reference"] = truth["order"][0]
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth

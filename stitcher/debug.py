"""Pictures for ``--debug-dir``: matches per pair, the match graph, warped outlines on the canvas."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from .geometry.projections import outline
from .io import write_image
from .registration.features import to_gray8
from .types import Features, Panorama, Reason

__all__ = ["write_debug"]

_MAX_SIDE = 1200  # debug pictures are for looking at, not archiving


def _small(gray: np.ndarray) -> tuple[np.ndarray, float]:
    s = min(1.0, _MAX_SIDE / 2 / max(gray.shape))
    return cv2.resize(gray, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else gray, s


def _pair_picture(img_i, img_j, fi: Features, fj: Features, pg) -> np.ndarray:
    a, sa = _small(to_gray8(img_i))
    b, sb = _small(to_gray8(img_j))
    h = max(a.shape[0], b.shape[0])
    canvas = np.zeros((h, a.shape[1] + b.shape[1], 3), np.uint8)
    canvas[: a.shape[0], : a.shape[1]] = a[..., None]
    canvas[: b.shape[0], a.shape[1] :] = b[..., None]
    inl = set(map(tuple, pg.pairs.tolist()))
    # putative matches are not stored; show inliers green and the keypoints they came from
    for ka, kb in inl:
        pa = fi.keypoints[ka] * sa
        pb = fj.keypoints[kb] * sb + [a.shape[1], 0]
        cv2.line(canvas, tuple(int(v) for v in pa), tuple(int(v) for v in pb), (0, 200, 0), 1, cv2.LINE_AA)
    colour = (0, 200, 0) if pg.verified else (0, 0, 230)
    label = f"{pg.i}-{pg.j}: {pg.inliers} inliers / {pg.matches} matches, rounds {list(pg.rounds)}"
    if not pg.verified:
        label += f"  REJECTED: {pg.reason}"
    cv2.putText(canvas, label[:140], (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 2, cv2.LINE_AA)
    return canvas


def _graph_picture(pano: Panorama) -> np.ndarray:
    """Images on a circle; green lines are verified pairs (width ~ inliers), thin red dashes the
    pairs rejected for contradicting the match graph (a broken loop, or inconsistent with the
    panorama); the reference is blue, excluded images red.
    Labels sit outside the circle, on the side away from it, so that none is cut off."""
    n = len(pano.names)
    size = 1000
    img = np.full((size, size, 3), 255, np.uint8)
    c = size / 2
    rad = size * 0.3
    ang = {k: 2 * math.pi * k / n - math.pi / 2 for k in range(n)}
    pos = {k: (int(c + rad * math.cos(ang[k])), int(c + rad * math.sin(ang[k]))) for k in range(n)}
    wmax = max((p.inliers for p in pano.pairs if p.verified), default=1)
    for p in pano.pairs:
        if p.verified:
            cv2.line(img, pos[p.i], pos[p.j], (40, 140, 40), 1 + int(6 * p.inliers / wmax), cv2.LINE_AA)
        elif p.code in (Reason.INCONSISTENT, Reason.BREAKS_LOOP):
            (x0, y0), (x1, y1) = pos[p.i], pos[p.j]
            for t in np.linspace(0, 1, 24)[::2]:  # dashes
                u = min(1.0, t + 1 / 23)
                a0 = (int(x0 + t * (x1 - x0)), int(y0 + t * (y1 - y0)))
                a1 = (int(x0 + u * (x1 - x0)), int(y0 + u * (y1 - y0)))
                cv2.line(img, a0, a1, (0, 0, 220), 1, cv2.LINE_AA)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    for k in range(n):
        inc = k in pano.alignment.members
        col = (200, 60, 0) if k == pano.alignment.reference else ((60, 60, 60) if inc else (0, 0, 220))
        cv2.circle(img, pos[k], 12, col, -1, cv2.LINE_AA)
        label = f"{k} {pano.names[k]}"[:30]
        (tw, th), _ = cv2.getTextSize(label, font, scale, 1)
        lx = c + (rad + 22) * math.cos(ang[k])
        ly = c + (rad + 22) * math.sin(ang[k])
        x = int(lx if math.cos(ang[k]) >= 0 else lx - tw)  # right half: text starts at the point
        y = int(ly + th / 2 + (th if math.sin(ang[k]) > 0.9 else 0))
        cv2.putText(img, label, (max(2, min(size - tw - 2, x)), y), font, scale, col, 1, cv2.LINE_AA)
    return img


def _outline_picture(pano: Panorama, shapes) -> np.ndarray:
    img = pano.image if pano.image is not None else pano.preview  # a panorama streamed to a TIFF: its preview
    gray = to_gray8(img[..., :3] if img.ndim == 3 else img)
    small, s = _small(gray)
    small = cv2.resize(gray, None, fx=2 * s, fy=2 * s, interpolation=cv2.INTER_AREA) if 2 * s < 1 else gray
    s = small.shape[1] / pano.size[0]  # panorama pixels → picture pixels
    out = np.repeat(small[..., None], 3, axis=2)
    for k in pano.alignment.members:
        q = np.asarray(pano.project(k, outline(shapes[k])), np.float64)  # any projection, not only the plane
        q = q[np.all(np.isfinite(q), axis=1)]
        if len(q) < 2:
            continue
        pts = (q * s).astype(np.int32)
        col = (0, 80, 255) if k == pano.alignment.reference else (0, 200, 255)
        cv2.polylines(out, [pts], True, col, 2, cv2.LINE_AA)
        cx, cy = pts.mean(0).astype(int)
        cv2.putText(out, str(k), (int(cx), int(cy)), cv2.FONT_HERSHEY_SIMPLEX, 0.8, col, 2, cv2.LINE_AA)
    return out


def write_debug(folder: str | Path, pano: Panorama, images: list, features: list[Features] | None = None) -> list[Path]:
    """Write the debug pictures into ``folder`` (created if needed); returns the files written.

    ``images`` are the input pixel arrays by index; ``features`` (optional) enable the
    per-pair match pictures.
    """
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    if features is not None:
        for p in pano.pairs:
            if p.inliers:
                pic = _pair_picture(images[p.i], images[p.j], features[p.i], features[p.j], p)
                written.append(write_image(d / f"pair_{p.i:03d}_{p.j:03d}.png", pic[..., ::-1].copy()))
    written.append(write_image(d / "match_graph.png", _graph_picture(pano)[..., ::-1].copy()))
    shapes = {k: images[k].shape[:2] for k in range(len(images))}
    written.append(write_image(d / "outlines.png", _outline_picture(pano, shapes)[..., ::-1].copy()))
    return written

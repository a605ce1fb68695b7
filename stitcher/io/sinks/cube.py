"""Multi-resolution cube faces of a photo sphere, for the 360° page of a sphere too wide to show
as one image (Pannellum's ``multires`` format).

Each of the six faces is the sphere seen through a 90° plane projection — front, right, back,
left along the horizon (the front at the panorama's middle longitude, where the equirectangular
view starts too), up and down — cut into tiles of :data:`CUBE_TILE` pixels at every level:
level ``maxLevel`` holds the faces at ``cubeResolution`` pixels, each coarser level halves them,
down to level 1 of one tile a face.  Tiles are ``cube/LEVEL/FACEROW_COL.jpg`` inside the
pyramid's folder; a tile that shows none of a partial sphere is not written (the viewer leaves it
empty).

The faces are made from the pyramid's finest level, read back tile by tile: the same pixels as
the flat view and the equirectangular image, seams and exposure included.  The face side is the
sphere's width over π (rounded up to a multiple of the levels' halvings), which keeps the
panorama's detail at each face's centre.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from .tiling import TileLevel
from ..read.xmp import PhotoSphere

__all__ = ["CUBE_TILE", "FACES", "cube_levels", "face_frame", "write_cube"]

#: Pannellum's tile side.
CUBE_TILE = 512
#: JPEG quality of the face tiles.
CUBE_QUALITY = 88
#: Decoded pyramid tiles kept while the faces are made (bytes).
CACHE_BYTES = 96 * 2**20
#: OpenCV remaps from images under 32767 pixels a side: a wider region (a tile at a pole, where
#: the longitudes run all round) is first shrunk across, where the sphere's rows hold many times
#: the detail a face shows.
REMAP_SIDE = 32000

#: The faces by Pannellum's letters: (forward, right, down) in stitcher's world (x right, y down,
#: z forward) before the turn to the panorama's middle longitude.  Up and down are seen as when
#: the head tilts: looking up, the face's top is behind; looking down, it is ahead.
FACES = {
    "f": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    "r": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "b": ((0, 0, -1), (-1, 0, 0), (0, 1, 0)),
    "l": ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    "u": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    "d": ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
}


def cube_levels(sphere: PhotoSphere) -> tuple[int, int]:
    """``(cubeResolution, maxLevel)``: the face side and the number of levels (the finest last)."""
    want = max(CUBE_TILE, math.ceil(sphere.full_width / math.pi))
    levels = math.ceil(math.log2(want / CUBE_TILE)) + 1
    step = 2 ** (levels - 1)  # every level an exact halving
    return -(-want // step) * step, levels


def face_frame(face: str, yaw: float) -> np.ndarray:
    """(3, 3) rows right, down, forward of ``face`` turned by ``yaw`` (radians) about the vertical."""
    forward, right, down = (np.asarray(v, np.float64) for v in FACES[face])
    c, s = math.cos(yaw), math.sin(yaw)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # (0, 0, 1) → (sin yaw, 0, cos yaw)
    return np.stack([turn @ right, turn @ down, turn @ forward])


class _Source:
    """The pyramid's finest level, read a region at a time from its tiles (cached)."""

    def __init__(self, folder: Path, width: int, height: int, tile: int, overlap: int, fmt: str) -> None:
        self.folder, self.width, self.height = folder, width, height
        self.tile, self.overlap, self.fmt = tile, overlap, fmt
        self._cache: OrderedDict = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()  # face tiles are made on two threads

    def _tile(self, c: int, r: int) -> np.ndarray:
        key = (c, r)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        a = cv2.imread(str(self.folder / f"{c}_{r}.{self.fmt}"), cv2.IMREAD_COLOR)
        if a is None:
            raise OSError(f"could not read the pyramid's tile {c}_{r}.{self.fmt}")
        T, O = self.tile, self.overlap
        x0, y0 = (O if c > 0 else 0), (O if r > 0 else 0)
        a = cv2.cvtColor(a[y0:y0 + T, x0:x0 + T], cv2.COLOR_BGR2RGB)
        with self._lock:
            self._cache[key] = a
            self._bytes += a.nbytes
            while self._bytes > CACHE_BYTES and len(self._cache) > 1:
                _, old = self._cache.popitem(last=False)
                self._bytes -= old.nbytes
        return a

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """Pixels [y0, y1) × [x0, x1) (clipped to the image by the caller), (h, w, 3) uint8."""
        T = self.tile
        out = np.empty((y1 - y0, x1 - x0, 3), np.uint8)
        for r in range(y0 // T, -(-y1 // T)):
            for c in range(x0 // T, -(-x1 // T)):
                a = self._tile(c, r)
                ax0, ay0 = max(x0, c * T), max(y0, r * T)
                ax1, ay1 = min(x1, c * T + a.shape[1]), min(y1, r * T + a.shape[0])
                out[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0] = a[ay0 - r * T:ay1 - r * T, ax0 - c * T:ax1 - c * T]
        return out


def _directions(frame: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longitude and latitude (len(ys), len(xs)) of the face points (xs[c], ys[r]); a face along the
    horizon is separable (longitude by column, latitude from y over the horizontal distance)."""
    right, down, forward = frame
    if abs(down[1]) == 1.0:
        h = forward[None, :] + xs[:, None] * right[None, :]  # (len(xs), 3), horizontal
        lon = np.broadcast_to(np.arctan2(h[:, 0], h[:, 2])[None, :], (len(ys), len(xs)))
        lat = np.arctan2(down[1] * ys[:, None], np.hypot(h[:, 0], h[:, 2])[None, :])
        return lon, lat
    d = forward[None, None] + xs[None, :, None] * right[None, None] + ys[:, None, None] * down[None, None]
    return np.arctan2(d[..., 0], d[..., 2]), np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))


def _inside(sphere: PhotoSphere, src: _Source, lon: np.ndarray, lat: np.ndarray, scale: float,
            margin: float = 0.0) -> np.ndarray:
    """Which directions fall on the sphere's image (within ``margin`` pixels)."""
    px = (lon + math.pi) * scale - sphere.left - 0.5
    px = px % sphere.full_width if sphere.full_turn else np.where(px < -0.5 - margin, px + sphere.full_width, px)
    py = (lat + math.pi / 2) * scale - sphere.top - 0.5
    if sphere.full_turn:
        return (py > -1 - margin) & (py < src.height + margin)
    return (px > -1 - margin) & (px < src.width + margin) & (py > -1 - margin) & (py < src.height + margin)


def _face_tile(src: _Source, sphere: PhotoSphere, frame: np.ndarray, side: int, x0: int, y0: int, n: int):
    """The face tile at (x0, y0) of a face ``side`` pixels wide, ``n`` pixels a side, as (n, n, 3)
    uint8, or None when it shows none of the sphere."""
    scale = sphere.full_width / (2 * math.pi)  # pixels per radian
    t = (np.arange(n, dtype=np.float64) + 0.5) * (2.0 / side) - 1.0
    xs, ys = t + x0 * 2.0 / side, t + y0 * 2.0 / side
    right, down, forward = frame
    # a coarse look first: most tiles of a strip's cube show nothing of it (margin: a grid step)
    k = np.linspace(0, n - 1, 9).astype(int)
    lon, lat = _directions(frame, xs[k], ys[k])
    step = (n / 8) * (2.0 / side) * scale * 2
    if not _inside(sphere, src, lon, lat, scale, step).any():
        return None
    lon, lat = _directions(frame, xs, ys)
    px = (lon + math.pi) * scale - sphere.left - 0.5
    if sphere.full_turn:
        px %= sphere.full_width
    else:
        px = np.where(px < -0.5, px + sphere.full_width, px)  # a strip that crosses longitude ±180°
    py = (lat + math.pi / 2) * scale - sphere.top - 0.5
    inside = (px > -1) & (px < src.width) & (py > -1) & (py < src.height)
    if not inside.any():
        return None
    # the source region the tile needs: rows always a band; columns a band, or the whole width
    # where the tile wraps round (a full turn's seam, a pole)
    rows = py[inside]
    r0, r1 = max(0, int(math.floor(rows.min())) - 1), min(src.height, int(math.ceil(rows.max())) + 2)
    cols = px[inside]
    c0, c1 = max(0, int(math.floor(cols.min())) - 1), min(src.width, int(math.ceil(cols.max())) + 2)
    region = src.region(c0, r0, c1, r1)
    mx = (px - c0).astype(np.float32)
    my = (py - r0).astype(np.float32)
    if region.shape[1] > REMAP_SIDE:
        f = -(-region.shape[1] // REMAP_SIDE)
        region = cv2.resize(region, (-(-region.shape[1] // f), region.shape[0]), interpolation=cv2.INTER_AREA)
        mx = (mx + 0.5) / f - 0.5
    border = cv2.BORDER_WRAP if sphere.full_turn and c0 == 0 and c1 == src.width else cv2.BORDER_REPLICATE
    out = cv2.remap(region, mx, my, cv2.INTER_LINEAR, borderMode=border)
    out[~inside] = 0
    return out


def write_cube(folder: Path, top: Path, width: int, height: int, tile: int, overlap: int, fmt: str,
               sphere: PhotoSphere, write_tile) -> dict:
    """Make the six faces of ``sphere`` from the pyramid level in ``top`` (its tiles, ``width`` ×
    ``height``) into ``folder`` and return Pannellum's ``multiRes`` numbers (without paths).

    ``write_tile(path, pixels)`` encodes a tile (on the pyramid's encoder threads)."""
    side, levels = cube_levels(sphere)
    for L in range(1, levels + 1):
        (folder / str(L)).mkdir(parents=True, exist_ok=True)
    src = _Source(top, width, height, tile, overlap, fmt)
    yaw = ((sphere.left + sphere.width / 2) / sphere.full_width) * 2 * math.pi - math.pi
    T = CUBE_TILE
    with ThreadPoolExecutor(2, thread_name_prefix="cube-face") as pool:
        for face in FACES:
            _write_face(face, yaw, src, sphere, side, levels, folder, write_tile, pool)
    return {"tileResolution": T, "maxLevel": levels, "cubeResolution": side}


def _write_face(face: str, yaw: float, src: _Source, sphere: PhotoSphere, side: int, levels: int, folder: Path,
                write_tile, pool: ThreadPoolExecutor) -> None:
    """One face: its finest level a band of tiles at a time, each coarser level from the finer
    one's rows, halved (the sizes halve exactly), as in the pyramid."""
    T = CUBE_TILE
    frame = face_frame(face, yaw)

    def put(index: int, col: int, row: int, pixels: np.ndarray, face=face) -> None:
        if pixels.any():  # nothing of a partial sphere there: no tile (the viewer leaves it empty)
            write_tile(folder / str(index + 1) / f"{face}{row}_{col}.jpg", pixels)

    chain = None
    for L in range(levels):
        n = side >> (levels - 1 - L)
        chain = TileLevel(L, n, n, put, chain, T, 0)
    cols = -(-side // T)
    for row in range(-(-side // T)):
        y0, n_rows = row * T, min(T, side - row * T)
        band = np.zeros((n_rows, side, 3), np.uint8)

        def one(col: int, y0=y0, n_rows=n_rows, band=band, frame=frame) -> None:
            x0, n = col * T, min(T, side - col * T)
            px = _face_tile(src, sphere, frame, side, x0, y0, max(n, n_rows))
            if px is not None:
                band[:, x0:x0 + n] = px[:n_rows, :n]

        list(pool.map(one, range(cols)))  # NumPy's trigonometry and OpenCV's remap release the GIL
        chain.add(band)
    chain.finish()

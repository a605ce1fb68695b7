"""A tile pyramid's names and levels, shared by the Deep Zoom sink (:mod:`stitcher.io.sinks.pyramid`),
the cube faces (:mod:`stitcher.io.sinks.cube`) and the viewer pages (:mod:`stitcher.io.sinks.viewer_page`):
where a pyramid's files go, the sizes of its levels, and one level's rows in flight, written as
tiles and passed on halved."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["TILE_SIZE", "OVERLAP", "CUBE_DIR", "tiles_folder", "viewer_page", "cube_folder", "flat_page",
           "dzi_levels", "dzi_xml", "halve", "TileLevel"]

#: Deep Zoom's usual tile: 254 pixels and 1 of overlap make 256-pixel tiles inside the image.
TILE_SIZE = 254
OVERLAP = 1
def tiles_folder(dzi: str | Path) -> Path:
    """The folder of a pyramid's tiles: ``NAME_files`` beside ``NAME.dzi``."""
    dzi = Path(dzi)
    return dzi.with_name(f"{dzi.stem}_files")


def viewer_page(dzi: str | Path) -> Path:
    """The viewer page of a pyramid: ``NAME.html`` beside ``NAME.dzi``."""
    return Path(dzi).with_suffix(".html")


#: The folder of a photo sphere's cube faces inside its tiles' folder.
CUBE_DIR = "cube"


def cube_folder(dzi: str | Path) -> Path:
    """The cube faces of a photo sphere's pyramid (when it has them): ``NAME_files/cube``."""
    return tiles_folder(dzi) / CUBE_DIR


def flat_page(dzi: str | Path) -> Path:
    """The flat (zoomable) viewer page of a photo sphere's pyramid: ``NAME_flat.html``; a flat
    panorama's is ``NAME.html`` itself (:func:`viewer_page`)."""
    dzi = Path(dzi)
    return dzi.with_name(f"{dzi.stem}_flat.html")


def dzi_levels(width: int, height: int) -> list[tuple[int, int]]:
    """(width, height) of every level, level 0 (1 × 1) first."""
    top = max(0, math.ceil(math.log2(max(width, height, 1))))
    return [(-(-width // 2 ** (top - L)), -(-height // 2 ** (top - L))) for L in range(top + 1)]


def dzi_xml(width: int, height: int, tile_size: int = TILE_SIZE, overlap: int = OVERLAP, fmt: str = "jpg") -> str:
    """The ``.dzi`` description of a pyramid."""
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<Image xmlns="http://schemas.microsoft.com/deepzoom/2008" Format="{fmt}" Overlap="{overlap}" '
            f'TileSize="{tile_size}">\n  <Size Width="{width}" Height="{height}"/>\n</Image>\n')


def halve(rows: np.ndarray) -> np.ndarray:
    """2 × 2 area average of ``rows`` (H, W[, C]) → (ceil(H/2), ceil(W/2)[, C]) in their own dtype,
    integers rounded; an odd last row or column is averaged with itself."""
    wide = {np.dtype(np.uint8): np.uint16, np.dtype(np.uint16): np.uint32}.get(rows.dtype, np.float64)
    a = rows.astype(wide)
    if a.shape[1] % 2:
        a = np.concatenate([a, a[:, -1:]], axis=1)
    if a.shape[0] % 2:
        a = np.concatenate([a, a[-1:]], axis=0)
    s = a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]
    return ((s + 2) // 4 if wide is not np.float64 else s / 4).astype(rows.dtype)


class TileLevel:
    """One level's rows in flight: it writes each row of tiles once its rows are in, and passes
    its rows on, halved, to the next coarser level."""

    def __init__(self, index: int, width: int, height: int, write_tile, coarser: TileLevel | None,
                 tile: int, overlap: int) -> None:
        self.index, self.width, self.height = index, width, height
        self.write_tile, self.coarser = write_tile, coarser
        self.tile, self.overlap = tile, overlap
        self.buf: np.ndarray | None = None  # rows buf_y0 .. buf_y0 + len(buf) of this level
        self.buf_y0 = 0
        self.next_row = 0  # the next row of tiles to write
        self.carry: np.ndarray | None = None  # an odd row waiting for its partner
        self.keep = False  # a level that is also shown whole keeps every row, in ``kept``
        self.kept: np.ndarray | None = None
        self._kept_rows = 0

    def add(self, rows: np.ndarray) -> None:
        if self.keep:
            if self.kept is None:
                self.kept = np.empty((self.height, self.width) + rows.shape[2:], rows.dtype)
            self.kept[self._kept_rows:self._kept_rows + len(rows)] = rows
            self._kept_rows += len(rows)
        self.buf = rows if self.buf is None else np.concatenate([self.buf, rows])
        self._write_ready(final=False)
        if self.coarser is not None:
            pending = rows if self.carry is None else np.concatenate([self.carry, rows])
            even = len(pending) - len(pending) % 2
            self.carry = pending[even:] if even < len(pending) else None
            if even:
                self.coarser.add(halve(pending[:even]))

    def finish(self) -> None:
        self._write_ready(final=True)
        if self.coarser is not None:
            if self.carry is not None:
                self.coarser.add(halve(self.carry))
                self.carry = None
            self.coarser.finish()

    def _write_ready(self, final: bool) -> None:
        T, O = self.tile, self.overlap
        while self.next_row * T < self.height:
            r = self.next_row
            y0, y1 = max(0, r * T - O), min(self.height, (r + 1) * T + O)
            have = self.buf_y0 + (0 if self.buf is None else len(self.buf))
            if have < y1:
                return
            band = self.buf[y0 - self.buf_y0:y1 - self.buf_y0]
            for c in range(-(-self.width // T)):
                x0, x1 = max(0, c * T - O), min(self.width, (c + 1) * T + O)
                self.write_tile(self.index, c, r, band[:, x0:x1])
            self.next_row += 1
            keep = max(0, (r + 1) * T - O)  # the next row of tiles starts there
            if keep > self.buf_y0:
                self.buf = self.buf[keep - self.buf_y0:]
                self.buf_y0 = keep

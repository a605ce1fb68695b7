"""Deep Zoom (DZI) tile pyramids, written as the panorama is rendered.

A DZI is ``NAME.dzi`` (an XML description: tile size, overlap, format, full size) beside
``NAME_files/LEVEL/COL_ROW.jpg``: level ``L`` is the image shrunk by ``2^(max − L)`` (sizes
rounded up), down to level 0 of 1 × 1 pixel, ``max = ceil(log2(max(width, height)))``; each level
is cut into tiles of ``tile_size`` pixels, each tile extended by ``overlap`` pixels on every side
that has a neighbour (the viewer blends across them).

:class:`DeepZoomSink` takes the compositor's strips top to bottom (the sink interface of
:mod:`stitcher.io.sinks.strips`): each level keeps only the rows its next row of tiles needs,
writes those tiles, and hands pairs of its rows, averaged 2 × 2 (an area filter; an odd last row or
column is averaged with itself), to the next coarser level — so a gigapixel pyramid is written in
one pass, in memory of a few rows of tiles per level.  Tiles are 8-bit (16-bit panoramas keep
their top byte, float ones are scaled from white 1.0: :func:`stitcher.io.write.files.to_8bit`).
Everything is written under temporary names beside the output and renamed into place by
``close(True)``: a half-written pyramid never sits under the final name.  A viewer page,
``NAME.html``, is written beside it (:mod:`stitcher.io.sinks.viewer_page`); for a photo sphere that is a
360° page, showing the finest level that fits a browser's textures (kept whole as it streams past)
and, for a sphere wider than that, cube faces made from the finest level once it is written
(``NAME_files/cube``, :mod:`stitcher.io.sinks.cube`); the flat page is then ``NAME_flat.html``.
"""

from __future__ import annotations

import queue
import shutil
import tempfile
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ...errors import InputError
from ...options import TILE_FORMATS
from ..write.files import TEMP_MARK, publish, temporary_beside, to_8bit, write_error
from .strips import StripSink, stream_array
from .tiling import (CUBE_DIR, OVERLAP, TILE_SIZE, TileLevel, cube_folder, dzi_levels, dzi_xml, flat_page,
                     tiles_folder, viewer_page)

__all__ = ["DeepZoomSink", "dzi_levels", "dzi_xml", "tiles_folder", "viewer_page", "flat_page", "cube_folder",
           "CUBE_DIR", "TILE_SIZE", "OVERLAP", "TILE_FORMATS"]

#: JPEG quality of the tiles.
JPEG_QUALITY = 90
#: Threads encoding tiles (OpenCV's encoders release the GIL), and the tiles in flight at most.
ENCODERS = 2
IN_FLIGHT = 64


class DeepZoomSink(StripSink):
    """Writes the rendered strips as a Deep Zoom pyramid (see the module's text).

    Parameters
    ----------
    path : path
        The ``.dzi`` to write; the tiles go to ``<stem>_files/`` beside it.
    height, width, channels, dtype
        The panorama's size and pixel type (channels 1, 3, or 4 with alpha; JPEG tiles drop alpha).
    protect : paths
        Inputs that must not be written over.
    tile_size, overlap, tile_format
        DZI tiling: 254/1 (or 510/1, …), ``"jpg"`` or ``"png"``.
    sphere : PhotoSphere, optional
        Where a spherical panorama sits in its full sphere: its viewer page is then a 360° one.
    """

    row_multiple = 1

    def __init__(self, path, height: int, width: int, channels: int, dtype, protect=(),
                 tile_size: int = TILE_SIZE, overlap: int = OVERLAP, tile_format: str = "jpg",
                 sphere=None) -> None:
        self.path = Path(path)
        if any(Path(q).resolve() == self.path.resolve() for q in protect):
            raise InputError(f"refusing to write the output over input file {self.path}; choose another output path")
        if tile_format not in TILE_FORMATS:
            raise InputError(f"tile format {tile_format!r}: use one of {', '.join(TILE_FORMATS)}")
        if tile_size < 16 or overlap < 0 or overlap >= tile_size // 2:
            raise InputError(f"tile size {tile_size} with overlap {overlap}: a tile needs at least 16 pixels, "
                             "and an overlap under half of it")
        self.height, self.width, self.channels = height, width, channels
        self.dtype = np.dtype(dtype)
        self.tile_size, self.overlap, self.tile_format = tile_size, overlap, tile_format
        self.image = self.mask = None
        self.page: Path | None = None  # the viewer page, once written
        self.files = tiles_folder(self.path)
        try:
            self._dir = Path(tempfile.mkdtemp(prefix=f".{self.files.name}{TEMP_MARK}", dir=self.path.parent))
        except OSError as exc:
            raise write_error(self.path, exc) from None
        self.levels = dzi_levels(width, height)
        coarser = None
        for L, (w, h) in enumerate(self.levels):  # level 0 first: each level's coarser one exists
            (self._dir / str(L)).mkdir()
            coarser = TileLevel(L, w, h, self._write_tile, coarser, tile_size, overlap)
        self._top = coarser
        self.sphere = sphere
        self.multires: dict | None = None  # the cube faces' numbers, once made
        self._shown: TileLevel | None = None  # the level the 360° page shows
        if sphere is not None:
            from .viewer_page import SPHERE_HEIGHT, SPHERE_WIDTH

            level = self._top
            while level.width > SPHERE_WIDTH or level.height > SPHERE_HEIGHT:
                level = level.coarser
            level.keep = True
            self._shown = level
        self.tiles = 0
        self._pool = ThreadPoolExecutor(ENCODERS, thread_name_prefix="dzi-encode")
        self._pending: deque = deque()
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="dzi-writer", daemon=True)
        self._thread.start()

    def _write_tile(self, level: int, col: int, row: int, pixels: np.ndarray) -> None:
        self._submit(self._dir / str(level) / f"{col}_{row}.{self.tile_format}", pixels, self.tile_format)
        self.tiles += 1

    def _submit(self, path: Path, pixels: np.ndarray, fmt: str) -> None:
        """Encode a tile on the encoder threads, a bounded number in flight."""
        # the levels' buffers are never written in place, so a tile's view stays valid while it is encoded
        self._pending.append(self._pool.submit(_encode_tile, path, pixels, fmt))
        while len(self._pending) > IN_FLIGHT:
            self._pending.popleft().result()

    def _work(self) -> None:
        ended = False
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    ended = True
                    break
                self._top.add(to_8bit(item[1]))
            self._top.finish()
            while self._pending:
                self._pending.popleft().result()
        except BaseException as exc:  # reported in the rendering thread by done()/close()
            self._error = exc
            while not ended:  # unblock the renderer until it stops sending
                ended = self._queue.get() is None

    def _cube(self) -> dict | None:
        """A sphere wider than the 360° page's image: its cube faces (:mod:`stitcher.io.sinks.cube`) in
        ``NAME_files/cube``, made from the finest level's tiles; Pannellum's ``multiRes`` numbers."""
        from .cube import write_cube
        from .viewer_page import SPHERE_HEIGHT, SPHERE_WIDTH

        if self.sphere is None or (self.width <= SPHERE_WIDTH and self.height <= SPHERE_HEIGHT):
            return None

        multires = write_cube(self._dir / CUBE_DIR, self._dir / str(len(self.levels) - 1), self.width, self.height,
                              self.tile_size, self.overlap, self.tile_format, self.sphere,
                              lambda path, pixels: self._submit(path, pixels, "jpg"))
        while self._pending:
            self._pending.popleft().result()
        return multires

    def close(self, ok: bool) -> None:
        """Finish the pyramid and rename it into place (``ok``), or remove it (an error happened)."""
        self._queue.put(None)
        self._thread.join()
        old = None
        try:
            if ok:
                self._check()
                try:
                    self.multires = self._cube()
                except OSError as exc:
                    raise write_error(self.path, exc) from None
                self._pool.shutdown(wait=True)
                tmp = temporary_beside(self.path)
                try:
                    Path(tmp).write_text(dzi_xml(self.width, self.height, self.tile_size, self.overlap,
                                                 self.tile_format), encoding="utf-8")
                    if self.files.exists():  # an earlier pyramid: moved aside, removed once the new one is in
                        old = Path(tempfile.mkdtemp(prefix=f".{self.files.name}{TEMP_MARK}old-", dir=self.path.parent))
                        self.files.rename(old / "files")
                    self._dir.rename(self.files)
                    publish(tmp, self.path)
                    self.page = self._pages()
                except OSError as exc:
                    Path(tmp).unlink(missing_ok=True)
                    raise write_error(self.path, exc) from None
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
            shutil.rmtree(self._dir, ignore_errors=True)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)


    def _pages(self) -> Path:
        """The viewer page(s): a flat one, or for a sphere a 360° one and the flat one beside it."""
        from .viewer_page import write_deep_zoom_page, write_sphere_page

        flat = flat_page(self.path)
        if self.sphere is None:
            flat.unlink(missing_ok=True)  # an earlier sphere's, over these tiles
            return write_deep_zoom_page(self.path, self.width, self.height, self.tile_size, self.overlap,
                                        self.tile_format)
        write_deep_zoom_page(self.path, self.width, self.height, self.tile_size, self.overlap, self.tile_format,
                             page=flat)
        shown, self._shown.kept = self._shown.kept, None
        return write_sphere_page(self.path, shown, self.sphere, self.multires)


def _encode_tile(path: Path, pixels: np.ndarray, fmt: str) -> None:
    """Write ``pixels`` (h, w, C) uint8 RGB[A] or grey[+alpha] as a ``fmt`` ("jpg", "png") tile."""
    if fmt == "jpg":
        px = pixels[..., :3] if pixels.shape[2] in (3, 4) else pixels[..., :1]
        params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    else:
        px, params = pixels, [cv2.IMWRITE_PNG_COMPRESSION, 3]
    if px.shape[2] >= 3:
        px = cv2.cvtColor(px, cv2.COLOR_RGBA2BGRA if px.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    elif px.shape[2] == 2:  # grey with alpha (PNG tiles: JPEG took the grey alone) is written as RGBA
        px = np.dstack([px[..., 0]] * 3 + [px[..., 1]])
    ok, data = cv2.imencode("." + fmt, np.ascontiguousarray(px), params)
    if not ok:
        raise OSError(f"could not encode tile {path.parent.name}/{path.name}")
    path.write_bytes(data.tobytes())


def write_pyramid(path, pixels: np.ndarray, protect=(), **options) -> Path:
    """Write an image in memory ((H, W[, C]) array) as a DZI pyramid at ``path``."""
    a = pixels if pixels.ndim == 3 else pixels[..., None]
    stream_array(DeepZoomSink(path, a.shape[0], a.shape[1], a.shape[2], a.dtype, protect, **options), a)
    return Path(path)

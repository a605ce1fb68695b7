"""Where a rendered panorama goes: into memory, or into a file written as it is rendered, so that
a gigapixel panorama never exists whole in memory.

The compositor (:func:`stitcher.compositing.compose_panorama`) renders a row of tiles (a strip)
at a time into buffers a *sink* lends it (``rows``), then hands the strip back (``done``).
:class:`ArraySink` keeps every strip in one array.  The sinks that write as the panorama is
rendered share :class:`StripSink`: ``done`` queues the strip for the sink's writer thread, and an
error on that thread is raised in the rendering thread, as the
:class:`~stitcher.errors.OutputError` of the output, by the next ``rows``, ``done`` or ``close``.
:class:`TiffSink` encodes each strip as compressed TIFF tiles (tifffile), BigTIFF past 4 GB, into
a temporary file renamed into place when the last strip is written; the Deep Zoom pyramid is
:class:`stitcher.io.sinks.pyramid.DeepZoomSink`.  Formats that hold the whole image to encode it (JPEG,
PNG, WebP) are written from memory, and have size limits of their own (:func:`check_size`),
checked before any work.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path

import numpy as np

from ...errors import InputError
from ..write.files import publish, temporary_beside, write_error
from .tiling import halve

__all__ = ["StripSink", "ArraySink", "TiffSink", "check_size", "streams", "is_ome", "ome_pixel_size", "stream_array", "FORMAT_LIMITS", "TIFF_TILE"]



#: The largest side each format can hold, in pixels (JPEG: 16-bit sizes; WebP: 14 bits).
FORMAT_LIMITS = {".jpg": 65535, ".jpeg": 65535, ".webp": 16383, ".png": 2**31 - 1, ".bmp": 2**31 - 1,
                 ".tif": 2**32 - 1, ".tiff": 2**32 - 1}
_NAMES = {".jpg": "JPEG", ".jpeg": "JPEG", ".webp": "WebP", ".png": "PNG", ".bmp": "BMP", ".tif": "TIFF",
          ".tiff": "TIFF"}
#: Side of the TIFF tiles written (a multiple of 16, as TIFF requires).
TIFF_TILE = 256
#: Bytes of tiles tifffile compresses in one pass (the strips they come from stay in memory).
BUFFER_BYTES = 32 * 2**20
#: Past this many bytes a TIFF is written as BigTIFF (classic TIFF offsets are 32-bit).
BIGTIFF_BYTES = 2**32 - 2**25
#: An OME-TIFF's first reduced level larger than this (bytes) is kept in a file, not in memory.
HALF_IN_MEMORY = 64 * 2**20
#: An OME-TIFF's reduced levels halve until the longer side is at most this.
OME_SMALLEST = 1024


def is_ome(path: str | os.PathLike) -> bool:
    """Whether ``path`` names an OME-TIFF (``NAME.ome.tif`` or ``.ome.tiff``)."""
    name = Path(path).name.lower()
    return name.endswith(".ome.tif") or name.endswith(".ome.tiff")


def _halve_in_bands(level: np.ndarray, rows: int = 2048) -> np.ndarray:
    """:func:`~.tiling.halve` of ``level`` a band of (an even number of) rows at a time, so a
    large level kept in a file is not copied into memory whole (a 771 MP mosaic's first reduced
    level, halved at once: about 2 GB of temporaries)."""
    out = np.empty((-(-level.shape[0] // 2), -(-level.shape[1] // 2)) + level.shape[2:], level.dtype)
    for r in range(0, level.shape[0], rows):
        band = halve(np.asarray(level[r:r + rows]))
        out[r // 2:r // 2 + len(band)] = band
    return out


def ome_pixel_size(pixel_size: float | None) -> dict:
    """OME-XML's physical pixel size fields for ``pixel_size`` micrometres (none when unknown)."""
    if not pixel_size:
        return {}
    return {"PhysicalSizeX": float(pixel_size), "PhysicalSizeXUnit": "µm",
            "PhysicalSizeY": float(pixel_size), "PhysicalSizeYUnit": "µm"}


def _ome_levels(height: int, width: int) -> int:
    """Reduced levels of an OME-TIFF pyramid of that size (each half the one before)."""
    n = 0
    while max(height, width) > OME_SMALLEST:
        height, width, n = -(-height // 2), -(-width // 2), n + 1
    return n


def streams(path: str | os.PathLike | None) -> bool:
    """Whether a panorama for ``path`` is written as it is rendered (TIFF, a Deep Zoom pyramid)
    rather than from memory."""
    return path is not None and Path(path).suffix.lower() in (".tif", ".tiff", ".dzi")


def check_size(path: str | os.PathLike, width: int, height: int) -> None:
    """Refuse a panorama that the format of ``path`` cannot hold, naming a format that can."""
    suffix = Path(path).suffix.lower()
    limit = FORMAT_LIMITS.get(suffix)
    if limit is not None and max(width, height) > limit:
        raise InputError(
            f"output {Path(path).name}: the panorama is {width}x{height} pixels, and {_NAMES[suffix]} holds at "
            f"most {limit} pixels on a side; write a TIFF (-o {Path(path).with_suffix('.tif').name}), which has no "
            "such limit, or lower --scale")



class StripSink:
    """Lends strips and queues the finished ones as ``(y0, strip)`` on ``self._queue`` (a
    ``queue.Queue``); subclasses set ``path``, ``width``, ``channels``, ``dtype``, ``_queue`` and
    ``_error`` and run the writer."""

    path: Path
    width: int
    channels: int
    dtype: np.dtype
    _error: BaseException | None = None
    _strip: np.ndarray | None = None

    def rows(self, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Where rows y0:y1 are to be rendered (a new strip, and a coverage mask the sink does not keep)."""
        self._check()
        self._strip = np.zeros((y1 - y0, self.width, self.channels), self.dtype)
        return self._strip, np.zeros((y1 - y0, self.width), bool)

    def done(self, y0: int, y1: int) -> None:
        """Rows y0:y1 are rendered: queue them for the writer."""
        self._check()
        self._queue.put((y0, self._strip))
        self._strip = None

    def _check(self) -> None:
        if self._error is not None:
            raise write_error(self.path, self._error) from self._error


class ArraySink:
    """Collects the rendered strips into one array (the panorama in memory)."""

    row_multiple = 1

    def __init__(self, height: int, width: int, channels: int, dtype) -> None:
        self.image = np.zeros((height, width, channels), dtype)
        self.mask = np.zeros((height, width), bool)

    def rows(self, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Where rows y0:y1 are to be rendered."""
        return self.image[y0:y1], self.mask[y0:y1]

    def done(self, y0: int, y1: int) -> None:
        pass

    def close(self, ok: bool) -> None:
        pass


class TiffSink(StripSink):
    """Writes the rendered strips to a tiled, compressed TIFF as they finish.

    Strips start on a multiple of :data:`TIFF_TILE` rows (``row_multiple``); one waits while the
    writer encodes another, so memory is about three strips whatever the panorama's height.  The file is
    written under a temporary name in the output's folder and renamed into place by
    ``close(True)``; ``close(False)`` (an error) removes it.

    Parameters
    ----------
    path : path
        The ``.tif`` / ``.tiff`` to write.
    height, width, channels, dtype
        The panorama's size and pixel type (channels 1, 3, or 4 with alpha).
    protect : paths
        Inputs that must not be written over.
    bigtiff_bytes : int
        Past this many bytes of pixels the file is a BigTIFF (a classic TIFF ends at 4 GB).
    xmp : bytes, optional
        An XMP packet (a photo sphere's GPano) for the file's XMP tag (700).
    pixel_size : float, optional
        Micrometres per pixel, for an OME-TIFF's OME-XML.

    A ``NAME.ome.tif`` is a pyramidal OME-TIFF, as napari, QuPath and OMERO open it: the full
    resolution tiled as above with OME-XML (axes, channels), and reduced levels, each half the
    one before down to :data:`OME_SMALLEST` pixels, as its SubIFDs.  The first reduced level is
    made strip by strip as the strips pass (a quarter of the pixels, in memory), the others
    from it.
    """

    row_multiple = TIFF_TILE

    def __init__(self, path, height: int, width: int, channels: int, dtype, protect=(),
                 bigtiff_bytes: int = BIGTIFF_BYTES, xmp: bytes | None = None, pixel_size: float | None = None) -> None:
        import tifffile

        self.path = Path(path)
        target = self.path.resolve()
        if any(Path(q).resolve() == target for q in protect):
            raise InputError(f"refusing to write the output over input file {self.path}; choose another output path")
        self.height, self.width, self.channels = height, width, channels
        self.dtype = np.dtype(dtype)
        self.mask = None
        self.image = None
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._tmp = temporary_beside(self.path)
        nbytes = height * width * channels * self.dtype.itemsize
        shape = (height, width) if channels == 1 else (height, width, channels)
        photometric = "rgb" if channels >= 3 else "minisblack"
        extra = {"extrasamples": ("unassalpha",)} if channels in (2, 4) else {}
        if xmp:
            extra["extratags"] = [(700, 1, len(xmp), xmp, True)]  # XMP: BYTE, as TIFF readers expect it

        self._ome = is_ome(self.path)
        physical = ome_pixel_size(pixel_size)
        levels = _ome_levels(height, width) if self._ome else 0
        self._half = None  # an OME-TIFF's first reduced level, filled as the strips pass
        self._half_file = None
        if levels:
            half = (-(-height // 2), -(-width // 2)) + shape[2:]
            if np.prod(half) * self.dtype.itemsize > HALF_IN_MEMORY:
                # a large mosaic's (a 771 MP grid: 385 MB) on disk beside the output, paged by the
                # system, not held in memory beside the strips
                self._half_file = temporary_beside(self.path)
                self._half = np.lib.format.open_memmap(self._half_file, mode="w+", dtype=self.dtype, shape=half)
            else:
                self._half = np.zeros(half, self.dtype)

        def write() -> None:
            try:
                # tifffile compresses tiles in passes of ``buffersize`` bytes (by default 512 MB,
                # which would keep every strip of a 300 MP panorama alive): small passes, two threads
                options = dict(tile=(TIFF_TILE, TIFF_TILE), compression="zlib", compressionargs={"level": 1},
                               photometric=photometric, maxworkers=2, buffersize=BUFFER_BYTES)
                if not self._ome:
                    tifffile.imwrite(self._tmp, data=self._tiles(), shape=shape, dtype=self.dtype,
                                     bigtiff=nbytes > bigtiff_bytes, **options, **extra)
                    return
                axes = "YX" if channels == 1 else "YXS"
                names = ["gray"] if channels == 1 else (["red", "green", "blue", "alpha"][:channels])
                with tifffile.TiffWriter(self._tmp, bigtiff=nbytes > bigtiff_bytes, ome=True) as tw:
                    tw.write(data=self._tiles(), shape=shape, dtype=self.dtype, subifds=levels,
                             metadata={"axes": axes, "Channel": {"Name": names}} | physical, **options, **extra)
                    level = self._half
                    for n in range(levels):
                        if n:
                            level = _halve_in_bands(level)
                        tw.write(level, subfiletype=1, **options)
            except BaseException as exc:  # reported by done()/close() in the rendering thread
                self._error = exc
                while True:  # unblock the renderer: drain until it stops sending
                    try:
                        if self._queue.get(timeout=0.1) is None:
                            break
                    except queue.Empty:
                        if self._closing:
                            break

        self._closing = False
        self._thread = threading.Thread(target=write, name="tiff-writer", daemon=True)
        self._thread.start()

    def _tiles(self):
        """The tiles, row-major, from the strips as they arrive (each ``TIFF_TILE`` rows high, the
        last padded)."""
        T = TIFF_TILE
        while True:
            item = self._queue.get()
            if item is None:
                return
            y0, strip = item
            if self._half is not None:  # the first reduced level (strips start on even rows)
                half = halve(strip) if self.channels > 1 else halve(strip)[..., 0]
                self._half[y0 // 2:y0 // 2 + len(half)] = half[:len(self._half) - y0 // 2]
            for r in range(0, strip.shape[0], T):
                band = strip[r:r + T]
                for c in range(0, self.width, T):
                    tile = band[:, c:c + T]
                    if tile.shape[0] < T or tile.shape[1] < T:
                        full = np.zeros((T, T) + tile.shape[2:], tile.dtype)
                        full[:tile.shape[0], :tile.shape[1]] = tile
                        tile = full
                    yield tile if self.channels > 1 else tile[..., 0]

    def close(self, ok: bool) -> None:
        """Finish the file (``ok``) or abandon it (an error happened), and wait for the writer."""
        self._closing = True
        self._queue.put(None)
        self._thread.join()
        try:
            if ok:
                self._check()
                try:
                    publish(self._tmp, self.path)
                except OSError as exc:
                    raise write_error(self.path, exc) from None
        finally:
            Path(self._tmp).unlink(missing_ok=True)
            if self._half_file is not None:
                self._half = None
                Path(self._half_file).unlink(missing_ok=True)


#: Rows of an array in memory fed to a sink at a time (:func:`stream_array`; a multiple of
#: :data:`TIFF_TILE`).
STREAM_ROWS = 1024


def stream_array(sink: StripSink, pixels: np.ndarray) -> None:
    """Feed an image in memory ((H, W[, C]) array; the sink made for (H, W, C)) through ``sink``
    strip by strip, as the compositor would, and close it (abandoning the file on an error)."""
    a = pixels if pixels.ndim == 3 else pixels[..., None]
    ok = False
    try:
        for y0 in range(0, a.shape[0], STREAM_ROWS):
            y1 = min(a.shape[0], y0 + STREAM_ROWS)
            rows, _ = sink.rows(y0, y1)
            rows[...] = a[y0:y1]
            sink.done(y0, y1)
        ok = True
    finally:
        sink.close(ok)

"""The memory a panorama's compositing may take: the tile side and the sink (the array in
memory, or a TIFF written tile by tile) for a canvas within the memory limit, or an error that
says what to change."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..config import StitchConfig
from ..errors import MemoryLimitError
from .render import output_format

__all__ = ["budget"]

#: A streamed panorama's strips (a row of tiles) are kept below this when tiles of 256 rows or
#: more allow it: up to four are alive at once (rendered, queued, being encoded).  Smaller tiles
#: cost time (the margin is a larger part of them): 300 MP of boat, 1024-px tiles 18.9 s and
#: 1.05 GB peak, 512-px tiles 21.2 s and 0.67 GB.
_STRIP_BYTES = 64 * 2**20


#: Bytes a rendering thread works in per multi-band tile pixel (with its margin): the tile's
#: float pixels, two pyramids and the band sums, about six float planes per channel.
_TILE_BYTES_PER_PIXEL = 6 * 4


def budget(pixels: Mapping[int, np.ndarray], canvas, cfg: StitchConfig, output: Path | None,
            protect: Sequence[Path], projection: str = ""):
    """The multi-band tile side and the sink for a panorama of (at most) ``canvas``'s size
    within ``cfg.memory_bytes``, or a MemoryLimitError saying what to change.

    A TIFF or Deep Zoom output is written as it is rendered, four strips of tiles in memory at
    most (a pyramid's levels keep a few rows of tiles each besides, less than a strip): the tiles
    shrink (1024 → 256 pixels) until a strip is at most 64 MB and everything fits.  Any other output is held whole, so it
    must fit beside the images; its format's size limit is checked too.  A streamed ``spherical``
    (``projection``) panorama carries its photo sphere: GPano XMP in a TIFF, a 360° viewer page
    beside a pyramid.
    """
    from ..io.sinks.strips import ArraySink, TiffSink, check_size, streams

    limit = cfg.memory_bytes
    channels, dtype, _ = output_format(list(pixels.values()))
    channels += 1 if cfg.alpha else 0
    item = np.dtype(dtype).itemsize
    sources = sum(p.nbytes for p in pixels.values() if not isinstance(p, np.memmap))  # mapped ones can be paged out
    threads = cfg.workers

    def working(tile: int) -> int:
        margin = 4 * 2**5
        return threads * (tile + 2 * margin) ** 2 * channels * _TILE_BYTES_PER_PIXEL

    def gb(n: float) -> str:
        return f"{n / 1e9:.2g} GB" if n < 1e9 else f"{n / 1e9:.1f} GB"

    if output is not None and streams(output):
        for tile in (1024, 512, 256):
            strip = tile * canvas.width * channels * item
            need = sources + 4 * strip + working(tile)
            if need <= limit and (strip <= _STRIP_BYTES or tile == 256):
                break
        else:
            raise MemoryLimitError(
                f"composing the {canvas.width}x{canvas.height} panorama tile by tile needs about {gb(need)} "
                f"(the images {gb(sources)}, strips of 256 rows), more than --memory-limit "
                f"{limit / 1e9:g} GB; raise --memory-limit, or lower --scale")

        def sphere(width, height, origin):
            from ..io.read.xmp import canvas_sphere

            return canvas_sphere(projection, canvas, origin, (width, height))

        if Path(output).suffix.lower() == ".dzi":
            from ..io.sinks.pyramid import DeepZoomSink

            def pyramid(height, width, c, dt, origin=(0, 0)):
                return DeepZoomSink(output, height, width, c, dt, protect, tile_size=cfg.tile_size,
                                    tile_format=cfg.tile_format, sphere=sphere(width, height, origin))

            return tile, pyramid

        def tiff(height, width, c, dt, origin=(0, 0)):
            from ..io.read.xmp import gpano_xmp

            check_size(output, width, height)
            s = sphere(width, height, origin)
            return TiffSink(output, height, width, c, dt, protect, xmp=None if s is None else gpano_xmp(s),
                            pixel_size=None if cfg.pixel_size is None else cfg.pixel_size / cfg.scale)

        return tile, tiff

    def in_memory(height, width, c, dt, origin=(0, 0)):
        if output is not None:
            check_size(output, width, height)
        need = sources + height * width * (c * np.dtype(dt).itemsize + 1) + working(1024)
        if need > limit:
            where = f"-o {Path(output).with_suffix('.tif').name}" if output is not None else "output= a .tif path"
            raise MemoryLimitError(
                f"the {width}x{height} panorama would need about {gb(need)} in memory (the image "
                f"{gb(height * width * c * np.dtype(dt).itemsize)}, the source images {gb(sources)}), "
                f"more than --memory-limit {limit / 1e9:g} GB; write a TIFF ({where}), which is composed tile by tile "
                "in bounded memory, or lower --scale, or raise --memory-limit")
        return ArraySink(height, width, c, dt)

    return 1024, in_memory

"""Writing a whole panorama held in memory by its file's suffix: a flat image format
(:func:`stitcher.io.write.files.write_flat`) or a Deep Zoom pyramid (:mod:`stitcher.io.sinks.pyramid`, fed as
the compositor would stream it)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..write.files import writable, write_flat
from .strips import TiffSink, is_ome, ome_pixel_size, stream_array

__all__ = ["write_image", "write_stack"]


def write_stack(path: str | os.PathLike, stack: np.ndarray, names: tuple[str, ...], *,
                pixel_size: float | None = None, protect: tuple[Path, ...] = ()) -> Path:
    """Write a multi-channel mosaic ((H, W, C), channel ``names``) to a TIFF atomically, one page
    per channel (axes CYX, as Fiji and OMERO take channels); a ``NAME.ome.tif`` as a pyramidal
    OME-TIFF with the channels' names and ``pixel_size`` (µm) in its OME-XML, reduced levels as
    SubIFDs down to :data:`~.strips.OME_SMALLEST` pixels."""
    import tifffile

    from ..write.files import publish, temporary_beside, write_error
    from .strips import TIFF_TILE, _halve_in_bands, _ome_levels

    out = writable(path, protect)
    planes = np.ascontiguousarray(np.moveaxis(stack, -1, 0))
    options = dict(tile=(TIFF_TILE, TIFF_TILE), compression="zlib", compressionargs={"level": 1},
                   photometric="minisblack")
    big = planes.nbytes > 2**32 - 2**25
    tmp = temporary_beside(out)
    try:
        if is_ome(out):
            levels = _ome_levels(*planes.shape[1:])
            with tifffile.TiffWriter(tmp, bigtiff=big, ome=True) as tw:
                tw.write(planes, subifds=levels, metadata={"axes": "CYX", "Channel": {"Name": list(names)}}
                         | ome_pixel_size(pixel_size), **options)
                level = stack
                for _ in range(levels):
                    level = _halve_in_bands(level)  # a band of rows at a time, as TiffSink halves
                    tw.write(np.ascontiguousarray(np.moveaxis(level, -1, 0)), subfiletype=1, **options)
        else:
            tifffile.imwrite(tmp, planes, bigtiff=big, metadata={"axes": "CYX"}, **options)
        publish(tmp, out)
    except OSError as exc:
        raise write_error(out, exc) from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    return out


def write_image(path: str | os.PathLike, pixels: np.ndarray, *, protect: tuple[Path, ...] = (),
                xmp: bytes | None = None, pixel_size: float | None = None) -> Path:
    """Write ``pixels`` to ``path`` atomically, in the format its suffix names (a ``.dzi`` as a
    Deep Zoom pyramid beside its tiles); see :func:`~stitcher.io.write.files.write_flat` for the flat
    formats' rules.  ``protect`` lists input files, which are never written over; ``pixel_size``
    (µm) goes into an OME-TIFF's OME-XML."""
    out = writable(path, protect)
    if out.suffix.lower() == ".dzi":
        from .pyramid import write_pyramid

        return write_pyramid(out, pixels, protect)
    if is_ome(out):  # a pyramidal OME-TIFF: through the sink that writes it as it is rendered
        a = pixels if pixels.ndim == 3 else pixels[..., None]
        stream_array(TiffSink(out, a.shape[0], a.shape[1], a.shape[2], a.dtype, protect, xmp=xmp,
                              pixel_size=pixel_size), a)
        return out
    return write_flat(out, pixels, protect=protect, xmp=xmp)

"""Writing a whole panorama held in memory by its file's suffix: a flat image format
(:func:`stitcher.io.write.files.write_flat`) or a Deep Zoom pyramid (:mod:`stitcher.io.sinks.pyramid`, fed as
the compositor would stream it)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..write.files import writable, write_flat
from .strips import TiffSink, is_ome, stream_array

__all__ = ["write_image"]


def write_image(path: str | os.PathLike, pixels: np.ndarray, *, protect: tuple[Path, ...] = (),
                xmp: bytes | None = None) -> Path:
    """Write ``pixels`` to ``path`` atomically, in the format its suffix names (a ``.dzi`` as a
    Deep Zoom pyramid beside its tiles); see :func:`~stitcher.io.write.files.write_flat` for the flat
    formats' rules.  ``protect`` lists input files, which are never written over."""
    out = writable(path, protect)
    if out.suffix.lower() == ".dzi":
        from .pyramid import write_pyramid

        return write_pyramid(out, pixels, protect)
    if is_ome(out):  # a pyramidal OME-TIFF: through the sink that writes it as it is rendered
        a = pixels if pixels.ndim == 3 else pixels[..., None]
        stream_array(TiffSink(out, a.shape[0], a.shape[1], a.shape[2], a.dtype, protect, xmp=xmp), a)
        return out
    return write_flat(out, pixels, protect=protect, xmp=xmp)

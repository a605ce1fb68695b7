"""The choices that the settings (:mod:`stitcher.config`) and the files layer (:mod:`stitcher.io`)
both name: how input files are decoded, and how a Deep Zoom output is tiled.  It imports nothing
of either, so that neither imports the other for them."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RAW_MODES", "TILE_FORMATS", "TILE_SIZES", "ReadOptions"]

#: Camera raws: 16-bit sRGB-encoded or linear.
RAW_MODES = ("srgb", "linear")
#: Tile formats and sizes of a Deep Zoom (``.dzi``) output (tiles of 254 or 510 pixels, 1 of overlap).
TILE_FORMATS = ("jpg", "png")
TILE_SIZES = (254, 510)


@dataclass(frozen=True)
class ReadOptions:
    """How files are decoded.

    Attributes
    ----------
    raw : {"srgb", "linear"}
        Camera raws: 16-bit sRGB-encoded or linear (see :data:`RAW_MODES`).
    """

    raw: str = "srgb"

"""The decoded images of a stitch, within a byte budget: beyond it, memory-mapped from a
temporary file."""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from .image import Image

__all__ = ["SourceCache"]


class SourceCache:
    """Keeps decoded images within a byte budget: past it, an image's pixels move to a
    memory-mapped file in a temporary folder, which the system pages in as tiles need them and
    can drop again, instead of holding them in memory.  Arrays a caller passed in stay as they are
    (they are the caller's memory already).  Use as a context manager: the folder goes at exit.
    """

    def __init__(self, budget: int) -> None:
        import threading

        self.budget = int(budget)
        self.used = 0
        self.spilled = 0
        self._lock = threading.Lock()
        self._dir: tempfile.TemporaryDirectory | None = None

    def __enter__(self) -> "SourceCache":
        return self

    def __exit__(self, *exc) -> None:
        if self._dir is not None:
            self._dir.cleanup()  # mappings still in use stay valid until they are dropped
            self._dir = None

    def keep(self, img: Image) -> Image:
        """``img``, its pixels memory-mapped when they would take the budget past its limit."""
        if img.path is None:
            return img
        n = img.pixels.nbytes
        with self._lock:
            if self.used + n <= self.budget:
                self.used += n
                return img
            if self._dir is None:
                self._dir = tempfile.TemporaryDirectory(prefix="stitcher-cache-")
            self.spilled += 1
            path = Path(self._dir.name) / f"{img.index}.npy"
        mm = np.lib.format.open_memmap(path, mode="w+", dtype=img.pixels.dtype, shape=img.pixels.shape)
        mm[...] = img.pixels
        mm.flush()
        del mm
        pixels = np.load(path, mmap_mode="r")
        return replace(img, pixels=pixels)

"""The file suffixes that name an input's kind where no reader need be imported to tell it."""

from __future__ import annotations

__all__ = ["VIDEO_SUFFIXES"]

#: Videos, which stand for their keyframes (:mod:`stitcher.io.read.video`).
VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".webm", ".avi", ".m4v")

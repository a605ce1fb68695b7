"""Reading and writing files: one reader interface for every input format (photos, HEIC/HEIF/AVIF,
camera raws, videos' keyframes), each returning the same :class:`Image` record with its metadata;
atomic writes of outputs; the cache that keeps decoded images within a memory budget.

Every failure is an :class:`~stitcher.errors.InputError` (or
:class:`~stitcher.errors.OutputError`) naming the file.  Inputs are never modified; outputs are
written to a temporary file in the destination folder and renamed into place.
"""

from __future__ import annotations

from .cache import SourceCache
from .exif import exif_camera
from .files import (
    OUTPUT_SUFFIXES,
    TEMP_MARK,
    check_output,
    checked_output,
    list_images,
    publish,
    temporary_beside,
    write_error,
    write_image,
    write_json,
    write_text,
)
from .image import Image, check_pixels
from .readers import IMAGE_SUFFIXES, INPUT_SUFFIXES, RAW_MODES, READERS, ReadOptions, as_image, read_image

__all__ = ["Image", "IMAGE_SUFFIXES", "INPUT_SUFFIXES", "OUTPUT_SUFFIXES", "READERS", "RAW_MODES", "ReadOptions",
           "read_image", "as_image", "check_pixels", "list_images", "write_image", "write_json", "write_text",
           "write_error", "temporary_beside", "publish", "exif_camera", "TEMP_MARK", "SourceCache", "check_output",
           "checked_output"]

"""Reading and writing files, in four layers, each importing only those above it in this list:

* :mod:`.read` — formats that read: one reader interface for every input (photos, HEIC/HEIF/AVIF,
  camera raws, videos' keyframes), each returning the same :class:`Image` record with its
  metadata (EXIF, XMP); the cache that keeps decoded images within a memory budget;
* :mod:`.write` — writing primitives: atomic files, each format's 8-bit rules, output checks;
* :mod:`.sinks` — where a panorama goes strip by strip: TIFF, Deep Zoom pyramids, cube faces,
  viewer pages; and a whole panorama written by its suffix;
* :mod:`.projects` — other programs' project files (Hugin's ``.pto``).

Every failure is an :class:`~stitcher.errors.InputError` (or
:class:`~stitcher.errors.OutputError`) naming the file.  Inputs are never modified; outputs are
written to a temporary file in the destination folder and renamed into place.
"""

from __future__ import annotations

from .read.cache import SourceCache
from .read.exif import exif_camera
from .read.image import Image, check_pixels
from .read.readers import (IMAGE_SUFFIXES, INPUT_SUFFIXES, RAW_MODES, READERS, ReadOptions, as_image, list_images,
                           read_image)
from .sinks.output import write_image
from .write.files import (
    OUTPUT_SUFFIXES,
    TEMP_MARK,
    check_output,
    checked_output,
    publish,
    temporary_beside,
    write_error,
    write_json,
    write_text,
)

__all__ = ["Image", "IMAGE_SUFFIXES", "INPUT_SUFFIXES", "OUTPUT_SUFFIXES", "READERS", "RAW_MODES", "ReadOptions",
           "read_image", "as_image", "check_pixels", "list_images", "write_image", "write_json", "write_text",
           "write_error", "temporary_beside", "publish", "exif_camera", "TEMP_MARK", "SourceCache", "check_output",
           "checked_output"]

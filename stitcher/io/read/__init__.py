"""Formats that read: photos (JPEG, PNG, TIFF, WebP, BMP, AVIF), HEIC/HEIF, camera raws, videos'
keyframes, EXIF and XMP metadata; the :class:`~stitcher.io.read.image.Image` record every reader
returns, and the cache of decoded images.  The lowest layer of :mod:`stitcher.io`: it imports no
other part of it."""

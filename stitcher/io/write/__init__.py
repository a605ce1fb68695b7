"""Writing primitives: atomic files (a temporary name beside the output, renamed into place),
the 8-bit rules of each format, the checks an output path passes before anything is written.
Imports only :mod:`stitcher.io.read` (XMP packets to embed)."""

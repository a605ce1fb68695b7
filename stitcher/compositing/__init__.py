"""Compositing, the second half: an :class:`~stitcher.types.Alignment` and the images become a
panorama — canvas and remap tables, a low-resolution overview, exposure, seams, crop, blending,
rendered tile by tile into memory or a file."""

"""Registration, the first half of a stitch: features → candidate pairs and putative matches →
verified pair geometry → the match graph and the rotation consensus → one global alignment per
panorama (cameras or homographies).  Its output is an :class:`~stitcher.types.Alignment`."""

"""Synthetic data with ground truth for stitcher's tests and benchmarks.

* :mod:`datasets_synth.correspondences` — point correspondences under a known homography with
  noise and (uniform or structured) outliers.
"""

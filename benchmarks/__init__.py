"""stitcher's benchmarks: ``python -m benchmarks --help``."""

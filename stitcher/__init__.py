"""stitcher: panorama mosaicing and stitching.

The homography and RANSAC core (:mod:`stitcher.homography`, :mod:`stitcher.ransac`) is written
here in vectorised NumPy; OpenCV supplies features and pixel remapping.
"""

from .errors import StitchError
from .ransac import HomographyFit, find_homography

__version__ = "0.1.0"

__all__ = ["find_homography", "HomographyFit", "StitchError", "__version__"]

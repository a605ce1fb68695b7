"""stitcher: panorama mosaicing and stitching.

``stitch(images, config)`` builds a mosaic and returns it with the geometry it found; the
homography and RANSAC core (:mod:`stitcher.homography`, :mod:`stitcher.ransac`) is written here
in vectorised NumPy; OpenCV supplies features and pixel remapping.
"""

from .config import StitchConfig
from .errors import CanvasTooLargeError, InputError, RegistrationError, StitchError
from .pipeline import report, stitch
from .ransac import HomographyFit, find_homography
from .types import Alignment, Exclusion, Panorama, PairGeometry, Reason

__version__ = "0.2.0"

__all__ = [
    "stitch",
    "report",
    "StitchConfig",
    "Panorama",
    "Alignment",
    "PairGeometry",
    "Reason",
    "Exclusion",
    "find_homography",
    "HomographyFit",
    "StitchError",
    "InputError",
    "RegistrationError",
    "CanvasTooLargeError",
    "__version__",
]

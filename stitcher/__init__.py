"""stitcher: panorama mosaicing and stitching.

``stitch(images, config)`` builds a panorama — a rotating camera's cylindrical, spherical or flat
mosaic, or a flat mosaic of a document — and returns it with the geometry it found; ``compose``
renders any panorama again from that geometry.  The homography, RANSAC and bundle adjustment
core (:mod:`stitcher.geometry.homography`, :mod:`stitcher.geometry.ransac`,
:mod:`stitcher.registration.bundle`) is written here in vectorised NumPy; OpenCV supplies features
and pixel remapping.
"""

from ._version import __version__
from .batch import BatchSummary, stitch_batch
from .config import StitchConfig
from .errors import CanvasTooLargeError, InputError, MemoryLimitError, RegistrationError, StitchError
from .geometry.cameras import Camera
from .geometry.homography import HomographyFit, find_homography
from .pipeline import compose, stitch
from .report import from_report, report
from .types import Alignment, Exclusion, PairGeometry, Panorama, Reason

__all__ = [
    "stitch",
    "compose",
    "stitch_batch",
    "BatchSummary",
    "report",
    "from_report",
    "Camera",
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
    "MemoryLimitError",
    "__version__",
]

"""stitcher: panorama mosaicing and stitching.

``stitch(images, config)`` builds a panorama — a rotating camera's cylindrical, spherical or flat
mosaic, or a flat mosaic of a document — and returns it with the geometry it found; ``compose``
renders any panorama again from that geometry.  The homography, RANSAC and bundle adjustment
core (:mod:`stitcher.geometry.homography`, :mod:`stitcher.geometry.ransac`,
:mod:`stitcher.registration.bundle`) is written here in vectorised NumPy; OpenCV supplies features
and pixel remapping.
"""

from typing import TYPE_CHECKING

from ._version import __version__

# `report` is both a module and its function: imported here, so that importing the module later
# (the import system then sets the package's attribute of that name) cannot hide the function.
from .report import from_report, report

# Every other public name is imported on first use (PEP 562), so `stitcher stitch` loads the
# stitching path only, not the batch job.
_PUBLIC = {
    "stitch": "run.pipeline", "compose": "run.pipeline",
    "stitch_batch": "batch", "BatchSummary": "batch",
    "Camera": "geometry.cameras",
    "Warped": "geometry.deformation", "Mesh": "geometry.deformation",
    "find_homography": "geometry.homography", "HomographyFit": "geometry.homography",
    "StitchConfig": "config",
    "Panorama": "types", "Alignment": "types", "PairGeometry": "types", "Reason": "types", "Exclusion": "types",
    "StitchError": "errors", "InputError": "errors", "RegistrationError": "errors",
    "CanvasTooLargeError": "errors", "MemoryLimitError": "errors", "ClusterError": "errors",
}

if TYPE_CHECKING:
    from .batch import BatchSummary, stitch_batch
    from .config import StitchConfig
    from .errors import (
        CanvasTooLargeError,
        ClusterError,
        InputError,
        MemoryLimitError,
        RegistrationError,
        StitchError,
    )
    from .geometry.cameras import Camera
    from .geometry.deformation import Mesh, Warped
    from .geometry.homography import HomographyFit, find_homography
    from .run.pipeline import compose, stitch
    from .types import Alignment, Exclusion, PairGeometry, Panorama, Reason


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'stitcher' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))


__all__ = [
    "stitch",
    "compose",
    "stitch_batch",
    "BatchSummary",
    "report",
    "from_report",
    "Camera",
    "Warped",
    "Mesh",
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
    "ClusterError",
    "__version__",
]

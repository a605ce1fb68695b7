"""All settings of :func:`stitcher.stitch`, in one validated place."""

from __future__ import annotations

from dataclasses import dataclass, fields

from .errors import InputError
from .features import DETECTORS

__all__ = ["StitchConfig", "OVERLAP_SUPPORT"]

#: Default overlap-support threshold per detector (see ``StitchConfig.min_overlap_support``),
#: between the chance pairs' highest and the correct pairs' lowest share measured for each.
OVERLAP_SUPPORT = {"sift": 0.2, "akaze": 0.15, "orb": 0.1}


@dataclass(frozen=True)
class StitchConfig:
    """Settings of the stitching pipeline, with defaults that suit hand-held photo sets.

    Attributes
    ----------
    detector : {"sift", "orb", "akaze"}
        Feature detector.
    work_megapix : float
        Resolution at which features are detected (≤ 0: full resolution); 0.6 MP, as OpenCV's
        stitcher registers, is as accurate as 1 MP on the test sets and a third faster.
    max_features : int
        Cap on features per image, strongest first (0: the detector's own default); 2000 keeps
        exhaustive matching of a pair well under a tenth of a second.
    ratio : float
        Lowe ratio threshold for putative matches.
    sigma : float
        Expected keypoint noise in pixels of the work resolution; the RANSAC threshold is
        √5.99·sigma / work scale in full-resolution pixels.
    min_inliers : int
        A pair needs at least this many verified inliers (besides Brown & Lowe's
        ``inliers > 8 + 0.3 · matches``).
    min_overlap_support : float or None
        A pair's inliers must be at least this fraction of the features in the area of overlap
        its homography implies (0 turns the test off).  ``None``: the detector's default,
        :data:`OVERLAP_SUPPORT` (detectors differ in how many of their features repeat).  On the
        real test sets correct pairs keep at least 31 % (SIFT), 21 % (AKAZE) and 12 % (ORB); on
        a synthetic strip with repeated crops, chance pairs keep at most 16 %, 12 % and 9 %.
    candidate_pairs : int
        For sets larger than ``2 × candidate_pairs + 1`` images, each image is matched only with
        this many partners chosen by cheap shared-feature votes.
    guided_rounds : int
        Maximum rounds of guided matching per pair.
    max_canvas_megapix : float
        Refuse to render a panorama larger than this (megapixels).
    scale : float
        Panorama pixels per pixel of the reference image (1: its scale).  In a set of mixed
        resolutions, e.g. 2 keeps the detail of images with twice the reference's resolution;
        below 1 gives a quick preview (bilinear sampling, no low-pass filter).
    max_stretch : float
        Leave out (and name) images that the flat panorama would magnify more than this in area;
        30 is about 72° away from the reference view for a rotating camera.
    alpha : bool
        Transparent uncovered area (PNG/TIFF output).
    seed : int
        Seeds every random choice, so the same input gives the same panorama.
    threads : int
        Threads for feature detection and pair matching (0: one per core).  Results do not
        depend on it.
    """

    detector: str = "sift"
    work_megapix: float = 0.6
    max_features: int = 2000
    ratio: float = 0.8
    sigma: float = 1.0
    min_inliers: int = 15
    min_overlap_support: float | None = None
    candidate_pairs: int = 6
    guided_rounds: int = 4
    max_canvas_megapix: float = 200.0
    scale: float = 1.0
    max_stretch: float = 30.0
    alpha: bool = False
    seed: int = 0
    threads: int = 0

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise InputError(f"detector must be one of {sorted(DETECTORS)}, got {self.detector!r}")
        checks = [
            ("work_megapix", self.work_megapix <= 1000, "at most 1000 (≤ 0: full resolution)"),
            ("max_features", self.max_features >= 0, "0 (the detector's default) or more"),
            ("ratio", 0 < self.ratio <= 1, "in (0, 1]"),
            ("sigma", self.sigma > 0, "above 0 (pixels)"),
            ("min_inliers", self.min_inliers >= 4, "at least 4 (a homography needs 4 points)"),
            ("min_overlap_support", self.min_overlap_support is None or 0 <= self.min_overlap_support < 1,
             "in [0, 1) (0: off), or None for the detector's default"),
            ("candidate_pairs", self.candidate_pairs >= 1, "at least 1"),
            ("guided_rounds", self.guided_rounds >= 0, "0 or more"),
            ("max_canvas_megapix", self.max_canvas_megapix > 0, "above 0"),
            ("scale", 0.01 <= self.scale <= 16, "from 0.01 to 16"),
            ("threads", self.threads >= 0, "0 (one per core) or more"),
            ("max_stretch", self.max_stretch >= 1, "at least 1"),
        ]
        for name, ok, rule in checks:
            if not ok:
                raise InputError(f"invalid setting {name}={getattr(self, name)!r}: must be {rule}")

    @property
    def overlap_support(self) -> float:
        """The overlap-support threshold in force (``min_overlap_support`` or the detector's)."""
        return OVERLAP_SUPPORT[self.detector] if self.min_overlap_support is None else self.min_overlap_support

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

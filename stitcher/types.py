"""Small frozen dataclasses passed between the pipeline stages.

All coordinates are float64 full-resolution pixels (x, y) with pixel centres at integers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Features", "Matches"]


def reference_to_raster(offset, scale: float = 1.0) -> np.ndarray:
    """(3, 3) map from reference pixels to the pixels of a raster whose pixel (0, 0) is reference
    point ``offset`` (x, y), sampled ``scale`` raster pixels per reference pixel: a translation,
    then the scale."""
    s = float(scale)
    return np.array([[s, 0, -s * offset[0]], [0, s, -s * offset[1]], [0, 0, 1.0]])


@dataclass(frozen=True)
class Features:
    """Keypoints and descriptors of one image.

    Attributes
    ----------
    index : int
        Position of the image in the input list.
    keypoints : (N, 2) float64 ndarray
        (x, y) in full-resolution pixels.
    descriptors : (N, D) ndarray
        float32 (SIFT) or uint8 (binary: ORB, AKAZE).
    work_scale : float
        Scale at which the features were detected (work pixels = full pixels × work_scale).
    binary : bool
        True when descriptors are compared by Hamming distance.
    sizes : (N,) float64 ndarray or None
        Keypoint diameters in full-resolution pixels (the detector's scale; a keypoint's
        location error grows with it).  None when unknown.
    """

    index: int
    keypoints: np.ndarray
    descriptors: np.ndarray
    work_scale: float = 1.0
    binary: bool = False
    sizes: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.keypoints)


@dataclass(frozen=True)
class Matches:
    """Putative correspondences between image ``i`` and image ``j``.

    Attributes
    ----------
    i, j : int
        Image indices.
    pairs : (M, 2) int64 ndarray
        Rows ``(keypoint index in i, keypoint index in j)``.
    scores : (M,) float64 ndarray
        Lowe ratio (best / second-best distance), lower is better; feeds PROSAC ordering.
    """

    i: int
    j: int
    pairs: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.pairs)

    def points(self, fi: Features, fj: Features) -> tuple[np.ndarray, np.ndarray]:
        """Matched (x, y) coordinates ``(src in i, dst in j)``, each (M, 2)."""
        return fi.keypoints[self.pairs[:, 0]], fj.keypoints[self.pairs[:, 1]]


@dataclass(frozen=True)
class PairGeometry:
    """Verified (or rejected) geometry of an image pair.

    Attributes
    ----------
    i, j : int
        Image indices, ``i < j``.
    H : (3, 3) float64 ndarray or None
        Maps full-resolution pixels (x, y) of image ``i`` to image ``j``.
    pairs : (K, 2) int64 ndarray
        Inlier keypoint index pairs ``(index in i, index in j)`` under ``H``.
    matches : int
        Number of putative matches.
    rounds : tuple of int
        Inlier count after RANSAC on the putative matches, then after each guided round.
    verified : bool
        Passed the Brown & Lowe test and the geometric sanity checks.
    reason : str
        Why it was rejected (empty when verified).
    """

    i: int
    j: int
    H: np.ndarray | None
    pairs: np.ndarray
    matches: int
    rounds: tuple[int, ...]
    verified: bool
    reason: str = ""

    @property
    def inliers(self) -> int:
        return len(self.pairs)


@dataclass(frozen=True)
class Alignment:
    """Global alignment of one connected set of images (one panorama).

    Attributes
    ----------
    reference : int
        Image whose pixel frame is the panorama's plane.
    members : tuple of int
        Images of this panorama, sorted.
    homographies : dict int → (3, 3) ndarray
        Maps full-resolution pixels of each member to pixels of the reference image.
    projection : str
        ``"plane"`` (the reference image plane).
    rms : float
        RMS distance between matched inliers after joint refinement, in the images' own pixels
        (distances on the reference plane divided by the local scale of the maps).
    """

    reference: int
    members: tuple[int, ...]
    homographies: dict
    projection: str = "plane"
    rms: float = float("nan")


@dataclass(frozen=True)
class Panorama:
    """Result of :func:`stitcher.stitch`.

    Attributes
    ----------
    image : (H, W[, C]) ndarray
        The mosaic, in the input bit depth; RGBA when ``alpha`` was asked for.
    mask : (H, W) bool ndarray
        Pixels covered by at least one image.
    alignment : Alignment
        Geometry of the rendered panorama.
    panoramas : tuple of Alignment
        Every connected set found (the rendered one first).
    excluded : dict int → str
        Images left out of the rendered panorama, with the reason.
    pairs : tuple of PairGeometry
        Every pair that was examined.
    names : tuple of str
        Input names (file names, or ``array k``), by index.
    offset : (2,) ndarray
        Reference-pixel coordinates (x, y) of the panorama's pixel (0, 0).
    scale : float
        Panorama pixels per reference-image pixel (``StitchConfig.scale``): panorama pixel
        (c, r) is reference point ``offset + (c, r) / scale``.
    native_scales : dict int → float
        For each rendered image, the ``scale`` at which its pixels would keep their own size at
        its centre (:func:`stitcher.warping.native_scale`): about 2 for an image with twice the
        reference's resolution.
    timings : dict str → float
        Wall seconds per stage: ``read`` (until the last image had been read), ``features``
        (until the last detection ended; in sets of up to 13 images pairs are matched and
        verified meanwhile), ``matching`` (the rest of putative matching and pair
        verification, which overlap), ``alignment``, ``blending``.
    features : tuple of Features
        The keypoints (full-resolution x, y) and descriptors of every image, by index.
    """

    image: np.ndarray
    mask: np.ndarray
    alignment: Alignment
    panoramas: tuple
    excluded: dict
    pairs: tuple
    names: tuple
    offset: np.ndarray
    timings: dict
    features: tuple = ()
    scale: float = 1.0
    native_scales: dict = field(default_factory=dict)

    def homography_to_panorama(self, index: int) -> np.ndarray | None:
        """Map from image ``index`` pixels to pixels of :attr:`image`; None when excluded."""
        H = self.alignment.homographies.get(index)
        if H is None:
            return None
        return reference_to_raster(self.offset, self.scale) @ H

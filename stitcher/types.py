"""Small frozen dataclasses passed between the pipeline stages.

All coordinates are float64 full-resolution pixels (x, y) with pixel centres at integers.  The
result types hold read-only arrays and mappings: a frozen result cannot be edited in place
(copy an array first to change it).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .frozen import FrozenMap, freeze, readonly
from .geometry.deformation import unwarped
from .geometry.projections import PlaneProjection
from .geometry.transforms import Homography, Transform, reference_to_raster, transfer

__all__ = ["Features", "Matches", "PairGeometry", "Alignment", "Panorama", "Reason", "Exclusion"]


# --------------------------------------------------------------------------------------------
# Why an image or a pair was left out
# --------------------------------------------------------------------------------------------
class Reason(str, enum.Enum):
    """Machine-readable codes of the reasons for leaving out an image or rejecting a pair.

    The report writes the value (``"code": "too_wide"``) beside the human message; programs
    decide by the code, never by the wording of the message.
    """

    # images
    COPY = "copy"  #: the same pixels as another input
    TOO_SMALL = "too_small"  #: fewer than 8 pixels across or down: a sliver, a line, a thumbnail
    FEATURELESS = "featureless"  #: (almost) no features: blank, blurred, or masked away
    NO_OVERLAP = "no_overlap"  #: no verified match with any other image
    SEPARATE = "separate_panorama"  #: belongs to another connected set of images
    TOO_WIDE = "too_wide"  #: beyond what the projection can hold (a flat panorama's limit)
    # pairs
    FEW_MATCHES = "few_matches"  #: too few putative matches to fit a model
    NO_CONSENSUS = "no_consensus"  #: RANSAC found no model (degenerate points, no agreement)
    FEW_INLIERS = "few_inliers"  #: Brown & Lowe's test: inliers ≤ 8 + 0.3 · matches, or < min_inliers
    REPEATED_PATTERN = "repeated_pattern"  #: too little overlap support: shares a pattern, not the scene
    IMPLAUSIBLE = "implausible"  #: the map folds, mirrors or distorts the image implausibly
    BREAKS_LOOP = "breaks_loop"  #: contradicts the chain of stronger pairs around a loop
    INCONSISTENT = "inconsistent"  #: contradicts the panorama's jointly refined maps

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Exclusion:
    """An image left out of the rendered panorama: the reason's code and its message."""

    code: Reason
    message: str


# --------------------------------------------------------------------------------------------
# Stage results
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Features:
    """Keypoints and descriptors of one image.

    Attributes
    ----------
    index : int
        Position of the image in the input list.
    keypoints : (N, 2) float64 ndarray
        (x, y) in full-resolution pixels.
    descriptors : (N, D) uint8 ndarray
        SIFT's 128 values (whole numbers 0–255, compared by L2) or binary strings (ORB, AKAZE,
        compared by Hamming distance); :func:`stitcher.registration.matching` compares them as
        float32.
    work_scale : float
        Scale at which the features were detected (work pixels = full pixels × work_scale).
    binary : bool
        True when descriptors are compared by Hamming distance.
    sizes : (N,) float64 ndarray or None
        Keypoint diameters in full-resolution pixels (the detector's scale; a keypoint's
        location error grows with it).  None when unknown.
    thumbnail : (h, w) uint8 ndarray or None
        The image in grey at about :data:`~stitcher.registration.features.THUMBNAIL_PIXELS`
        (area-averaged), for photometric checks of a pair's overlap; None when not made.
    """

    index: int
    keypoints: np.ndarray
    descriptors: np.ndarray
    work_scale: float = 1.0
    binary: bool = False
    sizes: np.ndarray | None = None
    thumbnail: np.ndarray | None = None

    def __post_init__(self) -> None:
        freeze(self, "keypoints", "descriptors", "sizes", "thumbnail")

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

    def __post_init__(self) -> None:
        freeze(self, "pairs", "scores")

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
    code : Reason or None
        The reason's code (None when verified).
    local_pairs : (L, 2) int64 ndarray or None
        Correspondences under a local model (``H`` plus a smooth field of the inliers' residuals,
        grown by guided matching): the parallax a scene with depth adds to ``H``'s inliers; None
        when not sought (``warp="global"``, or a pair rejected before).
    note : str
        How a verified pair passed when it says more than the inliers (verified under parallax,
        or on the evidence of the whole overlap).
    evidence : PairEvidence or None
        What verification measured of a pair that passed Brown & Lowe's test and the plausibility
        checks, and the rule's log-odds (:mod:`stitcher.registration.evidence`); None before.
    """

    i: int
    j: int
    H: np.ndarray | None
    pairs: np.ndarray
    matches: int
    rounds: tuple[int, ...]
    verified: bool
    reason: str = ""
    code: Reason | None = None
    local_pairs: np.ndarray | None = None
    note: str = ""
    evidence: object | None = None

    def __post_init__(self) -> None:
        freeze(self, "H", "pairs", "local_pairs")

    @property
    def inliers(self) -> int:
        return len(self.pairs)


def _as_transform(t) -> Transform:
    return Homography(t) if isinstance(t, np.ndarray) or isinstance(t, list) else t


@dataclass(frozen=True)
class Alignment:
    """Global alignment of one connected set of images (one panorama).

    Attributes
    ----------
    reference : int
        The image whose frame fixes the panorama's (under the homography model: whose pixel
        plane is the world).
    members : tuple of int
        Images of this panorama, sorted.
    transforms : mapping int → Transform
        One per member (:class:`Homography` under the homography model); (3, 3) arrays given
        here are taken as homographies.
    projection : str
        ``"plane"`` (the reference image plane).
    rms : float
        RMS distance between matched inliers after joint refinement, in the images' own pixels.
    model : str
        ``"homography"`` or ``"rotation"`` (transforms are :class:`~stitcher.geometry.cameras.Camera`).
    note : str
        What the alignment says of itself (why this model; a bundle adjustment that did not
        converge; how it was straightened).
    warp : str
        ``"local"`` when the transforms carry local warps
        (:class:`~stitcher.geometry.deformation.Warped`), else ``"global"``.
    warp_note : str
        Why (:mod:`stitcher.registration.warps`).
    heldout : mapping
        The panorama's held-out error, RMS in panorama pixels (at scale 1): ``{"global": …,
        "local": …}`` (``local`` None when no local warp was fitted); empty when not measured.
    pair_heldout : mapping (i, j) → (global, local)
        The same per verified pair (local None when no local warp was fitted).
    fits : mapping str → float
        With ``model="auto"``, how well each model explained the verified matches when the model
        was chosen (median transfer error, pixels of the feature resolution; see
        :func:`stitcher.registration.planar.planar_fits`); empty otherwise.
    """

    reference: int
    members: tuple[int, ...]
    transforms: Mapping
    projection: str = "plane"
    rms: float = float("nan")
    model: str = "homography"
    note: str = ""
    warp: str = "global"
    warp_note: str = ""
    heldout: Mapping = field(default_factory=dict)
    pair_heldout: Mapping = field(default_factory=dict)
    fits: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "transforms", FrozenMap({k: _as_transform(t) for k, t in self.transforms.items()}))
        object.__setattr__(self, "heldout", FrozenMap(self.heldout))
        object.__setattr__(self, "pair_heldout", FrozenMap(self.pair_heldout))
        object.__setattr__(self, "fits", FrozenMap(self.fits))

    @property
    def global_transforms(self) -> FrozenMap:
        """The transforms without their local warps (the global model's)."""
        return FrozenMap({k: unwarped(t) for k, t in self.transforms.items()})

    @property
    def homographies(self) -> FrozenMap:
        """Maps (3, 3) from each member's pixels to the reference image's pixels, where one exists:
        every member under the homography model; under the rotation model
        ``K_ref R_ref R_kᵀ K_k⁻¹`` for cameras without distortion less than 90° from the
        reference's axis."""
        transforms = self.global_transforms
        ref = transforms.get(self.reference)
        if ref is None or ref.linear is None:
            return FrozenMap()
        to_ref = np.linalg.inv(ref.linear)
        out = {}
        for k, t in transforms.items():
            if isinstance(t, Homography):  # the homography model's maps go to the reference's plane already
                out[k] = t.linear
            elif t.linear is not None and float(np.asarray(t.R)[2] @ np.asarray(ref.R)[2]) > 0:
                H = to_ref @ t.linear
                out[k] = readonly(np.eye(3) if k == self.reference else H / H[2, 2])
        return FrozenMap(out)

    def transfer(self, i: int, j: int, points: np.ndarray) -> np.ndarray:
        """Image ``i``'s pixels (N, 2) mapped into image ``j`` (see :func:`transfer`)."""
        return transfer(self.transforms, i, j, points)


@dataclass(frozen=True)
class Panorama:
    """Result of :func:`stitcher.stitch`.

    Attributes
    ----------
    image : (H, W[, C]) ndarray or None
        The mosaic, in the input bit depth; RGBA when ``alpha`` was asked for.  Read-only
        (``pano.image.copy()`` to draw on it).  None when it was written straight to a file
        (``output``) instead of being held in memory.
    mask : (H, W) bool ndarray or None
        Pixels covered by at least one image (None likewise).
    alignment : Alignment
        Geometry of the rendered panorama.
    panoramas : tuple of Alignment
        Every connected set found (the rendered one first).
    exclusions : mapping int → Exclusion
        Images left out of the rendered panorama: the reason's code and message.
    pairs : tuple of PairGeometry
        Every pair that was examined.
    names : tuple of str
        Input names (file names, or ``array k``), by index.
    paths : tuple of str or None
        The path each image was read from (None for an image given as an array), by index.
    offset : (2,) ndarray
        The projection's coordinates ``uv`` of the panorama's pixel (0, 0): on the plane
        reference-image pixels (x, y); cylindrical (θ, h), spherical (θ, φ) in radians,
        stereographic (u, v) (see :mod:`stitcher.geometry.projections`).
    scale : float
        Panorama pixels per unit of ``uv``: panorama pixel (c, r) is ``offset + (c, r) / scale``
        (on the plane ``StitchConfig.scale``; on the others that times the median focal length).
    native_scales : mapping int → float
        For each rendered image, the ``scale`` at which its pixels would keep their own size at
        its centre, in the units of :attr:`scale` (:func:`stitcher.geometry.projections.native_scales`):
        on the plane about 2 for an image with twice the reference's resolution.
    timings : mapping str → float
        Wall seconds per stage: ``read`` (until the last image had been read), ``features``
        (until the last detection ended; in sets of up to 13 images pairs are matched and
        verified meanwhile), ``matching`` (the rest of putative matching and pair
        verification, which overlap), ``alignment``, ``blending``.
    features : tuple of Features
        The keypoints (full-resolution x, y) and descriptors of every image, by index.
    projection : Projection
        How the world lies on the panorama (:mod:`stitcher.geometry.projections`): panorama pixel (c, r)
        is the projection's point ``uv = offset + (c, r) / scale``.
    wrap : bool
        The panorama is one full turn: its last column meets its first.
    crop : (x, y, w, h) or None
        The rectangle of the canvas that :attr:`image` shows: its pixel (c, r) is canvas pixel
        (c + x, r + y), the canvas whose pixel grid :attr:`offset` and :attr:`scale` define.
    crop_note : str
        What the crop kept of the covered area (of a sweep: the share of its span and of its
        extent across), empty without a crop.
    gains : mapping int → list of float
        Each rendered image's exposure gains, per colour channel.
    vignetting : (a, b) or None
        The lens fall-off correction ``exp(a r² + b r⁴)`` applied to every image (r = 1 at an
        image's corners), when ``exposure`` measured it.
    shape : tuple
        The image's shape (H, W[, C]), also when it went to a file.
    preview : ndarray or None
        The image shrunk to at most 1024 pixels on its longest side.
    output : str or None
        The file the image was written to, if any.
    config : StitchConfig or None
        The settings it was made with (the report keeps them, to compose it again).
    frames : tuple of dict or None
        Per image: ``{"frame", "time_s", "sharpness"}`` when it is a keyframe of a video, else None
        (empty when no video was given).
    videos : tuple of VideoSummary
        What was done with each video given: frames decoded, keyframes chosen, frames skipped and why.
    sizes : tuple of (w, h) or None
        Per image: its size in pixels as read (None for an image not read; empty when unknown).
    fidelity : mapping int → PhotoFidelity
        Per rendered image: how faithfully the panorama shows it (:mod:`stitcher.fidelity`: the
        panorama sampled back where the image lies in it, SSIM where it covers the image, and the
        share it covers); empty when the panorama went straight to a file.
    notes : tuple of str or None
        Per image: what its reader said of the file (a HEIF file holding several images, of
        which the primary one is stitched), else None (empty when no reader said anything).
    stacks : tuple of tuple of str
        Bracketed stacks (:mod:`stitcher.run.brackets`): per stack the file names of its shots,
        darkest first.  The images of the panorama are then one per stack (named by its
        reference shot, the best exposed) and the shots in no stack; empty without brackets.
    """

    image: np.ndarray
    mask: np.ndarray
    alignment: Alignment
    panoramas: tuple
    exclusions: Mapping
    pairs: tuple
    names: tuple
    offset: np.ndarray
    timings: Mapping
    features: tuple = ()
    scale: float = 1.0
    native_scales: Mapping = field(default_factory=dict)
    projection: object = None
    wrap: bool = False
    crop: tuple | None = None
    gains: Mapping = field(default_factory=dict)
    vignetting: tuple | None = None
    shape: tuple = ()
    preview: np.ndarray | None = None
    output: str | None = None
    config: object = None
    paths: tuple = ()
    frames: tuple = ()
    videos: tuple = ()
    crop_note: str = ""
    notes: tuple = ()
    sizes: tuple = ()
    fidelity: Mapping = field(default_factory=dict)
    stacks: tuple = ()

    def __post_init__(self) -> None:
        if not self.shape and self.image is not None:
            object.__setattr__(self, "shape", tuple(self.image.shape))
        freeze(self, "image", "mask", "offset", "preview")
        for n in ("exclusions", "timings", "native_scales", "gains", "fidelity"):
            object.__setattr__(self, n, FrozenMap(getattr(self, n)))
        if self.projection is None:
            object.__setattr__(self, "projection", PlaneProjection())

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the panorama in pixels."""
        return int(self.shape[1]), int(self.shape[0])

    @property
    def _crop_origin(self) -> np.ndarray:
        return np.zeros(2) if self.crop is None else np.array(self.crop[:2], float)

    def project(self, index: int, points) -> np.ndarray:
        """Image ``index``'s pixels (N, 2) → pixels (c, r) of :attr:`image` (N, 2), whatever the
        projection; NaN where the panorama cannot show a point.  On a full turn columns wrap
        into [0, width)."""
        t = self.alignment.transforms[index]
        uv = self.projection.image_points(t, np.asarray(points, dtype=np.float64).reshape(-1, 2))
        px = (uv - self.offset) * self.scale
        if self.wrap:
            px[:, 0] = np.mod(px[:, 0], round(2 * np.pi * self.scale))
        return px - self._crop_origin

    def unproject(self, index: int, pixels) -> np.ndarray:
        """Pixels (c, r) of :attr:`image` (N, 2) → image ``index``'s pixels (N, 2) showing the same
        point of the world (NaN where it is behind that camera; points outside the image are
        returned as they fall)."""
        t = self.alignment.transforms[index]
        uv = self.offset + (np.asarray(pixels, dtype=np.float64).reshape(-1, 2) + self._crop_origin) / self.scale
        with np.errstate(all="ignore"):
            return t.from_world(self.projection.inverse(uv))

    @property
    def excluded(self) -> FrozenMap:
        """``{index: message}`` for the images left out (codes in :attr:`exclusions`)."""
        return FrozenMap({k: e.message for k, e in self.exclusions.items()})

    def homography_to_panorama(self, index: int) -> np.ndarray | None:
        """Map (3, 3) from image ``index`` pixels to pixels of :attr:`image` when the panorama is a
        plane and the map a homography; None otherwise (excluded; another projection: see
        :meth:`project`)."""
        if index not in self.alignment.members:
            return None
        H = self.projection.homography(self.alignment.transforms[index])
        if H is None:
            return None
        to_image = np.array([[1.0, 0, -self._crop_origin[0]], [0, 1.0, -self._crop_origin[1]], [0, 0, 1]])
        return to_image @ reference_to_raster(self.offset, self.scale) @ H

"""All settings of :func:`stitcher.stitch`, in one validated place."""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

import numpy as np

from .errors import InputError
from .options import RAW_MODES, TILE_FORMATS, TILE_SIZES, ReadOptions

__all__ = ["StitchConfig", "OVERLAP_SUPPORT", "DETECTORS", "MODELS", "PROJECTION_NAMES", "EXPOSURE_MODES",
           "SEAM_METHODS", "BLENDS", "WARPS", "RAW_MODES"]

#: Default overlap-support threshold per detector (see ``StitchConfig.min_overlap_support``),
#: between the chance pairs' highest and the correct pairs' lowest share measured for each.
OVERLAP_SUPPORT = {"sift": 0.2, "akaze": 0.15, "orb": 0.1}

#: The names each choice of a stage accepts.  The settings own this vocabulary; each stage keeps
#: a registry of its implementations under these names (tests check that the two agree).
DETECTORS = ("sift", "orb", "akaze")
MODELS = ("auto", "rotation", "homography", "translation", "similarity", "affine")
#: The models of flat work (scans, stage grids, documents): maps onto the reference tile's plane.
PLANAR = ("homography", "translation", "similarity", "affine")
#: How a grid of tiles was acquired (:mod:`stitcher.registration.stage`).
GRID_ORDERS = ("row", "column", "snake")
PROJECTION_NAMES = ("auto", "plane", "cylindrical", "spherical", "stereographic")
EXPOSURE_MODES = ("gain", "channels", "vignetting", "blocks", "none")
SEAM_METHODS = ("dp", "graphcut", "none")
BLENDS = ("multiband", "feather", "none")
WARPS = ("auto", "global", "local")
#: What a set of bracketed stacks becomes (:mod:`stitcher.run.brackets`).
HDR_MODES = ("auto", "fused", "radiance", "none")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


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
    first_megapix : float
        The detection cascade's first pass (megapixels; e.g. 0.3): every image is detected at
        this resolution first, and again at ``work_megapix`` only where its pairs are left in
        doubt (:mod:`stitcher.registration.cascade`); ≤ 0 (the default) or at least
        ``work_megapix``: one pass at ``work_megapix``.  On the small photo sets of
        ``benchmarks pipeline --cli --small`` it saved as much on clear sets as it cost on sets
        with a doubtful photo (1.01x one pass's time), so it is not the default.
    max_features : int
        Cap on features per image, strongest first (0: the detector's own default); 2000 keeps
        exhaustive matching of a pair well under a tenth of a second.  SIFT keeps every
        orientation of the last location it keeps, so it may return a few more.
    ratio : float
        Lowe ratio threshold for putative matches.
    sigma : float
        Expected keypoint noise in pixels of the work resolution; the RANSAC threshold is
        √5.99·sigma / work scale in full-resolution pixels.
    min_inliers : int
        A pair needs at least this many verified inliers (besides Brown & Lowe's
        ``inliers > 8 + 0.3 · matches``).
    min_overlap_support : float or None
        ``None`` (default): pairs are verified by their evidence — support, coverage, photometric
        agreement, parallax and the priors of how the images were taken, weighed by a rule
        fitted on a labelled corpus (:mod:`stitcher.registration.evidence`).  A number: by one
        ratio instead, the fraction of the features in the area of overlap its homography
        implies that a pair's inliers must reach (0 turns the test off); the detectors' own
        bars, :data:`OVERLAP_SUPPORT`, scale the evidence rule's support for AKAZE and ORB.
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
    model : {"auto", "rotation", "homography", "translation", "similarity", "affine"}
        How the images relate.  ``rotation``: a camera turning about its centre (per image a
        focal length and a rotation, by bundle adjustment); ``homography``: each image's
        homography to the reference image's plane (documents, maps, murals shot from different
        places); ``translation`` (a microscope stage, a scanner's tiles), ``similarity`` (scans
        laid by hand: a shift, a small turn and scale) and ``affine``: flat work, every tile's map
        solved over all verified pairs at once (:mod:`stitcher.registration.planar`).  ``auto``
        chooses per panorama from the evidence (see :func:`stitcher.registration.choose_model`).
    projection : {"auto", "plane", "cylindrical", "spherical", "stereographic"}
        The panorama's projection.  ``auto``: the plane when the view is narrow (under about
        100° both ways), cylindrical for a wide strip, spherical for a tall or 360° set; always
        the plane under the homography model.  A projection other than the plane asks for the
        rotation model.
    lens : tuple of float or None
        Known radial distortion ``(k1, k2[, k3])`` of focal-normalised points,
        ``x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶)``: applied when registering and rendering.
    estimate_distortion : bool
        Estimate k1 in the bundle adjustment (rotation model).
    exposure : {"gain", "channels", "vignetting", "blocks", "none"}
        Exposure compensation: a gain per image (Brown & Lowe; it changes no photo's colours);
        a gain per image and colour channel (evens out white balance too, showing colours no
        photo shows where one photo alone shows a place); a gain and the lens's radial fall-off
        (one model for all images); those and a coarse grid of gains over each image (uneven
        light); or none.
    seams : {"dp", "graphcut", "none"}
        Where images meet: along the path of least colour and gradient difference in each overlap
        (dynamic programming, or a graph cut: better on odd overlaps, many times slower), or nowhere
        (overlaps are averaged).
    blend : {"multiband", "feather", "none"}
        Blending across the seams: multi-band (Burt & Adelson), feathering, or none (a hard cut).
    warp : {"auto", "global", "local"}
        Local warps on top of the global alignment, for photos taken from slightly different
        places (a hand-held camera that moved between shots: parallax).  ``local``: each image
        gets a smooth deformation fitted to its matches with its neighbours, fading to the global
        transform away from them; ``global``: one transform per image; ``auto``: local where the
        held-out error shows that the global model leaves mild misalignment (1 to 3 px) and the
        local warp removes a clear part of it; stronger parallax is left to the seams
        (:mod:`stitcher.registration.warps`).
    hdr : {"auto", "fused", "radiance", "none"}
        Bracketed shots (several exposures of each camera position, found from their EXIF and
        confirmed by the images; :mod:`stitcher.run.brackets`): ``fused`` blends each stack's
        brackets by exposure fusion into one picture that holds both the windows and the shadows;
        ``radiance`` merges them to scene radiance through the camera's response, for a
        ``.exr`` or ``.hdr`` output; ``auto``: radiance for those outputs, else fused; ``none``:
        every shot is a photo of its own.
    crop : bool or None
        Crop to the largest rectangle inside the covered area; None: yes unless the panorama is a
        full turn.
    alpha : bool
        Transparent uncovered area (PNG/TIFF output, or a Deep Zoom pyramid of PNG tiles).
    remove_moving : bool
        Where three or more photos cover a place, show the median of their pixels (what most of
        them agree on), so that people walking through vanish (:mod:`stitcher.compositing.median`).
    tile_format : {"jpg", "png"}
        Tiles of a Deep Zoom (``.dzi``) output.
    tile_size : {254, 510}
        Their side, without the 1-pixel overlap.
    memory_limit : float or None
        Gigabytes the compositing may use (None: :func:`default_memory_limit`, 4 GB or three
        quarters of the machine's memory if less).  A TIFF output is composed tile by tile within
        it whatever its size; a panorama held in memory (JPEG, PNG, WebP outputs; the library's
        ``Panorama.image``) that would not fit is refused before compositing, and images are kept
        in a memory-mapped cache rather than in memory when they would take more than half of it.
    seed : int
        Seeds every random choice, so the same input gives the same panorama.
    threads : int or None
        Threads for feature detection, pair matching and rendering (0 or None: one per core).
        Results do not depend on it.
    frame_overlap : float
        For a video input: the overlap (fraction of the frame) at which the next keyframe is taken
        (:mod:`stitcher.io.read.video`).
    frame_step : int
        For a video input: every ``frame_step``-th frame instead (0: chosen by motion and sharpness).
    max_frames : int
        For a video input: at most this many keyframes (0: no limit).
    raw : {"srgb", "linear"}
        How camera raws are decoded: 16-bit sRGB-encoded (what a photo shows) or linear (sRGB
        primaries without the tone curve) (:mod:`stitcher.io.read.raw`).
    grid : (rows, cols) or None
        The images are a stage's tiles on a regular grid, in acquisition order
        (:mod:`stitcher.registration.stage`): only neighbours are registered (by features, or by
        phase correlation where features do not verify them), and a tile that matches nothing is
        placed at its grid position.  ``model="auto"`` then means ``translation``.
    grid_overlap : float
        The grid's nominal overlap between neighbours (share of a tile's side).
    grid_order : {"row", "column", "snake"}
        How the grid was acquired: row by row, column by column, or snake (every other row reversed).
    stage_error : float or None
        How far (pixels) a tile may lie from its grid position; None: half the overlap strip.
    flatfield : {"auto", "none"}, a path, or None
        The illumination profile the tiles share, divided out before compositing
        (:mod:`stitcher.compositing.flatfield`): estimated from the tiles (``auto``), not at all
        (``none``), or an image file of the profile; None: ``none``.  The estimate suits sparse
        content (fluorescence: point sources, nuclei); a photograph's content fills every tile and
        does not average out.
    register_channel : int or None
        The channel to register on (from 0): of multi-channel tiles (a TIFF's pages, as
        microscopes write them; :mod:`stitcher.io.read.stacks`), which are then composed on every
        channel; or of colour photos (0 red, 1 green, 2 blue).  None: channel 0 of multi-channel
        tiles, the luminance of photos.
    pixel_size : float or None
        Micrometres per pixel of the reference tile, written into an OME-TIFF output's OME-XML
        (divided by ``scale``); None: what the first input's OME-XML says, if anything.
    """

    detector: str = "sift"
    work_megapix: float = 0.6
    first_megapix: float = 0.0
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
    model: str = "auto"
    projection: str = "auto"
    lens: tuple | None = None
    estimate_distortion: bool = False
    exposure: str = "gain"
    seams: str = "dp"
    blend: str = "multiband"
    warp: str = "auto"
    hdr: str = "auto"
    crop: bool | None = None
    alpha: bool = False
    remove_moving: bool = False
    tile_format: str = "jpg"
    tile_size: int = 254
    memory_limit: float | None = None
    seed: int = 0
    threads: int | None = 0
    frame_overlap: float = 0.6
    frame_step: int = 0
    max_frames: int = 0
    raw: str = "srgb"
    grid: tuple | None = None
    grid_overlap: float = 0.1
    grid_order: str = "row"
    stage_error: float | None = None
    flatfield: str | None = None
    register_channel: int | None = None
    pixel_size: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.detector, str) or self.detector not in DETECTORS:
            raise InputError(f"invalid setting detector={self.detector!r}: must be one of {', '.join(sorted(DETECTORS))}")
        # (name, kind, allows None, test, what is allowed); kind "int" takes whole numbers only,
        # "number" any real number; both refuse bools, strings and non-finite values
        rules = [
            ("work_megapix", "number", False, lambda v: v <= 1000, "at most 1000 (≤ 0: full resolution)"),
            ("first_megapix", "number", False, lambda v: v <= 1000, "at most 1000 (≤ 0: no first pass)"),
            ("max_features", "int", False, lambda v: v >= 0, "0 (the detector's default) or more"),
            ("ratio", "number", False, lambda v: 0 < v <= 1, "in (0, 1]"),
            ("sigma", "number", False, lambda v: v > 0, "above 0 (pixels)"),
            ("min_inliers", "int", False, lambda v: v >= 4, "at least 4 (a homography needs 4 points)"),
            ("min_overlap_support", "number", True, lambda v: 0 <= v < 1,
             "in [0, 1) (0: off), or None for the detector's default"),
            ("candidate_pairs", "int", False, lambda v: v >= 1, "at least 1"),
            ("guided_rounds", "int", False, lambda v: v >= 0, "0 or more"),
            ("max_canvas_megapix", "number", False, lambda v: v > 0, "above 0"),
            ("scale", "number", False, lambda v: 0.01 <= v <= 16, "from 0.01 to 16"),
            ("max_stretch", "number", False, lambda v: v >= 1, "at least 1"),
            ("memory_limit", "number", True, lambda v: 0.001 <= v <= 1e6, "at least 0.001 (GB), or None for the default"),
            ("seed", "int", False, lambda v: v >= 0, "0 or more"),
            ("threads", "int", True, lambda v: v >= 0, "0 or None (one per core), or more"),
            ("frame_overlap", "number", False, lambda v: 0.3 <= v <= 0.9, "from 0.3 to 0.9"),
            ("grid_overlap", "number", False, lambda v: 0 < v < 0.9, "above 0 and below 0.9"),
            ("stage_error", "number", True, lambda v: v > 0, "above 0 (pixels), or None for half the overlap"),
            ("frame_step", "int", False, lambda v: v >= 0, "0 (chosen by motion) or more"),
            ("max_frames", "int", False, lambda v: v == 0 or v >= 2, "0 (no limit) or at least 2"),
            ("register_channel", "int", True, lambda v: v >= 0, "0 or more (the first channel is 0), or None"),
            ("pixel_size", "number", True, lambda v: v > 0, "above 0 (micrometres per pixel), or None"),
        ]
        for name, kind, nullable, ok, rule in rules:
            value = getattr(self, name)
            if value is None and nullable:
                continue
            object.__setattr__(self, name, _checked(name, value, kind, ok, rule))
        for name in ("alpha", "estimate_distortion", "remove_moving"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"invalid setting {name}={getattr(self, name)!r}: must be True or False")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.crop is not None and not isinstance(self.crop, (bool, np.bool_)):
            raise InputError(f"invalid setting crop={self.crop!r}: must be True, False or None (not for a full turn)")
        for name, allowed in (("model", MODELS), ("projection", PROJECTION_NAMES), ("exposure", EXPOSURE_MODES),
                              ("seams", SEAM_METHODS), ("blend", BLENDS), ("warp", WARPS), ("hdr", HDR_MODES), ("raw", RAW_MODES),
                              ("tile_format", TILE_FORMATS), ("grid_order", GRID_ORDERS)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise InputError(f"invalid setting {name}={getattr(self, name)!r}: must be one of {', '.join(allowed)}")
        if isinstance(self.tile_size, (bool, np.bool_)) or self.tile_size not in TILE_SIZES:
            raise InputError(f"invalid setting tile_size={self.tile_size!r}: must be one of "
                             f"{', '.join(map(str, TILE_SIZES))} (Deep Zoom tiles, 1 pixel of overlap)")
        object.__setattr__(self, "tile_size", int(self.tile_size))
        if self.flatfield is not None and (not isinstance(self.flatfield, str) or (
                self.flatfield not in ("auto", "none") and not os.path.isfile(self.flatfield))):
            raise InputError(f"invalid setting flatfield={self.flatfield!r}: must be 'auto', 'none', an image "
                             "file of the profile (that exists), or None")
        if self.grid is not None:
            g = self.grid
            if isinstance(g, (str, bytes)) or not hasattr(g, "__len__") or len(g) != 2 or not all(
                    isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) and v >= 1 for v in g) \
                    or g[0] * g[1] < 2:
                raise InputError(f"invalid setting grid={self.grid!r}: must be (rows, cols), whole numbers of at "
                                 "least 1 and 2 tiles in all, or None")
            object.__setattr__(self, "grid", (int(g[0]), int(g[1])))
            if self.model == "rotation" or self.projection not in ("auto", "plane"):
                raise InputError("invalid settings: a grid of tiles is flat work; use model='translation', "
                                 "'similarity', 'affine', 'homography' or 'auto' with the plane")
        if self.model in PLANAR and self.projection not in ("auto", "plane"):
            raise InputError(f"invalid settings model={self.model!r} with projection={self.projection!r}: a "
                             f"{self.projection} panorama needs the rotating-camera model (model='rotation' or 'auto')")
        if self.lens is not None:
            k = self.lens
            if isinstance(k, (str, bytes)) or not hasattr(k, "__len__") or len(k) not in (2, 3) or not all(
                    isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
                    and np.isfinite(v) and abs(v) < 10 for v in k):
                raise InputError(f"invalid setting lens={self.lens!r}: must be 2 or 3 finite numbers (k1, k2[, k3]) "
                                 "of magnitude below 10, or None")
            object.__setattr__(self, "lens", tuple(float(v) for v in k) + (0.0,) * (3 - len(k)))

    @property
    def registration_model(self) -> str:
        """The model asked for, with a projection other than the plane asking for ``rotation``."""
        if self.model == "auto" and self.projection not in ("auto", "plane"):
            return "rotation"
        if self.model == "auto" and self.grid is not None:
            return "translation"
        return self.model

    @property
    def first_pass_megapix(self) -> float:
        """The first detection's resolution: ``first_megapix`` where it is below
        ``work_megapix`` (a cascade), else ``work_megapix`` (one pass)."""
        w, f = self.work_megapix, self.first_megapix
        return w if f <= 0 or (w > 0 and f >= w) else f

    @property
    def cascade(self) -> bool:
        """Features are detected in two passes (see ``first_megapix``)."""
        return self.first_pass_megapix != self.work_megapix

    @property
    def read_options(self):
        """How input files are decoded (:class:`stitcher.io.ReadOptions`)."""
        return ReadOptions(raw=self.raw)

    @property
    def workers(self) -> int:
        """Threads to use (``threads``, or one per core this process may run on when it is 0 or
        None: a process limited to some cores, by ``taskset`` or a container, uses those)."""
        return self.threads or available_cores()

    @property
    def memory_bytes(self) -> int:
        """The compositing's memory budget in bytes (``memory_limit`` or the default)."""
        return int((self.memory_limit or default_memory_limit()) * 1e9)

    @property
    def overlap_support(self) -> float:
        """The overlap-support threshold in force (``min_overlap_support`` or the detector's)."""
        return OVERLAP_SUPPORT[self.detector] if self.min_overlap_support is None else self.min_overlap_support

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def machine_memory() -> int:
    """Bytes of physical memory (0 when the system does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0


def default_memory_limit() -> float:
    """The default ``memory_limit`` in GB: 4, or three quarters of the machine's memory if less."""
    total = machine_memory()
    return 4.0 if not total else min(4.0, 0.75 * total / 1e9)


def _checked(name: str, value, kind: str, ok, rule: str):
    """``value`` as a Python int or float when it is a finite number of the right kind that
    passes ``ok``; else an InputError saying what is allowed."""
    whole = kind == "int"
    wanted = "a whole number" if whole else "a number"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"invalid setting {name}={value!r}: must be {wanted} {rule}")
    if whole and not isinstance(value, (int, np.integer)):
        if not (np.isfinite(value) and float(value).is_integer()):
            raise InputError(f"invalid setting {name}={value!r}: must be {wanted} {rule}")
    if not np.isfinite(value):
        raise InputError(f"invalid setting {name}={value!r}: must be a finite number {rule}")
    value = int(value) if whole else float(value)
    if not ok(value):
        raise InputError(f"invalid setting {name}={value!r}: must be {rule}")
    return value

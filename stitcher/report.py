"""The JSON report (``--report``): what a panorama is made of, as versioned dataclasses.

:class:`Report` holds every field README's "Report" section describes; :meth:`Report.to_json`
writes it and :meth:`Report.from_json` reads it back, refusing (with an :class:`InputError` that
says what to do) a report of another schema version or one with fields missing — nothing is
silently defaulted.  A report holds everything :func:`~stitcher.run.pipeline.compose` needs to render
a panorama again: each panorama's transforms under its own model (cameras, or homographies to
its reference), the settings, and the paths the images were read from (absolute, so a report
recomposes from anywhere; images moved beside the report are found there too).

The settings are serialised one way for reports and batch manifests alike
(:func:`settings_to_json`, :func:`settings_from_json`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from .config import PLANAR, StitchConfig
from .errors import InputError
from .geometry.cameras import Camera
from .geometry.deformation import Mesh, Warped, unwarped
from .geometry.homography import apply_homography
from .geometry.lenses import LensCamera
from .geometry.transforms import Homography
from .types import Alignment, Panorama

__all__ = ["SCHEMA_VERSION", "Report", "ImageEntry", "PairEntry", "PanoramaEntry", "report", "from_report",
           "settings_to_json", "settings_from_json"]

#: The report's schema version: raised whenever a field changes meaning or goes.
SCHEMA_VERSION = 1


def settings_to_json(cfg: StitchConfig) -> dict:
    """The settings as plain JSON values (tuples as lists), every field named."""
    return {n: list(v) if isinstance(v, tuple) else v for n in StitchConfig.names() for v in [getattr(cfg, n)]}


def settings_from_json(d: Mapping) -> StitchConfig:
    """The :class:`StitchConfig` of :func:`settings_to_json`'s dict (fields it does not name keep
    their defaults: settings added since); an unknown name or an invalid value is an error."""
    unknown = sorted(set(d) - set(StitchConfig.names()))
    if unknown:
        raise InputError(f"the settings name {', '.join(unknown)}, which this stitcher does not know; "
                         "they were written by a newer stitcher")
    return StitchConfig(**dict(d))


def _px(v) -> float | None:
    """A pixel measure for JSON: rounded to 1/1000, None when unknown."""
    return None if v is None or not np.isfinite(v) else round(float(v), 3)


def _mat(H) -> list | None:
    return None if H is None else [[float(v) for v in row] for row in np.asarray(H)]


def _camera_json(t) -> dict:
    """A camera as JSON: K, R and distortion; a PanoTools lens (a Hugin project's image) also
    with its own model (``lens``: type, focal, a, b, c, shift, size), which is what renders."""
    if isinstance(t, LensCamera):
        return {"K": _mat(t.K), "R": _mat(t.R),
                "lens": {"type": t.lens, "focal": t.focal, "abc": list(t.abc), "shift": list(t.shift),
                         "size": list(t.size)}}
    out = {"K": _mat(t.K), "R": _mat(t.R)}
    if t.distortion:
        out["distortion"] = [float(v) for v in t.distortion]
    return out


def _camera_of(c: Mapping):
    """The camera of :func:`_camera_json`'s dict."""
    if "lens" in c:
        lens = c["lens"]
        return LensCamera(np.array(c["R"]), tuple(lens["size"]), int(lens["type"]), float(lens["focal"]),
                          tuple(lens["abc"]), tuple(lens["shift"]))
    return Camera(np.array(c["K"]), np.array(c["R"]), c.get("distortion"))


@dataclass(frozen=True)
class ImageEntry:
    """One input image: where it was read from, whether the main panorama includes it (and which
    panorama does), why not, its geometry and gains in the main panorama, and what its reader
    said of the file (``note``: a HEIF file holding several images); ``size`` its [width,
    height] in pixels; ``masks`` the compositing masks it was given as files (kind → absolute
    path: ``keep``, ``remove``, ``compose_masks``)."""

    path: str
    included: bool
    panorama: int | None
    reason: str | None
    code: str | None
    homography_to_reference: list | None
    camera: dict | None
    native_scale: float | None
    gains: list | None
    frame: int | None = None
    time_s: float | None = None
    sharpness: float | None = None
    note: str | None = None
    size: list | None = None
    fidelity: dict | None = None
    parameters: dict | None = None
    masks: dict | None = None


#: Fields a report may lack (written before they were added): their defaults apply.
OPTIONAL_FIELDS = frozenset({"frame", "time_s", "sharpness", "videos", "local_inliers", "note", "heldout_global_px",
                             "heldout_local_px", "warp", "warp_note", "heldout_px", "warps", "crop_note", "evidence",
                             "size", "control_points", "fidelity", "parameters", "stacks",
                             "masks"})


@dataclass(frozen=True)
class PairEntry:
    """One examined pair: its matches, inliers (per round), verdict and own homography (i → j);
    its correspondences under a local model (parallax), how it passed when that says more, its
    held-out error in panorama pixels under the global model and with local warps, and what
    pair verification measured (``evidence``: support, coverage, photometric agreement, prior,
    motion, the rule's score and its terms; see :mod:`stitcher.registration.evidence`); of a
    verified pair, ``control_points``: a well-spread subset of its inlier correspondences
    ``[x_i, y_i, x_j, y_j]`` (full-resolution pixels; what a Hugin project export writes as
    control points)."""

    i: int
    j: int
    matches: int
    inliers: int
    rounds: list
    verified: bool
    reason: str | None
    code: str | None
    homography: list | None
    local_inliers: int | None = None
    note: str | None = None
    heldout_global_px: float | None = None
    heldout_local_px: float | None = None
    evidence: dict | None = None
    control_points: list | None = None


@dataclass(frozen=True)
class PanoramaEntry:
    """One connected set of images: its members, output file, model and transforms — ``cameras``
    (image → K, R[, distortion]) under the rotation model, ``homographies_to_reference`` under the
    homography model, the other None — and its warps: ``warp`` ("local" or "global") and why,
    its held-out error (``{"global", "local"}``, panorama pixels), and with local warps each
    warped image's displacement mesh (``warps``: image → origin, step, dx, dy)."""

    reference: int
    members: list
    output: str | None
    model: str
    rms_px: float | None
    note: str | None
    homographies_to_reference: dict | None
    cameras: dict | None
    warp: str | None = None
    warp_note: str | None = None
    heldout_px: dict | None = None
    warps: dict | None = None
    model_fits_px: dict | None = None

    def alignment(self, projection: str) -> Alignment:
        """The :class:`Alignment` this entry describes."""
        m = self.members
        if self.model == "rotation":
            cams = self.cameras or {}
            missing = [k for k in m if str(k) not in cams]
            if missing:
                raise InputError(f"the report's panorama of {self.reference} has no camera for image {missing[0]}")
            try:
                transforms = {k: _camera_of(cams[str(k)]) for k in m}
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(f"the report's cameras are not valid ({exc}); use a report written by stitcher "
                                 "stitch --report") from None
        elif self.model in PLANAR:
            hs = self.homographies_to_reference or {}
            missing = [k for k in m if str(k) not in hs]
            if missing:
                raise InputError(f"the report's panorama of {self.reference} has no map for image {missing[0]}")
            transforms = {k: Homography(np.array(hs[str(k)], dtype=np.float64)) for k in m}
        else:
            raise InputError(f"the report's panorama has model {self.model!r}; expected 'rotation' or one of {', '.join(PLANAR)}")
        for k, mesh in (self.warps or {}).items():
            if int(k) in transforms:
                try:
                    transforms[int(k)] = Warped(transforms[int(k)], Mesh.from_json(mesh))
                except (KeyError, TypeError, ValueError) as exc:
                    raise InputError(f"the report's warp of image {k} is not valid ({exc}); use a report written "
                                     "by stitcher stitch --report") from None
        rms = float("nan") if self.rms_px is None else float(self.rms_px)
        return Alignment(self.reference, tuple(m), transforms, projection, rms, self.model, self.note or "",
                         warp=self.warp or "global", warp_note=self.warp_note or "",
                         heldout=dict(self.heldout_px or {}))


@dataclass(frozen=True)
class Report:
    """The report of one stitch (README, "Report").  ``schema_version`` is :data:`SCHEMA_VERSION`."""

    output: str | None
    reference: int
    model: str
    projection: str
    full_turn: bool
    size: list
    offset: list
    scale: float
    alignment_rms_px: float | None
    note: str | None
    images: tuple
    pairs: tuple
    panoramas: tuple
    crop: list | None
    settings: dict | None
    vignetting: list | None
    timings: dict
    videos: list = field(default_factory=list)
    crop_note: str | None = None
    fidelity: dict | None = None
    pyramid: dict | None = None
    stacks: list = field(default_factory=list)
    schema_version: int = SCHEMA_VERSION

    def to_json(self) -> dict:
        """The report as plain JSON values."""
        return asdict(self)

    @classmethod
    def from_json(cls, d: Mapping) -> Report:
        """The report of a dict read from a JSON file; an :class:`InputError` for a report of
        another schema version or one that lacks fields."""
        if not isinstance(d, Mapping):
            raise InputError("a report is a JSON object; this file holds something else")
        version = d.get("schema_version")
        if version != SCHEMA_VERSION:
            seen = "no schema_version (written before reports were versioned)" if version is None else \
                f"schema_version {version!r}"
            raise InputError(f"the report has {seen}; this stitcher reads schema_version {SCHEMA_VERSION}: "
                             "stitch the images again with --report to write a report it can read")

        def build(kind, data, where: str):
            names = [f.name for f in fields(kind)]
            if not isinstance(data, Mapping):
                raise InputError(f"the report's {where} is not an object")
            missing = [n for n in names if n not in data and n != "schema_version" and n not in OPTIONAL_FIELDS]
            if missing:
                raise InputError(f"the report's {where} lacks {', '.join(missing)}; use a report written by "
                                 "stitcher stitch --report")
            return {n: data[n] for n in names if n in data}

        top = build(cls, d, "top level")
        try:
            top["images"] = tuple(ImageEntry(**build(ImageEntry, x, f"image {k}")) for k, x in enumerate(d["images"]))
            top["pairs"] = tuple(PairEntry(**build(PairEntry, x, f"pair {k}")) for k, x in enumerate(d["pairs"]))
            top["panoramas"] = tuple(PanoramaEntry(**build(PanoramaEntry, x, f"panorama {k}"))
                                     for k, x in enumerate(d["panoramas"]))
        except TypeError:
            raise InputError("the report's images, pairs and panoramas must be lists") from None
        return cls(**top)

    def config(self) -> StitchConfig:
        """The settings the panorama was made with."""
        if self.settings is None:
            raise InputError("the report holds no settings; use a report written by stitcher stitch --report")
        try:
            return settings_from_json(self.settings)
        except InputError as exc:
            raise InputError(f"the report's settings are not valid: {exc}") from None

    def panorama(self, index: int):
        """The ``index``-th panorama (0: the main one); an InputError saying how many there are."""
        if not 0 <= index < len(self.panoramas):
            raise InputError(f"the report has {len(self.panoramas)} panorama(s); there is no panorama {index + 1}")
        entry = self.panoramas[index]
        bad = [k for k in entry.members if not 0 <= k < len(self.images)]
        if bad:
            raise InputError(f"the report's panorama refers to image {bad[0]}, but it lists {len(self.images)} images")
        return entry

    def image_paths(self, base: str | os.PathLike | None = None) -> list:
        """The images' paths: as the report gives them, or, when they are not there, beside the
        report (``base``) under the same relative path or the same name; a video's keyframe is a
        :class:`~stitcher.io.read.video.FrameRef` to that frame of the video."""
        from .io.read.video import FrameRef

        out = []
        for item in self.images:
            p = Path(item.path)
            if not p.exists() and base is not None:
                for cand in ((Path(base) / p) if not p.is_absolute() else None, Path(base) / p.name):
                    if cand is not None and cand.exists():
                        p = cand
                        break
            out.append(p if item.frame is None else FrameRef(p, int(item.frame), float(item.time_s or 0.0),
                                                             item.sharpness))
        return out


#: A verified pair's control points in the report: the best inlier of each cell of this grid
#: over image i's inliers (Hugin's cpfind keeps the same 5 × 5 per pair).
CONTROL_GRID = 5


def _control_points(p, features) -> list | None:
    """A well-spread subset of a verified pair's inlier correspondences (at most one per cell of a
    :data:`CONTROL_GRID` square grid over image i's inliers, the one its homography fits best),
    as ``[x_i, y_i, x_j, y_j]`` rounded to 1/1000 px; None without features."""
    if p.H is None or len(p.pairs) == 0 or not features or max(p.i, p.j) >= len(features):
        return None
    pi = np.asarray(features[p.i].keypoints)[p.pairs[:, 0]]
    pj = np.asarray(features[p.j].keypoints)[p.pairs[:, 1]]
    err = np.hypot(*(apply_homography(np.asarray(p.H), pi) - pj).T)
    lo, hi = pi.min(0), pi.max(0)
    cell = np.minimum((CONTROL_GRID * (pi - lo) / np.maximum(hi - lo, 1e-9)).astype(int), CONTROL_GRID - 1)
    key = cell[:, 1] * CONTROL_GRID + cell[:, 0]
    order = np.lexsort((err, key))  # by cell, best first within each
    first = order[np.r_[True, key[order][1:] != key[order][:-1]]]
    return [[round(float(v), 3) for v in (*pi[k], *pj[k])] for k in sorted(first)]


def report(pano: Panorama, output: str | None = None, paths: Sequence[object] | None = None,
           outputs: Sequence[str | None] | None = None, masks: Mapping[str, Sequence] | None = None) -> dict:
    """The JSON report of a panorama (a plain dict, :class:`Report`'s ``to_json``): see README,
    "Report".

    ``paths`` are the images as the caller gave them (default: the paths :func:`stitch` read,
    or the names of images given as arrays); they are written absolute.  ``outputs`` names the
    file written for each of ``pano.panoramas`` (the first is ``output``); ``masks`` the
    compositing masks the stitch was given (kind → one per image; files are recorded).
    """
    if pano.frames:  # a video gave several images: the caller's list does not line up with them
        paths = None
    sources = list(paths) if paths is not None else [p if p is not None else n for p, n in zip(pano.paths, pano.names)]
    frames = list(pano.frames) or [None] * len(sources)
    names = [str(Path(p).resolve()) if isinstance(p, (str, os.PathLike)) and Path(p).exists() else str(p)
             for p in sources]
    main = pano.alignment
    where = {m: n for n, a in enumerate(pano.panoramas) for m in a.members if len(a.members) > 1}
    files = list(outputs) if outputs is not None else [output] + [None] * (len(pano.panoramas) - 1)
    homographies = main.homographies
    own = None  # a planar model's maps in its own terms (translation, similarity, affine)
    if main.model in PLANAR and main.model != "homography":
        from .registration.planar import parameters_of

        own = {k: parameters_of(main.model, H) for k, H in homographies.items()}
    images = []
    for k, name in enumerate(names):
        ex = pano.exclusions.get(k)
        t = main.transforms.get(k) if k in main.members else None
        images.append(ImageEntry(
            path=name, included=k in main.members, panorama=where.get(k),
            reason=None if ex is None else ex.message, code=None if ex is None else ex.code.value,
            homography_to_reference=_mat(homographies.get(k)) if k in main.members else None,
            camera=_camera_json(unwarped(t)) if isinstance(unwarped(t), (Camera, LensCamera)) else None,
            native_scale=pano.native_scales.get(k), gains=pano.gains.get(k),
            **(frames[k] if k < len(frames) and frames[k] else {}),
            note=pano.notes[k] if k < len(pano.notes) else None,
            size=list(pano.sizes[k]) if k < len(pano.sizes) and pano.sizes[k] else None,
            fidelity=_fidelity_entry(pano.fidelity.get(k)),
            parameters=own.get(k) if own is not None and k in main.members else None,
            masks={kind: str(Path(ms[k]).resolve()) for kind, ms in (masks or {}).items()
                   if ms is not None and k < len(ms) and isinstance(ms[k], (str, os.PathLike))} or None))
    heldout = {key: v for a in pano.panoramas for key, v in a.pair_heldout.items()}
    pairs = [PairEntry(p.i, p.j, p.matches, p.inliers, list(p.rounds), p.verified, p.reason or None,
                       None if p.code is None else p.code.value, _mat(p.H) if p.verified else None,
                       None if p.local_pairs is None else len(p.local_pairs), p.note or None,
                       *(_px(v) for v in heldout.get((p.i, p.j), (None, None))),
                       None if p.evidence is None else p.evidence.to_json(),
                       _control_points(p, pano.features) if p.verified else None)
             for p in pano.pairs]
    panoramas = []
    for n, a in enumerate(pano.panoramas):
        rotation = a.model == "rotation"
        base = a.global_transforms
        meshes = {str(k): t.mesh.to_json() for k, t in a.transforms.items() if isinstance(t, Warped)}
        panoramas.append(PanoramaEntry(
            reference=a.reference, members=list(a.members), output=files[n] if n < len(files) else None,
            model=a.model, rms_px=None if not np.isfinite(a.rms) else float(a.rms), note=a.note or None,
            homographies_to_reference=None if rotation else {str(k): _mat(t.linear) for k, t in base.items()},
            cameras={str(k): _camera_json(t) for k, t in base.items()} if rotation else None,
            warp=a.warp, warp_note=a.warp_note or None,
            heldout_px={k: _px(v) for k, v in a.heldout.items()} if a.heldout else None,
            warps=meshes or None, model_fits_px={k: _px(v) for k, v in a.fits.items()} or None))
    rep = Report(
        output=output, reference=main.reference, model=main.model, projection=pano.projection.name,
        full_turn=bool(pano.wrap), size=list(pano.size), offset=[float(pano.offset[0]), float(pano.offset[1])],
        scale=float(pano.scale), alignment_rms_px=None if not np.isfinite(main.rms) else float(main.rms),
        note=main.note or None, images=tuple(images), pairs=tuple(pairs), panoramas=tuple(panoramas),
        crop=None if pano.crop is None else [int(v) for v in pano.crop],
        settings=None if pano.config is None else settings_to_json(pano.config),
        vignetting=None if pano.vignetting is None else [float(v) for v in pano.vignetting],
        timings=dict(pano.timings), videos=[v.to_json() for v in pano.videos], crop_note=pano.crop_note or None,
        fidelity=_fidelity_summary(pano.fidelity), pyramid=_pyramid(output, pano),
        stacks=[list(s) for s in pano.stacks])
    return rep.to_json()


def _pyramid(output: str | None, pano: Panorama) -> dict | None:
    """Where a Deep Zoom output went: the ``.dzi``, its tiles' folder, the viewer page (a photo
    sphere's is a 360° one, ``flat_viewer`` the flat one beside it, ``cube_faces`` the folder of its
    multi-resolution cube when it is too wide for one image), its levels and tiling (None for
    another output)."""
    if output is None or Path(output).suffix.lower() != ".dzi":
        return None
    from .io.sinks.tiling import OVERLAP, cube_folder, dzi_levels, flat_page, tiles_folder, viewer_page

    out = Path(output)
    page, flat = viewer_page(out), flat_page(out)
    cfg = pano.config
    return {"dzi": str(out), "tiles": str(tiles_folder(out)),
            "viewer": str(page) if page.is_file() else None,
            "flat_viewer": str(flat) if flat.is_file() else None,
            "cube_faces": str(cube) if (cube := cube_folder(out)).is_dir() else None,
            "levels": len(dzi_levels(*pano.size)),
            "tile_size": cfg.tile_size if cfg is not None else None, "overlap": OVERLAP,
            "format": cfg.tile_format if cfg is not None else None}


def _fidelity_entry(f) -> dict | None:
    """An image's fidelity in the report: SSIM and covered share (see :mod:`stitcher.fidelity`)."""
    if f is None:
        return None
    j = f.to_json()
    return {"ssim": j["ssim"], "structure": j["structure"], "covered": j["covered"],
            **({"note": j["note"]} if j["note"] else {})}


def _fidelity_summary(scores: Mapping) -> dict | None:
    """The images' mean fidelity and the one that came out worst (None when none was measured)."""
    from .fidelity import overall

    o = overall(scores)
    if o is None:
        return None
    return {"mean_ssim": round(o.mean_ssim, 4), "mean_structure": round(o.mean_structure, 4),
            "mean_covered": round(o.mean_covered, 4), "worst": int(o.worst), "worst_ssim": round(o.worst_ssim, 4)}


def from_report(rep: Mapping, panorama: int = 0, base: str | os.PathLike | None = None
                ) -> tuple[Alignment, list, StitchConfig]:
    """What :func:`~stitcher.run.pipeline.compose` needs to render a panorama of a report again: its
    alignment (the ``panorama``-th of the report's ``panoramas``, 0 the main one), the image
    paths (see :meth:`Report.image_paths`; ``base`` is the report's folder) and the settings.

    Raises
    ------
    InputError
        A report of another schema version, without the geometry, with a panorama index it does
        not have, or whose images cannot be found.
    """
    r = Report.from_json(rep)
    entry = r.panorama(panorama)
    alignment = entry.alignment(r.projection)
    paths = r.image_paths(base)
    missing = [str(getattr(paths[k], "path", paths[k])) for k in entry.members
               if not Path(getattr(paths[k], "path", paths[k])).exists()]
    if missing:
        raise InputError(f"image {missing[0]} of the report was not found (looked where the report says and beside "
                         "the report)" + (f", nor {len(missing) - 1} more" if len(missing) > 1 else ""))
    return alignment, paths, r.config()

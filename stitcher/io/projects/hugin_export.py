"""A stitch's report as a Hugin project (``.pto``) that Hugin opens with its alignment intact:
cameras as lenses and yaw/pitch/roll, gains as exposure and white balance, the verified
correspondences as control points, the canvas and crop of stitcher's panorama; inputs Hugin
cannot read as stitcher did go beside it as TIFF copies.  The project model is
:mod:`stitcher.io.projects.hugin`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from ...errors import InputError
from .hugin import TO_HUGIN, ControlPoint, Project, PtoImage, PtoPanorama, write_pto
from .hugin_masks import mask_lines

__all__ = ["project_from_report", "export_project", "HUGIN_READS"]


def _pt_lens(f: float, k, size: tuple[int, int]) -> tuple[float, tuple[float, float, float]]:
    """PanoTools' ideal focal length and ``(a, b, c)`` for a camera of focal ``f``, radial
    distortion ``k`` (k1, k2, k3 of focal-normalised points) and image ``size`` (w, h).

    PanoTools gives the source radius of a direction as ``ρ P(ρ / r₀)``, ρ = f_pt n its ideal
    radius (n = tan θ), ``P(t) = a t³ + b t² + c t + d`` with ``a + b + c + d = 1`` and r₀ half the
    image's shorter side.  Written out that is a quartic in n without a constant term,
    ``A₁ n + A₂ n² + A₃ n³ + A₄ n⁴`` (A₁ = f_pt d, A₂ = c f_pt² / r₀, A₃ = b f_pt³ / r₀²,
    A₄ = a f_pt⁴ / r₀³), any of which PanoTools can hold: the constraint fixes f_pt as a root of
    ``f_pt⁴ − A₁ f_pt³ − A₂ r₀ f_pt² − A₃ r₀² f_pt − A₄ r₀³``.  Ours is ``f (n + k1 n³ + k2 n⁵ +
    k3 n⁷)``: a k1 alone is exact (A₁ = f, A₃ = f k1: only ``b``); k2, k3 are fitted by least
    squares in pixels over the image's area (out to its corners).
    """
    from ...geometry.cameras import undistort

    w, h = size
    r0 = min(w, h) / 2.0
    if not k or not any(k):
        return float(f), (0.0, 0.0, 0.0)
    k1, k2, k3 = (tuple(k) + (0.0, 0.0, 0.0))[:3]
    if not (k2 or k3):
        A = np.array([f, 0.0, f * k1, 0.0])
    else:
        corner = undistort(np.array([[np.hypot(w, h) / 2.0 / f, 0.0]]), (k1, k2, k3))[0, 0]
        if not np.isfinite(corner) or corner <= 0:
            raise InputError("the lens distortion is too strong to write as Hugin's a, b, c (it folds back within "
                             "the image)")
        n = np.linspace(0.0, corner, 400)
        target = f * n * (1.0 + n * n * (k1 + n * n * (k2 + n * n * k3)))
        weight = np.sqrt(n)  # every pixel of the image alike: a ring's area grows with its radius
        A, *_ = np.linalg.lstsq(np.c_[n, n**2, n**3, n**4] * weight[:, None], target * weight, rcond=None)
    roots = np.roots([1.0, -A[0], -A[1] * r0, -A[2] * r0**2, -A[3] * r0**3])
    real = [float(x.real) for x in roots if abs(x.imag) < 1e-9 * max(1.0, abs(x)) and x.real > 0]
    if not real:
        raise InputError("the lens distortion cannot be written as Hugin's a, b, c")
    fpt = min(real, key=lambda x: abs(x - A[0]))
    a, b, c = A[3] * r0**3 / fpt**4, A[2] * r0**2 / fpt**3, A[1] * r0 / fpt**2
    return float(fpt), (float(a), float(b), float(c))


def _vignetting_poly(vignetting) -> tuple[float, float, float] | None:
    """Hugin's (Vb, Vc, Vd) for stitcher's fall-off correction ``exp(a r² + b r⁴)`` (r = 1 at the
    corners; Hugin's radius is the same): Hugin divides by ``1 + Vb r² + Vc r⁴ + Vd r⁶``, fitted
    to ``exp(−(a r² + b r⁴))`` by least squares over r in [0, 1]."""
    if not vignetting:
        return None
    a, b = vignetting
    r2 = np.linspace(0.0, 1.0, 101)
    target = np.exp(-(a * r2 + b * r2 * r2)) - 1.0
    coef, *_ = np.linalg.lstsq(np.c_[r2, r2**2, r2**3], target, rcond=None)
    return tuple(float(v) for v in coef)


def _canvas(rep, ref_camera) -> tuple[PtoPanorama, np.ndarray, float]:
    """The ``p`` line of a report's panorama, the rotation from stitcher's world to the project's
    (3, 3), and the shift (pixels, at most a quarter) Hugin's canvas leaves against stitcher's.

    The project's canvas shows exactly stitcher's panorama (after its crop): Hugin's canvas is
    centred on its world's axis, so it is made large enough around that axis and cropped to the
    panorama (S).  Periodic projections turn the world about its vertical so that stitcher's first
    column is Hugin's; the plane's world is the reference camera's, whose axis may fall between
    pixels: a canvas of even or odd size puts it there, or within a quarter pixel (other --scale).
    """
    name = rep.projection
    if name not in TO_HUGIN:
        raise InputError(f"a {name} panorama has no Hugin projection to write")
    width, height = (int(v) for v in rep.size)
    scale = float(rep.scale)
    x, y = (rep.crop[0], rep.crop[1]) if rep.crop else (0, 0)
    u0 = float(rep.offset[0]) + x / scale  # projection coordinates of the panorama's pixel (0, 0)
    v0 = float(rep.offset[1]) + y / scale
    world = np.eye(3)
    shift = 0.0
    if name in ("cylindrical", "spherical"):
        full = bool(rep.full_turn) and abs(width - 2 * math.pi * scale) < 0.5
        W = width
        hfov = 360.0 if full else math.degrees(W / scale)
        if hfov > 360.0 + 1e-9:
            raise InputError("the panorama is wider than a full turn; it cannot be written as a Hugin project")
        # Hugin's column c shows longitude (c − (W − 1)/2)/scale: turn the world so that it is ours
        turn = u0 + (W - 1) / (2.0 * scale)
        c, s = math.cos(-turn), math.sin(-turn)
        world = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        top, H, _ = _centred(v0 * scale, height)  # a whole number: stitcher's rows start on whole pixels
        crop = (0, W, top, top + height)
    elif name == "stereographic":
        (left, W, _), (top, H, _) = _centred(u0 * scale, width), _centred(v0 * scale, height)
        hfov = math.degrees(4 * math.atan((W / 2.0) / (2 * scale)))
        crop = (left, left + width, top, top + height)
    else:  # the plane of the reference camera: its frame is the project's world
        K, R = ref_camera
        world = np.asarray(R)
        F = scale * K[0, 0]
        # where our first column and row lie from the reference's axis, Hugin's canvas centre
        (left, W, sx), (top, H, sy) = (_centred((u0 - K[0, 2]) * scale, width),
                                       _centred((v0 - K[1, 2]) * scale, height))
        shift = float(np.hypot(sx, sy))
        hfov = math.degrees(2 * math.atan((W / 2.0) / F))
        crop = (left, left + width, top, top + height)
    if crop == (0, W, 0, H):
        crop = None
    return PtoPanorama(TO_HUGIN[name], W, H, hfov, crop), world, shift


def _centred(start: float, length: int) -> tuple[int, int, float]:
    """For a run of ``length`` pixels whose first lies ``start`` pixels (any real) from the centre
    of a canvas: ``(first pixel, canvas size, shift)`` of the smallest canvas holding the run, the
    run's first pixel on it, and what is left over (a canvas of odd size has its centre on a pixel,
    of even size between two: the one that leaves less, at most a quarter pixel)."""
    odd = round(start)
    even = math.floor(start) + 0.5  # a canvas of even size: its centre lies half a pixel from one
    best = min((abs(start - odd), odd), (abs(start - even), even))
    s0 = best[1]
    half = max(-s0, s0 + length - 1, 0.0)  # the canvas's centre must be this far from either end
    size = int(round(2 * half + 1))  # odd for a whole s0, even for a half one
    return int(round((size - 1) / 2.0 + s0)), size, float(start - s0)


def project_from_report(rep: Mapping, panorama: int = 0, base: str | os.PathLike | None = None,
                        report_dir: str | os.PathLike | None = None,
                        image_paths: Mapping[int, str] | None = None) -> tuple[Project, list[str]]:
    """A stitch's report (:func:`stitcher.report.report`) as a Hugin :class:`Project`, and notes
    on what the project cannot hold.

    Parameters
    ----------
    rep : mapping
        The report (as written by ``stitcher stitch --report``).
    panorama : int
        Which of the report's panoramas (0: the main one).
    base : path, optional
        The folder the project file goes to: image paths are written relative to it (absolute
        when on another drive).
    report_dir : path, optional
        The report's folder, where its images are looked for when they are not where it says.
    image_paths : mapping int → str, optional
        The file to name for these images (report index → path as written in the project) in
        place of the report's: copies Hugin can read (:func:`export_project`).

    Raises
    ------
    InputError
        A report of another schema version, a homography-model panorama (Hugin describes cameras;
        its mosaic mode models a camera moving over a plane, which the homographies do not give),
        a projection Hugin lacks.
    """
    from ...geometry.lenses import matrix_to_ypr
    from ...report import Report

    r = Report.from_json(rep)
    entry = r.panorama(panorama)
    if entry.model != "rotation":
        raise InputError(
            "this panorama was aligned by homographies (a flat scene, a scan, or --model homography): a Hugin project "
            "describes cameras turning about one point (lens, yaw, pitch, roll), and Hugin's mosaic mode (TrX, TrY, "
            "TrZ) a camera moving over a plane, which a set of homographies does not determine; stitch it with "
            "--model rotation to export it, or render it with stitcher compose --from-report")
    if panorama != 0:
        raise InputError("only the main panorama of a report (--panorama 1) can be exported: the report keeps the "
                         "canvas of that one; compose the other with stitcher compose --from-report --panorama N "
                         "--report to get a report of its own, and export that")
    notes: list[str] = []
    cams = entry.cameras or {}
    members = list(entry.members)
    paths = r.image_paths(report_dir)
    sizes = {}
    for k in members:
        size = r.images[k].size
        if size is None:  # a report written before images' sizes were kept: the file's header
            size = _image_size(paths[k])
        sizes[k] = (int(size[0]), int(size[1]))
    ref = entry.reference
    K_ref = np.asarray(cams[str(ref)]["K"])
    R_ref = np.asarray(cams[str(ref)]["R"])
    pline, world, shift = _canvas(r, (K_ref, R_ref))
    if shift > 1e-3:
        notes.append(f"Hugin's flat canvas is centred on the reference camera's axis: the project's panorama lies "
                     f"{shift:.2f} px from stitcher's (a whole-pixel crop)")
    if entry.warp == "local":
        notes.append("the panorama's local warps (parallax) are left out: Hugin has no such model, so the project "
                     "holds the global cameras")
    image_paths = image_paths or {}
    if any(r.images[k].frame is not None and k not in image_paths for k in members):
        notes.append("a video's keyframes are written as the video's file name with the frame number; Hugin reads "
                     "image files, so extract the frames first")
    gains = {k: r.images[k].gains for k in members}
    vig = _vignetting_poly(r.vignetting)
    base = Path(base) if base is not None else None
    lenses: dict[tuple, int] = {}
    images = []
    index = {k: n for n, k in enumerate(members)}
    for n, k in enumerate(members):
        cam = cams[str(k)]
        K, R = np.asarray(cam["K"]), np.asarray(cam["R"])
        w, h = sizes[k]
        fpt, abc = _pt_lens(float(K[0, 0]), cam.get("distortion"), (w, h))
        d, e = float(K[0, 2] - (w - 1) / 2.0), float(K[1, 2] - (h - 1) / 2.0)
        yaw, pitch, roll = matrix_to_ypr(R @ world.T)
        values = {"f": 0, "v": math.degrees(2 * math.atan((w / 2.0) / fpt)), "a": abc[0], "b": abc[1], "c": abc[2],
                  "d": d, "e": e, "g": 0.0, "t": 0.0, "y": yaw, "p": pitch, "r": roll, "Rt": 1,
                  "Ra": 0.0, "Rb": 0.0, "Rc": 0.0, "Rd": 0.0, "Re": 0.0,
                  "TrX": 0.0, "TrY": 0.0, "TrZ": 0.0, "Tpy": 0.0, "Tpp": 0.0, "j": 0,
                  "Va": 1.0, "Vb": 0.0, "Vc": 0.0, "Vd": 0.0, "Vx": 0.0, "Vy": 0.0, "Vm": 5}
        values.update(_exposure(gains.get(k)))
        if vig is not None:
            values.update({"Vb": vig[0], "Vc": vig[1], "Vd": vig[2]})
        # one lens for the images with the same size, focal length, distortion and centre
        key = (w, h) + tuple(round(values[x], 9) for x in ("v", "a", "b", "c", "d", "e"))
        links = {}
        if key in lenses:
            links = {x: lenses[key] for x in ("v", "a", "b", "c", "d", "e", "g", "t")}
            if vig is not None:
                links.update({x: lenses[key] for x in ("Vb", "Vc", "Vd", "Vx", "Vy")})
        else:
            lenses[key] = n
        path = image_paths.get(k) or _relative(paths[k], base, r.images[k].frame)
        images.append(PtoImage(path, w, h, values, links))
    cps = []
    for p in r.pairs:
        if p.verified and p.i in index and p.j in index and p.control_points:
            cps.extend(ControlPoint(index[p.i], index[p.j], *pt) for pt in p.control_points)
    if not cps:
        notes.append("the report holds no control points (it was written before they were kept): Hugin can find "
                     "its own with cpfind")
    # the optimiser may turn every image but the reference, and refine the lenses' field of view
    opt = [("v", n) for n in sorted(set(lenses.values()))]
    for n, k in enumerate(members):
        if k != ref:
            opt += [("y", n), ("p", n), ("r", n)]
    project = Project(pline, tuple(images), tuple(cps), tuple(opt), (), index[ref],
                      (("blender", "enblend"), ("remapper", "nona"), ("optimizerMasterSwitch", "1"),
                       ("optimizerPhotoMasterSwitch", "0")))
    return project, notes


#: The image files Hugin's tools read as stitcher reads them (vigra's codecs; Hugin applies no EXIF
#: orientation to the pixels): other inputs go into an exported project as TIFF copies.
HUGIN_READS = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def _needs_copy(path) -> bool:
    """Whether Hugin would not see the pixels stitcher read from ``path``: a format it lacks
    (HEIC, AVIF, WebP, camera raws, a video's frame) or a photo turned by its EXIF orientation."""
    from ..read.exif import exif_orientation

    if getattr(path, "frame", None) is not None or not isinstance(path, (str, os.PathLike)):
        return True
    p = Path(path)
    if p.suffix.lower() not in HUGIN_READS:
        return True
    try:
        return exif_orientation(p) != 1
    except Exception:  # no readable EXIF: the file as it is
        return False


def export_project(rep: Mapping, pto: str | os.PathLike, panorama: int = 0,
                   report_dir: str | os.PathLike | None = None, protect: tuple = (),
                   masks: Mapping | None = None) -> tuple[Project, list[str]]:
    """Write a report's panorama as a Hugin project at ``pto`` (:func:`project_from_report`).

    Images Hugin cannot read as stitcher read them (:func:`_needs_copy`: HEIC, AVIF, camera raws
    as developed with the report's ``--raw`` mode, a video's keyframes, photos turned by EXIF) are
    written as TIFF copies in the folder ``<project name>_images`` beside it, and the project
    names the copies; with a 16-bit copy among them, 8-bit images are copied at 16 bits too
    (Hugin renders one pixel type per project).  ``masks``: per image (the report's index) its
    keep and remove regions ((h, w) bool or None each), written as ``k`` lines (include, exclude:
    :func:`~.hugin_masks.mask_lines`).  Returns the project and the notes on what it cannot hold.
    """
    from ...report import Report
    from ..sinks.output import write_image
    from ..read.readers import as_image

    pto = Path(pto)
    r = Report.from_json(rep)
    members = list(r.panorama(panorama).members)
    paths = r.image_paths(report_dir)
    need = [k for k in members if _needs_copy(paths[k])]
    pixels = {}
    if need:
        # Hugin's tools take one pixel type for a whole project: an 8-bit photo beside a 16-bit raw
        # is copied too, at 16 bits (×257, the same picture)
        pixels = {k: as_image(paths[k], k, r.config().read_options).pixels for k in members}
        if any(a.dtype == np.uint16 for a in pixels.values()):
            need = [k for k in members if k in need or pixels[k].dtype == np.uint8]
            pixels = {k: a.astype(np.uint16) * 257 if a.dtype == np.uint8 else a for k, a in pixels.items()}
    folder = pto.parent / f"{pto.stem}_images"
    copies, used = {}, set()
    for k in need:
        name = Path(r.images[k].path).stem
        if r.images[k].frame is not None:
            name += f"_frame{int(r.images[k].frame)}"
        if name.lower() in used:  # IMG_0001.HEIC beside IMG_0001.DNG
            name += f"_{k}"
        used.add(name.lower())
        copies[k] = folder / f"{name}.tif"
    # the project first: a report it cannot hold is refused before any copy is written
    project, notes = project_from_report(rep, panorama, base=pto.parent, report_dir=report_dir,
                                         image_paths={k: os.path.relpath(d, pto.parent) for k, d in copies.items()})
    if masks:  # the project's images are the panorama's members, in order
        at = {k: n for n, k in enumerate(members)}
        lines = mask_lines({at[k]: m[0] for k, m in masks.items() if k in at and m[0] is not None},
                           {at[k]: m[1] for k, m in masks.items() if k in at and m[1] is not None})
        project = replace(project, masks=tuple(lines))
    for k, dest in copies.items():
        folder.mkdir(parents=True, exist_ok=True)
        write_image(dest, pixels[k], protect=protect)
    if copies:
        notes.append(f"Hugin reads none of HEIC, AVIF, WebP, camera raws or video frames, nor turns photos by their "
                     f"EXIF orientation: {len(copies)} image(s) were written as TIFF copies to {folder} for the project")
    write_pto(pto, project, protect=protect)
    return project, notes


def _exposure(gain) -> dict:
    """Hugin's Eev, Er, Eb for stitcher's gains (per channel, multiplying the pixel values):
    with a linear response (``Rt1``, which the project sets) Hugin multiplies by
    ``2^(Eev − E)`` and divides red by Er and blue by Eb, so Eev = log₂ of the green gain and Er,
    Eb the green gain over the red and blue ones."""
    if not gain:
        return {"Eev": 0.0, "Er": 1.0, "Eb": 1.0}
    g = [float(v) for v in gain]
    if len(g) == 1:
        return {"Eev": math.log2(g[0]), "Er": 1.0, "Eb": 1.0}
    return {"Eev": math.log2(g[1]), "Er": g[1] / g[0], "Eb": g[1] / g[2]}


def _relative(path, base: Path | None, frame) -> str:
    p = Path(getattr(path, "path", path))
    text = str(p)
    if base is not None:
        try:
            text = os.path.relpath(p.resolve(), base.resolve())
        except ValueError:  # another drive: absolute
            text = str(p.resolve())
    if frame is not None:
        text += f"#frame{int(frame)}"
    return text.replace('"', "")


def _image_size(path) -> tuple[int, int]:
    """An image file's (width, height) as shown (its EXIF orientation applied)."""
    from ..read.readers import read_image

    p = Path(getattr(path, "path", path))
    if not p.exists():
        raise InputError(f"image {p} of the report was not found: its size is needed for the project")
    img = read_image(p)
    return img.shape[1], img.shape[0]



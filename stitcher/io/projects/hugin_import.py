"""A Hugin project (``.pto``) as what :func:`~stitcher.run.pipeline.compose` needs to render it: an
:class:`~stitcher.types.Alignment` of :class:`~stitcher.geometry.lenses.LensCamera` transforms,
the projection and canvas of its ``p`` line, and the images with the project's exposure,
vignetting and crop applied as they are read.  The project model is
:mod:`stitcher.io.projects.hugin`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ...errors import InputError
from .hugin import LENS_NAMES, OTHER_PROJECTIONS, PANORAMA_PROJECTIONS, Project, PtoImage, PtoPanorama
from .hugin_masks import parse_masks, project_masks

__all__ = ["layout_from_project", "Layout", "ProjectImage", "EMOR_GAMMA"]


#: The response curve assumed for photos when a project gives Hugin's EMoR response (stitcher
#: does not carry the EMoR basis), used only to turn the project's exposure and vignetting into
#: gains; a linear response (Rt1) is exact.  γ 1.7 came out closest to nona's renderings of the EMoR
#: mean curve and of curves Hugin fitted to real photos (``python -m benchmarks hugin --part
#: response``: within 4.1 levels at exposures up to ±1 EV apart, where 2.2 was 11.8 levels off).
EMOR_GAMMA = 1.7


@dataclass(frozen=True)
class ProjectImage:
    """One image of a project as :func:`~stitcher.io.read.readers.as_image` reads it: the file, then
    the project's photometric correction (``gains`` per channel, applied in the response's linear
    space with ``gamma``; the radial ``vignetting`` (Vb, Vc, Vd, Vx, Vy) divided out) and its crop
    (``crop`` l, r, t, b, an ``ellipse`` for a circular fisheye) as an alpha channel."""

    path: Path
    size: tuple[int, int]
    gains: tuple[float, ...] | None = None
    gamma: float = 1.0
    vignetting: tuple[float, ...] | None = None
    crop: tuple[int, int, int, int] | None = None
    ellipse: bool = False

    def read(self, index: int, options=None):
        """The image as the project shows it (an :class:`~stitcher.io.read.image.Image`)."""
        from ..read.readers import ReadOptions, read_image

        img = read_image(self.path, index, options or ReadOptions())
        h, w = img.shape
        if (w, h) != tuple(self.size):
            raise InputError(f"{img.label}: the project gives it as {self.size[0]}x{self.size[1]}, but the file is "
                             f"{w}x{h}; the project was made with other images")
        pixels = img.pixels
        if self.gains is not None or self.vignetting is not None:
            pixels = _corrected(pixels, self.gains, self.gamma, self.vignetting)
        if self.crop is not None:
            pixels = _with_crop(pixels, self.crop, self.ellipse)
        return replace(img, pixels=pixels)


def _corrected(pixels: np.ndarray, gains, gamma: float, vignetting) -> np.ndarray:
    """Pixels through the project's exposure (per-channel gains) and vignetting (divided out),
    both in linear light.  With the response a power γ, decoding, multiplying by g / v and
    encoding again is multiplying the encoded pixel by (g / v)^(1/γ), then clipping at white: no
    power of the pixels themselves, only of the per-pixel vignetting factor (one pass per channel
    through OpenCV, which rounds and saturates)."""
    import cv2

    has_alpha = pixels.ndim == 3 and pixels.shape[2] in (2, 4)
    colour = pixels[..., :-1] if has_alpha else pixels
    planes = [colour] if colour.ndim == 2 else [np.ascontiguousarray(colour[..., c]) for c in range(colour.shape[2])]
    inv = 1.0 / gamma
    g = [1.0] * len(planes) if gains is None else [float(x) ** inv for x in gains]
    if len(g) != len(planes):
        g = [g[len(g) // 2]] * len(planes)
    h, w = pixels.shape[:2]
    if vignetting is not None:
        vb, vc, vd, vx, vy = vignetting
        norm = np.float32((w / 2) ** 2 + (h / 2) ** 2)
        dx = (np.arange(w, dtype=np.float32) - np.float32((w - 1) / 2 + vx)) ** 2 / norm
        dy = (np.arange(h, dtype=np.float32) - np.float32((h - 1) / 2 + vy)) ** 2 / norm
        r2 = dy[:, None] + dx[None, :]
        v = np.maximum(1.0 + r2 * (np.float32(vb) + r2 * (np.float32(vc) + r2 * np.float32(vd))), np.float32(1e-3))
        factor = cv2.pow(v, -inv)
    else:
        factor = np.ones((h, w), np.float32)
    depth = {np.dtype(np.uint8): cv2.CV_8U, np.dtype(np.uint16): cv2.CV_16U}.get(pixels.dtype)
    if depth is None:  # float pixels in [0, 1]
        out = [np.clip(p.astype(np.float32) * factor * np.float32(gc), 0.0, 1.0) for p, gc in zip(planes, g)]
    else:
        out = [cv2.multiply(p, factor, scale=gc, dtype=depth) for p, gc in zip(planes, g)]
    if has_alpha:
        out.append(pixels[..., -1])
    return out[0] if len(out) == 1 else np.dstack(out).astype(pixels.dtype, copy=False)


def _with_crop(pixels: np.ndarray, crop, ellipse: bool) -> np.ndarray:
    """The pixels with an alpha channel that keeps only the crop (l, r, t, b): a rectangle, or the
    ellipse inside it (a circular fisheye's image circle)."""
    h, w = pixels.shape[:2]
    white = {np.dtype(np.uint8): 255, np.dtype(np.uint16): 65535}.get(pixels.dtype, 1.0)
    left, right, top, bottom = crop
    ys, xs = np.ogrid[0:h, 0:w]
    if ellipse:
        cx, cy = (left + right - 1) / 2.0, (top + bottom - 1) / 2.0
        rx, ry = max((right - left) / 2.0, 1e-9), max((bottom - top) / 2.0, 1e-9)
        keep = ((xs - cx) / rx) ** 2 + ((ys - cy) / ry) ** 2 <= 1.0
    else:
        keep = (xs >= left) & (xs < right) & (ys >= top) & (ys < bottom)
    alpha = np.where(keep, white, 0).astype(pixels.dtype)
    if pixels.ndim == 2:
        return np.stack([pixels, alpha], axis=2)
    if pixels.shape[2] in (2, 4):
        return np.concatenate([pixels[..., :-1], np.minimum(pixels[..., -1:], alpha[..., None])], axis=2)
    return np.concatenate([pixels, alpha[..., None]], axis=2)


@dataclass(frozen=True)
class Layout:
    """What :func:`~stitcher.run.pipeline.compose` needs to render a project: the images
    (:class:`ProjectImage`), their alignment, the projection and canvas of the ``p`` line, and
    notes on what was left out or approximated; ``keep`` and ``remove``: the project's masks
    (``k`` lines, :mod:`.hugin_masks`), per image index its region ((h, w) bool)."""

    images: tuple
    alignment: object
    projection: object
    canvas: object
    notes: tuple = ()
    names: tuple = ()
    keep: dict = field(default_factory=dict)
    remove: dict = field(default_factory=dict)


def layout_from_project(project: Project, base: str | os.PathLike) -> Layout:
    """How to render a project (see :class:`Layout`); ``base`` is the project file's folder (its
    image paths are relative to it).

    Raises
    ------
    InputError
        What stitcher cannot render, named: a panorama projection it lacks, a lens it lacks
        (panoramic, equirectangular or mirror inputs), translation (mosaic mode) or tilt
        parameters, shear, stacks (brackets merged as HDR or fused), images that are not found.
        Masks and flat-field vignetting are ignored, with a note.
    """
    from ...compositing.warping import Canvas
    from ...geometry.lenses import LENSES, LensCamera, lens_focal, ypr_to_matrix
    from ...geometry.projections import (
        CylindricalProjection,
        PlaneProjection,
        SphericalProjection,
        StereographicProjection,
    )
    from ...types import Alignment

    p = project.panorama
    if p.projection not in PANORAMA_PROJECTIONS:
        what = OTHER_PROJECTIONS.get(p.projection, f"projection {p.projection}")
        raise InputError(f"the project's panorama is {what} (p f{p.projection}), a projection stitcher does not "
                         "render; it renders rectilinear (f0), cylindrical (f1), equirectangular (f2) and "
                         "stereographic (f4): change the projection in Hugin, or render it with nona")
    if p.mode == 1:
        raise InputError("the project's output is HDR (p R1), which stitcher does not merge: set the output to LDR "
                         "(R0) in Hugin")
    notes = []
    base = Path(base)
    stacks = [k for k, im in enumerate(project.images) if "j" in im.links]
    if stacks:
        raise InputError(f"the project stacks images (bracketed exposures: image {stacks[0]} is in the stack of image "
                         f"{project.images[stacks[0]].links['j']}), which Hugin merges or fuses; stitcher does not: "
                         "remove the stacks' extra exposures from the project")
    sources, transforms, names = [], {}, []
    for k, im in enumerate(project.images):
        label = f"image {k} ({Path(im.path).name})"
        lens = int(im["f"])
        if lens not in LENSES:
            what = LENS_NAMES.get(lens, f"lens type {lens}")
            raise InputError(f"{label} is a {what} image (i f{lens}), which stitcher does not read as a lens; it reads "
                             "rectilinear (f0), circular and full-frame fisheye (f2, f3), orthographic (f8), "
                             "stereographic (f10) and equisolid (f21) lenses")
        moved = [n for n in ("TrX", "TrY", "TrZ", "Tpy", "Tpp", "TiX", "TiY", "TiZ", "TiS") if abs(float(im[n])) > 1e-12]
        if moved:
            raise InputError(f"{label} has {', '.join(moved)} (Hugin's mosaic mode: the camera moves over a plane), "
                             "which stitcher's rotating cameras do not model: optimise the project for rotation only")
        shear = [n for n in ("g", "t") if abs(float(im[n])) > 1e-12]
        if shear:
            raise InputError(f"{label} has lens shear {', '.join(shear)} (scanned film), which stitcher does not model: "
                             "set g and t to 0 in the project")
        path = Path(im.path)
        if not path.is_absolute():
            path = base / path
        if not path.exists():
            raise InputError(f"{label}: the file {path} the project names was not found")
        w, h = im.width, im.height
        R = ypr_to_matrix(float(im["y"]), float(im["p"]), float(im["r"]))
        hfov = float(im["v"])
        if not 0 < hfov < (180 if lens == 0 else 360):
            raise InputError(f"{label}: a field of view of {hfov:g}° for a {LENSES[lens][0]} lens")
        transforms[k] = LensCamera(R, (w, h), lens, lens_focal(lens, w, hfov), (float(im["a"]), float(im["b"]),
                                                                               float(im["c"])),
                                   (float(im["d"]), float(im["e"])))
        sources.append(_photometric(im, path, p, lens, notes, label))
        names.append(path.name)
    projection, canvas = _layout_canvas(p, PlaneProjection, CylindricalProjection, SphericalProjection,
                                        StereographicProjection, Canvas)
    ref = project.reference if 0 <= project.reference < len(project.images) else 0
    alignment = Alignment(ref, tuple(range(len(project.images))), transforms, projection.name, model="rotation",
                          note="a Hugin project's geometry")
    keep, remove = project_masks(parse_masks(project.masks, len(project.images)),
                                 [(im.width, im.height) for im in project.images],
                                 [im.links.get("v", k) for k, im in enumerate(project.images)])
    return Layout(tuple(sources), alignment, projection, canvas, tuple(dict.fromkeys(notes)), tuple(names),
                  keep, remove)


def _photometric(im: PtoImage, path: Path, p: PtoPanorama, lens: int, notes: list, label: str) -> ProjectImage:
    """The image's photometric correction and crop, as the project gives them."""
    linear = int(im["Rt"]) == 1
    gamma = 1.0 if linear else EMOR_GAMMA
    ev = float(im["Eev"]) - p.exposure
    er, eb = float(im["Er"]), float(im["Eb"])
    if not (er > 0 and eb > 0):
        raise InputError(f"{label}: a white balance of Er{er:g} Eb{eb:g} (both must be more than 0)")
    gains = None
    if abs(ev) > 1e-9 or abs(er - 1) > 1e-9 or abs(eb - 1) > 1e-9:
        g = 2.0 ** ev
        gains = (g / er, g, g / eb)
        if not linear:
            notes.append(f"the project's exposure and white balance are applied through a {EMOR_GAMMA:g} gamma in "
                         "place of Hugin's EMoR response curve; stitcher's exposure compensation evens out the rest")
    vig = None
    mode = int(im["Vm"])
    coeffs = (float(im["Vb"]), float(im["Vc"]), float(im["Vd"]))
    if mode & 1 and any(abs(c) > 1e-12 for c in coeffs):
        va = float(im["Va"]) or 1.0
        vig = tuple(c / va for c in coeffs) + (float(im["Vx"]), float(im["Vy"]))
        if not mode & 4:
            notes.append("the project's vignetting correction is additive (Vm1); stitcher divides it out (as Vm5 does)")
    if mode & 2:
        notes.append("the project's flat-field vignetting correction (Vm2, a calibration image) is ignored")
    crop = im.values.get("S") or im.values.get("C")
    w, h = im.width, im.height
    if crop is not None and tuple(crop) == (0, w, 0, h):
        crop = None
    return ProjectImage(path, (w, h), gains, gamma, vig, None if crop is None else tuple(crop), lens == 2)


def _layout_canvas(p: PtoPanorama, Plane, Cylinder, Sphere, Stereo, Canvas):
    """The projection and canvas of a ``p`` line: Hugin's canvas pixel (c, r) shows the world
    direction at its projection's coordinates ``((c, r) − centre) / scale``, the centre at
    ``((W − 1) / 2, (H − 1) / 2)``; the canvas here is the crop of it."""
    W, H = p.width, p.height
    if W < 1 or H < 1:
        raise InputError(f"the project's canvas is {W}x{H} pixels (p line w, h): give it a size in Hugin")
    if not (math.isfinite(p.hfov) and p.hfov > 0):
        raise InputError(f"the project's panorama is {p.hfov:g}° across (p line v): it must be more than 0°")
    v = math.radians(p.hfov)
    left, right, top, bottom = p.crop or (0, W, 0, H)
    left, top = max(0, left), max(0, top)
    right, bottom = min(W, right), min(H, bottom)
    if right <= left or bottom <= top:
        raise InputError(f"the project's crop S{','.join(map(str, p.crop or (0, W, 0, H)))} leaves nothing of its "
                         f"{W}x{H} canvas")
    name = PANORAMA_PROJECTIONS[p.projection]
    if name == "plane":
        if not 0 < p.hfov < 180:
            raise InputError(f"a rectilinear panorama of {p.hfov:g}° across (it must be under 180°)")
        F = (W / 2.0) / math.tan(v / 2.0)
        projection = Plane(to_plane=np.diag([F, F, 1.0]))
        scale = 1.0
    elif name == "stereographic":
        if not p.hfov < 360:
            raise InputError(f"a stereographic panorama of {p.hfov:g}° across (it must be under 360°)")
        scale = (W / 2.0) / (2.0 * math.tan(v / 4.0))
        projection = Stereo()
    else:
        if not 0 < p.hfov <= 360:
            raise InputError(f"a {name} panorama of {p.hfov:g}° across (at most 360°)")
        scale = W / v
        projection = Cylinder() if name == "cylindrical" else Sphere()
    cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
    wrap = name in ("cylindrical", "spherical") and abs(p.hfov - 360.0) < 1e-9 and (left, right) == (0, W)
    canvas = Canvas(((left - cx) / scale, (top - cy) / scale), right - left, bottom - top, float(scale), wrap)
    return projection, canvas

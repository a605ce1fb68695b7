"""Hugin (and PTGui) project files, ``.pto``: the project as data, its parser and its writer.

A project is a ``p`` line (the panorama: projection, canvas size, field of view, crop, exposure),
one ``i`` line per image (its lens: projection, field of view, ``a, b, c`` distortion, ``d, e``
shift; yaw, pitch, roll; exposure, white balance, response, vignetting; crop), ``c`` lines
(control points), ``v`` lines (what Hugin's optimiser may change) and ``k`` lines (masks).  An
image parameter written ``=N`` is linked to image N's (a shared lens, a stack).

* :func:`read_pto` / :func:`format_pto` / :func:`write_pto` — the file and :class:`Project` (here).
* :func:`~stitcher.io.projects.hugin_export.project_from_report` — a stitch's report as a project Hugin opens with its alignment
  intact (cameras as lenses and yaw/pitch/roll, gains as exposure and white balance, the verified
  correspondences as control points, the canvas and crop of stitcher's panorama).
* :func:`~stitcher.io.projects.hugin_import.layout_from_project` — what :func:`~stitcher.run.pipeline.compose` needs to render a
  project: an :class:`~stitcher.types.Alignment` of :class:`~stitcher.geometry.lenses.LensCamera`
  transforms, the projection and canvas of its ``p`` line, and the images with the project's
  exposure, vignetting and crop applied as they are read.

The geometry follows PanoTools exactly (:mod:`stitcher.geometry.lenses`); the tests check it
against Hugin's own ``pano_trafo`` and ``nona``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputError

__all__ = ["Project", "PtoImage", "PtoPanorama", "ControlPoint", "read_pto", "parse_pto", "format_pto",
           "write_pto", "PANORAMA_PROJECTIONS", "TO_HUGIN", "OTHER_PROJECTIONS", "LENS_NAMES"]

#: Hugin's panorama projections (p line ``f``) that stitcher renders, by code: our projection name.
PANORAMA_PROJECTIONS = {0: "plane", 1: "cylindrical", 2: "spherical", 4: "stereographic"}
#: Our projection names → Hugin's code.
TO_HUGIN = {v: k for k, v in PANORAMA_PROJECTIONS.items()}
#: Names of Hugin's other panorama projections, for messages.
OTHER_PROJECTIONS = {3: "full-frame fisheye", 5: "Mercator", 6: "transverse Mercator", 7: "sinusoidal",
                      8: "Lambert cylindrical equal area", 9: "Lambert equal area azimuthal", 10: "Albers equal area conic",
                      11: "Miller cylindrical", 12: "Panini", 13: "architectural", 14: "orthographic", 15: "equisolid",
                      16: "equirectangular Panini", 17: "biplane", 18: "triplane", 19: "general Panini",
                      20: "Thoby", 21: "Hammer-Aitoff"}
LENS_NAMES = {1: "panoramic (cylindrical)", 4: "equirectangular", 7: "mirror", 20: "Thoby fisheye"}

#: The image line's parameters by name (longest first, so ``Eev`` is not read as ``E``), with
#: their defaults.  Names not listed are kept as they are written (``extra``).
_I_KEYS = ("Eev", "Er", "Eb", "Ra", "Rb", "Rc", "Rd", "Re", "Rt", "Va", "Vb", "Vc", "Vd", "Vx", "Vy", "Vm", "Vf",
           "TrX", "TrY", "TrZ", "Tpy", "Tpp", "TiX", "TiY", "TiZ", "TiS", "Te0", "Te1", "Te2", "Te3",
           "w", "h", "f", "v", "y", "p", "r", "a", "b", "c", "d", "e", "g", "t", "j", "n", "S", "C")
_I_DEFAULTS = {"f": 0, "v": 50.0, "y": 0.0, "p": 0.0, "r": 0.0, "a": 0.0, "b": 0.0, "c": 0.0, "d": 0.0, "e": 0.0,
               "g": 0.0, "t": 0.0, "Eev": 0.0, "Er": 1.0, "Eb": 1.0, "Rt": 0, "Va": 1.0, "Vb": 0.0, "Vc": 0.0,
               "Vd": 0.0, "Vx": 0.0, "Vy": 0.0, "Vm": 0, "Ra": 0.0, "Rb": 0.0, "Rc": 0.0, "Rd": 0.0, "Re": 0.0,
               "TrX": 0.0, "TrY": 0.0, "TrZ": 0.0, "Tpy": 0.0, "Tpp": 0.0, "TiX": 0.0, "TiY": 0.0, "TiZ": 0.0,
               "TiS": 0.0, "j": 0}
_P_KEYS = ("f", "w", "h", "v", "E", "R", "S", "n", "k", "T", "P", "b", "d")
#: Parameters Hugin may link between images ("=N").
_LINKABLE = ("v", "a", "b", "c", "d", "e", "g", "t", "Ra", "Rb", "Rc", "Rd", "Re", "Va", "Vb", "Vc", "Vd", "Vx", "Vy",
             "y", "p", "r", "j", "Eev", "Er", "Eb", "TrX", "TrY", "TrZ", "Tpy", "Tpp")


# --------------------------------------------------------------------------------------------
# The project as data
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PtoPanorama:
    """The ``p`` line: ``projection`` (Hugin's code), ``width`` × ``height`` canvas, ``hfov``
    (degrees across the canvas's width), ``crop`` (left, right, top, bottom; right and bottom
    exclusive) or None, ``exposure`` (E, the output's EV), ``mode`` (R: 0 LDR, 1 HDR),
    ``output`` (n: the format string), ``extra`` other parameters as written."""

    projection: int = 2
    width: int = 3000
    height: int = 1500
    hfov: float = 360.0
    crop: tuple[int, int, int, int] | None = None
    exposure: float = 0.0
    mode: int = 0
    output: str = "TIFF_m c:LZW r:CROP"
    extra: tuple = ()


@dataclass(frozen=True)
class PtoImage:
    """An ``i`` line, links resolved: ``values`` by parameter name (:data:`_I_KEYS`; defaults for
    those not written), ``links`` the names written ``=N`` (name → N), ``path`` the image's file
    as written, ``extra`` parameters stitcher does not know, as written."""

    path: str
    width: int
    height: int
    values: Mapping = field(default_factory=dict)
    links: Mapping = field(default_factory=dict)
    extra: tuple = ()

    def __getitem__(self, name: str):
        return self.values.get(name, _I_DEFAULTS.get(name))


@dataclass(frozen=True)
class ControlPoint:
    """A ``c`` line: image ``i``'s pixel (x, y) and image ``j``'s (X, Y) show the same point
    (``kind`` 0: a point; 1, 2: a vertical or horizontal line)."""

    i: int
    j: int
    x: float
    y: float
    X: float
    Y: float
    kind: int = 0


@dataclass(frozen=True)
class Project:
    """A Hugin project: panorama, images, control points, the variables to optimise (``v``
    lines: (name, image)), masks (``k`` lines, as written), the optimiser's reference image, and
    the ``#hugin_`` settings (name → value, as written)."""

    panorama: PtoPanorama
    images: tuple[PtoImage, ...]
    control_points: tuple[ControlPoint, ...] = ()
    optimise: tuple[tuple[str, int], ...] = ()
    masks: tuple[str, ...] = ()
    reference: int = 0
    settings: tuple[tuple[str, str], ...] = ()


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
_TOKEN = re.compile(r'\S*?"[^"]*"|\S+')


def _tokens(line: str) -> list[str]:
    return _TOKEN.findall(line)[1:]


def _split(token: str, keys: Sequence[str]) -> tuple[str, str]:
    for k in keys:  # longest first, and case matters: Eev is not E, Vb is not v
        if token.startswith(k):
            return k, token[len(k):]
    m = re.match(r"([A-Za-z]+)(.*)", token)
    return (m.group(1), m.group(2)) if m else (token, "")


def _number(text: str, what: str):
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{what}: {text!r} is not a finite number")
    return int(v) if v.is_integer() and re.fullmatch(r"[-+]?\d+", text) else v


def _quoted(text: str) -> str:
    return text[1:-1] if len(text) >= 2 and text[0] == text[-1] == '"' else text


def _crop(text: str, what: str) -> tuple[int, int, int, int]:
    parts = text.split(",")
    if len(parts) != 4:
        raise InputError(f"{what}: a crop S is left,right,top,bottom, got {text!r}")
    return tuple(int(round(float(_number(v, what)))) for v in parts)


def parse_pto(text: str, name: str = "the project") -> Project:
    """A :class:`Project` of a ``.pto`` file's text; an :class:`InputError` naming the line for
    a line it cannot read, a missing ``p`` line or image size, a link to an image that is not there."""
    pano = None
    raw_images: list[tuple[int, dict, dict, list]] = []
    cps, opt, masks, settings = [], [], [], []
    reference = 0
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        where = f"{name}, line {n}"
        if not line:
            continue
        if line.startswith("#"):
            if line.startswith("#hugin_"):
                key, _, value = line[len("#hugin_"):].partition(" ")
                settings.append((key, value))
                if key == "optimizeReferenceImage" and value.strip().lstrip("-").isdigit():
                    reference = int(value)
            continue
        kind = line.split(None, 1)[0]
        if kind == "p":
            values, extra = {}, []
            for tok in _tokens(line):
                k, v = _split(tok, _P_KEYS)
                if k == "n":
                    values[k] = _quoted(v)
                elif k == "S":
                    values[k] = _crop(v, where)
                elif k in ("f", "w", "h", "v", "E", "R"):
                    values[k] = _number(v, where)
                else:
                    extra.append(tok)
            if "w" not in values or "h" not in values:
                raise InputError(f"{where}: the p line gives no canvas size (w, h)")
            pano = PtoPanorama(int(values.get("f", 0)), int(values["w"]), int(values["h"]),
                               float(values.get("v", 360.0)), values.get("S"), float(values.get("E", 0.0)),
                               int(values.get("R", 0)), values.get("n", ""), tuple(extra))
        elif kind in ("i", "o"):
            if kind == "o":  # PTOptimizer's output lines: the same as i lines, written by old tools
                continue
            values, links, extra = {}, {}, []
            for tok in _tokens(line):
                k, v = _split(tok, _I_KEYS)
                if k == "n":
                    values[k] = _quoted(v)
                elif k in ("S", "C"):
                    values[k] = _crop(v, where)
                elif k in _I_KEYS:
                    if v.startswith("="):
                        links[k] = int(_number(v[1:], where))
                    else:
                        values[k] = _number(v, where)
                else:
                    extra.append(tok)
            raw_images.append((n, values, links, extra))
        elif kind == "c":
            vals = {}
            for tok in _tokens(line):
                k, v = _split(tok, ("n", "N", "x", "y", "X", "Y", "t"))
                vals[k] = _number(v, where)
            try:
                cps.append(ControlPoint(int(vals["n"]), int(vals["N"]), float(vals["x"]), float(vals["y"]),
                                        float(vals["X"]), float(vals["Y"]), int(vals.get("t", 0))))
            except KeyError as exc:
                raise InputError(f"{where}: a control point needs n, N, x, y, X, Y (no {exc.args[0]})") from None
        elif kind == "v":
            for tok in _tokens(line):
                m = re.fullmatch(r"([A-Za-z]+)(\d+)", tok)
                if m:
                    opt.append((m.group(1), int(m.group(2))))
        elif kind == "k":
            masks.append(line)
        elif kind in ("m", "*"):
            continue
        else:
            raise InputError(f"{where}: a line of kind {kind[:20]!r}, which a project file does not have "
                             "(is it a Hugin .pto file?)")
    if pano is None:
        raise InputError(f"{name} has no p line (the panorama's projection and size): not a Hugin project")
    if not raw_images:
        raise InputError(f"{name} lists no images (i lines)")
    images = []
    for k, (n, values, links, extra) in enumerate(raw_images):
        where = f"{name}, line {n}"
        for key, target in links.items():
            if not 0 <= target < len(raw_images) or target == k:
                raise InputError(f"{where}: {key}={target} links to an image the project does not have")
        for need in ("w", "h", "n"):
            if need not in values:
                raise InputError(f"{where}: image {k} gives no {'file name' if need == 'n' else 'size ' + need}")
        images.append((values, links, extra))
    resolved = []
    for k, (values, links, extra) in enumerate(images):
        vals = dict(values)
        for key, target in links.items():
            seen = {k}
            while key in images[target][1] and target not in seen:  # a link to a link
                seen.add(target)
                target = images[target][1][key]
            vals[key] = images[target][0].get(key, _I_DEFAULTS.get(key))
        resolved.append(PtoImage(str(vals.pop("n")), int(vals.pop("w")), int(vals.pop("h")), vals, dict(links),
                                 tuple(extra)))
    return Project(pano, tuple(resolved), tuple(cps), tuple(opt), tuple(masks), reference, tuple(settings))


def read_pto(path: str | os.PathLike) -> Project:
    """The :class:`Project` of a ``.pto`` file (see :func:`parse_pto`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    return parse_pto(text, p.name)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    return "0" if v == 0 else repr(round(v, 12))


#: The i line's parameters in the order Hugin writes them.
_I_ORDER = ("f", "v", "Ra", "Rb", "Rc", "Rd", "Re", "Eev", "Er", "Eb", "r", "p", "y", "TrX", "TrY", "TrZ", "Tpy",
            "Tpp", "j", "a", "b", "c", "d", "e", "g", "t", "Va", "Vb", "Vc", "Vd", "Vx", "Vy", "Vm", "Rt")


def format_pto(project: Project) -> str:
    """A project as the text of a ``.pto`` file Hugin opens."""
    p = project.panorama
    head = [f"p f{p.projection} w{p.width} h{p.height} v{_fmt(p.hfov)} E{_fmt(p.exposure)} R{p.mode}"
            + (f" S{','.join(str(int(v)) for v in p.crop)}" if p.crop else "")
            + "".join(f" {x}" for x in p.extra) + f' n"{p.output}"']
    lines = ["# hugin project file", "#hugin_ptoversion 2", *head, "m i0", "", "# image lines"]
    for im in project.images:
        parts = [f"i w{im.width} h{im.height}"]
        for key in _I_ORDER:
            if key in im.links:
                parts.append(f"{key}={im.links[key]}")
            elif key in im.values:
                parts.append(f"{key}{_fmt(im.values[key])}")
        if "S" in im.values:
            parts.append("S" + ",".join(str(int(v)) for v in im.values["S"]))
        parts.extend(im.extra)
        parts.append(f'n"{im.path}"')
        lines += ["#-hugin  cropFactor=1", " ".join(parts)]
    lines += ["", "# specify variables that should be optimized"]
    lines += [f"v {name}{k}" for name, k in project.optimise] + ["v", "", "# control points"]
    lines += [f"c n{c.i} N{c.j} x{_fmt(c.x)} y{_fmt(c.y)} X{_fmt(c.X)} Y{_fmt(c.Y)} t{c.kind}"
              for c in project.control_points]
    lines += ["", *project.masks, f"#hugin_optimizeReferenceImage {project.reference}"]
    lines += [f"#hugin_{k} {v}" for k, v in project.settings if k != "optimizeReferenceImage"]
    return "\n".join(lines) + "\n"


def write_pto(path: str | os.PathLike, project: Project, *, protect: tuple = ()) -> Path:
    """Write a project atomically (a temporary file beside it, renamed into place)."""
    from ..write.files import write_text

    return write_text(path, format_pto(project), protect=protect)

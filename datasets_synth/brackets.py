"""Bracketed exposures of a high-dynamic-range scene, with the true radiance.

A camera turns about its centre and shoots every position several times at different exposure
times (a bracket, 1–2 EV apart), as photographers of interiors and 360° tours do.  The world is
a sphere of *radiance* (linear, float): a photographic texture lit by a light map with bright
windows and lamps (``interior``) or a sun in the sky (``sun``), spanning far more stops than one
8-bit photo can hold.  Each shot is the radiance × its exposure through the camera's response
curve (a gamma or a filmic curve, clipped to 0–255), with sensor noise, written as a JPEG with
EXIF ExposureTime, FNumber, ISO, ExposureBiasValue and DateTimeOriginal (+ sub-seconds): the
brackets of one position a fraction of a second apart, positions seconds apart.

``truth.json`` gives, per file, ``K``, ``R`` (world → camera, as :mod:`datasets_synth.render`),
its ``position`` and ``ev``, the ``stacks`` (file names per position, darkest first), the
``response`` and the ``world``'s description: :func:`true_radiance` renders the true radiance
seen along any rays, so a radiance panorama can be compared with the truth at any projection.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .render import _directions, rotation, world_texture

__all__ = ["BracketSpec", "render_brackets", "bracket_world", "true_radiance", "recordable", "view_rays", "response",
           "inverse_response"]


@dataclass(frozen=True)
class BracketSpec:
    """A bracketed turn.

    ``positions`` camera positions ``step_deg`` apart (in ``rows`` rows ``row_pitch_deg``
    apart), each shot at the EV offsets ``evs`` of a base exposure that puts the scene's median
    radiance at mid-grey.  ``scene``: ``interior`` (windows 3.5–4.5 stops above the room, lamps 8 stops,
    a floor 3 stops below) or ``sun`` (a sky 2.5 stops up, a sun disk 12 stops up, a shaded
    foreground).  ``curve``: ``gamma`` (x^(1/2.2)) or ``filmic`` (a shoulder before white).
    ``handheld_deg``: each bracket's own rotation jitter within its stack (0: a tripod).
    ``ghost``: a person-like dark object standing in one bracket of the middle stack only.
    """

    positions: int = 4
    step_deg: float = 32.0
    rows: int = 1
    row_pitch_deg: float = 35.0
    evs: tuple[float, ...] = (-2.0, 0.0, 2.0)
    size: tuple[int, int] = (640, 480)
    focal: float = 520.0
    scene: str = "interior"
    curve: str = "gamma"
    handheld_deg: float = 0.0
    noise: float = 1.0
    ghost: bool = False
    seed: int = 0


def response(x: np.ndarray, curve: str) -> np.ndarray:
    """The camera's response: exposure (radiance × time, 1 = white) → 0–1 (clipped)."""
    x = np.clip(np.asarray(x, np.float64), 0.0, None)
    if curve == "gamma":
        return np.clip(x, 0.0, 1.0) ** (1 / 2.2)
    if curve == "filmic":  # a toe and a shoulder: white reached at exposure 1.6
        y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
        y = y / ((1.6 * (2.51 * 1.6 + 0.03)) / (1.6 * (2.43 * 1.6 + 0.59) + 0.14))
        return np.clip(y, 0.0, 1.0) ** (1 / 2.2)
    raise ValueError(f"curve must be gamma or filmic, not {curve!r}")


def inverse_response(v: np.ndarray, curve: str) -> np.ndarray:
    """Exposure from a response value 0–1 (by a table: the curves are monotonic below white)."""
    xs = np.geomspace(1e-6, 1.6 if curve == "filmic" else 1.0, 4096)
    ys = response(xs, curve)
    return np.interp(np.asarray(v, np.float64), ys, xs)


def _light_map(width: int, height: int, ppr: float, lat0: float, scene: str, rng) -> np.ndarray:
    """The scene's illumination (height, width) float32 in stops above the base level."""
    lon = (np.arange(width) + 0.5) / ppr - np.pi
    lat = lat0 + (np.arange(height) + 0.5) / ppr
    LON, LAT = np.meshgrid(lon, lat)
    stops = np.zeros((height, width), np.float32)
    if scene == "interior":
        stops -= 3.0 * (LAT > 0.25)  # the floor in shadow (y down: positive latitude is below)
        for c in np.linspace(-np.pi, np.pi, 4, endpoint=False) + rng.uniform(0, 1.2):  # windows
            inside = (np.abs(np.angle(np.exp(1j * (LON - c)))) < 0.22) & (LAT > -0.30) & (LAT < 0.12)
            stops[inside] = 3.5 + float(rng.uniform(0, 1.0))
        for c in rng.uniform(-np.pi, np.pi, 5):  # lamps: small bright disks
            lat_c = float(rng.uniform(-0.35, -0.2))
            r = np.hypot(np.angle(np.exp(1j * (LON - c))) * np.cos(lat_c), LAT - lat_c)
            stops = np.maximum(stops, np.where(r < 0.035, 8.0, 0.0).astype(np.float32))
    elif scene == "sun":
        stops += np.where(LAT < -0.05, 2.5, 0.0).astype(np.float32)  # the sky
        stops -= 2.0 * (LAT > 0.3)  # a shaded foreground
        c, lat_c = float(rng.uniform(-0.5, 0.5)), -0.3
        r = np.hypot(np.angle(np.exp(1j * (LON - c))) * np.cos(lat_c), LAT - lat_c)
        stops = np.maximum(stops, np.where(r < 0.03, 12.0, 0.0).astype(np.float32))
    else:
        raise ValueError(f"scene must be interior or sun, not {scene!r}")
    return cv2.GaussianBlur(stops, (0, 0), 1.5)


def bracket_world(world: dict) -> np.ndarray:
    """The radiance texture (height, width, 3) float32 of a bracketed set's ``world`` entry:
    the photographic texture made linear, times 2 ** its light map, scaled so that the median
    radiance is 0.18."""
    rng = np.random.default_rng(world["seed"] + 101)
    tex = world_texture(world["width"], world["height"], world["seed"], tile=world["tile"]).astype(np.float32)
    linear = (tex / 255.0) ** 2.2 + 0.01
    light = _light_map(world["width"], world["height"], world["ppr"], world["lat0"], world["scene"], rng)
    rad = linear * np.exp2(light)[..., None]
    return (rad * (0.18 / world["median"])).astype(np.float32) if world.get("median") else rad.astype(np.float32)


def true_radiance(truth: dict, rays: np.ndarray, view: str | None = None) -> np.ndarray:
    """The true radiance (..., 3) float32 seen along ``rays`` (..., 3), directions in the camera
    frame of image ``view`` (default the reference): the radiance panorama's truth."""
    wd = truth["world"]
    world = bracket_world(wd)
    R_ref = np.asarray(truth["images"][view or truth["reference"]]["R"])
    d = np.asarray(rays, np.float64).reshape(-1, 3) @ R_ref
    lon = np.arctan2(d[:, 0], d[:, 2])
    lat = np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2]))
    n, side = len(d), 1024
    pad = -n % side
    mx = np.r_[(lon + np.pi) * wd["ppr"], np.zeros(pad)].astype(np.float32).reshape(-1, side)
    my = np.r_[(lat - wd["lat0"]) * wd["ppr"], np.zeros(pad)].astype(np.float32).reshape(-1, side)
    out = np.concatenate([cv2.remap(world, mx[r:r + side], my[r:r + side], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                          for r in range(0, len(mx), side)]).reshape(-1, 3)[:n]
    return out.reshape(np.shape(rays)[:-1] + (3,))


def recordable(true: np.ndarray, truth: dict) -> np.ndarray:
    """Where a set's brackets can record the true radiance (..., 3): the darkest shot does not
    clip there and the brightest is not black ((...) bool)."""
    darkest, brightest = 2.0 ** min(truth["evs"]), 2.0 ** max(truth["evs"])
    return (response(true * darkest, truth["curve"]).max(-1) < 0.97) & \
        (response(true * brightest, truth["curve"]).min(-1) > 0.05)


def view_rays(truth: dict, name: str) -> np.ndarray:
    """(h, w, 3) rays of shot ``name``'s pixels in its own camera's frame (its true K), for
    :func:`true_radiance` with ``view=name``."""
    w, h = truth["size"]
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    return np.stack([xs, ys, np.ones_like(xs)], -1).astype(np.float64) @ np.linalg.inv(truth["images"][name]["K"]).T


def _exif(time_s: float, ev: float, taken: float, sub: int) -> bytes:
    """EXIF bytes: ExposureTime, FNumber 8, ISO 100, ExposureBiasValue, DateTimeOriginal."""
    from fractions import Fraction

    from PIL import Image as PILImage
    from PIL.TiffImagePlugin import IFDRational

    exif = PILImage.Exif()
    exif[0x010F] = "Synth"
    exif[0x0110] = "Bracket 1"
    ifd = exif.get_ifd(0x8769)
    fr = Fraction(time_s).limit_denominator(100000)
    ifd[0x829A] = IFDRational(fr.numerator, fr.denominator)
    ifd[0x829D] = IFDRational(8, 1)
    ifd[0x8827] = 100
    b = Fraction(ev).limit_denominator(3)
    ifd[0x9204] = IFDRational(b.numerator, b.denominator)
    import datetime

    t = datetime.datetime.fromtimestamp(int(taken), datetime.timezone.utc)
    ifd[0x9003] = t.strftime("%Y:%m:%d %H:%M:%S")
    ifd[0x9291] = f"{sub:02d}"
    return exif.tobytes()


def render_brackets(out: str | Path, spec: BracketSpec = BracketSpec()) -> dict:
    """Render a bracketed turn into ``out`` (JPEGs with EXIF); returns (and writes) the truth."""
    from PIL import Image as PILImage

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    f = spec.focal
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    ref_pos = (spec.rows // 2) * spec.positions + spec.positions // 2
    poses = []
    for r in range(spec.rows):
        pitch = (r - (spec.rows - 1) / 2) * spec.row_pitch_deg
        for c in range(spec.positions):
            yaw = (c - spec.positions // 2) * spec.step_deg
            jit = tuple(rng.uniform(-1.0, 1.0, 2)) if len(poses) != ref_pos else (0.0, 0.0)
            poses.append((yaw, pitch + jit[0], jit[1]))
    ppr = 1.25 * f
    Rs = [rotation(*p) for p in poses]
    lat_all = []
    for R in Rs:
        d = _directions(K, R, (w, h), 0.0, 0.0)
        lat_all.append(np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2])))
    lat0 = max(-np.pi / 2, min(float(a.min()) for a in lat_all) - 0.15)
    lat1 = min(np.pi / 2, max(float(a.max()) for a in lat_all) + 0.15)
    tw, th = int(math.ceil(2 * np.pi * ppr)), int(math.ceil((lat1 - lat0) * ppr)) + 2
    world = {"width": tw, "height": th, "seed": spec.seed, "tile": max(64, int(ppr * 0.3)), "ppr": ppr,
             "lat0": lat0, "scene": spec.scene, "median": None}
    rad = bracket_world(world)
    world["median"] = float(np.median(rad))
    rad *= 0.18 / world["median"]
    names_rng = np.random.default_rng(spec.seed + 5)
    base = 0.18 / 0.18  # exposure 1: the median radiance (0.18) shows as mid-grey on the gamma curve
    truth = {"kind": "brackets", "size": [w, h], "curve": spec.curve, "evs": list(spec.evs), "world": world,
             "images": {}, "stacks": [], "handheld_deg": spec.handheld_deg}
    t0 = 1_700_000_000.0
    for p, R_pos in enumerate(Rs):
        stack = []
        for b, ev in enumerate(spec.evs):
            name = f"IMG_{names_rng.integers(16 ** 5):05x}.jpg"
            R = R_pos if not spec.handheld_deg or b == len(spec.evs) // 2 else \
                rotation(*rng.uniform(-spec.handheld_deg, spec.handheld_deg, 3)) @ R_pos
            d = _directions(K, R, (w, h), 0.0, 0.0)
            lon = np.arctan2(d[..., 0], d[..., 2])
            lat = np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))
            mx = ((lon + np.pi) * ppr).astype(np.float32)
            my = ((lat - lat0) * ppr).astype(np.float32)
            view = cv2.remap(rad, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            exposure = base * 2.0 ** ev
            if spec.ghost and p == ref_pos and b == 0:  # a person in the darkest shot only
                x0, y0 = w // 2 - w // 16, h // 3
                view = view.copy()
                view[y0:y0 + h // 3, x0:x0 + w // 8] = (0.9, 0.05, 0.6)  # bright enough to show at -2 EV
                truth["ghost"] = {"view": name, "box": [x0, y0, w // 8, h // 3]}
            v = response(view * exposure, spec.curve) * 255.0 + rng.normal(0, spec.noise, view.shape)
            img = np.clip(np.rint(v), 0, 255).astype(np.uint8)
            t_s = 1 / 60 * 2.0 ** ev
            taken = t0 + 6.0 * p + 0.4 * b
            PILImage.fromarray(img).save(out / name, quality=95, exif=_exif(t_s, ev, taken, int(round((taken % 1) * 100))))
            stack.append(name)
            yaw, pitch, roll = poses[p]
            truth["images"][name] = {"K": K.tolist(), "R": R.tolist(), "position": p, "ev": ev,
                                     "exposure_time": t_s, "exposure": exposure, "yaw_deg": yaw}
            if p == ref_pos and b == len(spec.evs) // 2:
                truth["reference"] = name
        truth["stacks"].append(stack)
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth

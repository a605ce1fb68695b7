"""Synthetic photo sets with ground truth.

``rotating``: views of a textured sphere around a camera turning about its centre — a strip, a
full turn, or several rows — with per-view focal lengths, pitch/roll jitter, radial lens
distortion, exposure gains, vignetting and noise.  ``planar``: views of a flat document under
general homographies.  Both write shuffled file names and ``truth.json`` with, per file,
``homography_to_reference`` (maps that image's full-resolution pixels (x, y), centres at integers,
to the reference view's pixels; null for views 80° or more from the reference) and, for
``rotating``, ``K`` and ``R`` (x ~ K · D(R X) for a world direction X, R world → camera, x right,
y down, z forward) with the distortion ``D(n) = n (1 + k1 r² + k2 r⁴)`` of focal-normalised
points.  An optional distractor image shows unrelated content and belongs to no panorama.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .textures import motion_blur, waves, wind

__all__ = ["RotatingSpec", "CourtyardSpec", "HandheldSpec", "world_texture", "render_rotating",
           "render_clipped_sky",
           "render_courtyard", "render_handheld", "rotation", "true_view", "sphere_spec", "OBJECT_RGB", "scene_world", "repeat_content"]


def rotation(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Camera rotation R (world → camera) for yaw about y, pitch about x, roll about z."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    Ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    Rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


@functools.lru_cache(maxsize=1)
def _sources() -> tuple[np.ndarray, ...]:
    """RGB uint8 photos bundled with scikit-image (no download), read once (read-only)."""
    from skimage import data

    out = []
    for name in ("astronaut", "coffee", "chelsea", "rocket", "hubble_deep_field", "immunohistochemistry", "retina", "motorcycle_left"):
        fn = getattr(data, name, None)
        if fn is None:
            continue
        try:
            a = np.asarray(fn())
        except Exception:  # a data file that needs a download (pooch) is skipped
            continue
        if a.ndim == 2:
            a = np.repeat(a[..., None], 3, axis=2)
        a = np.ascontiguousarray(a[..., :3], dtype=np.uint8)
        a.setflags(write=False)
        out.append(a)
    return tuple(out)


@functools.lru_cache(maxsize=1)
def _source_levels() -> tuple[tuple[np.ndarray, ...], ...]:
    """Each of :func:`_sources`' photos and its halvings down to 64 pixels (read-only)."""
    out = []
    for a in _sources():
        levels = [a]
        while min(levels[-1].shape[:2]) >= 128:
            h, w = levels[-1].shape[:2]
            b = cv2.resize(levels[-1], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
            b.setflags(write=False)
            levels.append(b)
        out.append(tuple(levels))
    return tuple(out)


def world_texture(width: int, height: int, seed: int = 0, tile: int | None = None) -> np.ndarray:
    """A richly textured RGB uint8 world: a mosaic of scikit-image photos with procedural detail.

    Every region has texture at several scales (the photos, coloured blobs, fine noise), so feature
    detectors find points everywhere.  The tiles are random crops of a handful of photos, so a
    small world hardly repeats, but a wide one (a long strip) holds near-copies of the same crop
    far apart: distant views can then share a pattern and not the scene, as repetitive real
    scenes do (the tests use this).  ``tile`` is the tiles' side in pixels (default a third of
    the shorter side).
    """
    rng = np.random.default_rng(seed)
    world = np.zeros((height, width, 3), np.float32)
    photos = _source_levels()
    tile = max(64, min(width, height) // 3) if tile is None else int(tile)
    for y0 in range(0, height, tile):
        for x0 in range(0, width, tile):
            src = photos[rng.integers(len(photos))]  # the photo and its halvings
            s = tile / min(src[0].shape[:2]) * rng.uniform(1.0, 1.6)
            # a square of the photo, scaled by s to the tile's side: only that square is resized,
            # from the photo's halving no smaller than the tile needs
            n = min(min(src[0].shape[:2]), max(1, int(round(tile / s))))
            oy = rng.integers(0, src[0].shape[0] - n + 1)
            ox = rng.integers(0, src[0].shape[1] - n + 1)
            level = max(0, min(len(src) - 1, int(np.floor(np.log2(max(1.0, n / tile))))))
            a, d = src[level], 2**level
            m = max(1, n // d)
            patch = cv2.resize(a[oy // d : oy // d + m, ox // d : ox // d + m], (tile, tile),
                               interpolation=cv2.INTER_AREA if m > tile else cv2.INTER_LINEAR).astype(np.float32)
            if rng.random() < 0.5:
                patch = patch[:, ::-1]
            h = min(tile, height - y0)
            w = min(tile, width - x0)
            world[y0 : y0 + h, x0 : x0 + w] = patch[:h, :w]
    # procedural detail: coloured blobs and two octaves of noise
    n_blobs = width * height // 4000
    for _ in range(n_blobs):
        c = (int(rng.integers(width)), int(rng.integers(height)))
        cv2.circle(world, c, int(rng.integers(2, 12)), tuple(float(v) for v in rng.uniform(0, 255, 3)), -1, cv2.LINE_AA)
    for scale in (4, 16):
        small = rng.normal(0, 18, (height // scale + 1, width // scale + 1, 3)).astype(np.float32)
        world += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(world, 0, 255).astype(np.uint8)


PATTERNS = ("", "floor", "facades")


def scene_world(scene: dict) -> np.ndarray:
    """The latitude–longitude texture of a rotating set's world from its description (the
    ``world`` entry of ``truth.json``): :func:`world_texture` and, when asked, repeated content."""
    if scene.get("texture"):
        from .textures import texture

        world = texture(scene["texture"], scene["width"], scene["height"], scene["seed"])
    else:
        world = world_texture(scene["width"], scene["height"], scene["seed"], tile=scene["tile"])
    if scene.get("repeat") or scene.get("pattern"):
        world = repeat_content(world, scene["ppr"], scene["lat0"], scene.get("repeat", 0), scene.get("pattern", ""),
                               scene["seed"])
    return world


def repeat_content(world: np.ndarray, ppr: float, lat0: float, repeat: int = 0, pattern: str = "",
                   seed: int = 0) -> np.ndarray:
    """``world`` (a latitude–longitude texture, ``ppr`` pixels per radian, first row at latitude
    ``lat0``) with content that repeats around the turn, as real scenes do.

    A yaw of the camera shifts the texture along its rows, so content copied to other longitudes
    at the same latitude looks exactly the same from the views that face it: two views far apart
    then share a picture, not the scene.

    - ``repeat`` ≥ 2: three pictures (about 40° × 30° each, cut from the world itself) are each
      shown ``repeat`` times, evenly spread around the turn with some jitter; every other copy
      is mirrored (a poster on facing walls, a printed pattern).
    - ``pattern="floor"``: everything more than 12° below the horizon is a floor of identical
      square tiles, one unit below the camera and half a unit wide, seen in perspective;
      ``"facades"``: a band from 15° above to 10° below the horizon is one 45°-wide façade
      repeated around the turn (a courtyard of eight identical buildings).
    """
    if pattern not in PATTERNS:
        raise ValueError(f"pattern must be one of {PATTERNS}, not {pattern!r}")
    rng = np.random.default_rng(seed + 7919)
    out = world.copy()
    th, tw = out.shape[:2]

    def row(lat: float) -> int:
        return int(np.clip(round((lat - lat0) * ppr), 0, th))

    if pattern == "floor":
        # a floor one unit below the camera, of square tiles 0.5 units wide, seen in perspective
        # (the ground a camera on a tripod sees; beyond 12° below the horizon, where the tiles
        # would shrink past the texture's resolution, the world's own content stays)
        r0 = row(np.radians(12))
        if r0 < th:
            side = 256
            y0 = int(rng.integers(0, max(1, th - side)))
            x0 = int(rng.integers(0, tw - side))
            cell = np.ascontiguousarray(world[y0:y0 + side, x0:x0 + side])
            lat = lat0 + (np.arange(r0, th) + 0.0) / ppr
            lon = np.arange(tw) / ppr - np.pi
            cot = 1.0 / np.tan(lat)[:, None]
            fx, fz = cot * np.sin(lon)[None, :], cot * np.cos(lon)[None, :]
            mx = (np.mod(fx / 0.5, 1.0) * side).astype(np.float32)
            my = (np.mod(fz / 0.5, 1.0) * side).astype(np.float32)
            out[r0:] = cv2.remap(cell, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    elif pattern == "facades":
        period = tw // 8
        r0, r1 = row(np.radians(-15)), row(np.radians(10))
        if r1 > r0:
            x0 = int(rng.integers(0, tw - period))
            facade = world[r0:r1, x0:x0 + period]
            out[r0:r1] = np.tile(facade, (1, -(-tw // period), 1))[:, :tw]
    if repeat >= 2:
        pw, ph = int(np.radians(40) * ppr), int(np.radians(30) * ppr)
        ph = min(ph, th)
        for _ in range(3):
            lat = rng.uniform(-0.25, 0.25)
            y = int(np.clip(row(lat) - ph // 2, 0, th - ph))
            xs = int(rng.integers(0, tw - pw))
            picture = world[y:y + ph, xs:xs + pw].copy()
            start = rng.uniform(0, tw)
            for c in range(repeat):
                x = int(start + c * tw / repeat + rng.uniform(-0.04, 0.04) * tw) % tw
                copy = picture[:, ::-1] if c % 2 else picture
                cols = (x + np.arange(pw)) % tw
                out[y:y + ph, cols] = copy
    return out


def _radial_inverse(d: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """Undistorted focal-normalised points n (N, 2) with ``n (1 + k1 |n|² + k2 |n|⁴) = d``, by
    fixed-point iteration (written here, independent of the code under test)."""
    dx, dy = d[:, 0], d[:, 1]
    x, y = dx.copy(), dy.copy()
    for _ in range(50):  # until the points stop moving (about 15 rounds at k1 = -0.05)
        r2 = x * x + y * y
        s = 1.0 / (1 + k1 * r2 + k2 * r2 * r2)
        nx, ny = dx * s, dy * s
        moved = max(float(np.abs(nx - x).max(initial=0)), float(np.abs(ny - y).max(initial=0)))
        x, y = nx, ny
        if moved < 1e-13:
            break
    return np.stack([x, y], 1)


def _finish_view(img: np.ndarray, rng, noise: float, gain: float, vignetting: float) -> np.ndarray:
    """Apply vignetting, exposure gain and sensor noise to a rendered view."""
    h, w = img.shape[:2]
    f = img.astype(np.float32)
    if vignetting:
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        f *= (1 - vignetting * r2)[..., None]
    f = f * gain + rng.normal(0, noise, f.shape).astype(np.float32)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


def _names(rng, n: int, prefix: str) -> list[str]:
    return [f"{prefix}_{rng.integers(16**6):06x}.png" for _ in range(n)]


@dataclass(frozen=True)
class RotatingSpec:
    """Parameters of :func:`render_rotating`.

    ``views`` per row, ``step_deg`` of yaw between neighbours (ignored with ``full_turn``, where the
    views of a row are 360° / views apart), ``rows`` rows ``row_pitch_deg`` apart in pitch,
    ``focal`` in pixels (each view's focal multiplied by a random factor within ±``zoom``),
    ``jitter_deg`` random pitch and roll per view (none on the reference), ``tilt_deg`` a pitch
    common to all views (positive: looking down), ``pitch_ramp_deg`` a pitch that grows from 0 to
    that many degrees over the last third of a row's views (a pan that tilts at its end), ``k1``, ``k2`` the radial distortion of
    focal-normalised points.  ``moving_object`` pastes an object into one view only (something that
    moved between shots), where that view overlaps the next.  Repeated content (see
    :func:`repeat_content`): ``repeat`` shows each of a few large pictures that many times around
    the turn (some mirrored), as a room with the same poster on several walls; ``pattern``
    ``"floor"`` tiles the ground below the horizon with one small tile, ``"facades"`` lines the
    horizon with one façade repeated every 45°.  What real photos hold that the photo mosaic does
    not (:mod:`datasets_synth.textures`): ``texture`` ``"foliage"`` (leaves that all look alike),
    ``"water"`` (sky above, a shore band, water below whose waves change from view to view) or
    ``"lowtex"`` (smooth walls with few marks); ``wind_px`` moves the scene non-rigidly between
    views by about that many pixels (leaves in the wind); ``blur_px`` blurs every view by about that
    much horizontal motion (each between half and one and a half times as much).
    """

    views: int = 4
    step_deg: float = 18.0
    size: tuple[int, int] = (640, 480)
    focal: float = 600.0
    noise: float = 2.0
    gain_range: tuple[float, float] = (0.85, 1.15)
    jitter_deg: float = 2.0
    k1: float = 0.0
    k2: float = 0.0
    vignetting: float = 0.0
    distractor: bool = False
    seed: int = 0
    full_turn: bool = False
    rows: int = 1
    row_pitch_deg: float = 30.0
    zoom: float = 0.0
    tilt_deg: float = 0.0
    moving_object: bool = False
    repeat: int = 0
    pattern: str = ""
    texture: str = ""
    wind_px: float = 0.0
    blur_px: float = 0.0
    pitch_ramp_deg: float = 0.0


@functools.lru_cache(maxsize=4)
def _rays(fx: float, fy: float, cx: float, cy: float, w: int, h: int, k1: float, k2: float) -> np.ndarray:
    """Camera rays (h · w, 3) of each pixel of a view (the views of a set share them)."""
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.stack([(xs - cx) / fx, (ys - cy) / fy], -1).reshape(-1, 2)
    n = _radial_inverse(d, k1, k2) if (k1 or k2) else d
    rays = np.c_[n, np.ones(len(n))]
    rays.setflags(write=False)
    return rays


def _directions(K: np.ndarray, R: np.ndarray, size, k1: float, k2: float) -> np.ndarray:
    """World directions (h, w, 3) seen by each pixel of a view."""
    w, h = size
    rays = _rays(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(w), int(h), float(k1), float(k2))
    return (rays @ R).reshape(h, w, 3)


def render_rotating(out: str | Path, spec: RotatingSpec = RotatingSpec()) -> dict:
    """Render a rotating-camera set into ``out``; returns (and writes) the truth dict.

    The world is a sphere around the camera, textured in latitude–longitude (θ = atan2(X, Z),
    φ = atan2(Y, √(X² + Z²)), y down) at 1.25 × the largest focal length in pixels per radian,
    so every view samples it at about its own resolution or finer.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    n_views, n_rows = spec.views, spec.rows
    ref_row, ref_col = n_rows // 2, n_views // 2
    poses = []
    for r in range(n_rows):
        pitch = (r - (n_rows - 1) / 2) * spec.row_pitch_deg + spec.tilt_deg
        for c in range(n_views):
            yaw = (c * 360.0 / n_views) if spec.full_turn else (c - ref_col) * spec.step_deg
            if spec.full_turn:
                yaw -= ref_col * 360.0 / n_views
            is_ref = (r, c) == (ref_row, ref_col)
            jit = (0.0, 0.0) if is_ref else tuple(rng.uniform(-spec.jitter_deg, spec.jitter_deg, 2))
            start = n_views - max(1, n_views // 3) - 1  # the last third of the row tilts
            ramp = spec.pitch_ramp_deg * max(0, c - start) / max(1, n_views - 1 - start)
            zoom = 1.0 if is_ref else float(rng.uniform(1 - spec.zoom, 1 + spec.zoom))
            poses.append((float(yaw), pitch + ramp + jit[0], jit[1], spec.focal * zoom))
    ref = ref_row * n_views + ref_col
    Ks = [np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]]) for *_, f in poses]
    Rs = [rotation(yaw, pitch, roll) for yaw, pitch, roll, _ in poses]
    # the texture: every longitude, and the latitudes the views reach (plus a margin)
    ppr = 1.25 * max(f for *_, f in poses)
    dirs = [_directions(K, R, (w, h), spec.k1, spec.k2) for K, R in zip(Ks, Rs)]
    lat = [np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2])) for d in dirs]
    lat0 = max(-np.pi / 2, min(float(a.min()) for a in lat) - 0.05)
    lat1 = min(np.pi / 2, max(float(a.max()) for a in lat) + 0.05)
    tw, th = int(np.ceil(2 * np.pi * ppr)), int(np.ceil((lat1 - lat0) * ppr)) + 2
    if tw * th > 80e6:
        raise ValueError("the views need too large a texture; use a smaller focal length or fewer rows")
    tile = max(64, int(ppr * 0.3))
    scene = {"width": tw, "height": th, "seed": spec.seed, "tile": tile, "ppr": ppr, "lat0": lat0,
             "repeat": int(spec.repeat), "pattern": spec.pattern, "texture": spec.texture}
    world = scene_world(scene)
    water_lat = lat0 + 0.5 * th / ppr + 1.0 / 16 * th / ppr  # below the shore band of the water texture
    names = _names(rng, len(poses), "view")
    truth = {"kind": "rotating", "reference": names[ref], "size": [w, h], "full_turn": spec.full_turn,
             "rows": n_rows, "k1": spec.k1, "k2": spec.k2, "images": {},
             # enough to render the world again (true_view): the texture's size, seed and tiles,
             # its sampling (pixels per radian; the latitude of its first row), repeated content
             "world": scene}
    moving = (ref + 1) % len(poses) if spec.moving_object and len(poses) > 1 else None
    for k, (K, R, d, a) in enumerate(zip(Ks, Rs, dirs, lat)):
        lon = np.arctan2(d[..., 0], d[..., 2])
        mx = ((lon + np.pi) * ppr).astype(np.float32)
        my = ((a - lat0) * ppr).astype(np.float32)
        img = cv2.remap(world, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        gain = float(rng.uniform(*spec.gain_range))
        if spec.texture == "water":
            img = waves(img, a > water_lat, rng)
        img = wind(img, rng, spec.wind_px)
        if spec.blur_px:  # each shot blurred by its own speed of the turn
            img = motion_blur(img, spec.blur_px * float(rng.uniform(0.5, 1.5)))
        if k == moving:
            img = _paste_object(img, ref < k, truth, names[k])
        img = _finish_view(img, rng, spec.noise, gain, spec.vignetting)
        cv2.imwrite(str(out / names[k]), img[..., ::-1])
        yaw, pitch, roll, f = poses[k]
        H = None
        if np.degrees(np.arccos(np.clip(R[2] @ Rs[ref][2], -1, 1))) < 80:
            H = Ks[ref] @ Rs[ref] @ R.T @ np.linalg.inv(K)  # view k pixels → reference pixels
            H = (H / H[2, 2]).tolist()
        truth["images"][names[k]] = {"K": K.tolist(), "R": R.tolist(), "homography_to_reference": H,
                                     "gain": gain, "yaw_deg": yaw, "pitch_deg": pitch, "roll_deg": roll,
                                     "focal": f}
    if spec.distractor:
        _write_distractor(out, rng, (w, h), truth)
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


#: Colour of the moving object (RGB): a saturated magenta the textures hardly contain.
OBJECT_RGB = (230, 20, 200)


def _paste_object(img: np.ndarray, right: bool, truth: dict, name: str) -> np.ndarray:
    """A person-sized object (a striped magenta rectangle, 1/8 × 1/3 of the view) pasted on the
    view's side towards the reference (``right``: the reference is to its right, at a smaller
    yaw), inside their overlap, and recorded in ``truth["moving"]`` (its box in that view's pixels)."""
    h, w = img.shape[:2]
    ow, oh = w // 8, h // 3
    x = w - w // 4 - ow if right else w // 4
    y = (h - oh) // 2
    img = img.copy()
    patch = np.empty((oh, ow, 3), np.uint8)
    patch[...] = OBJECT_RGB
    patch[::8] = (40, 0, 40)  # stripes: the object has edges of its own
    img[y:y + oh, x:x + ow] = patch
    truth["moving"] = {"view": name, "box": [x, y, ow, oh], "rgb": list(OBJECT_RGB)}
    return img


def true_view(truth: dict, rays: np.ndarray, view: str | None = None) -> np.ndarray:
    """The world seen along ``rays`` (..., 3), directions in the camera frame of image ``view``
    (a file name; default the set's reference) (x right, y down, z ahead): the texture at gain 1,
    without noise, vignetting or the moving object, as float32 RGB (..., 3) 0–255 — the true
    panorama of a set, for whatever projection, size and crop a panorama of it was rendered at."""
    wd = truth["world"]
    world = scene_world(wd)
    R_ref = np.asarray(truth["images"][view or truth["reference"]]["R"])
    d = np.asarray(rays, np.float64).reshape(-1, 3) @ R_ref  # camera frame → world: Rᵀ d
    lon = np.arctan2(d[:, 0], d[:, 2])
    lat = np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2]))
    n = len(d)
    side = 1024  # cv2.remap takes at most 32767 rows: sample as rows of 1024
    pad = -n % side
    mx = np.r_[(lon + np.pi) * wd["ppr"], np.zeros(pad)].astype(np.float32).reshape(-1, side)
    my = np.r_[(lat - wd["lat0"]) * wd["ppr"], np.zeros(pad)].astype(np.float32).reshape(-1, side)
    out = np.concatenate([cv2.remap(world, mx[r:r + side], my[r:r + side], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                          for r in range(0, len(mx), side)]).reshape(-1, 3)[:n]
    return out.astype(np.float32).reshape(np.shape(rays)[:-1] + (3,))


def _write_distractor(out: Path, rng, size, truth: dict) -> None:
    """An image of unrelated content: purely procedural shapes and noise, none of the photos the
    worlds are made of (a distractor sharing a photo would genuinely overlap the panorama)."""
    w, h = size
    img = np.zeros((h, w, 3), np.float32)
    img += rng.uniform(40, 200, 3).astype(np.float32)
    for _ in range(w * h // 1500):
        pts = (rng.uniform(0, 1, (int(rng.integers(3, 7)), 2)) * [w, h]).astype(np.int32)
        col = tuple(float(v) for v in rng.uniform(0, 255, 3))
        if rng.random() < 0.5:
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
        else:
            cv2.polylines(img, [pts], True, col, int(rng.integers(1, 4)), cv2.LINE_AA)
    small = rng.normal(0, 20, (h // 8 + 1, w // 8 + 1, 3)).astype(np.float32)
    img += cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    name = _names(rng, 1, "view")[0]
    cv2.imwrite(str(out / name), np.clip(img, 0, 255).astype(np.uint8)[..., ::-1])
    truth["distractor"] = name


def sphere_spec(rows: int, views: int = 30) -> RotatingSpec:
    """The synthetic sphere of ``bench scale``: ``rows`` rows (25° apart) of ``views`` views making
    full turns, 480 × 360 px, f = 550 px (a 47° × 36° view; neighbours overlap 72 % across, 30 %
    between rows)."""
    return RotatingSpec(views=views, rows=rows, row_pitch_deg=25.0, full_turn=True, size=(480, 360), focal=550.0,
                        seed=9)


@dataclass(frozen=True)
class CourtyardSpec:
    """Parameters of :func:`render_courtyard`: a hand-held turn in a courtyard, with parallax.

    ``views`` around a full turn (or ``step_deg`` apart), ``size`` and ``focal`` in pixels.  The
    camera turns about a vertical axis it is ``offset`` metres in front of (a photographer turning
    on the spot holds the camera at arm's length), with ``wobble`` metres of random shift and
    ``jitter_deg`` of pitch and roll per view.  The courtyard: walls ``radius`` metres away and 8 m
    high, a paved floor 1.5 m below the camera, and ``pillars`` columns 0.3 m thick between 2.5 and
    5 m away, so near and far things shift against each other from view to view.  With ``depth``
    each view's depth map is written beside it, as :func:`render_handheld` does; with
    ``true_views`` the true panorama in each view's frame (:func:`_write_true_views`).
    """

    views: int = 24
    full_turn: bool = True
    step_deg: float = 15.0
    size: tuple[int, int] = (720, 480)
    focal: float = 480.0
    offset: float = 0.15
    wobble: float = 0.02
    jitter_deg: float = 1.5
    radius: float = 9.0
    pillars: int = 6
    noise: float = 2.0
    gain_range: tuple[float, float] = (0.9, 1.1)
    seed: int = 0
    depth: bool = False
    true_views: bool = False


def _courtyard_scene(spec: CourtyardSpec, rng, pillar_angles: np.ndarray | None = None):
    """The courtyard's camera matrix, textures and pillar positions (x, z)."""
    w, h = spec.size
    K = np.array([[spec.focal, 0, (w - 1) / 2], [0, spec.focal, (h - 1) / 2], [0, 0, 1.0]])
    # surfaces' textures: walls in (angle around, height), floor in (x, z), pillars in (angle, height)
    px_per_m = 1.5 * spec.focal / 2.5  # about a view's resolution at the nearest pillar, finer further
    wall_w = int(2 * np.pi * spec.radius * px_per_m / 3)
    wall = world_texture(wall_w, int(8.0 * px_per_m / 3), spec.seed, tile=max(64, int(1.5 * px_per_m / 3)))  # a third of the resolution
    side = int(2 * spec.radius * px_per_m / 3)
    floor_tex = world_texture(side, side, spec.seed + 1, tile=max(64, int(0.6 * px_per_m / 3)))
    pillar_tex = world_texture(int(2 * np.pi * 0.3 * px_per_m), int(8.0 * px_per_m / 3), spec.seed + 2)
    ang = rng.uniform(0, 2 * np.pi, spec.pillars) if pillar_angles is None else np.asarray(pillar_angles, float)
    dist = rng.uniform(0.25 * spec.radius, 0.55 * spec.radius, len(ang))
    pillars = np.c_[dist * np.sin(ang), dist * np.cos(ang)]  # (x, z) of each column
    return K, (wall, floor_tex, pillar_tex, pillars, px_per_m)


def render_courtyard(out: str | Path, spec: CourtyardSpec = CourtyardSpec()) -> dict:
    """Render a hand-held turn in a courtyard (see :class:`CourtyardSpec`) by ray casting into
    ``out``; returns (and writes) the truth dict: per file ``K``, ``R`` (world → camera, x right,
    y down, z forward) and ``centre`` (the camera's position in metres; the turning axis is the
    world's y axis through the origin).  No homography relates the views exactly (the scene has
    depth); ``homography_to_reference`` is null."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    K, scene = _courtyard_scene(spec, rng)
    ref = spec.views // 2
    names = _names(rng, spec.views, "view")
    truth = {"kind": "courtyard", "reference": names[ref], "size": [w, h], "full_turn": spec.full_turn,
             "rows": 1, "k1": 0.0, "k2": 0.0, "images": {}}
    for k in range(spec.views):
        yaw = (k - ref) * (360.0 / spec.views if spec.full_turn else spec.step_deg)
        jit = (0.0, 0.0) if k == ref else tuple(rng.uniform(-spec.jitter_deg, spec.jitter_deg, 2))
        R = rotation(yaw, jit[0], jit[1])
        # the camera sits `offset` in front of the axis, along its own viewing direction
        fwd = R[2] * np.array([1.0, 0.0, 1.0])
        fwd /= np.linalg.norm(fwd)
        C = spec.offset * fwd + (rng.normal(0, spec.wobble, 3) if k != ref else 0.0)
        img, depth = _cast(K, R, C, (w, h), spec, *scene)
        gain = float(rng.uniform(*spec.gain_range))
        img = _finish_view(img, rng, spec.noise, gain, 0.0)
        cv2.imwrite(str(out / names[k]), img[..., ::-1])
        truth["images"][names[k]] = {"K": K.tolist(), "R": R.tolist(), "centre": [float(v) for v in C],
                                     "homography_to_reference": None, "gain": gain, "yaw_deg": yaw,
                                     "pitch_deg": jit[0], "roll_deg": jit[1], "focal": spec.focal}
        if spec.depth:
            dname = f"depth_{Path(names[k]).stem}.npy"
            np.save(out / dname, depth.astype(np.float32))
            truth["images"][names[k]]["depth"] = dname
    if spec.true_views:
        _write_true_views(out, truth, K, (w, h), spec, scene)
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


def _write_true_views(out: Path, truth: dict, K: np.ndarray, size, spec: CourtyardSpec, scene) -> None:
    """The true panorama of a set with depth, in each view's frame: the scene cast from the views'
    mean centre along each view's rays (its K and R), at gain 1 without noise, written as
    ``true/<name>`` (truth ``true_view``; the centre as ``true_centre``).  A panorama shows the
    world as seen from one point; these are what a faithful one shows where each photo is."""
    (out / "true").mkdir(exist_ok=True)
    centre = np.mean([v["centre"] for v in truth["images"].values()], axis=0)
    truth["true_centre"] = [float(c) for c in centre]
    for name, v in truth["images"].items():
        img, _ = _cast(K, np.asarray(v["R"]), centre, size, spec, *scene)
        cv2.imwrite(str(out / "true" / name), np.clip(np.rint(img), 0, 255).astype(np.uint8)[..., ::-1])
        v["true_view"] = f"true/{name}"


@dataclass(frozen=True)
class HandheldSpec:
    """Parameters of :func:`render_handheld`: a photographer walking sideways while turning.

    ``views`` photos ``step_deg`` apart in yaw, the camera moving ``walk`` metres to its right
    between shots (plus ``wobble`` metres of random shift, ``jitter_deg`` of pitch and roll), in
    the courtyard of :class:`CourtyardSpec` (walls ``radius`` metres away, a floor 1.5 m below
    the camera) with ``pillars`` columns placed across the views, 2.2 to 5 m away: near and far
    surfaces shift against each other by tens of pixels from view to view.  With ``true_views``
    the true panorama in each view's frame is written too (:func:`_write_true_views`).
    """

    views: int = 5
    step_deg: float = 16.0
    walk: float = 0.25
    size: tuple[int, int] = (640, 480)
    focal: float = 520.0
    wobble: float = 0.02
    jitter_deg: float = 1.0
    radius: float = 9.0
    pillars: int = 4
    noise: float = 2.0
    gain_range: tuple[float, float] = (0.95, 1.05)
    seed: int = 0
    true_views: bool = False


def render_handheld(out: str | Path, spec: HandheldSpec = HandheldSpec()) -> dict:
    """Render a hand-held walk-and-turn (see :class:`HandheldSpec`) into ``out``, with each view's
    depth: ``depth_<name>.npy`` (float32 (h, w), metres along each pixel's ray, inf for the sky),
    so that the true correspondence of every pixel is known
    (:func:`datasets_synth.depth.true_correspondence`).
    Returns (and writes) the truth dict: per file ``K``, ``R``, ``centre`` and ``depth``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    w, h = spec.size
    court = CourtyardSpec(size=spec.size, focal=spec.focal, radius=spec.radius, pillars=spec.pillars,
                          noise=spec.noise, seed=spec.seed)
    ref = spec.views // 2
    span = np.radians(spec.step_deg * (spec.views - 1))
    angles = np.linspace(-span / 2, span / 2, max(spec.pillars, 1)) + rng.uniform(-0.1, 0.1, max(spec.pillars, 1))
    K, scene = _courtyard_scene(court, rng, angles[:spec.pillars])
    names = _names(rng, spec.views, "hand")
    truth = {"kind": "handheld", "reference": names[ref], "size": [w, h], "full_turn": False, "rows": 1,
             "k1": 0.0, "k2": 0.0, "images": {}}
    for k in range(spec.views):
        yaw = (k - ref) * spec.step_deg
        jit = (0.0, 0.0) if k == ref else tuple(rng.uniform(-spec.jitter_deg, spec.jitter_deg, 2))
        R = rotation(yaw, jit[0], jit[1])
        C = np.array([(k - ref) * spec.walk, 0.0, 0.0]) + (rng.normal(0, spec.wobble, 3) if k != ref else 0.0)
        img, depth = _cast(K, R, C, (w, h), court, *scene)
        gain = float(rng.uniform(*spec.gain_range))
        img = _finish_view(img, rng, spec.noise, gain, 0.0)
        cv2.imwrite(str(out / names[k]), img[..., ::-1])
        dname = f"depth_{Path(names[k]).stem}.npy"
        np.save(out / dname, depth.astype(np.float32))
        truth["images"][names[k]] = {"K": K.tolist(), "R": R.tolist(), "centre": [float(v) for v in C],
                                     "homography_to_reference": None, "gain": gain, "yaw_deg": yaw,
                                     "pitch_deg": jit[0], "roll_deg": jit[1], "focal": spec.focal, "depth": dname}
    if spec.true_views:
        _write_true_views(out, truth, K, (w, h), court, scene)
    (out / "truth.json").write_text(json.dumps(truth, indent=2))
    return truth


def _cast(K, R, C, size, spec: CourtyardSpec, wall, floor_tex, pillar_tex, pillars, px_per_m):
    """One view of the courtyard: each pixel's ray from ``C`` to the nearest surface, textured;
    returns the image (h, w, 3) and each ray's length to its surface (h, w), inf for the sky."""
    w, h = size
    d = _directions(K, R, (w, h), 0.0, 0.0).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = len(d)
    floor_y, top_y = 1.5, -6.5
    best = np.full(n, np.inf)
    u = np.zeros(n, np.float32)
    v = np.zeros(n, np.float32)
    which = np.zeros(n, np.int8)  # 0 sky, 1 wall, 2 floor, 3 pillar
    # walls: |C_xz + t d_xz| = radius, the far root
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = C[0] * d[:, 0] + C[2] * d[:, 2]
    c = C[0] ** 2 + C[2] ** 2 - spec.radius ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b + np.sqrt(b * b - a * c)) / a
    y = C[1] + t * d[:, 1]
    hit = np.isfinite(t) & (t > 0) & (y <= floor_y) & (y >= top_y)
    best[hit] = t[hit]
    which[hit] = 1
    P = C + t[:, None] * d
    u[hit] = (np.arctan2(P[hit, 0], P[hit, 2]) + np.pi) / (2 * np.pi) * wall.shape[1]
    v[hit] = (y[hit] - top_y) / (floor_y - top_y) * wall.shape[0]
    # floor
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (floor_y - C[1]) / d[:, 1]
    P = C + t[:, None] * d
    hit = (d[:, 1] > 0) & (t < best) & (P[:, 0] ** 2 + P[:, 2] ** 2 < spec.radius ** 2)
    best[hit] = t[hit]
    which[hit] = 2
    u[hit] = (P[hit, 0] + spec.radius) / (2 * spec.radius) * floor_tex.shape[1]
    v[hit] = (P[hit, 2] + spec.radius) / (2 * spec.radius) * floor_tex.shape[0]
    # pillars: |C_xz + t d_xz − p| = 0.3, the near root
    for k, (px, pz) in enumerate(pillars):
        bx, bz = C[0] - px, C[2] - pz
        b = bx * d[:, 0] + bz * d[:, 2]
        c = bx * bx + bz * bz - 0.09
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(b * b - a * c)) / a
        y = C[1] + t * d[:, 1]
        hit = np.isfinite(t) & (t > 0) & (t < best) & (y <= floor_y) & (y >= top_y)
        best[hit] = t[hit]
        which[hit] = 3
        P = C + t[:, None] * d
        around = np.arctan2(P[hit, 0] - px, P[hit, 2] - pz) + np.pi + k  # each pillar its own strip
        u[hit] = np.mod(around / (2 * np.pi), 1.0) * pillar_tex.shape[1]
        v[hit] = (y[hit] - top_y) / (floor_y - top_y) * pillar_tex.shape[0]
    img = np.zeros((n, 3), np.float32)
    for code, tex in ((1, wall), (2, floor_tex), (3, pillar_tex)):
        sel = which == code
        if sel.any():
            m = int(sel.sum())
            side = 1024
            pad = -m % side
            mx = np.r_[u[sel], np.zeros(pad)].astype(np.float32).reshape(-1, side)
            my = np.r_[v[sel], np.zeros(pad)].astype(np.float32).reshape(-1, side)
            img[sel] = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 3)[:m]
    sky = which == 0
    img[sky] = np.array([150.0, 190.0, 230.0]) * (0.8 + 0.2 * np.clip(-d[sky, 1:2], 0, 1))
    return img.reshape(h, w, 3), best.reshape(h, w)


def render_clipped_sky(out: str | Path, gains=(1.0, 1.35, 1.0, 1.35), seed: int = 0, white_balance=None,
                       sky_colour=(200.0, 186.0, 192.0)) -> dict:
    """Four views slid along a wall under a smooth pink-grey sky (a flat scene: the homography
    model holds exactly), each exposed with its gain: a gain past ~1.2 clips the whole sky to
    white, so clipped and unclipped views alternate, as a brighter and a darker shot of one sky.
    ``white_balance``: per view an RGB multiplier (4 × 3) as a camera's white balance that
    differs between shots (default neutral); ``sky_colour`` the sky's RGB at its top left.
    Writes ``v0.png``..``v3.png``; returns the truth: each view's ``x0`` on the 2400 × 700 world,
    its ``gain``, the ``sky_rows`` (0-300) and the sky's true colour ``sky`` (rows, 2400, 3)."""
    import cv2

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    H, W = 700, 2400
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, W)[None, :]
    y = np.linspace(0, 1, 300)[:, None]
    world = np.zeros((H, W, 3), np.float32)
    r, g, b = sky_colour
    world[:300, :, 0] = r + 12 * x + 10 * y
    world[:300, :, 1] = g + 6 * x + 10 * y
    world[:300, :, 2] = b + 10 * y
    world[300:] = world_texture(W, H - 300, seed=seed + 3).astype(np.float32)[..., :3]
    views = []
    wb = np.ones((4, 3)) if white_balance is None else np.asarray(white_balance, np.float64).reshape(4, 3)
    for k, (x0, g) in enumerate(zip([0, 520, 1040, 1560], gains)):
        f = (g * wb[k]).astype(np.float32)
        v = np.clip(world[:, x0:x0 + 800] * f + rng.normal(0, 1.0, (H, 800, 3)), 0, 255).astype(np.uint8)
        cv2.imwrite(str(out / f"v{k}.png"), cv2.cvtColor(v, cv2.COLOR_RGB2BGR))
        views.append({"x0": x0, "gain": float(g), "white_balance": wb[k].tolist()})
    return {"views": views, "sky_rows": (0, 300), "sky": world[:300]}

"""Compositing a panorama tile by tile: exposure, seams, blending, crop, any output size.

First a low-resolution pass (:mod:`stitcher.compositing.overview`) decides everything that needs the whole
panorama — the images' gains (:mod:`stitcher.compositing.exposure`), the seams (:mod:`stitcher.compositing.seams`) and the
crop rectangle (:mod:`stitcher.compositing.crop`) — from small arrays.  Then the kept region of the canvas is
rendered in rows of tiles: for each tile every image that reaches it is warped from its own pixels
(:func:`stitcher.compositing.warping.warp`), given its gains and its share along the seams, and fed to a blender
(:mod:`stitcher.compositing.blending`: multi-band, feathering, or none); the multi-band blender works on the
tile plus a margin as deep as its pyramid reaches, so tiles blended apart equal one whole blend.
Each finished row of tiles goes to a sink — the output array, or a TIFF written tile by tile — so
memory is a row of tiles and the images' pixels, whatever the output's size.  Every pixel sums its
images in the same order: threads change no pixel.  The low-resolution pass's outcome
(:class:`StripPlan`) is all a strip's rendering needs besides the images it reaches, so strips
rendered in other processes (:mod:`stitcher.run.cluster`) give the same pixels too.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..geometry.projections import Projection
from ..geometry.transforms import Transform
from ..io.sinks.strips import ArraySink
from .blending import BLENDERS, MultiBandBlender
from .crop import overview_crop
from .exposure import COMPENSATORS, Gains, NoCompensator, within_white
from .masks import keep_at, keep_in_labels, kept_shares, split, without_removed
from .median import median_over
from .overview import build_overview, overview_factor
from .seams import SEAM_FINDERS, SEAM_PIXELS, NoSeams, Seams
from .warping import Canvas, feather_weights, image_boxes, premultiply, remap_tables, warp

__all__ = ["output_format", "render", "Settings", "Composite", "compose_panorama", "PREVIEW_SIDE", "StripPlan",
           "plan_strips", "render_rows", "render_tile"]

#: Rows of a strip (feathering, no blending) are chosen so a strip holds about this many pixels.
STRIP_PIXELS = 1_000_000
#: An image is low-pass filtered (shrunk by area averaging) before warping when the panorama
#: samples it more than this much more coarsely than its own pixels (``--scale`` below 1):
#: bilinear sampling alone would alias.
PREFILTER = 1.5
#: Side of a multi-band tile (plus its margin on every side).
TILE = 1024
#: The longest side of the preview every composite also gives (thumbnails, results pages).
PREVIEW_SIDE = 1024

_WHITE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def output_format(images: Sequence[np.ndarray]) -> tuple[int, np.dtype, float]:
    """Channels (1 or 3), dtype and white level of a panorama of these images: colour if any
    is, and the deepest of their types (float32 > uint16 > uint8)."""
    colour = any(im.ndim == 3 and im.shape[2] >= 3 for im in images)  # grey + alpha is grey
    dtypes = {im.dtype for im in images}
    channels = 3 if colour else 1
    if np.dtype(np.float32) in dtypes:
        return channels, np.dtype(np.float32), 1.0
    if np.dtype(np.uint16) in dtypes:
        return channels, np.dtype(np.uint16), 65535.0
    return channels, np.dtype(np.uint8), 255.0


@dataclass(frozen=True)
class Settings:
    """How to composite: ``exposure`` (a key of :data:`~stitcher.compositing.exposure.COMPENSATORS`),
    ``seams`` (of :data:`~stitcher.compositing.seams.SEAM_FINDERS`), ``blend`` (of
    :data:`~stitcher.compositing.blending.BLENDERS`), ``bands`` of the multi-band blender, ``crop``
    to the largest rectangle inside the covered area, ``alpha`` channel, ``tile`` side of the
    tiles of a tiled blender (each blended with its margin around it), ``strip_pixels`` about
    as many pixels in a strip of an untiled one, ``seam_pixels`` the most overview pixels the seam
    finder works on, ``prefilter`` the coarsening beyond which an image is area-averaged first,
    ``remove_moving`` the median of the photos where three or more cover a place
    (:mod:`~stitcher.compositing.median`)."""

    exposure: str = "gain"
    seams: str = "dp"
    blend: str = "multiband"
    bands: int = 5
    crop: bool = False
    alpha: bool = False
    tile: int = TILE
    strip_pixels: int = STRIP_PIXELS
    seam_pixels: int = SEAM_PIXELS
    prefilter: float = PREFILTER
    remove_moving: bool = False


@dataclass(frozen=True)
class Composite:
    """A rendered panorama: ``image`` (None when a sink other than the array took it), ``mask``
    (None likewise), ``crop`` (x, y, w, h) in pixels of the uncropped canvas or None, ``region``
    the canvas box rendered, the images' ``gains``, ``shape`` of the image, ``preview`` (the
    image shrunk to at most :data:`PREVIEW_SIDE` pixels on its longest side), ``crop_note``
    (what the crop kept of the covered area, see :func:`_crop`) and ``overview_seconds`` (the
    low-resolution pass: gains, seams, crop)."""

    image: np.ndarray | None
    mask: np.ndarray | None
    crop: tuple | None
    region: tuple
    gains: Gains | None = None
    channels: int = 3
    dtype: np.dtype = field(default=np.dtype(np.uint8))
    shape: tuple = ()
    preview: np.ndarray | None = None
    crop_note: str = ""
    overview_seconds: float = 0.0


@dataclass(frozen=True)
class _Source:
    index: int
    pixels: np.ndarray  # (h', w') or (h', w', 3) colour, native dtype; shrunk when prefiltered
    valid: np.ndarray | None  # (h', w') uint8 alpha, 255 where the image has content
    scale: np.float32  # native value → output value
    transform: Transform
    boxes: list  # (c0, r0, c1, r1) on the canvas: two for an image across a wrapping canvas's seam
    shape: tuple  # (h, w): the full-resolution image, whose pixels the transform maps


def _source(k: int, pixels: np.ndarray, transform: Transform, projection: Projection, canvas: Canvas,
            white: float, density: float = 1.0, prefilter: float = PREFILTER) -> _Source | None:
    """An image ready to warp (its alpha as validity), or None when it misses the canvas.  Pixels
    are kept by reference, not copied or converted, unless the panorama samples the image
    ``density`` > ``prefilter`` times more coarsely than its pixels: then it is shrunk by area
    averaging first to about 1.25 of its pixels per panorama pixel (no aliasing)."""
    pixels = np.asarray(pixels)
    shape = pixels.shape[:2]
    boxes = image_boxes(transform, shape, projection, canvas)
    if not boxes:
        return None
    valid = None
    if pixels.dtype not in (np.uint8, np.uint16, np.float32):
        pixels = pixels.astype(np.float32)
    if pixels.ndim == 3 and pixels.shape[2] in (2, 4):  # colour or grey with alpha
        pixels, valid = premultiply(pixels)
    elif pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[..., 0]
    if density > prefilter:
        f = 1.25 / density
        size = (max(2, round(shape[1] * f)), max(2, round(shape[0] * f)))
        pixels = cv2.resize(np.ascontiguousarray(pixels), size, interpolation=cv2.INTER_AREA)
        if valid is not None:
            valid = cv2.resize(valid, size, interpolation=cv2.INTER_AREA)
    scale = np.float32(white / _WHITE.get(pixels.dtype, white))
    return _Source(k, np.ascontiguousarray(pixels), valid, scale, transform, boxes, shape)


def _sampling(src: _Source) -> tuple[float, float]:
    """Stored pixels per full-resolution pixel of a source (x, y): 1 unless it was shrunk."""
    return src.pixels.shape[1] / src.shape[1], src.pixels.shape[0] / src.shape[0]


def _intersect(a, b):
    c0, r0 = max(a[0], b[0]), max(a[1], b[1])
    c1, r1 = min(a[2], b[2]), min(a[3], b[3])
    return (c0, r0, c1, r1) if c0 < c1 and r0 < r1 else None


@dataclass(frozen=True)
class StripPlan:
    """Everything the rendering of a strip of the panorama needs besides the images' pixels,
    decided once on the overview: so any process holding the plan and the images its strips
    reach renders the same pixels (:mod:`stitcher.run.cluster` ships it to a Dask cluster's workers).

    ``members`` the images that reach the canvas, their ``transforms``, ``density`` (the
    panorama's sampling of each image, which decides prefiltering) and ``boxes`` on the canvas;
    ``region`` the canvas box rendered (the crop); ``tile`` the side of a blender's tiles and
    ``rows`` the rows of a strip; ``margin`` and ``align`` the blender's reach and grid."""

    settings: Settings
    projection: Projection
    canvas: Canvas
    members: tuple
    transforms: dict
    density: dict
    boxes: dict
    channels: int
    dtype: np.dtype
    white: float
    gains: Gains | None
    seams: object
    region: tuple
    tile: int
    rows: int
    margin: int
    align: int
    keep: dict = field(default_factory=dict)  # index → (h, w) bool: the kept region (masks.py)

    @property
    def width(self) -> int:
        return self.region[2] - self.region[0]

    @property
    def height(self) -> int:
        return self.region[3] - self.region[1]

    @property
    def out_channels(self) -> int:
        return self.channels + (1 if self.settings.alpha else 0)

    def strips(self) -> list[tuple[int, int]]:
        """The strips' rows (y0, y1), top to bottom, in the region's pixels."""
        return [(y0, min(self.height, y0 + self.rows)) for y0 in range(0, self.height, self.rows)]

    def needs(self, y0: int, y1: int, columns: tuple[int, int] | None = None) -> list[int]:
        """The images whose pixels strip rows ``y0``–``y1`` (of ``columns`` (x0, x1), default
        all) may use: their boxes meet that part and the blender's margin around it."""
        reach = self.margin + self.align
        a, z = columns or (0, self.width)
        top, bottom = self.region[1] + y0 - reach, self.region[1] + y1 + reach
        left, right = self.region[0] + a - reach, self.region[0] + z + reach
        return [k for k in self.members
                if any(b[1] < bottom and b[3] > top and b[0] < right and b[2] > left for b in self.boxes[k])]

    def source(self, k: int, pixels: np.ndarray) -> _Source:
        """Image k ready to warp, from its pixels (prefiltered as the plan's density asks)."""
        return _source(k, pixels, self.transforms[k], self.projection, self.canvas, self.white, self.density[k],
                       self.settings.prefilter)


def _new_blender(settings: Settings, channels: int, dtype, white: float):
    kind = BLENDERS[settings.blend]
    if kind is MultiBandBlender:
        return MultiBandBlender(channels, dtype, white, settings.alpha, settings.bands)
    return kind(channels, dtype, white, settings.alpha)


def _blender(plan: StripPlan):
    return _new_blender(plan.settings, plan.channels, plan.dtype, plan.white)


def plan_strips(
    images: Mapping[int, np.ndarray],
    transforms: Mapping[int, Transform],
    projection: Projection,
    canvas: Canvas,
    settings: Settings = Settings(),
    native: Mapping[int, float] | None = None,
    keep: Mapping[int, np.ndarray] | None = None,
) -> tuple[StripPlan, dict, tuple | None, str]:
    """The low-resolution pass — gains, seams, crop on the overview — and the strips: the
    :class:`StripPlan`, the images ready to warp (index → source), the crop (x, y, w, h) or None
    and its note.  ``keep``: per image its kept region ((h, w) bool, :mod:`~stitcher.compositing.masks`)."""
    # the stages, chosen once from the settings
    for name, choices in (("blend", BLENDERS), ("exposure", COMPENSATORS), ("seams", SEAM_FINDERS)):
        if getattr(settings, name) not in choices:
            raise ValueError(f"{name} must be one of {', '.join(choices)}, got {getattr(settings, name)!r}")
    compensator, seam_finder = COMPENSATORS[settings.exposure], SEAM_FINDERS[settings.seams]

    members = sorted(transforms)
    channels, dtype, white = output_format([np.asarray(images[k]) for k in members])
    native = native or {}
    density = {k: native.get(k, canvas.scale) / canvas.scale for k in members}
    sources = {k: s for k in members
               if (s := _source(k, images[k], transforms[k], projection, canvas, white, density[k],
                                settings.prefilter)) is not None}
    shapes = {k: s.shape for k, s in sources.items()}

    gains = seams = None
    region = (0, 0, canvas.width, canvas.height)
    crop, crop_note = None, ""
    if not isinstance(compensator, NoCompensator) or not isinstance(seam_finder, NoSeams) or settings.crop:
        factor = overview_factor(canvas, shapes, native)
        whites = {k: _WHITE.get(np.asarray(images[k]).dtype, 1.0) for k in sources}
        ov = build_overview({k: images[k] for k in sources}, transforms, projection, canvas, factor, whites)
        gains = compensator.solve(ov, shapes)
        # a blob where photos disagree is grown by the blender's reach: no transition runs into it
        reach = 2**settings.bands if settings.blend == "multiband" else 2
        seams = seam_finder.find(ov, gains, settings.seam_pixels, int(np.ceil(reach * ov.factor)) + 1)
        if keep and seams is not None:  # a kept region wins the seam
            seams = Seams(keep_in_labels(seams.labels, ov.views, keep), seams.factor, sorted(ov.views))
        if settings.crop:
            crop, crop_note = overview_crop(ov, canvas,
                                            lambda box: _covered(list(sources.values()), projection, canvas, box))
            if crop is not None:
                x, y, w, h = crop
                region = (x, y, x + w, y + h)
        del ov

    probe = _new_blender(settings, channels, dtype, white)
    width = region[2] - region[0]
    if probe.tiled:
        tile = max(1, settings.tile)
        rows = tile
    else:
        tile = width
        rows = max(8, settings.strip_pixels // max(width, 1))
    plan = StripPlan(settings, projection, canvas, tuple(sources), {k: transforms[k] for k in sources},
                     {k: density[k] for k in sources}, {k: s.boxes for k, s in sources.items()}, channels,
                     np.dtype(dtype), white, gains, seams, region, tile, rows, probe.margin, probe.align,
                     {k: m for k, m in (keep or {}).items() if k in sources})
    return plan, sources, crop, crop_note


def render_tile(plan: StripPlan, sources: Mapping[int, _Source], box: tuple, out: np.ndarray,
                mask: np.ndarray) -> None:
    """Blend canvas box ``box`` (c0, r0, c1, r1) into ``out`` and ``mask`` (views of a strip's rows)."""
    c0, r0, c1, r1 = box
    canvas, projection, seams, gains = plan.canvas, plan.projection, plan.seams, plan.gains
    blender = _blender(plan)
    margin, align = plan.margin, plan.align
    # the tile plus the blender's margin, its origin on the blender's grid (clipped to the canvas)
    e0 = max(0, (c0 - margin) // align * align)
    f0 = max(0, (r0 - margin) // align * align)
    roi = (e0, f0, min(canvas.width, c1 + margin), min(canvas.height, r1 + margin))
    blender.prepare(roi)
    parts, kept = [], []
    # how far beyond its seam an image's pixels count: the blender's reach, or the softened seam
    pad = margin if margin else (int(np.ceil(6 / seams.factor)) if seams else 0)
    for k in plan.members:  # the same order for every tile, thread and process
        src = sources.get(k)
        for bx in plan.boxes[k]:
            b = _intersect(bx, roi)
            if b is not None and seams is not None and not plan.settings.remove_moving:
                b = seams.extent(k, b, pad)  # (the median takes every photo that covers a place)
            if b is None:
                continue
            if src is None:
                raise KeyError(f"strip rendering was not given image {k}, which it reaches")
            warped, cov, mx, my = warp(src.pixels, src.valid, src.transform, projection, canvas, b,
                                       return_maps=True, shape=src.shape)
            if not (cov > 0).any():
                continue
            field_ = gains.field(k, mx, my, src.shape) if gains is not None else None
            lift = gains.lift(k, warped, mx, my, src.shape, _WHITE.get(src.pixels.dtype, plan.white)) \
                if gains is not None else None
            if lift is not None:  # clipped highlights: a neighbour's colour, or the photo's white
                field_ = lift if field_ is None else lift * field_[..., None]
                if warped.ndim == 2:
                    field_ = field_[..., 0]
            if gains is not None and warped.dtype != np.float32:  # a gained pixel keeps its hue at white
                field_ = within_white(warped, field_, gains.channel[k], _WHITE.get(warped.dtype, plan.white))
            if field_ is not None:
                warped = warped.astype(np.float32) * (field_[..., None] if warped.ndim == 3 and field_.ndim == 2
                                                      else field_)
            g = src.scale * (gains.channel[k].astype(np.float32) if gains is not None else np.float32(1))
            if plan.channels == 1:
                g = g.reshape(-1)[0]
            parts.append((k, b, warped, cov, g))
            kept.append(keep_at(plan.keep[k], mx, my) & (cov > 0) if k in plan.keep else None)
    for (k, b, warped, weight, g), (*_, cov, _g) in zip(kept_shares(_shares(parts, seams, blender), kept), parts):
        # the image's own pixels (a blender with a reach fills its bands in beyond them)
        blender.feed(warped, weight, (b[0], b[1]), g, support=cov >= 1.0)
    blender.blend(out, mask, inner=(c0, r0, c1, r1))
    if plan.settings.remove_moving:  # passers-by: the photos' median where three or more cover
        median_over(parts, (c0, r0, c1, r1), out, plan.channels, plan.white, kept)


def render_rows(plan: StripPlan, sources: Mapping[int, _Source], y0: int, y1: int,
                out: np.ndarray | None = None, mask: np.ndarray | None = None,
                run: Callable | None = None, columns: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Render rows ``y0``–``y1`` of the plan's region, every tile of them (or of ``columns``
    (x0, x1), on the tiles' grid), into ``out`` ((y1 − y0, x1 − x0, out channels)) and ``mask``
    ((y1 − y0, x1 − x0) uint8), allocated when not given; ``run(function, list of args)`` may
    run the tiles at once (they cover disjoint pixels)."""
    a, z = columns or (0, plan.width)
    if out is None:
        out = np.zeros((y1 - y0, z - a, plan.out_channels), plan.dtype)
        mask = np.zeros((y1 - y0, z - a), np.uint8)
    rx0, ry0 = plan.region[0], plan.region[1]
    tasks = []
    for x0 in range(a, z, plan.tile):
        x1 = min(z, x0 + plan.tile)
        tasks.append((plan, sources, (rx0 + x0, ry0 + y0, rx0 + x1, ry0 + y1), out[:, x0 - a:x1 - a],
                      mask[:, x0 - a:x1 - a]))
    if run is None:
        for t in tasks:
            render_tile(*t)
    else:
        run(render_tile, tasks)
    return out, mask


def compose_panorama(
    images: Mapping[int, np.ndarray],
    transforms: Mapping[int, Transform],
    projection: Projection,
    canvas: Canvas,
    settings: Settings = Settings(),
    native: Mapping[int, float] | None = None,
    *,
    sink_factory: Callable | None = None,
    run: Callable | None = None,
    farm: Callable | None = None,
    masks: Mapping[int, np.ndarray] | None = None,
) -> Composite:
    """Composite the panorama of ``images`` (index → pixels) with their ``transforms``.

    Parameters
    ----------
    masks : mapping int → (h, w) uint8, optional
        Compositing masks (:mod:`~stitcher.compositing.masks`: white keep, black remove, grey
        neutral), each its image's size.
    native : mapping int → float, optional
        Each image's native scale (canvas units, :func:`stitcher.geometry.projections.native_scales`),
        which sizes the overview.
    sink_factory : callable(height, width, channels, dtype, origin) → sink, optional
        Where the rendered region goes, a row of tiles at a time (default :class:`ArraySink`);
        ``origin`` is the region's (x, y) on the canvas (a crop's corner), which places a sphere.
    run : callable(function, list of args), optional
        Runs ``function(*args)`` for every tile of a row, e.g. on a thread pool, and returns the
        results in order; default one by one.
    farm : callable(plan, strips) → iterator of (y0, y1, out, mask), optional
        Renders the plan's strips elsewhere (:func:`stitcher.run.cluster.strip_farm`: a Dask
        cluster's workers) and yields them in order; default here, with ``run``.

    Returns
    -------
    Composite
    """
    t0 = time.perf_counter()
    keep = {}
    if masks:  # a removed region is transparent from here on; a kept one is handed to the plan
        images = {k: without_removed(p, masks[k]) if k in masks else p for k, p in images.items()}
        keep = {k: kept for k, m in masks.items() if k in images and (kept := split(m)[0]).any()}
    plan, sources, crop, crop_note = plan_strips(images, transforms, projection, canvas, settings, native, keep)
    overview_seconds = time.perf_counter() - t0
    height, width = plan.height, plan.width
    region, out_channels = plan.region, plan.out_channels
    if sink_factory is None:
        sink = ArraySink(height, width, out_channels, plan.dtype)
    else:
        sink = sink_factory(height, width, out_channels, plan.dtype, origin=(region[0], region[1]))
    m = getattr(sink, "row_multiple", 1)  # strips start where the sink can take them (TIFF tile rows)
    if plan.rows % m:
        plan = replace(plan, rows=-(-plan.rows // m) * m)
    shrink = min(1.0, PREVIEW_SIDE / max(width, height))
    preview = np.zeros((max(1, round(height * shrink)), max(1, round(width * shrink)), out_channels), plan.dtype)

    def finished(y0: int, y1: int, out: np.ndarray) -> None:
        p0 = round(y0 * shrink)
        p1 = min(max(p0 + 1, round(y1 * shrink)), preview.shape[0])
        if p1 > p0:
            small = cv2.resize(out, (preview.shape[1], p1 - p0), interpolation=cv2.INTER_AREA)
            preview[p0:p1] = small.reshape(p1 - p0, preview.shape[1], -1)
        sink.done(y0, y1)

    try:
        if farm is None:
            for y0, y1 in plan.strips():
                out, mask = sink.rows(y0, y1)
                render_rows(plan, sources, y0, y1, out, mask, run)
                finished(y0, y1, out)
        else:
            del sources  # the workers read their own
            for y0, y1, strip, strip_mask in farm(plan, plan.strips()):
                out, mask = sink.rows(y0, y1)
                out[...] = strip
                mask[...] = strip_mask
                finished(y0, y1, out)
    except BaseException:
        sink.close(False)
        raise
    sink.close(True)
    image = getattr(sink, "image", None)
    channels = plan.channels
    if channels == 1 and not settings.alpha:
        preview = preview[..., 0]
        if image is not None:
            image = image[..., 0]
    shape = (height, width) if channels == 1 and not settings.alpha else (height, width, out_channels)
    return Composite(image, getattr(sink, "mask", None), crop, region, plan.gains, channels, plan.dtype, shape,
                     preview, crop_note, overview_seconds)


def _shares(parts, seams, blender):
    """Each image's weight in a tile: its coverage, shaped by the seams as the blender says
    (:meth:`~stitcher.compositing.blending.Blender.share`: feathering softly, multi-band and no
    blending by the pixels the seams give the image).  Where the low-resolution seams give a
    covered pixel to nobody (at the images' edges), the coverage decides
    (:meth:`~stitcher.compositing.blending.Blender.orphan`).
    """
    if not parts:
        return []
    if seams is None and blender.soft:  # the coverage itself, no pixel unclaimed
        return parts
    shares = [blender.share(cov, seams, k, b) for k, b, warped, cov, g in parts]
    # where nobody was given a covered pixel, give it by coverage
    c0 = min(b[0] for _, b, *_ in parts)
    r0 = min(b[1] for _, b, *_ in parts)
    c1 = max(b[2] for _, b, *_ in parts)
    r1 = max(b[3] for _, b, *_ in parts)
    claimed = np.zeros((r1 - r0, c1 - c0), np.float32)
    deepest = np.zeros((r1 - r0, c1 - c0), np.float32)
    for (k, b, warped, cov, g), s in zip(parts, shares):
        sl = (slice(b[1] - r0, b[3] - r0), slice(b[0] - c0, b[2] - c0))
        claimed[sl] += s
        np.maximum(deepest[sl], cov, out=deepest[sl])
    out = []
    for (k, b, warped, cov, g), s in zip(parts, shares):
        sl = (slice(b[1] - r0, b[3] - r0), slice(b[0] - c0, b[2] - c0))
        orphan = (claimed[sl] <= 0) & (cov > 0)
        if orphan.any():
            s = s.copy()
            blender.orphan(s, cov, orphan, deepest[sl])
        out.append((k, b, warped, s, g))
    return out


def _covered(sources: Sequence[_Source], projection: Projection, canvas: Canvas, box) -> bool:
    """Whether every canvas pixel of ``box`` shows some image's content (its source position at
    least half a pixel inside the image's border, where bilinear sampling has only real pixels)."""
    c0, r0, c1, r1 = box
    need = np.ones((r1 - r0, c1 - c0), bool)
    for src in sources:
        for b in src.boxes:
            b = _intersect(b, box)
            if b is None:
                continue
            mx, my = remap_tables(src.transform, projection, canvas, b)
            inside = feather_weights(mx, my, src.shape) >= 1.0
            if src.valid is not None:
                sx, sy = _sampling(src)
                inside &= cv2.remap(src.valid, mx * sx + (sx - 1) / 2, my * sy + (sy - 1) / 2, cv2.INTER_NEAREST,
                                    borderMode=cv2.BORDER_CONSTANT) > 0
            need[b[1] - r0:b[3] - r0, b[0] - c0:b[2] - c0] &= ~inside
            if not need.any():
                return True
    return not need.any()


def render(images, transforms, projection, canvas, alpha: bool = False, run=None, strip_pixels: int = STRIP_PIXELS):
    """Feathered rendering of the whole canvas without exposure compensation or seams:
    ``(image, mask)``."""
    c = compose_panorama(images, transforms, projection, canvas,
                         Settings(exposure="none", seams="none", blend="feather", alpha=alpha,
                                  strip_pixels=strip_pixels), run=run)
    return c.image, c.mask

"""Multi-channel images: a microscope's channels (fluorescence stains, phase contrast) stored as
the pages of a TIFF (axes ``CYX``, as Fiji, Micro-Manager and OME-TIFF write them) or as an
array's last axis when that is not colour (two channels, or five and more).

Such a stack is registered on one channel and composed on all (:func:`stitcher.stitch`): each
channel is read as a gray image through a :class:`ChannelSource`, which the pipeline takes like
any other image.  :func:`stack_info` tells a stack from a photo by its header, and gives the
channels' names and the physical pixel size where the file records them (OME-XML).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...options import ReadOptions
from .image import Image, check_pixels

__all__ = ["StackInfo", "stack_info", "read_stack", "ChannelSource", "pixel_size_of"]

#: Micrometres per unit of OME-XML's PhysicalSizeXUnit.
_UNITS = {"µm": 1.0, "um": 1.0, "micron": 1.0, "nm": 1e-3, "mm": 1e3, "cm": 1e4, "m": 1e6, "Å": 1e-4}


@dataclass(frozen=True)
class StackInfo:
    """What a multi-channel image is: its channel count, their names, and its pixel size
    (micrometres, None when the file does not say)."""

    channels: int
    names: tuple[str, ...]
    pixel_size: float | None = None


def _is_tiff(item) -> bool:
    return isinstance(item, (str, os.PathLike)) and Path(item).suffix.lower() in (".tif", ".tiff")


def _ome(tf) -> tuple[tuple[str, ...], float | None]:
    """Channel names and pixel size (µm) from a TIFF's OME-XML."""
    xml = tf.ome_metadata if tf.is_ome else None
    if not xml:
        return (), None
    names = tuple(re.findall(r'<Channel\b[^>]*\bName="([^"]*)"', xml))
    size = None
    m = re.search(r'<Pixels\b[^>]*>', xml)
    if m:
        px = re.search(r'PhysicalSizeX="([0-9.eE+-]+)"', m.group(0))
        unit = re.search(r'PhysicalSizeXUnit="([^"]+)"', m.group(0))
        if px:
            size = float(px.group(1)) * _UNITS.get(unit.group(1) if unit else "µm", 1.0)
    return names, size if size and size > 0 else None


def _axes(tf) -> tuple[str, tuple[int, ...]]:
    series = tf.series[0]
    return series.axes, tuple(series.shape)


def stack_info(item) -> StackInfo | None:
    """The channels of a multi-channel image (a TIFF's pages along ``C``, or an (H, W, C) array
    with C = 2 or C ≥ 5); None for a photo (gray, RGB, RGBA) or anything else.  Reads a file's
    header only."""
    if isinstance(item, ChannelSource):
        return None
    if isinstance(item, np.ndarray):
        if item.ndim == 3 and (item.shape[2] == 2 or item.shape[2] >= 5):
            return StackInfo(item.shape[2], tuple(f"channel {c}" for c in range(item.shape[2])))
        return None
    if not _is_tiff(item) or not Path(item).is_file():
        return None
    import tifffile

    try:
        with tifffile.TiffFile(item) as tf:
            axes, shape = _axes(tf)
            names, size = _ome(tf)
    except Exception:  # not a TIFF tifffile reads: the photo reader says what is wrong with it
        return None
    dims = {a: n for a, n in zip(axes, shape) if n > 1}
    if "Y" not in axes or "X" not in axes:
        return None
    other = [a for a in dims if a not in "YX"]
    if other == ["S"] and dims["S"] in (3, 4):
        return None  # colour samples
    if len(other) != 1:
        return None  # a photo, or a time series / z-stack this reader does not take apart
    n = dims[other[0]]
    names = names if len(names) == n else tuple(f"channel {c}" for c in range(n))
    return StackInfo(n, names, size)


def read_stack(item, channel: int | None = None) -> np.ndarray:
    """(H, W, C) pixels of a multi-channel image (see :func:`stack_info`), or with ``channel``
    that channel's (H, W) alone: a TIFF with a page per channel (CYX) decodes that page only.
    Raises IndexError for a channel the image does not hold."""
    if isinstance(item, np.ndarray):
        a = item
    else:
        import tifffile

        with tifffile.TiffFile(item) as tf:
            series = tf.series[0]
            axes = series.axes
            dims = [(x, n) for x, n in zip(axes, series.shape) if n > 1 or x in "YX"]
            if channel is not None and dims[0][0] not in "YX" and len(series.pages) == dims[0][1] \
                    and [x for x, _ in dims[1:]] == ["Y", "X"]:
                if not 0 <= channel < dims[0][1]:
                    raise IndexError(f"channel {channel} of {dims[0][1]}")
                return series.pages[channel].asarray()
            a = series.asarray()
        keep = [k for k, n in enumerate(a.shape) if n > 1 or axes[k] in "YX"]
        a = a.reshape([a.shape[k] for k in keep])
        axes = "".join(axes[k] for k in keep)
        a = np.moveaxis(a, next(k for k, x in enumerate(axes) if x not in "YX"), -1)
    if channel is None:
        return a
    if not 0 <= channel < a.shape[2]:
        raise IndexError(f"channel {channel} of {a.shape[2]}")
    return a[..., channel]


def pixel_size_of(item) -> float | None:
    """The physical pixel size (µm) a TIFF's OME-XML records; None otherwise."""
    if isinstance(item, ChannelSource):
        item = item.item
    if not _is_tiff(item) or not Path(item).is_file():
        return None
    import tifffile

    try:
        with tifffile.TiffFile(item) as tf:
            return _ome(tf)[1]
    except Exception:
        return None


@dataclass(frozen=True)
class ChannelSource:
    """One channel of an image, read as a gray image: a channel of a stack (``stack=True``), or
    one colour channel of a photo (registration on one channel, ``--register-channel``).  Taken
    by the pipeline as any image that reads itself (``read(index, options)``)."""

    item: object
    channel: int
    stack: bool = True

    @property
    def path(self) -> Path | None:
        return Path(self.item) if isinstance(self.item, (str, os.PathLike)) else None

    @property
    def name(self) -> str:
        return Path(self.item).name if self.path is not None else "array"

    def read(self, index: int, options: ReadOptions = ReadOptions()) -> Image:
        from .readers import as_image

        what = f"image {index} ({self.name})"
        if self.stack:
            try:
                plane = read_stack(self.item, self.channel)  # that channel's page alone, where it has one
            except IndexError:
                n = (stack_info(self.item) or StackInfo(0, ())).channels
                raise InputError(f"{what}: has {n} channels, so channel {self.channel} does not exist; "
                                 f"give --register-channel from 0 to {n - 1}") from None
            except Exception as exc:
                raise InputError(f"{what}: cannot be read as a multi-channel image ({type(exc).__name__}: {exc})"
                                 ) from None
            return Image(index, self.name if self.path is not None else f"array {index}",
                         check_pixels(np.ascontiguousarray(plane), what), self.path)
        image = as_image(self.item, index, options)
        channels = 1 if image.pixels.ndim == 2 else min(3, image.pixels.shape[2])  # alpha is no channel
        if not 0 <= self.channel < channels:
            raise InputError(f"{image.label}: has {channels} channel{'s' if channels > 1 else ''}, so channel "
                             f"{self.channel} does not exist; give --register-channel from 0 to {channels - 1}")
        if image.pixels.ndim == 2:
            return image
        return replace(image, pixels=np.ascontiguousarray(image.pixels[..., self.channel]))

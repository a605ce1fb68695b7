"""Registration on one channel: multi-channel tiles (a microscope's stains as a TIFF's pages) are
registered on one channel and composed on every one; colour photos may be registered on one
colour channel (``register_channel``) and composed in colour.

:func:`channel_plan` decides, before any work, what :func:`stitcher.stitch` does with the
inputs: which sources to register on (:class:`~stitcher.io.read.stacks.ChannelSource`), which to
compose, and what the output can hold; :func:`stack_planes` puts the composed channels together.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.read.stacks import ChannelSource, StackInfo, pixel_size_of, stack_info

__all__ = ["ChannelPlan", "channel_plan", "stack_planes"]


@dataclass(frozen=True)
class ChannelPlan:
    """What to register on and what to compose.

    ``register``: the sources registration reads (one gray channel each).  ``compose``: per
    output channel, the sources to compose (a stack's channels), or one entry of the inputs
    themselves (photos composed in colour).  ``channel``: the channel registered on; ``info``:
    the stack (None for photos); ``pixel_size``: micrometres per pixel, if known."""

    register: tuple
    compose: tuple
    channel: int
    info: StackInfo | None
    pixel_size: float | None

    @property
    def note(self) -> str:
        if self.info is None:
            return f"registered on colour channel {self.channel} ({('red', 'green', 'blue')[self.channel]})"
        return (f"registered on channel {self.channel} ({self.info.names[self.channel]}) of {self.info.channels}, "
                f"composed on all {self.info.channels}")


def _label(k: int, item) -> str:
    return f"image {k} ({Path(item).name})" if isinstance(item, (str, os.PathLike)) else f"image {k} (array)"


def channel_plan(images: Sequence[object], register_channel: int | None, pixel_size: float | None,
                 output: Path | None) -> ChannelPlan | None:
    """The plan for ``images`` (None: no stack among them and no channel asked for: a stitch as
    usual).  Refuses, naming the image, a mix of stacks and photos, stacks of different channel
    counts, a channel a stack does not have, and an output format that cannot hold the channels."""
    infos = [stack_info(it) for it in images]
    stacks = [(k, i) for k, i in enumerate(infos) if i is not None]
    if pixel_size is not None:
        size = pixel_size
    elif stacks:  # the first tile's, read with its channels
        size = infos[0].pixel_size if infos[0] is not None else None
    else:
        size = next((s for it in images[:1] if (s := pixel_size_of(it))), None)
    if not stacks:
        if register_channel is None:
            return None
        return ChannelPlan(tuple(ChannelSource(it, register_channel, stack=False) for it in images), (tuple(images),),
                           register_channel, None, size)
    if len(stacks) != len(images):
        k = next(k for k, i in enumerate(infos) if i is None)
        raise InputError(f"{_label(k, images[k])} is not a multi-channel image, but {_label(stacks[0][0], images[stacks[0][0]])} "
                         f"holds {stacks[0][1].channels} channels; give tiles of one kind")
    counts = {i.channels for _, i in stacks}
    if len(counts) > 1:
        k = next(k for k, i in stacks if i.channels != stacks[0][1].channels)
        raise InputError(f"{_label(k, images[k])} holds {infos[k].channels} channels, {_label(0, images[0])} "
                         f"{infos[0].channels}; every tile must hold the same channels")
    info = infos[0]
    channel = 0 if register_channel is None else register_channel
    if channel >= info.channels:
        raise InputError(f"--register-channel {channel}: the tiles hold {info.channels} channels "
                         f"({', '.join(info.names)}); give 0 to {info.channels - 1}")
    if output is not None and Path(output).suffix.lower() not in (".tif", ".tiff"):
        raise InputError(f"output {output}: {info.channels} channels can be written as TIFF (.tif) or OME-TIFF "
                         f"(.ome.tif), not {Path(output).suffix}")
    return ChannelPlan(tuple(ChannelSource(it, channel) for it in images),
                       tuple(tuple(ChannelSource(it, c) for it in images) for c in range(info.channels)),
                       channel, info, size)


def stack_planes(planes: Sequence[np.ndarray | None]) -> np.ndarray:
    """(H, W, C): the composed channels, each (H, W), stacked."""
    shapes = {p.shape[:2] for p in planes}
    if len(shapes) != 1:
        raise AssertionError(f"the channels were composed on different canvases: {sorted(shapes)}")
    return np.stack([p if p.ndim == 2 else p[..., 0] for p in planes], axis=-1)


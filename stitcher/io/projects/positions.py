"""Stage positions of tiles: Fiji's ``TileConfiguration.txt`` (its Grid/Collection stitching's
2-D format: ``name; ; (x, y)`` lines after ``dim = 2``) and a CSV (``file,x,y``, a header line
optional), read as a mapping from file name to the tile's top-left corner in pixels; and the
registered positions written back in Fiji's format (``TileConfiguration.registered.txt``)."""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping
from pathlib import Path

from ...errors import InputError

__all__ = ["read_positions", "format_tile_configuration", "write_tile_configuration"]

_LINE = re.compile(r"^\s*([^;]+?)\s*;\s*[^;]*;\s*\(\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*(?:,\s*[-+0-9.eE]+\s*)?\)\s*$")


def read_positions(path: str | os.PathLike) -> dict[str, tuple[float, float]]:
    """``{file name: (x, y)}`` from a TileConfiguration file or a CSV (by its content: a line
    ``name; ; (x, y)`` or ``dim = …`` makes it Fiji's).  Names are taken as file names (any
    folder part dropped), so the tiles may live anywhere."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"positions {p}: cannot be read ({exc})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    out: dict[str, tuple[float, float]] = {}
    fiji = any(ln.strip().lower().startswith("dim") or ";" in ln for ln in lines)
    if fiji:
        for n, ln in enumerate(lines, 1):
            if ln.strip().lower().startswith("dim"):
                if ln.split("=")[-1].strip() not in ("2", "3"):
                    raise InputError(f"positions {p}: {ln.strip()!r}: only 2-D tile configurations are read")
                continue
            m = _LINE.match(ln)
            if m is None:
                raise InputError(f"positions {p}, line {ln.strip()!r}: expected 'name; ; (x, y)'")
            out[Path(m.group(1).strip()).name] = (float(m.group(2)), float(m.group(3)))
    else:
        for row in csv.reader(lines):
            if len(row) < 3:
                raise InputError(f"positions {p}: the row {','.join(row)!r} needs file,x,y")
            try:
                x, y = float(row[1]), float(row[2])
            except ValueError:
                if not out:  # a header
                    continue
                raise InputError(f"positions {p}: the row {','.join(row)!r} has no numbers for x, y") from None
            out[Path(row[0].strip()).name] = (x, y)
    if not out:
        raise InputError(f"positions {p}: no tile positions in it")
    return out


def format_tile_configuration(positions: Mapping[str, tuple[float, float]]) -> str:
    """Fiji's 2-D TileConfiguration text for ``{file name: (x, y)}``."""
    body = "".join(f"{name}; ; ({x:.3f}, {y:.3f})\n" for name, (x, y) in positions.items())
    return "# Define the number of dimensions we are working on\ndim = 2\n\n# Define the image coordinates\n" + body


def write_tile_configuration(path: str | os.PathLike, positions: Mapping[str, tuple[float, float]],
                             *, protect: tuple = ()) -> Path:
    """Write :func:`format_tile_configuration` atomically."""
    from ..write.files import write_text

    return write_text(path, format_tile_configuration(positions), protect=protect)

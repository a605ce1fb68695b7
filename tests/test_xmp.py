"""Photo-sphere (GPano) metadata: read back with an independent reader (exiftool), the values
checked against the panorama's own geometry, for a full turn and a partial sphere."""

from __future__ import annotations

import json
import math
import shutil
import subprocess

import pytest

from datasets_synth.render import RotatingSpec, render_rotating
from stitcher import StitchConfig, stitch
from stitcher.io.read.xmp import gpano_xmp, photo_sphere

needs_exiftool = pytest.mark.skipif(shutil.which("exiftool") is None, reason="exiftool (Debian libimage-exiftool-perl) not installed")


def _gpano(path) -> dict:
    out = subprocess.run(["exiftool", "-j", "-n", "-XMP-GPano:all", str(path)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)[0]


def _expected(pano) -> dict:
    w, h = pano.size
    full = round(2 * math.pi * pano.scale)
    x, y = (pano.crop[0], pano.crop[1]) if pano.crop is not None else (0, 0)  # offset is the uncropped canvas'
    u0, v0 = pano.offset[0] + x / pano.scale, pano.offset[1] + y / pano.scale
    return {"ProjectionType": "equirectangular", "FullPanoWidthPixels": full, "FullPanoHeightPixels": full // 2,
            "CroppedAreaImageWidthPixels": min(w, full), "CroppedAreaImageHeightPixels": h,
            "CroppedAreaLeftPixels": round((u0 + math.pi) * pano.scale) % full,
            "CroppedAreaTopPixels": round((v0 + math.pi / 2) * pano.scale)}


def _check(got: dict, want: dict) -> None:
    for k, v in want.items():
        if k in ("CroppedAreaLeftPixels", "CroppedAreaTopPixels"):  # a position: rounding either way
            assert abs(got[k] - v) <= 1, (k, got[k], v)
        else:
            assert got[k] == v, (k, got[k], v)


@needs_exiftool
def test_a_full_turn_is_a_photo_sphere_in_jpeg_and_png(tmp_path):
    render_rotating(tmp_path / "in", RotatingSpec(views=12, full_turn=True, size=(480, 360), focal=420.0, seed=1))
    files = sorted((tmp_path / "in").glob("*.png"))
    for suffix in (".jpg", ".png"):
        out = tmp_path / f"pano{suffix}"
        pano = stitch(files, output=out)
        assert pano.projection.name == "spherical" and pano.wrap
        got = _gpano(out)
        want = _expected(pano)
        assert got["UsePanoramaViewer"] in (True, 1, "True")
        _check(got, want)
        assert got["CroppedAreaImageWidthPixels"] == got["FullPanoWidthPixels"] == pano.size[0]  # all the way round
        # the strip sits about the horizon: its rows straddle the full sphere's middle row
        assert got["CroppedAreaTopPixels"] < got["FullPanoHeightPixels"] / 2 < got["CroppedAreaTopPixels"] + pano.size[1]


@needs_exiftool
def test_a_tiff_written_as_it_is_rendered_carries_the_sphere(tmp_path):
    """The TIFF sink is opened once the crop is known: its XMP tag places the cropped strip."""
    render_rotating(tmp_path / "in", RotatingSpec(views=12, full_turn=True, size=(480, 360), focal=420.0, seed=1))
    out = tmp_path / "pano.tif"
    pano = stitch(sorted((tmp_path / "in").glob("*.png")), output=out)
    assert pano.image is None, "written as it was rendered"
    got = _gpano(out)
    _check(got, _expected(pano))
    assert got["CroppedAreaImageWidthPixels"] == got["FullPanoWidthPixels"]


@needs_exiftool
def test_a_partial_sphere_says_where_it_sits(tmp_path):
    render_rotating(tmp_path / "in", RotatingSpec(views=4, step_deg=30.0, size=(480, 360), focal=420.0, seed=2))
    for suffix in (".jpg", ".tif"):  # in memory, and streamed (the crop's corner passed to the TIFF sink)
        out = tmp_path / f"strip{suffix}"
        pano = stitch(sorted((tmp_path / "in").glob("*.png")), StitchConfig(projection="spherical"), output=out)
        assert pano.crop is not None and pano.crop[:2] != (0, 0)
        got = _gpano(out)
        _check(got, _expected(pano))
        assert got["CroppedAreaImageWidthPixels"] < got["FullPanoWidthPixels"] / 2  # about 140 of 360 degrees


@needs_exiftool
def test_other_projections_carry_no_sphere(tmp_path):
    render_rotating(tmp_path / "in", RotatingSpec(views=3, seed=3))
    out = tmp_path / "flat.jpg"
    pano = stitch(sorted((tmp_path / "in").glob("*.png")), StitchConfig(projection="cylindrical"), output=out)
    assert pano.projection.name == "cylindrical"
    assert "FullPanoWidthPixels" not in _gpano(out)


def test_photo_sphere_numbers():
    s = photo_sphere("spherical", (-math.pi, -0.5), 1000 / (2 * math.pi), (1000, 160))
    assert (s.full_width, s.full_height, s.width, s.left, s.full_turn) == (1000, 500, 1000, 0, True)
    assert s.top == round((math.pi / 2 - 0.5) * 1000 / (2 * math.pi))
    assert photo_sphere("cylindrical", (0, 0), 100.0, (10, 10)) is None
    assert b'GPano:CroppedAreaTopPixels="%d"' % s.top in gpano_xmp(s)

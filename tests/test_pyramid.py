"""Deep Zoom output: the top level is the panorama pixel for pixel, each coarser level an area
downsample of the finer one, tile names and counts by the DZI rules for odd sizes, and the
pyramid written atomically."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import FOUR_VIEWS

from stitcher import StitchConfig, compose
from stitcher.errors import InputError
from stitcher.io import TEMP_MARK
from stitcher.io.sinks.pyramid import DeepZoomSink, dzi_levels, write_pyramid
from stitcher.io.sinks.viewer_page import SPHERE_WIDTH, sphere_view
from stitcher.io.read.xmp import PhotoSphere, photo_sphere


def _read(path: Path) -> np.ndarray:
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return cv2.cvtColor(a, cv2.COLOR_BGRA2RGBA if a.shape[2] == 4 else cv2.COLOR_BGR2RGB) if a.ndim == 3 else a


def _level(files: Path, L: int, size, tile: int = 254, overlap: int = 1) -> np.ndarray:
    """Level L reassembled from its tiles, checking every tile's extent on the way."""
    w, h = size
    out = None
    names = sorted(p.name for p in (files / str(L)).iterdir())
    cols, rows = -(-w // tile), -(-h // tile)
    assert len(names) == cols * rows
    for c in range(cols):
        for r in range(rows):
            a = _read(files / str(L) / f"{c}_{r}.png")
            x0, y0 = max(0, c * tile - overlap), max(0, r * tile - overlap)
            x1, y1 = min(w, (c + 1) * tile + overlap), min(h, (r + 1) * tile + overlap)
            assert a.shape[:2] == (y1 - y0, x1 - x0), (L, c, r)
            if out is None:
                out = np.zeros((h, w) + a.shape[2:], a.dtype)
            out[y0:y1, x0:x1] = a
    return out


def test_dzi_level_sizes_follow_the_rules_for_odd_sizes():
    levels = dzi_levels(1517, 1003)
    assert len(levels) == 1 + math.ceil(math.log2(1517)) == 12
    assert levels[0] == (1, 1) and levels[-1] == (1517, 1003)
    assert levels[-2] == (759, 502) and levels[-3] == (380, 251)  # rounded up at every halving
    assert dzi_levels(1, 1) == [(1, 1)]


def test_every_level_is_an_area_downsample_of_the_finer(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (1003, 1517, 3), dtype=np.uint8)
    img[:, :500] = cv2.GaussianBlur(img[:, :500], (0, 0), 3)  # smooth and rough content both
    write_pyramid(tmp_path / "p.dzi", img, tile_format="png")
    text = (tmp_path / "p.dzi").read_text()
    assert re.search(r'TileSize="254"', text) and 'Overlap="1"' in text and 'Format="png"' in text
    assert '<Size Width="1517" Height="1003"/>' in text
    levels = dzi_levels(1517, 1003)
    files = tmp_path / "p_files"
    assert sorted(int(p.name) for p in files.iterdir()) == list(range(len(levels)))
    finer = _level(files, len(levels) - 1, levels[-1])
    assert np.array_equal(finer, img)
    for L in range(len(levels) - 2, -1, -1):
        coarse = _level(files, L, levels[L])
        h, w = finer.shape[:2]
        even = np.pad(finer, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")  # an odd edge averages with itself
        want = cv2.resize(even, (even.shape[1] // 2, even.shape[0] // 2), interpolation=cv2.INTER_AREA)
        assert coarse.shape == want.shape
        assert np.abs(coarse.astype(int) - want.astype(int)).max() <= 1, L
        finer = coarse
    assert finer.shape[:2] == (1, 1)


def test_the_top_level_is_the_tiff_rendering_pixel_for_pixel(stitched, tmp_path):
    files, _, first = stitched(**FOUR_VIEWS)
    tif = compose(files, first.alignment, StitchConfig(), output=tmp_path / "p.tif")
    dzi = compose(files, first.alignment, StitchConfig(tile_format="png", tile_size=510), output=tmp_path / "p.dzi")
    assert dzi.image is None and dzi.output == str(tmp_path / "p.dzi")
    import tifffile

    want = tifffile.imread(tmp_path / "p.tif")
    h, w = want.shape[:2]
    assert '<Size Width="%d" Height="%d"/>' % (w, h) in (tmp_path / "p.dzi").read_text()
    top = _level(tmp_path / "p_files", len(dzi_levels(w, h)) - 1, (w, h), tile=510)
    assert np.array_equal(top, want)
    assert tif.shape == dzi.shape


def test_a_failed_pyramid_leaves_nothing_and_a_new_one_replaces_the_old(tmp_path):
    img = np.full((300, 400, 3), 128, np.uint8)
    write_pyramid(tmp_path / "p.dzi", img)
    sink = DeepZoomSink(tmp_path / "p.dzi", 300, 600, 3, np.uint8)
    rows, _ = sink.rows(0, 300)
    rows[...] = 7
    sink.done(0, 300)
    sink.close(False)  # an error while rendering: the old pyramid stays, nothing half-written
    assert not [p for p in tmp_path.iterdir() if TEMP_MARK in p.name]
    assert '<Size Width="400"' in (tmp_path / "p.dzi").read_text()
    write_pyramid(tmp_path / "p.dzi", np.zeros((300, 600, 3), np.uint8))
    assert '<Size Width="600"' in (tmp_path / "p.dzi").read_text()
    assert len(list((tmp_path / "p_files" / "10").iterdir())) == 3 * 2  # 600x300 at 254: 3 x 2 tiles
    assert not [p for p in tmp_path.iterdir() if TEMP_MARK in p.name]


def test_tile_settings_are_checked():
    with pytest.raises(InputError, match="tile_size"):
        StitchConfig(tile_size=300)
    with pytest.raises(InputError, match="tile_format"):
        StitchConfig(tile_format="webp")


def test_cli_writes_a_pyramid(stitched, tmp_path):
    files, _, _ = stitched(**FOUR_VIEWS)
    out = tmp_path / "pano.dzi"
    run = subprocess.run([sys.executable, "-m", "stitcher", "stitch", *map(str, files), "-o", str(out), "-q",
                          "--tile-format", "png"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert out.is_file() and (tmp_path / "pano_files" / "0" / "0_0.png").is_file()
    assert "into pano.dzi" in run.stdout or "pano.dzi" in run.stdout


def test_a_write_error_is_an_output_error_and_leaves_nothing(tmp_path, monkeypatch):
    """A full disk while tiles are written: an OutputError naming the output (errno kept), no
    half-written pyramid or temporary folder, and no hang."""
    from stitcher.errors import OutputError
    from stitcher.io.sinks import pyramid

    def full(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pyramid, "_encode_tile", full)
    with pytest.raises(OutputError, match="p.dzi") as err:
        write_pyramid(tmp_path / "p.dzi", np.zeros((600, 800, 3), np.uint8))
    assert err.value.errno == 28
    assert list(tmp_path.iterdir()) == []


def test_the_viewer_page_in_a_real_browser(stitched, tmp_path):
    """pano.html beside the pyramid, opened from disk in headless Chromium: tiles load, none is
    missing, the screenshot is not blank, and zooming in fetches finer levels."""
    import shutil
    import time

    from test_batch import _browser

    files, _, first = stitched(**FOUR_VIEWS)
    # three times the images' size: the whole panorama on screen needs coarser levels than the top
    compose(files, first.alignment, StitchConfig(scale=3.0), output=tmp_path / "pano.dzi")
    page = tmp_path / "pano.html"
    assert page.is_file()
    text = page.read_text()
    assert "OpenSeadragon" in text and "http" not in text.split("<script>")[0]
    moved = tmp_path / "moved"  # the page's links are relative: the folder works wherever it is
    moved.mkdir()
    shutil.copytree(tmp_path / "pano_files", moved / "pano_files")
    shutil.copy(page, moved / "pano.html")
    driver = _browser()
    try:
        driver.get((moved / "pano.html").as_uri())

        def wait(cond, limit=10.0):
            t0 = time.time()
            while time.time() - t0 < limit:
                if driver.execute_script(f"return {cond}"):
                    return True
                time.sleep(0.1)
            return False

        assert wait("window.viewer && viewer.world.getItemCount() > 0 && viewer.world.getItemAt(0).getFullyLoaded()")
        first_levels = driver.execute_script("return Math.max(...window.tileLevels)")
        shot = tmp_path / "page.png"
        driver.save_screenshot(str(shot))
        driver.execute_script("viewer.viewport.zoomTo(viewer.viewport.getMaxZoom(), null, true)")
        assert wait("Math.max(...window.tileLevels) > %d" % first_levels)
        assert driver.execute_script("return window.tileFailures") == []
    finally:
        driver.quit()
    img = _read(shot)
    assert img.std() > 20, "the panorama shows (not a blank screenshot)"


def test_stitcher_view_opens_the_page_from_disk_or_a_local_server(tmp_path):
    import time
    import urllib.request

    write_pyramid(tmp_path / "pano.dzi", np.full((300, 500, 3), 90, np.uint8))
    run = subprocess.run([sys.executable, "-m", "stitcher", "view", str(tmp_path / "pano.dzi"), "--no-browser"],
                         capture_output=True, text=True)
    assert run.returncode == 0 and (tmp_path / "pano.html").as_uri() in run.stdout
    missing = subprocess.run([sys.executable, "-m", "stitcher", "view", str(tmp_path / "none.dzi"), "--no-browser"],
                             capture_output=True, text=True)
    assert missing.returncode == 1 and "no viewer page" in missing.stderr
    server = subprocess.Popen([sys.executable, "-m", "stitcher", "view", str(tmp_path), "--serve", "--no-browser"],
                              stdout=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/pano\.html", line).group(0)
        for _ in range(50):
            try:
                page = urllib.request.urlopen(url, timeout=5).read().decode()
                break
            except OSError:
                time.sleep(0.1)
        assert "OpenSeadragon" in page
        tile = urllib.request.urlopen(url.rsplit("/", 1)[0] + "/pano_files/0/0_0.jpg", timeout=5).read()
        assert tile[:2] == b"\xff\xd8"
    finally:
        server.terminate()
        server.wait(10)


def test_a_batch_of_pyramids_links_every_viewer(tmp_path):
    from datasets_synth.render import RotatingSpec, render_rotating

    for k in range(2):
        render_rotating(tmp_path / "in" / f"set{k}", RotatingSpec(views=3, size=(320, 240), focal=300.0, seed=k))
    run = subprocess.run([sys.executable, "-m", "stitcher", "batch", str(tmp_path / "in"), "-o", str(tmp_path / "out"),
                          "--format", ".dzi", "-q"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    page = (tmp_path / "out" / "index.html").read_text()
    for k in range(2):
        assert (tmp_path / "out" / f"set{k}" / "panorama.html").is_file()
        assert f'href="set{k}/panorama.html"' in page


def test_the_report_says_where_the_pyramid_went(stitched, tmp_path):
    from stitcher import report

    files, _, first = stitched(**FOUR_VIEWS)
    out = tmp_path / "pano.dzi"
    pano = compose(files, first.alignment, StitchConfig(tile_size=510, tile_format="png"), output=out)
    rep = report(pano, str(out), files)
    p = rep["pyramid"]
    assert p == {"dzi": str(out), "tiles": str(tmp_path / "pano_files"), "viewer": str(tmp_path / "pano.html"),
                 "flat_viewer": None, "cube_faces": None,
                 "levels": len(dzi_levels(*pano.size)), "tile_size": 510, "overlap": 1, "format": "png"}
    assert report(first, None, files)["pyramid"] is None


def _sphere_config(page: Path) -> dict:
    import json

    return json.loads(re.search(r"Object\.assign\((\{.*?\}),\s*\n", page.read_text()).group(1))


def test_a_photo_sphere_pyramid_opens_in_a_360_viewer(tmp_path):
    """A full turn and a partial sphere written as pyramids: each NAME.html is a 360° page whose
    extent is the sphere's (from the panorama's own geometry), NAME_flat.html the zoomable one;
    opened from disk in headless Chromium (WebGL in software) each loads without error and shows
    the panorama (not blank, and another view when turned)."""
    import shutil
    import time

    from test_batch import _browser

    from datasets_synth.render import RotatingSpec, render_rotating
    from stitcher import stitch

    render_rotating(tmp_path / "turn", RotatingSpec(views=12, full_turn=True, size=(480, 360), focal=420.0, seed=1))
    render_rotating(tmp_path / "part", RotatingSpec(views=4, step_deg=30.0, size=(480, 360), focal=420.0, seed=2))
    pages = {}
    for name, cfg in (("turn", StitchConfig()), ("part", StitchConfig(projection="spherical"))):
        out = tmp_path / f"{name}.dzi"
        pano = stitch(sorted((tmp_path / name).glob("*.png")), cfg, output=out)
        assert pano.projection.name == "spherical"
        x, y = pano.crop[:2] if pano.crop is not None else (0, 0)
        sphere = photo_sphere("spherical", (pano.offset[0] + x / pano.scale, pano.offset[1] + y / pano.scale),
                              pano.scale, pano.size)
        config = _sphere_config(tmp_path / f"{name}.html")
        assert config["type"] == "equirectangular" and config["autoLoad"]
        want = sphere_view(sphere)
        for k, v in want.items():
            assert config[k] == pytest.approx(v, abs=1e-3), k
        assert "OpenSeadragon" in (tmp_path / f"{name}_flat.html").read_text()
        assert f'href="{name}_flat.html"' in (tmp_path / f"{name}.html").read_text()
        # the extent in degrees is the panorama's size over its scale (pixels per radian)
        assert config["vaov"] == pytest.approx(math.degrees(pano.size[1] / pano.scale), abs=0.2)
        if name == "part":
            assert config["haov"] == pytest.approx(math.degrees(pano.size[0] / pano.scale), abs=0.2)
        pages[name] = (tmp_path / f"{name}.html", config)
    turn, part = pages["turn"][1], pages["part"][1]
    assert turn["haov"] == 360.0 and "minYaw" not in turn
    assert 100 < part["haov"] < 180 and part["maxYaw"] - part["minYaw"] == pytest.approx(part["haov"])
    moved = tmp_path / "moved"  # the page holds its image: it works wherever it is copied
    moved.mkdir()
    driver = _browser(webgl=True)
    try:
        for name, (page, _) in pages.items():
            shutil.copy(page, moved / page.name)
            driver.get((moved / page.name).as_uri())
            t0 = time.time()
            while time.time() - t0 < 10 and not driver.execute_script("return window.sphereLoaded || window.sphereError"):
                time.sleep(0.05)
            assert driver.execute_script("return [window.sphereLoaded, window.sphereError]") == [True, None], name
            time.sleep(0.3)
            shots = [tmp_path / f"{name}-0.png", tmp_path / f"{name}-1.png"]
            driver.save_screenshot(str(shots[0]))
            driver.execute_script("viewer.setYaw(viewer.getYaw() + (viewer.getConfig().haov >= 360 ? 150 : 30), false)")
            time.sleep(0.3)
            driver.save_screenshot(str(shots[1]))
            a, b = (_read(s).astype(np.float32) for s in shots)
            assert a.std() > 20, f"{name}: the sphere shows (not a blank screenshot)"
            assert np.abs(a - b).mean() > 5, f"{name}: turning shows another part of it"
    finally:
        driver.quit()


def test_a_sphere_wider_than_a_texture_shows_a_coarser_level(tmp_path):
    """The 360° page inlines the pyramid's finest level that fits two WebGL textures (for a page
    opened from disk; served, it shows the cube faces); the pyramid keeps every level; numbers of a
    partial sphere's extent."""
    import base64

    w, h = SPHERE_WIDTH + 100, 1000
    sphere = PhotoSphere(w, w // 2, w, h, 0, w // 4 - 300 - h // 2)
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), np.uint8)
    sink = DeepZoomSink(tmp_path / "wide.dzi", h, w, 3, np.uint8, sphere=sphere)
    rows, _ = sink.rows(0, h)
    rows[...] = img
    sink.done(0, h)
    sink.close(True)
    text = (tmp_path / "wide.html").read_text()
    data = base64.b64decode(re.search(r"data:image/jpeg;base64,([A-Za-z0-9+/=]+)", text).group(1))
    shown = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert shown.shape[:2] == (h // 2, -(-w // 2))  # the next level down
    levels = sorted(p.name for p in (tmp_path / "wide_files").iterdir())
    assert levels == sorted([str(L) for L in range(len(dzi_levels(w, h)))] + ["cube"])  # and the cube faces
    assert '"type": "multires"' in text and sink.multires["cubeResolution"] >= w / math.pi
    view = sphere_view(sphere)
    assert view["haov"] == 360.0 and view["vaov"] == pytest.approx(180 * h / (w // 2))
    # the strip's middle is 300 rows above the sphere's: above the horizon by 300 rows' degrees
    assert view["vOffset"] == pytest.approx(180 * 300 / (w // 2), abs=1e-3)
    part = sphere_view(PhotoSphere(3600, 1800, 900, 450, 100, 900))
    assert part == {"haov": 90.0, "vaov": 45.0, "vOffset": -22.5, "minPitch": -45.0, "maxPitch": 0.0,
                    "minYaw": -45.0, "maxYaw": 45.0}


def test_float_and_16_bit_panoramas_become_the_same_8_bit_tiles_as_a_png(tmp_path):
    """One rule for 8-bit output, whole images and a pyramid's strips alike: 16-bit keeps its top
    byte, float (white 1.0) is scaled by 255 — even where a float image is dark throughout."""
    from stitcher.io import write_image

    rng = np.random.default_rng(3)
    for name, img in (("float", rng.random((70, 90, 3)).astype(np.float32) * 0.5),
                      ("u16", rng.integers(0, 65536, (70, 90, 3)).astype(np.uint16))):
        write_pyramid(tmp_path / f"{name}.dzi", img, tile_format="png")
        top = _level(tmp_path / f"{name}_files", len(dzi_levels(90, 70)) - 1, (90, 70))
        want = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8) if name == "float" else (img >> 8).astype(np.uint8)
        assert np.array_equal(top, want), name
        if name == "float":  # a PNG holds 8 bits of a float image (16-bit stays 16-bit there)
            write_image(tmp_path / "float.png", img)
            assert np.array_equal(_read(tmp_path / "float.png"), want)


def _served(folder: Path):
    import functools
    import http.server
    import threading

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(folder)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def test_a_sphere_too_wide_for_a_texture_gets_cube_faces_pannellum_shows_as_the_sphere(tmp_path, monkeypatch):
    """A sphere wider than the 360° page's image gets Pannellum's multi-resolution cube faces:
    served over HTTP the page shows them, from disk the inlined image; at views all round (the
    horizon, up, down, the poles) and for a partial sphere the two show the same picture in
    headless Chromium — so the faces are placed and turned as Pannellum expects."""
    import time

    from test_batch import _browser

    import stitcher.io.sinks.viewer_page as page_mod
    from stitcher.io.sinks.cube import cube_levels

    monkeypatch.setattr(page_mod, "SPHERE_WIDTH", 1024)  # a small sphere stands in for a wide one
    monkeypatch.setattr(page_mod, "SPHERE_HEIGHT", 512)
    rng = np.random.default_rng(0)
    spheres = {}
    for name, (w, h, full, top) in {"full": (2048, 1024, 2048, 0), "part": (1200, 400, 2048, 350)}.items():
        img = cv2.resize(rng.integers(0, 255, (12, 24, 3), np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
        img[:, ::96] = 255
        img[::96] = 0
        sphere = PhotoSphere(full, full // 2, w, h, (full - w) // 2 if w < full else 0, top)
        sink = DeepZoomSink(tmp_path / f"{name}.dzi", h, w, 3, np.uint8, sphere=sphere)
        rows, _ = sink.rows(0, h)
        rows[...] = img
        sink.done(0, h)
        sink.close(True)
        side, levels = cube_levels(sphere)
        assert sink.multires == {"tileResolution": 512, "maxLevel": levels, "cubeResolution": side}
        assert side >= full / math.pi and side % 2 ** (levels - 1) == 0 and side >> (levels - 1) <= 512
        cube = tmp_path / f"{name}_files" / "cube"
        assert sorted(int(p.name) for p in cube.iterdir()) == list(range(1, levels + 1))
        spheres[name] = sphere
    # a partial sphere writes no tile of what it does not show: no face above it, none behind it
    assert not list((tmp_path / "part_files" / "cube").glob("*/u*")) and not list((tmp_path / "part_files" / "cube").glob("*/b*"))
    assert list((tmp_path / "full_files" / "cube").glob("*/u*"))
    # stitcher view serves a page with cube faces (a browser loads them by script over HTTP only)
    view = subprocess.Popen([sys.executable, "-m", "stitcher", "view", str(tmp_path / "full.dzi"), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert re.match(r"viewer: http://127\.0\.0\.1:\d+/full\.html", view.stdout.readline())
    finally:
        view.terminate()
        view.wait(10)
    server = _served(tmp_path)
    driver = _browser(webgl=True)
    views = {"full": [(0, 0), (90, 0), (180, 0), (-90, 0), (0, 60), (45, 80), (30, -85)],
             "part": [(0, 0), (60, 10), (-60, -10)]}
    try:
        shots = {}
        for name in spheres:
            for mode, url in (("equirectangular", (tmp_path / f"{name}.html").as_uri()),
                              ("multires", f"http://127.0.0.1:{server.server_address[1]}/{name}.html")):
                driver.get(url)
                t0 = time.time()
                while time.time() - t0 < 15 and not driver.execute_script("return window.sphereLoaded || window.sphereError"):
                    time.sleep(0.05)
                assert driver.execute_script("return [window.sphereMode, window.sphereLoaded, window.sphereError]") == \
                    [mode, True, None], (name, mode)
                for yaw, pitch in views[name]:
                    driver.execute_script(f"viewer.setHfov(70, false); viewer.setPitch({pitch}, false); "
                                          f"viewer.setYaw({yaw}, false)")
                    time.sleep(0.6)
                    shot = tmp_path / f"{name}-{mode}-{yaw}-{pitch}.png"
                    driver.save_screenshot(str(shot))
                    shots[name, mode, yaw, pitch] = _read(shot)[40:-60].astype(np.float32)  # not the controls
    finally:
        driver.quit()
        server.shutdown()
    for name in spheres:
        first = views[name][0]
        for yaw, pitch in views[name]:
            a, b = shots[name, "equirectangular", yaw, pitch], shots[name, "multires", yaw, pitch]
            assert a.std() > 20, (name, yaw, pitch)
            same = np.abs(a - b).mean()
            assert same < 8, f"{name} at yaw {yaw}, pitch {pitch}: the faces differ from the sphere by {same:.1f}"
            if (yaw, pitch) != first:  # and the views differ from each other: the comparison can fail
                assert np.abs(a - shots[(name, "equirectangular", *first)]).mean() > 3 * same + 10

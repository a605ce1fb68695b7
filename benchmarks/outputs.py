"""``bench outputs``: the Deep Zoom pyramid against libvips' ``dzsave`` on the same image.

Each run is its own process (peak memory is the process's): a synthetic panorama of the size
asked for (a smooth world with fine texture, so JPEG has work to do) is written as a tiled TIFF
once, then (a) stitcher's pyramid step — the TIFF read strip by strip into
:class:`stitcher.io.sinks.pyramid.DeepZoomSink`, as the compositor feeds it — and (b) ``vips dzsave``
(pyvips, when installed: ``pip install pyvips pyvips-binary``) turn it into a 254/1 JPEG
pyramid.  Wall seconds and peak RSS each, and their ratio.

Then the viewer pages in headless Chromium (Selenium and Debian's ``chromium`` /
``chromium-driver``, when installed), opened from disk: the seconds until the first tile is on
screen and until every tile of the first view is, for the flat page; for a photo sphere of the same
size (the pyramid written again with its sphere), the seconds until the 360° page has drawn.

``--compose`` (a rendered 12-view full turn, its report reused at ``--compose-scale``): the
whole ``stitcher compose --from-report`` to a TIFF and to a pyramid, fresh processes, wall
seconds and peak RSS, and their ratio.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_MAKE = r"""
import sys, numpy as np, tifffile, cv2
w, h, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rng = np.random.default_rng(0)
base = cv2.resize(rng.integers(0, 256, (max(2, h // 64), max(2, w // 64), 3), dtype=np.uint8), (w, 256))
def tiles():
    for y in range(0, h, 256):
        n = min(256, h - y)
        strip = np.zeros((256, -(-w // 256) * 256, 3), np.uint8)
        strip[:n, :w] = base[:n] // 2 + rng.integers(0, 128, (n, w, 3), dtype=np.uint8)
        for x in range(0, w, 256):
            yield strip[:, x:x + 256]
tifffile.imwrite(out, data=tiles(), shape=(h, w, 3), dtype=np.uint8, tile=(256, 256), compression="zlib",
                 compressionargs={"level": 1}, photometric="rgb", bigtiff=w * h * 3 > 2**32 - 2**25)
"""

_OURS = r"""
import sys, time, resource, json, numpy as np, tifffile
from stitcher.io.sinks.pyramid import DeepZoomSink
from stitcher.io.read.xmp import PhotoSphere
src, out = sys.argv[1], sys.argv[2]
as_sphere = len(sys.argv) > 3 and sys.argv[3] == "sphere"
t = time.perf_counter()
with tifffile.TiffFile(src) as tf:
    page = tf.pages[0]
    h, w = page.shape[:2]
    th = page.tilelength
    # a strip about the horizon of a full sphere as wide as the image
    sphere = PhotoSphere(w, w // 2, w, min(h, w // 2), 0, max(0, (w // 2 - h) // 2)) if as_sphere else None
    sink = DeepZoomSink(out, h, w, 3, "uint8", sphere=sphere)
    ok = False
    try:
        rows = None
        # the TIFF's tiles, row of tiles by row of tiles, into 256-row strips (as the compositor renders)
        for data, index, shape in page.segments(maxworkers=1, buffersize=16 * 2**20):
            y, x = index[2], index[3]
            if rows is None:
                y0, y1 = y, min(h, y + th)
                rows, _ = sink.rows(y0, y1)
            n = min(shape[2], w - x)
            rows[:, x:x + n] = data[0, :y1 - y0, :n]
            if x + shape[2] >= w:
                sink.done(y0, y1)
                rows = None
        ok = True
    finally:
        sink.close(ok)
print(json.dumps({"wall": time.perf_counter() - t, "peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

_VIPS = r"""
import sys, time, resource, json, pyvips
src, out = sys.argv[1], sys.argv[2]
t = time.perf_counter()
pyvips.Image.new_from_file(src, access="sequential").dzsave(out, tile_size=254, overlap=1, suffix=".jpg[Q=90]")
print(json.dumps({"wall": time.perf_counter() - t, "peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _run(code: str, *args) -> dict | None:
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        print("   failed:", (r.stderr.strip().splitlines() or ["?"])[-1])
        return None
    return json.loads(r.stdout.strip().splitlines()[-1])


def _browser():
    import shutil

    chromium, driver = shutil.which("chromium") or shutil.which("chromium-browser"), shutil.which("chromedriver")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return None
    if not chromium or not driver:
        return None
    opts = Options()
    opts.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--no-first-run", "--window-size=1300,900"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(driver), options=opts)


def _wait(driver, condition: str, t0: float, limit: float = 30.0) -> float:
    while time.perf_counter() - t0 < limit:
        if driver.execute_script(f"return Boolean({condition})"):
            return time.perf_counter() - t0
        time.sleep(0.01)
    return float("nan")


def _page_times(page: Path, sphere: bool) -> str:
    """Seconds from asking the browser for ``page`` (from disk, a fresh browser cache) to the first
    tile and the whole first view (flat), or to the 360° view drawn (sphere)."""
    driver = _browser()
    if driver is None:
        return "no browser (pip install selenium; apt-get install chromium chromium-driver)"
    server = None
    url = page.as_uri()
    from stitcher.io.sinks.pyramid import cube_folder

    if cube_folder(page.with_suffix(".dzi")).is_dir():  # cube faces load over HTTP only
        import functools
        import http.server
        import threading

        class Quiet(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *a):
                pass

        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(page.parent)))
        threading.Thread(target=server.serve_forever, daemon=True).start()
        url = f"http://127.0.0.1:{server.server_address[1]}/{page.name}"
    try:
        t0 = time.perf_counter()
        driver.get(url)
        if sphere:
            drawn = _wait(driver, "window.sphereLoaded || window.sphereError", t0)
            error, mode = driver.execute_script("return [window.sphereError, window.sphereMode]")
            return f"360° view ({mode}) drawn {drawn:.2f} s" + (f" (error: {error})" if error else "")
        first = _wait(driver, "window.tileLevels && window.tileLevels.length > 0", t0)
        full = _wait(driver, "window.viewer && viewer.world.getItemCount() > 0 && "
                             "viewer.world.getItemAt(0).getFullyLoaded()", t0)
        return f"first tile {first:.2f} s, first view complete {full:.2f} s"
    finally:
        driver.quit()
        if server is not None:
            server.shutdown()


_COMPOSE_SET = r"""
import sys
from pathlib import Path
from datasets_synth.render import RotatingSpec, render_rotating
render_rotating(Path(sys.argv[1]), RotatingSpec(views=12, full_turn=True, size=(960, 720), focal=840.0, seed=1))
"""


def bench_compose(work: Path, scale: float) -> None:
    from .common import run_process

    print(f"\n# compose --from-report to a TIFF and to a Deep Zoom pyramid (12-view full turn of 960x720 photos at "
          f"--scale {scale:g}); fresh processes, wall seconds and peak RSS")
    photos, report = work / "turn", work / "turn.json"
    subprocess.run([sys.executable, "-c", _COMPOSE_SET, str(photos)], check=True)
    files = sorted(map(str, photos.glob("*.png")))
    stitch = run_process([sys.executable, "-m", "stitcher", "stitch", *files, "-o", str(work / "first.jpg"),
                          "--report", str(report), "-q"])
    if stitch.code != 0:
        print("  the stitch failed")
        return
    runs = {}
    for out in ("pano.tif", "pano.dzi"):
        r = run_process([sys.executable, "-m", "stitcher", "compose", "--from-report", str(report), "-o",
                         str(work / out), "--scale", str(scale), "--max-canvas-megapix", "5000", "-q"])
        runs[out] = r
        print(f"  compose to {out:9s} {r.wall:7.1f} s  {r.peak_mb:7.0f} MB" + ("" if r.code == 0 else f"  (exit {r.code})"),
              flush=True)
    a, b = runs["pano.dzi"], runs["pano.tif"]
    if a.code == 0 and b.code == 0:
        import tifffile

        with tifffile.TiffFile(work / "pano.tif") as tf:
            h, w = tf.pages[0].shape[:2]
        print(f"  {w}x{h} ({w * h / 1e6:.0f} MP): ratio pyramid / TIFF: time {a.wall / b.wall:.2f}, "
              f"memory {a.peak_mb / b.peak_mb:.2f}")


def bench_outputs(args) -> int:
    sizes = [(int(a), int(b)) for a, b in (s.lower().split("x") for s in args.sizes)]
    print("# python -m benchmarks outputs: a synthetic panorama as a tiled TIFF, then its 254/1 JPEG (Q 90) Deep Zoom "
          "pyramid by stitcher's streaming sink (the TIFF read in 256-row strips) and by vips dzsave; each a fresh "
          "process, wall seconds and peak RSS")
    for w, h in sizes:
        with tempfile.TemporaryDirectory(prefix="bench_outputs_", dir=args.work) as tmp:
            src = Path(tmp) / "pano.tif"
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c", _MAKE, str(w), str(h), str(src)], check=True)
            print(f"{w}x{h} ({w * h / 1e6:.0f} MP; TIFF made in {time.perf_counter() - t:.0f} s)", flush=True)
            ours = _run(_OURS, src, Path(tmp) / "ours.dzi")
            vips = _run(_VIPS, src, Path(tmp) / "vips")
            for name, r in (("stitcher DeepZoomSink", ours), ("vips dzsave", vips)):
                if r:
                    print(f"  {name:22s} {r['wall']:7.1f} s  {r['peak']:7.0f} MB", flush=True)
            if ours and vips:
                print(f"  ratio stitcher / vips: time {ours['wall'] / vips['wall']:.2f}, memory "
                      f"{ours['peak'] / vips['peak']:.2f}")
            if ours:
                print(f"  flat viewer page from disk: {_page_times(Path(tmp) / 'ours.html', sphere=False)}", flush=True)
                sph = _run(_OURS, src, Path(tmp) / "sphere.dzi", "sphere")
                if sph:
                    print(f"  {'as a photo sphere':22s} {sph['wall']:7.1f} s  {sph['peak']:7.0f} MB  "
                          f"(the pyramid and the 360° page)", flush=True)
                    print(f"  360° viewer page from disk: {_page_times(Path(tmp) / 'sphere.html', sphere=True)}",
                          flush=True)
    if args.compose:
        with tempfile.TemporaryDirectory(prefix="bench_compose_", dir=args.work) as tmp:
            bench_compose(Path(tmp), args.compose_scale)
    return 0

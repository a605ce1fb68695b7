"""The viewer pages beside a Deep Zoom pyramid.

``NAME.html`` opens ``NAME_files/`` with OpenSeadragon (vendored from its npm release,
BSD-3-Clause: ``assets/LICENSE-openseadragon.txt``).  The page is one self-contained file: the
viewer's script is inlined and the tile source is given inline (the ``.dzi``'s numbers), so
nothing is fetched but the tiles themselves, as images — it works opened from disk (where a
browser refuses to read the ``.dzi`` by script) and from any static web server.

A spherical panorama's ``NAME.html`` is a 360° view instead, with Pannellum (vendored from its npm
release, MIT: ``assets/LICENSE-pannellum.txt``): the pyramid's finest level that fits two WebGL
textures (:data:`SPHERE_WIDTH` × :data:`SPHERE_HEIGHT`) inlined as a JPEG — a browser will not
texture WebGL with an image read from disk — and the sphere's horizontal and vertical extent and
vertical offset from its GPano numbers, so a partial sphere sits where it was taken.  A sphere
wider than that has cube faces too (:mod:`stitcher.io.sinks.cube`), which the page shows at full
resolution when it is served over HTTP (from disk, the inlined image).  The flat, zoomable view of
every level is ``NAME_flat.html`` beside it, linked from the 360° page.
"""

from __future__ import annotations

import base64
import html
import json
import math
from importlib import resources
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np

from ..write.files import write_text
from .tiling import CUBE_DIR, flat_page, tiles_folder, viewer_page
from ..read.xmp import PhotoSphere

__all__ = ["deep_zoom_page", "write_deep_zoom_page", "sphere_page", "sphere_view", "write_sphere_page",
           "OPENSEADRAGON_VERSION", "PANNELLUM_VERSION", "SPHERE_WIDTH", "SPHERE_HEIGHT"]

OPENSEADRAGON_VERSION = "6.1.1"
PANNELLUM_VERSION = "2.5.7"
#: The largest equirectangular image the 360° page shows: Pannellum splits one across two
#: textures, and 4096 is the texture side nearly every WebGL device has (phones included).
SPHERE_WIDTH, SPHERE_HEIGHT = 8192, 4096
#: JPEG quality of the 360° page's image.
SPHERE_QUALITY = 88


def _asset(name: str) -> str:
    text = resources.files(__package__).joinpath(f"assets/{name}").read_text(encoding="utf-8")
    # source maps are not shipped: no request for them
    return "\n".join(line for line in text.splitlines() if not line.startswith(("//# sourceMappingURL", "/*# sourceMappingURL")))


def _script() -> str:
    return _asset("openseadragon.min.js")


def _page(title: str, style: str) -> str:
    """A viewer page's head (``title`` escaped already, ``style`` its own CSS) up to ``<body>``."""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
html, body {{ margin: 0; height: 100%; background: #111; color: #ccc; font: 13px system-ui, sans-serif; }}
#view {{ position: fixed; inset: 0; }}
#hint {{ position: fixed; left: 8px; bottom: 6px; }}
{style}
</style>
</head>
<body>
"""


def deep_zoom_page(name: str, width: int, height: int, tile_size: int, overlap: int, fmt: str,
                   title: str | None = None) -> str:
    """The HTML of the page for the pyramid ``<name>.dzi`` / ``<name>_files/`` beside it."""
    source = {"Image": {"xmlns": "http://schemas.microsoft.com/deepzoom/2008",
                        "Url": quote(tiles_folder(f"{name}.dzi").name) + "/",
                        "Format": fmt, "Overlap": str(overlap), "TileSize": str(tile_size),
                        "Size": {"Width": str(width), "Height": str(height)}}}
    title = html.escape(title or name)
    return _page(title, "#hint { opacity: 0.7; pointer-events: none; }") + f"""<div id="view"></div>
<div id="hint">{title} — {width} × {height} px · scroll or pinch to zoom, drag to pan</div>
<script>
{_script()}
</script>
<script>
window.tileFailures = []; window.tileLevels = [];
// the 2D canvas drawer, the level the view needs first and no fade-in: the first view is on
// screen in a fraction of a second, with or without a GPU
window.viewer = OpenSeadragon({{
  id: "view", showNavigationControl: false, visibilityRatio: 0.5, minZoomImageRatio: 0.8,
  maxZoomPixelRatio: 4, drawer: "canvas", immediateRender: true, blendTime: 0,
  tileSources: {json.dumps(source)}
}});
viewer.addHandler("tile-load-failed", function (e) {{ window.tileFailures.push(e.tile ? e.tile.url : String(e.message)); }});
viewer.addHandler("tile-loaded", function (e) {{ window.tileLevels.push(e.tile.level); }});
</script>
</body>
</html>
"""


def write_deep_zoom_page(dzi: str | Path, width: int, height: int, tile_size: int, overlap: int, fmt: str,
                         page: Path | None = None) -> Path:
    """Write the flat viewer page of the pyramid ``dzi`` (atomically; ``NAME.html`` unless ``page``)
    and return its path."""
    dzi = Path(dzi)
    page = viewer_page(dzi) if page is None else page
    write_text(page, deep_zoom_page(dzi.stem, width, height, tile_size, overlap, fmt))
    return page


def sphere_view(sphere: PhotoSphere) -> dict:
    """Pannellum's extent of a (partial) sphere, in degrees: ``haov``, ``vaov``, ``vOffset`` (the
    image's vertical middle above the horizon) and the yaw and pitch limits that keep the view on it."""
    haov = 360.0 * min(sphere.width, sphere.full_width) / sphere.full_width
    vaov = 180.0 * sphere.height / sphere.full_height
    middle = sphere.top + sphere.height / 2
    voffset = 90.0 - 180.0 * middle / sphere.full_height
    view = {"haov": round(haov, 4), "vaov": round(vaov, 4), "vOffset": round(voffset, 4),
            "minPitch": round(voffset - vaov / 2, 4), "maxPitch": round(voffset + vaov / 2, 4)}
    if haov < 360.0:
        view |= {"minYaw": round(-haov / 2, 4), "maxYaw": round(haov / 2, 4)}
    return view


def sphere_page(name: str, image: np.ndarray, sphere: PhotoSphere, multires: dict | None = None,
                title: str | None = None) -> str:
    """The HTML of the 360° page of ``sphere``, showing ``image`` ((H, W, C) uint8 RGB[A], the
    sphere's image at any scale) inlined as a JPEG; it links ``NAME_flat.html``.  With
    ``multires`` (the cube faces' ``tileResolution``, ``maxLevel``, ``cubeResolution``, tiles in
    ``NAME_files/cube``) a page served over HTTP shows the faces at full resolution — a browser
    loads no WebGL texture from disk by script — and opened from disk the inlined image."""
    rgb = image[..., :3] if image.ndim == 3 and image.shape[2] >= 3 else np.dstack([image[..., 0] if image.ndim == 3 else image] * 3)
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, SPHERE_QUALITY])
    if not ok:
        raise OSError("could not encode the 360° page's image")
    view = sphere_view(sphere)
    # a field of view whose height, on a 16:10 window, stays within the sphere's vertical extent
    fit = math.degrees(2 * math.atan(math.tan(math.radians(min(view["vaov"], 170.0)) / 2) * 1.6))
    config = {"type": "equirectangular", "autoLoad": True, "showZoomCtrl": True, "showFullscreenCtrl": True,
              "avoidShowingBackground": True, "ignoreGPanoXMP": True, "hfov": round(min(100.0, view["haov"], fit), 2),
              "maxHfov": round(min(120.0, view["haov"], fit), 2), "minHfov": 10.0, **view}
    title = html.escape(title or name)
    flat = html.escape(quote(flat_page(f"{name}.dzi").name))
    uri = "data:image/jpeg;base64," + base64.b64encode(data.tobytes()).decode("ascii")
    cube = "null"
    if multires is not None:
        cube = json.dumps({"type": "multires", "multiRes": {
            "basePath": quote(tiles_folder(f"{name}.dzi").name) + "/" + CUBE_DIR, "path": "/%l/%s%y_%x", "extension": "jpg",
            **multires}})
    return _page(title, _asset("pannellum.css") + "\n#hint { opacity: 0.8; z-index: 10; }\n#hint a { color: #9cf; }") + f"""<div id="view"></div>
<div id="hint">{title} — {sphere.width} × {sphere.height} px, {view["haov"]:.0f}° × {view["vaov"]:.0f}° · drag to look around ·
<a href="{flat}">flat, zoomable view</a></div>
<script>
{_asset("pannellum.js")}
</script>
<script>
window.sphereLoaded = false; window.sphereError = null;
// the cube faces (full resolution) where the page is served; from disk the image inlined here
var cube = {cube};
window.sphereMode = cube && location.protocol !== "file:" ? "multires" : "equirectangular";
window.viewer = pannellum.viewer("view", Object.assign({json.dumps(config)},
  window.sphereMode === "multires" ? cube : {{panorama: "{uri}"}}));
viewer.on("load", function () {{ window.sphereLoaded = true; }});
viewer.on("error", function (e) {{ window.sphereError = String(e); }});
if (viewer.isLoaded()) window.sphereLoaded = true;  // the faces can be in before the handler
</script>
</body>
</html>
"""


def write_sphere_page(dzi: str | Path, image: np.ndarray, sphere: PhotoSphere, multires: dict | None = None) -> Path:
    """Write the 360° page ``NAME.html`` of the pyramid ``dzi`` (atomically) and return its path."""
    dzi = Path(dzi)
    page = viewer_page(dzi)
    write_text(page, sphere_page(dzi.stem, image, sphere, multires))
    return page

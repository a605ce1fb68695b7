"""``stitcher view``: a Deep Zoom output's viewer page opened in the browser, from disk or served on 127.0.0.1."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import InputError


def _add_view(sub) -> None:
    v = sub.add_parser("view", help="open a panorama's viewer page (a .dzi's pano.html) in the browser",
                       description="Open the viewer page of a Deep Zoom output (-o pano.dzi writes pano.html beside "
                                   "it) in the default browser; with --serve, from a local web server on 127.0.0.1 "
                                   "(a photo sphere with cube faces is always served: its 360° page loads them by "
                                   "script).")
    v.add_argument("path", help="the .dzi, its .html page, or the folder holding one")
    v.add_argument("--serve", action="store_true", help="serve the page's folder on 127.0.0.1 (until interrupted)")
    v.add_argument("--port", type=int, default=0, help="port for --serve (default: a free one)")
    v.add_argument("--no-browser", action="store_true", help="print the page's address without opening a browser")
    v.set_defaults(func=_cmd_view)


def _viewer_page(path: Path) -> Path:
    if path.is_dir():
        pages = sorted(p for p in path.glob("*.html") if p.with_suffix(".dzi").is_file())
        if not pages:
            raise InputError(f"{path}: no viewer page (NAME.html beside NAME.dzi) in this folder")
        return pages[0]
    from ..io.sinks.tiling import viewer_page

    page = viewer_page(path)
    if path.suffix.lower() not in (".dzi", ".html") or not page.is_file():
        raise InputError(f"{path}: no viewer page {page.name} beside it; a Deep Zoom output (-o pano.dzi) writes one")
    return page


def _cmd_view(args) -> int:
    import webbrowser

    page = _viewer_page(Path(args.path))
    from ..io.sinks.tiling import cube_folder

    # a sphere's full-resolution cube faces are loaded by script, which a browser allows over HTTP only
    cube = cube_folder(page.with_suffix(".dzi")).is_dir()
    if cube and not args.serve:
        print("stitcher view: serving the folder, where the 360° page shows the cube faces at full resolution "
              "(opened from disk it shows the sphere at 8192 pixels)", file=sys.stderr)
    if not (args.serve or cube):
        url = page.resolve().as_uri()
        print(f"viewer: {url}", flush=True)
        if not args.no_browser and not webbrowser.open(url):
            print("stitcher view: no browser found here; open the address above in one", file=sys.stderr)
        return 0
    import functools
    import http.server

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a):  # the tiles' requests are not the user's business
            pass

    folder = page.parent.resolve()
    server = http.server.ThreadingHTTPServer(("127.0.0.1", args.port), functools.partial(Quiet, directory=str(folder)))
    from urllib.parse import quote

    url = f"http://127.0.0.1:{server.server_address[1]}/{quote(page.name)}"
    print(f"viewer: {url} (serving {folder}; Ctrl-C to stop)", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0

"""The stitching package (OpenStitching) on the files given, at its defaults, for
``python -m benchmarks pipeline --peer-python``: it needs the non-headless opencv-python, which
cannot share an environment with stitcher's, so a peer interpreter runs this file.  Prints one
JSON line: the images it included, whether it succeeded, its seconds."""

import json
import sys
import time

files = sys.argv[1:]  # the very files stitcher and cv2.Stitcher get
from stitching import Stitcher

kept = {}
_subset = Stitcher.subset
def subset(self, *a):
    r = _subset(self, *a)
    kept["n"] = len(r[0])
    return r
Stitcher.subset = subset
t0 = time.perf_counter()
try:
    pano = Stitcher().stitch(files)
    out = {"included": kept.get("n", len(files)), "ok": True, "size": list(pano.shape[:2])}
except Exception as exc:
    out = {"included": 0, "ok": False, "error": f"{type(exc).__name__}: {exc}"[:100]}
out["seconds"] = time.perf_counter() - t0
print(json.dumps(out))

"""Run by a Python with m2stitch installed (``--peer-python``): the tiles of a grid folder (its
``truth.json`` gives rows, columns and names) → JSON of each tile's top-left position in pixels
and the seconds m2stitch took.  Not imported by the benchmarks' own interpreter."""

import json
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import m2stitch


def main(folder: str) -> None:
    d = Path(folder)
    truth = json.loads((d / "truth.json").read_text())
    names = truth["order"]
    rows = [truth["images"][n]["cell"][0] for n in names]
    cols = [truth["images"][n]["cell"][1] for n in names]
    images = np.stack([np.asarray(Image.open(d / n), dtype=np.float32) for n in names])
    t0 = time.perf_counter()
    try:
        grid, _ = m2stitch.stitch_images(images, rows, cols, row_col_transpose=False)
        note = ""
    except AssertionError as exc:  # its own advice: a lower NCC threshold
        grid, _ = m2stitch.stitch_images(images, rows, cols, row_col_transpose=False, ncc_threshold=0.1)
        note = f"default NCC threshold failed ({exc}); 0.1"
    seconds = time.perf_counter() - t0
    pos = {n: [float(grid["x_pos"][k]), float(grid["y_pos"][k])] for k, n in enumerate(names)}
    print(json.dumps({"positions": pos, "seconds": seconds, "note": note}))


if __name__ == "__main__":
    main(sys.argv[1])

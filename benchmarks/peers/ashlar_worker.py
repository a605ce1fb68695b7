"""Run by a Python with ASHLAR installed (``--peer-python``): the tiles of a grid folder (its
``truth.json`` gives rows, columns, overlap and names) → JSON of each tile's top-left position
in pixels and the seconds ASHLAR's edge aligner took (given the nominal grid, as its own tests
run it: FileSeriesReader, raster layout).  Not imported by the benchmarks' own interpreter."""

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image


def main(folder: str) -> None:
    from ashlar import fileseries, reg

    d = Path(folder)
    truth = json.loads((d / "truth.json").read_text())
    names = truth["order"]
    with tempfile.TemporaryDirectory(prefix="ashlar_tiles_") as tmp:
        import tifffile

        for k, n in enumerate(names):  # ASHLAR's file series: one numbered TIFF per tile
            tifffile.imwrite(Path(tmp) / f"img_{k:04d}.tif", np.asarray(Image.open(d / n)))
        t0 = time.perf_counter()
        reader = fileseries.FileSeriesReader(tmp, pattern="img_{series:04}.tif", overlap=truth["overlap"],
                                             width=truth["cols"], height=truth["rows"], layout="raster",
                                             direction="horizontal", pixel_size=1.0)
        aligner = reg.EdgeAligner(reader, channel=0, verbose=False)  # its defaults, as its command line
        aligner.run()
        seconds = time.perf_counter() - t0
        yx = np.asarray(aligner.positions, dtype=np.float64)
    pos = {n: [float(yx[k, 1]), float(yx[k, 0])] for k, n in enumerate(names)}
    print(json.dumps({"positions": pos, "seconds": seconds, "note": ""}))


if __name__ == "__main__":
    main(sys.argv[1])

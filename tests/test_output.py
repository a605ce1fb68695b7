"""Outputs: TIFF written tile by tile as it is rendered (same pixels as in memory), BigTIFF,
format size limits and the memory limit refused before compositing, atomic files."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import tifffile
from conftest import FOUR_VIEWS

from stitcher import StitchConfig, compose, stitch
from stitcher.errors import InputError, MemoryLimitError
from stitcher.io.sinks import strips as output_mod
from stitcher.io.sinks.strips import TIFF_TILE, check_size


@pytest.fixture(scope="module")
def views(stitched):
    files, _, first = stitched(**FOUR_VIEWS)
    # the in-memory panorama by compose(), as the outputs below: stitch() numbers the images in
    # its processing order, and the exposure solve's rounding follows it (a pixel can differ by 1)
    pano = compose(files, first.alignment, StitchConfig())
    assert np.abs(pano.image.astype(int) - first.image.astype(int)).max() <= 1
    return files, pano


def test_streamed_tiff_equals_the_panorama_in_memory(views, tmp_path):
    files, pano = views
    out = tmp_path / "pano.tif"
    streamed = compose(files, pano.alignment, StitchConfig(), output=out)
    assert streamed.image is None and streamed.mask is None and streamed.output == str(out)
    with tifffile.TiffFile(out) as tf:
        page = tf.pages[0]
        assert page.is_tiled and page.tilewidth == TIFF_TILE and page.compression != 1
        data = page.asarray()
    assert data.shape == pano.image.shape and streamed.shape == pano.image.shape
    assert np.array_equal(data, pano.image)
    assert streamed.size == pano.size and streamed.preview.shape[1] == min(1024, pano.size[0])
    assert not list(tmp_path.glob(".*")), "no temporary file left behind"


def test_a_small_memory_limit_tiles_finer_and_changes_no_pixel(views, tmp_path, monkeypatch):
    """With a limit that only fits 256-row strips the multi-band tiles shrink to 256 pixels; the
    pixels equal the default run's, to rounding (tiles blend like one region)."""
    files, pano = views
    import stitcher.run.pipeline as pipeline

    seen = []
    real = pipeline.compose_panorama

    def spy(*a, **k):
        seen.append(a[4].tile)
        return real(*a, **k)

    monkeypatch.setattr(pipeline, "compose_panorama", spy)
    sources = sum(iio.imread(f).nbytes for f in files)
    w = pano.size[0] + 200
    # room for 256-row strips and one thread's 512-px tiles, not for 512-row strips
    limit = (sources + 3 * 300 * w * 3 + 2 * 512**2 * 3 * 24) / 1e9
    out = tmp_path / "small.tif"
    compose(files, pano.alignment, StitchConfig(memory_limit=limit, threads=2), output=out)
    assert seen == [256]
    diff = np.abs(tifffile.imread(out).astype(int) - pano.image.astype(int))
    assert diff.max() <= 1 and (diff > 0).mean() < 0.01


def test_bigtiff_past_its_threshold(views, tmp_path):
    """A TIFF whose pixels pass the threshold is a BigTIFF, written strip by strip as any other
    (a real one would take over 4 GB of pixels; the threshold is the sink's parameter)."""
    files, pano = views
    out = tmp_path / "big.tif"
    h, w = pano.image.shape[:2]
    sink = output_mod.TiffSink(out, h, w, pano.image.shape[2], pano.image.dtype, bigtiff_bytes=0)
    for y0 in range(0, h, output_mod.TIFF_TILE):
        y1 = min(h, y0 + output_mod.TIFF_TILE)
        rows, _ = sink.rows(y0, y1)
        rows[...] = pano.image[y0:y1]
        sink.done(y0, y1)
    sink.close(True)
    with tifffile.TiffFile(out) as tf:
        assert tf.is_bigtiff
        assert np.array_equal(tf.asarray(), pano.image)
    small = tmp_path / "small.tif"
    compose(files, pano.alignment, StitchConfig(), output=small)
    with tifffile.TiffFile(small) as tf:
        assert not tf.is_bigtiff


def test_memory_limit_refuses_an_in_memory_panorama_and_names_tiff(views, tmp_path):
    files, pano = views
    out = tmp_path / "pano.jpg"
    with pytest.raises(MemoryLimitError, match=r"write a TIFF \(-o pano\.tif\)"):
        compose(files, pano.alignment, StitchConfig(memory_limit=0.05), output=out)
    assert not out.exists() and not list(tmp_path.iterdir())
    with pytest.raises(MemoryLimitError, match="tile by tile"):
        compose(files, pano.alignment, StitchConfig(memory_limit=0.01), output=tmp_path / "pano.tif")
    assert not list(tmp_path.iterdir())


def test_format_size_limits_are_checked_before_rendering(views, tmp_path, monkeypatch):
    files, pano = views
    with pytest.raises(InputError, match=r"JPEG holds at most 65535 pixels on a side; write a TIFF"):
        check_size(tmp_path / "x.jpg", 70000, 100)
    check_size(tmp_path / "x.tif", 70000, 100)
    import stitcher.compositing.render as compositing

    def no_tiles(*a, **k):
        raise AssertionError("rendering started")

    monkeypatch.setattr(compositing, "warp", no_tiles)
    # 16x the scale: about 18000 pixels wide, more than WebP holds
    with pytest.raises(InputError, match="WebP holds at most 16383"):
        compose(files, pano.alignment, StitchConfig(scale=16, max_canvas_megapix=500, crop=False, exposure="none",
                                                    seams="none"), output=tmp_path / "wide.webp")
    assert not list(tmp_path.iterdir())


def test_output_must_not_be_an_input(views):
    files, pano = views
    with pytest.raises(InputError, match="is one of the input files"):
        compose(files, pano.alignment, StitchConfig(), output=files[0])


def test_cli_writes_tiff_with_alpha_and_sixteen_bits(views, tmp_path):
    from stitcher.cli import main

    files, pano = views
    deep = []
    for f in files:
        p = tmp_path / (f.stem + ".tif")
        tifffile.imwrite(p, iio.imread(f).astype(np.uint16) * 257)
        deep.append(p)
    out = tmp_path / "deep.tif"
    assert main(["stitch", *map(str, deep), "-o", str(out), "-q", "--alpha", "--no-crop"]) == 0
    data = tifffile.imread(out)
    assert data.dtype == np.uint16 and data.shape[2] == 4
    assert set(np.unique(data[..., 3])) == {0, 65535}


def test_images_beyond_half_the_memory_limit_are_memory_mapped(views, tmp_path, monkeypatch):
    """stitch() keeps decoded images within half the memory limit; past that budget they go to a
    memory-mapped cache (removed afterwards) and the panorama is the same."""
    import stitcher.run.pipeline as pipeline
    from stitcher import io as io_mod

    files, pano = views
    one = iio.imread(files[0]).nbytes
    caches = []

    class Spy(io_mod.SourceCache):
        # the views are small next to the tiles' working memory, so the budget is narrowed to
        # two images here; what stitch() asked for is checked separately
        def __init__(self, budget):
            super().__init__(2 * one)
            self.asked = budget
            caches.append(self)

    monkeypatch.setattr(pipeline, "SourceCache", Spy)
    out = tmp_path / "mapped.tif"
    cfg = StitchConfig(memory_limit=0.5)
    small = stitch(files, cfg, output=out)
    assert caches and caches[0].asked == cfg.memory_bytes // 2
    assert caches[0].spilled == len(files) - 2 and caches[0].used <= caches[0].budget
    assert caches[0]._dir is None, "the cache folder is removed"
    diff = np.abs(tifffile.imread(out).astype(int) - pano.image.astype(int))
    assert small.size == pano.size and diff.max() <= 1


def test_source_cache_maps_what_exceeds_its_budget(tmp_path):
    from stitcher.io import Image, SourceCache

    rng = np.random.default_rng(0)
    imgs = [Image(i, f"{i}.png", rng.integers(0, 255, (40, 50, 3), dtype=np.uint8), tmp_path / f"{i}.png", i, None, None)
            for i in range(3)]
    given = Image(3, "array", imgs[0].pixels.copy(), None, 3, None, None)
    with SourceCache(2 * imgs[0].pixels.nbytes) as cache:
        kept = [cache.keep(im) for im in imgs + [given]]
        assert [isinstance(k.pixels, np.memmap) for k in kept] == [False, False, True, False]
        assert all(np.array_equal(k.pixels, im.pixels) for k, im in zip(kept, imgs + [given]))
        folder = cache._dir.name
        assert Path(folder).is_dir()
    assert not Path(folder).exists()

"""Input decoding (EXIF orientation, 16-bit, gray, RGBA) and atomic, input-safe writes."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image as PILImage

from stitcher.errors import InputError
from stitcher.io import as_image, list_images, read_image, write_image


def test_exif_orientation_applied(tmp_path):
    a = np.zeros((40, 80, 3), np.uint8)
    a[:, :10] = 255  # a white band on the left
    p = tmp_path / "rot.jpg"
    im = PILImage.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # "rotate 90° clockwise to display"
    im.save(p, exif=exif, quality=95)
    got = read_image(p).pixels
    assert got.shape[:2] == (80, 40), "portrait after applying the orientation"
    assert got[:10].mean() > 200 and got[-10:].mean() < 50, "the band is now at the top"


def test_16bit_png_and_gray_roundtrip(tmp_path):
    a = (np.arange(64 * 48, dtype=np.uint32).reshape(48, 64) * 20).astype(np.uint16)
    p = tmp_path / "deep.png"
    write_image(p, a)
    b = read_image(p).pixels
    assert b.dtype == np.uint16 and np.array_equal(a, b)


def test_rgba_kept(tmp_path):
    """An RGBA image round-trips with its alpha (not just four channels)."""
    a = np.zeros((20, 30, 4), np.uint8)
    a[..., 0] = 200
    a[..., 3] = 128
    a[5:10, 7:20, 3] = 0  # a transparent patch
    p = tmp_path / "a.png"
    write_image(p, a)
    b = read_image(p).pixels
    assert b.shape == (20, 30, 4) and np.array_equal(b[..., 3], a[..., 3]) and np.array_equal(b, a)


def test_not_an_image(tmp_path):
    p = tmp_path / "x.png"
    p.write_text("hello")
    with pytest.raises(InputError, match="x.png"):
        read_image(p)


def test_arrays_validated():
    with pytest.raises(InputError, match="shape"):
        as_image(np.zeros((10, 10, 5)), 0)
    with pytest.raises(InputError, match="NaN"):
        as_image(np.full((10, 10), np.nan, np.float32), 0)
    # a tiny image is read (stitch() leaves it out with a reason, see test_pipeline_synthetic)
    assert as_image(np.zeros((4, 4), np.uint8), 0).shape == (4, 4)


def test_write_refuses_input_and_leaves_nothing_on_error(tmp_path):
    src = tmp_path / "in.png"
    write_image(src, np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="input"):
        write_image(src, np.ones((10, 10), np.uint8), protect=(src,))
    assert read_image(src).pixels.max() == 0
    with pytest.raises(InputError, match="format"):
        write_image(tmp_path / "o.xyz", np.zeros((10, 10), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.png"]


def test_list_images_sorted_and_filtered(tmp_path):
    for n in ("b.JPG", "a.png", "notes.txt"):
        (tmp_path / n).write_bytes(b"")
    assert [p.name for p in list_images(tmp_path)] == ["a.png", "b.JPG"]


def test_16bit_rgb_tiff(tmp_path):
    a = (np.random.default_rng(0).random((30, 40, 3)) * 65535).astype(np.uint16)
    p = tmp_path / "deep.tif"
    write_image(p, a)
    b = read_image(p).pixels
    assert b.dtype == np.uint16 and np.array_equal(a, b)


def test_output_permissions_follow_umask(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        p = write_image(tmp_path / "o.png", np.zeros((10, 10), np.uint8))
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_other_integer_arrays_get_a_bit_depth():
    """int32/int64 arrays (e.g. from arithmetic) carry no bit depth: 0-255 is 8-bit, more is 16-bit."""
    small = np.arange(64 * 48, dtype=np.int64).reshape(48, 64) % 256
    a = as_image(small, 0).pixels
    assert a.dtype == np.uint8 and np.array_equal(a, small)
    big = small.astype(np.int32) * 200
    b = as_image(big, 0).pixels
    assert b.dtype == np.uint16 and b.max() == 255 * 200
    assert as_image(big - 100_000, 0).pixels.max() == 0  # negative values clip to black


@pytest.mark.parametrize("channels", [3, 4])
def test_16bit_colour_png_keeps_its_depth(tmp_path, channels):
    """Pillow reads 16-bit colour PNGs as 8-bit and cannot write them; both go through OpenCV."""
    rng = np.random.default_rng(channels)
    a = rng.integers(0, 65536, (30, 40, channels)).astype(np.uint16)
    p = tmp_path / "deep.png"
    write_image(p, a)
    b = read_image(p).pixels
    assert b.dtype == np.uint16 and np.array_equal(a, b)
    # 8-bit-only formats get the top byte
    write_image(tmp_path / "deep.webp", a[..., :3])
    assert read_image(tmp_path / "deep.webp").pixels.dtype == np.uint8


def test_16bit_colour_png_exif_orientation():
    """The OpenCV path applies the EXIF orientation itself: all 8 must turn the pixels as Pillow
    turns them for the 8-bit path."""
    import io

    from PIL import Image as PILImage
    from PIL import ImageOps

    from stitcher.io.read.exif import oriented as _oriented

    a = np.random.default_rng(0).integers(0, 256, (20, 30, 3)).astype(np.uint8)
    for o in range(1, 9):
        exif = PILImage.new("RGB", (1, 1)).getexif()
        exif[0x0112] = o
        buf = io.BytesIO()
        PILImage.fromarray(a).save(buf, format="PNG", exif=exif)
        buf.seek(0)
        assert np.array_equal(_oriented(a, o), np.asarray(ImageOps.exif_transpose(PILImage.open(buf)))), o


def test_float_tiff_stays_float(tmp_path):
    a = np.random.default_rng(1).random((12, 16, 3)).astype(np.float32)
    write_image(tmp_path / "f.tif", a)
    b = read_image(tmp_path / "f.tif").pixels
    assert b.dtype == np.float32 and np.array_equal(a, b)
    write_image(tmp_path / "f.png", a)  # PNG has no float: 8 bits
    assert read_image(tmp_path / "f.png").pixels.dtype == np.uint8


def test_cmyk_jpeg_and_gray_alpha_png_are_converted(tmp_path):
    """A CMYK JPEG's 4th channel is black ink, not alpha: it is read as RGB.  Gray + alpha (which
    the pipeline has no layout for) is read as RGBA."""
    from PIL import Image as PILImage

    a = np.random.default_rng(2).integers(0, 256, (24, 32, 3)).astype(np.uint8)
    PILImage.fromarray(a).convert("CMYK").save(tmp_path / "print.jpg")
    b = read_image(tmp_path / "print.jpg").pixels
    assert b.shape == (24, 32, 3)
    assert np.array_equal(b, np.asarray(PILImage.open(tmp_path / "print.jpg").convert("RGB")))
    la = np.stack([a[..., 0], np.full((24, 32), 200, np.uint8)], -1)
    PILImage.fromarray(la, "LA").save(tmp_path / "ga.png")
    c = read_image(tmp_path / "ga.png").pixels
    assert c.shape == (24, 32, 4) and (c[..., 3] == 200).all() and np.array_equal(c[..., 0], a[..., 0])


def test_lzw_and_jpeg_compressed_tiffs(tmp_path):
    """tifffile needs the imagecodecs package for LZW and JPEG, the compressions photo editors
    write; without it those TIFFs are decoded by Pillow (8 bits) or OpenCV (16 bits), with
    their orientation tag applied like any other file's."""
    import cv2
    import tifffile
    from PIL import Image as PILImage

    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (20, 30, 3)).astype(np.uint8)
    PILImage.fromarray(a).save(tmp_path / "lzw.tif", compression="tiff_lzw")
    assert np.array_equal(read_image(tmp_path / "lzw.tif").pixels, a)
    a4 = rng.integers(0, 256, (20, 30, 4)).astype(np.uint8)
    PILImage.fromarray(a4, "RGBA").save(tmp_path / "lzw4.tif", compression="tiff_lzw")
    assert np.array_equal(read_image(tmp_path / "lzw4.tif").pixels, a4), "alpha is not premultiplied"
    PILImage.fromarray(a).save(tmp_path / "jpeg.tif", compression="jpeg")
    assert read_image(tmp_path / "jpeg.tif").pixels.shape == (20, 30, 3)
    a16 = rng.integers(0, 65536, (20, 30, 3)).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "lzw16.tif"), a16[..., ::-1], [cv2.IMWRITE_TIFF_COMPRESSION, 5])
    b16 = read_image(tmp_path / "lzw16.tif").pixels
    assert b16.dtype == np.uint16 and np.array_equal(b16, a16)
    tifffile.imwrite(tmp_path / "turned.tif", a, extratags=[(274, "H", 1, 6, True)])  # Orientation = 6
    assert np.array_equal(read_image(tmp_path / "turned.tif").pixels, np.rot90(a, -1))


def _layouts(tmp_path):
    """One small file of every JPEG and PNG layout the reader meets, some EXIF-turned."""
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (24, 32, 3)).astype(np.uint8)
    files = []

    def save(im, name, orientation=None, **kw):
        p = tmp_path / name
        if orientation:
            exif = im.getexif()
            exif[0x0112] = orientation
            kw["exif"] = exif
        im.save(p, **kw)
        files.append(p)

    save(PILImage.fromarray(rgb), "rgb.jpg")
    for o in (2, 3, 5, 6, 7, 8):
        save(PILImage.fromarray(rgb), f"turned{o}.jpg", o)
    save(PILImage.fromarray(rgb[..., 0]), "gray.jpg")
    save(PILImage.fromarray(rgb).convert("CMYK"), "cmyk.jpg")
    save(PILImage.fromarray(rgb), "rgb.png", 6)
    save(PILImage.fromarray(np.dstack([rgb, rgb[..., :1]])), "rgba.png")
    save(PILImage.fromarray(np.stack([rgb[..., 0], rgb[..., 1]], -1), "LA"), "la.png")
    save(PILImage.fromarray(rgb).convert("P"), "palette.png")
    save(PILImage.fromarray(np.dstack([rgb, rgb[..., :1]])).convert("P"), "palette_alpha.png")  # tRNS
    save(PILImage.fromarray((rgb[..., 0].astype(np.uint16) * 257)), "gray16.png")
    save(PILImage.fromarray(rgb[..., 0] > 128), "bilevel.png")
    return files


def test_jpeg_and_png_read_as_imageio_reads_them(tmp_path):
    """JPEG and PNG go through Pillow directly (no imageio import on a stitch's path): the pixels
    must be those imageio's Pillow reader gives, with EXIF orientation, for every layout."""
    import imageio.v3 as iio

    from stitcher.io.read.readers import _pillow_mode

    for p in _layouts(tmp_path):
        ours = read_image(p).pixels
        theirs = np.asarray(iio.imread(p, plugin="pillow", rotate=True, **_pillow_mode(p)))
        if theirs.dtype == bool:
            theirs = theirs.astype(np.uint8) * 255  # as the image check converts a bilevel image
        assert ours.shape == theirs.shape and ours.dtype == theirs.dtype, p.name
        assert np.array_equal(ours, theirs), p.name


def test_jpeg_written_as_imageio_writes_it(tmp_path):
    """JPEG output through Pillow directly: the same bytes as imageio's writer (quality 75)."""
    import imageio.v3 as iio

    a = np.random.default_rng(1).integers(0, 256, (40, 60, 3)).astype(np.uint8)
    for data in (a, a[..., 0]):
        write_image(tmp_path / "ours.jpg", data)
        iio.imwrite(tmp_path / "theirs.jpg", data, extension=".jpg")
        assert (tmp_path / "ours.jpg").read_bytes() == (tmp_path / "theirs.jpg").read_bytes()


def test_one_channel_of_a_stack_is_read_from_its_own_page(tmp_path):
    """A TIFF with a page per channel (CYX) gives one channel by decoding that page alone; a
    stack with the channels interleaved (YXC) by taking them apart; the same pixels either way."""
    import tifffile

    from stitcher.io.read.stacks import read_stack

    rng = np.random.default_rng(0)
    planes = rng.integers(0, 65535, (3, 40, 50), np.uint16)
    tifffile.imwrite(tmp_path / "cyx.tif", planes, photometric="minisblack", metadata={"axes": "CYX"})
    with tifffile.TiffFile(tmp_path / "cyx.tif") as tf:
        assert len(tf.pages) == 3  # a page per channel, as microscopes write them
    tifffile.imwrite(tmp_path / "yxc.tif", np.moveaxis(np.concatenate([planes, planes[:2]]), 0, -1),
                     photometric="minisblack", planarconfig="contig", metadata={"axes": "YXC"})
    whole = read_stack(tmp_path / "cyx.tif")
    assert whole.shape == (40, 50, 3)
    for c in range(3):
        assert np.array_equal(read_stack(tmp_path / "cyx.tif", c), planes[c])
        assert np.array_equal(read_stack(tmp_path / "yxc.tif", c), planes[c])
    with pytest.raises(IndexError):
        read_stack(tmp_path / "cyx.tif", 3)
    from unittest import mock

    with mock.patch.object(tifffile.TiffPageSeries, "asarray", side_effect=AssertionError("the whole stack read")):
        assert np.array_equal(read_stack(tmp_path / "cyx.tif", 2), planes[2])  # its page alone

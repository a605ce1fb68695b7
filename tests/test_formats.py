"""The files people have: HEIC/HEIF photos and camera raws, read with their metadata and
stitched like JPEGs — files made in the test (with known focal length, orientation, bit depth)
and real ones from a phone and a camera (``tests/files``, see its SOURCES.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from conftest import FOUR_VIEWS

from datasets_synth.formats import exif_block, srgb_to_linear, write_dng, write_heic
from datasets_synth.metrics import grid_distance
from stitcher import StitchConfig
from stitcher.cli import main
from stitcher.errors import InputError
from stitcher.io import IMAGE_SUFFIXES, list_images, read_image

FILES = Path(__file__).parent / "files"
TAKEN = "2026:05:01 10:00:0{}"


def _view(files, k: int = 0) -> np.ndarray:
    return cv2.imread(str(files[k]))[..., ::-1].copy()


def _close(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference in 8-bit units of two images (8- or 16-bit)."""
    scale = [1.0 if x.dtype == np.uint8 else 1 / 257.0 for x in (a, b)]
    return float(np.abs(a.astype(np.float64) * scale[0] - b.astype(np.float64) * scale[1]).mean())


# --------------------------------------------------------------------------------------------
# HEIC / HEIF
# --------------------------------------------------------------------------------------------
def test_heic_is_read_upright_with_its_focal_length_and_time(rendered, tmp_path):
    """A phone's HEIC: the EXIF orientation applied once (the pixels a viewer shows), the focal
    length from the 35 mm equivalent of the image as shown, the time it was taken."""
    _, files, truth = rendered(**FOUR_VIEWS)
    rgb = _view(files)
    h, w = rgb.shape[:2]
    f = truth["images"][files[0].name]["focal"]
    for orientation, shown in ((1, rgb), (6, np.rot90(rgb, -1)), (8, np.rot90(rgb, 1)), (3, rgb[::-1, ::-1])):
        p = write_heic(tmp_path / f"IMG_{orientation}.HEIC", rgb,
                       exif=exif_block(f, w, h, orientation=orientation, taken=TAKEN.format(1)))
        im = read_image(p)
        assert im.pixels.shape == shown.shape and im.pixels.dtype == np.uint8
        right, turned = _close(im.pixels, shown), _close(im.pixels, shown[::-1, ::-1])
        assert right < 6.0 and turned > 3 * right, f"orientation {orientation}: not the picture a viewer shows"
        # the 35 mm equivalent is a whole number of millimetres: within 2 %
        assert im.focal == pytest.approx(f, rel=0.02)
        assert im.camera.startswith("Apple iPhone 15") and im.taken is not None and im.note is None


def test_avif_is_read_upright_with_its_focal_length(rendered, tmp_path):
    """AVIF (Pillow's decoder): the picture a viewer shows and the EXIF focal length, as a JPEG's."""
    from PIL import Image as PILImage
    from PIL import features

    if not features.check("avif"):
        pytest.skip("this Pillow reads no AVIF (Pillow 11.2 and later do)")
    _, files, truth = rendered(**FOUR_VIEWS)
    rgb = _view(files)
    h, w = rgb.shape[:2]
    f = truth["images"][files[0].name]["focal"]
    p = tmp_path / "IMG_6.avif"
    PILImage.fromarray(rgb).save(p, quality=95, exif=exif_block(f, w, h, orientation=6))
    im = read_image(p)
    shown = np.rot90(rgb, -1)
    assert im.pixels.shape == shown.shape and _close(im.pixels, shown) < 6.0
    assert im.focal == pytest.approx(f, rel=0.02)


def test_10_bit_heif_keeps_its_depth(tmp_path):
    """A 10-bit HEIF (cameras' HIF, HDR phone photos) is read as 16-bit, values in the top bits."""
    rng = np.random.default_rng(1)
    rgb = cv2.GaussianBlur(rng.integers(0, 65536, (96, 128, 3)).astype(np.float64), (0, 0), 8)
    rgb = np.clip((rgb - rgb.min()) / np.ptp(rgb) * 65535, 0, 65535).astype(np.uint16)
    im = read_image(write_heic(tmp_path / "deep.hif", rgb, bits=10, quality=95))
    assert im.pixels.dtype == np.uint16 and im.pixels.shape == rgb.shape
    assert len(np.unique(im.pixels)) > 256, "more than 8 bits of levels"
    assert not (im.pixels % 64).any(), "10-bit values in the top bits of 16"
    assert _close(im.pixels, rgb) < 3.0


def test_a_heif_holding_several_images_gives_its_primary_one_and_says_so(tmp_path):
    a = np.full((64, 96, 3), 200, np.uint8)
    b = np.full((64, 96, 3), 20, np.uint8)
    im = read_image(write_heic(tmp_path / "burst.heic", a, extra=(b, b)))
    assert abs(float(im.pixels.mean()) - 200) < 3
    assert im.note and "3 images" in im.note and "primary" in im.note


def test_a_real_iphone_heic(tmp_path):
    """A photo from an iPhone XS (tests/files/SOURCES.md): its pixels, camera and time, and the
    note that the file holds a second image."""
    im = read_image(FILES / "iphone_xs.heic")
    assert im.pixels.shape == (900, 1025, 3) and im.pixels.dtype == np.uint8
    assert 30 < im.pixels.mean() < 230 and im.pixels.std() > 10
    assert im.camera == "Apple iPhone XS 4.25 mm"
    assert im.focal == pytest.approx(26 * np.hypot(1025, 900) / 43.27, rel=1e-3)  # its 26 mm equivalent
    assert im.taken is not None and "2 images" in im.note
    # the suffix in capitals, as an iPhone names its files, in a folder: found and read
    shutil.copy(FILES / "iphone_xs.heic", tmp_path / "IMG_0001.HEIC")
    assert list_images(tmp_path) == [tmp_path / "IMG_0001.HEIC"]
    assert {".heic", ".heif", ".avif"} <= set(IMAGE_SUFFIXES)


def test_a_damaged_heic_is_a_clear_error(tmp_path):
    p = tmp_path / "IMG_0002.HEIC"
    p.write_bytes((FILES / "iphone_xs.heic").read_bytes()[:4000])
    with pytest.raises(InputError, match="IMG_0002.HEIC"):
        read_image(p)


def _as_files(rendered, folder: Path, write) -> tuple[Path, dict, dict]:
    """The four rendered views written by ``write(folder, k, rgb, focal, taken) -> path``: the
    folder, the new files' names → the views' names, and the truth."""
    _, files, truth = rendered(**FOUR_VIEWS)
    names = {}
    for k, f in enumerate(files):
        p = write(folder, k, _view(files, k), truth["images"][f.name]["focal"], TAKEN.format(k))
        names[p.name] = f.name
    return folder, names, truth


@pytest.fixture(scope="module")
def heic_set(rendered, tmp_path_factory):
    """The four rendered views as an iPhone's HEIC files (IMG_*.HEIC, EXIF focal and times)."""
    return _as_files(rendered, tmp_path_factory.mktemp("heic"), lambda d, k, rgb, f, taken: write_heic(
        d / f"IMG_{k:04d}.HEIC", rgb, quality=92, exif=exif_block(f, rgb.shape[1], rgb.shape[0], taken=taken)))


def _check_truth(rep: dict, names: dict, truth: dict, tol: float) -> None:
    """Every image included, its map to the reference within ``tol`` pixels of the truth's."""
    Ht = {k: np.array(v["homography_to_reference"]) for k, v in truth["images"].items()}
    shown = [names[Path(i["path"]).name] for i in rep["images"]]
    ref = shown[rep["reference"]]
    for name, info in zip(shown, rep["images"]):
        assert info["included"], info["reason"]
        err = grid_distance(info["homography_to_reference"], np.linalg.inv(Ht[ref]) @ Ht[name], tuple(truth["size"]))
        assert err < tol, f"{name}: {err:.2f} px from the truth"


def test_a_folder_of_heic_photos_stitches_like_jpegs(heic_set, tmp_path, capsys):
    """``stitcher stitch FOLDER`` of HEIC files: the geometry of the truth, the EXIF focal
    lengths used, and the report recomposes from the HEIC files."""
    d, names, truth = heic_set
    out, rep_path = tmp_path / "pano.png", tmp_path / "pano.json"
    assert main(["stitch", str(d), "-o", str(out), "--report", str(rep_path), "-q"]) == 0
    assert "stitched 4 of 4 images" in capsys.readouterr().out
    rep = json.loads(rep_path.read_text())
    _check_truth(rep, names, truth, tol=1.0)
    focal = [info["camera"]["K"][0][0] for info in rep["images"]]
    assert np.allclose(focal, truth["images"][next(iter(truth["images"]))]["focal"], rtol=0.02)
    again = tmp_path / "again.png"
    assert main(["compose", "--from-report", str(rep_path), "-o", str(again), "-q"]) == 0
    a, b = cv2.imread(str(out)), cv2.imread(str(again))
    assert a.shape == b.shape and _close(a, b) < 0.5


@pytest.mark.slow
def test_a_batch_folder_of_heic_photos(heic_set, tmp_path):
    d, _, _ = heic_set
    root = tmp_path / "photos"
    shutil.copytree(d, root / "trip")
    out = tmp_path / "out"
    assert main(["batch", str(root), "-o", str(out), "--workers", "1", "-q"]) == 0
    rep = json.loads((out / "trip" / "panorama.json").read_text())
    assert (out / "trip" / "panorama.jpg").is_file() and sum(i["included"] for i in rep["images"]) == 4


# --------------------------------------------------------------------------------------------
# Camera raws
# --------------------------------------------------------------------------------------------
def test_a_dng_is_developed_upright_with_its_focal_length(rendered, tmp_path):
    """A DNG written here (an RGGB mosaic of a view's linear light): developed with the camera's
    white balance to 16-bit sRGB it is the view again; the Orientation tag turns it; the focal
    length in pixels comes from FocalLength and FocalPlaneXResolution; linear gives the light."""
    _, files, truth = rendered(**FOUR_VIEWS)
    rgb = _view(files)
    f = truth["images"][files[0].name]["focal"]
    p = write_dng(tmp_path / "DSC_0001.DNG", rgb, focal_px=f, orientation=6, taken=TAKEN.format(3))
    im = read_image(p)
    shown = np.rot90(rgb, -1)
    assert im.pixels.shape == shown.shape and im.pixels.dtype == np.uint16
    assert _close(im.pixels, shown) < 6.0, "the developed raw is the view (up to demosaicing)"
    assert np.abs(im.pixels.reshape(-1, 3).mean(0) / 257 - shown.reshape(-1, 3).mean(0)).max() < 2.0, "colours"
    assert im.focal == pytest.approx(f, rel=1e-3)
    assert im.camera == f"Synthetic Sensor 1 {round(f * 36.0 / rgb.shape[1], 4):g} mm"
    assert im.taken is not None
    lin = read_image(p, options=StitchConfig(raw="linear").read_options)
    assert lin.pixels.dtype == np.uint16 and lin.pixels.shape == shown.shape
    assert _close(lin.pixels, srgb_to_linear(shown) * 65535) < 4.0
    assert lin.pixels.mean() < 0.8 * im.pixels.mean(), "linear light is darker than its sRGB encoding"


def test_a_real_camera_raw(tmp_path):
    """A raw from a Kodak DC50 (tests/files/SOURCES.md): developed to 16 bits, its camera and time;
    the file gives no sensor size, so no focal length in pixels (the cameras then start from the
    pair homographies)."""
    im = read_image(FILES / "kodak_dc50.kdc")
    assert im.pixels.shape == (512, 768, 3) and im.pixels.dtype == np.uint16
    assert 2000 < im.pixels.mean() < 60000 and im.pixels.std() > 1000
    assert im.camera.endswith("DC50 Zoom Camera 37 mm") and im.focal is None and im.taken is not None
    p = tmp_path / "not_a_raw.NEF"
    p.write_bytes(b"II*\x00" + bytes(200))
    with pytest.raises(InputError, match="not_a_raw.NEF"):
        read_image(p)


@pytest.fixture(scope="module")
def raw_set(rendered, tmp_path_factory):
    """The four rendered views as a camera's DNG raws (DSC_*.DNG, focal and times in the tags)."""
    return _as_files(rendered, tmp_path_factory.mktemp("raw"), lambda d, k, rgb, f, taken: write_dng(
        d / f"DSC_{k:04d}.DNG", rgb, focal_px=f, taken=taken))


def test_a_folder_of_raws_stitches_into_a_16_bit_panorama(raw_set, tmp_path):
    """``stitcher stitch FOLDER`` of DNG raws: the truth's geometry, cameras started from the
    files' focal lengths, a 16-bit TIFF; ``--raw linear`` develops the same panorama in linear
    light; the report recomposes from the raws."""
    d, names, truth = raw_set
    out, rep_path = tmp_path / "pano.tif", tmp_path / "pano.json"
    assert main(["stitch", str(d), "-o", str(out), "--report", str(rep_path), "-q"]) == 0
    rep = json.loads(rep_path.read_text())
    _check_truth(rep, names, truth, tol=1.0)
    f = truth["images"][next(iter(truth["images"]))]["focal"]
    assert np.allclose([i["camera"]["K"][0][0] for i in rep["images"]], f, rtol=0.02)
    pano = tifffile.imread(out)
    assert pano.dtype == np.uint16 and pano.ndim == 3 and len(np.unique(pano[..., 1])) > 256
    lin_out = tmp_path / "linear.tif"
    assert main(["stitch", str(d), "-o", str(lin_out), "--raw", "linear", "-q"]) == 0
    lin = tifffile.imread(lin_out)
    assert lin.dtype == np.uint16 and lin.mean() < 0.8 * pano.mean()
    assert rep["settings"]["raw"] == "srgb"
    again = tmp_path / "again.tif"
    assert main(["compose", "--from-report", str(rep_path), "-o", str(again), "-q"]) == 0
    b = tifffile.imread(again)
    assert b.shape == pano.shape and b.dtype == np.uint16 and _close(b, pano) < 1.0

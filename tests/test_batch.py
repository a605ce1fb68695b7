"""Batch stitching of image folders: outputs mirror the tree, failures are isolated, reruns skip
what is unchanged, a killed batch loses nothing, two batches cannot share an output folder, a Dask
cluster gives the same outputs, and the results page is safe and complete in a real browser."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from datasets_synth.render import RotatingSpec, render_rotating
from stitcher import StitchConfig, batch
from stitcher.batch import BatchLockedError, stitch_batch
from stitcher.cli import main

pytestmark = pytest.mark.slow  # worker processes, a Dask cluster, a browser

SMALL = dict(size=(320, 240), focal=300.0, step_deg=18.0)
WEIRD = "<img src=x onerror=alert(1)>"


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A root with three good folders (one nested, one named to attack the results page), a
    folder of corrupt files, a folder with one image (not a job) and an empty one."""
    root = tmp_path_factory.mktemp("photos")
    render_rotating(root / "trip" / "day1", RotatingSpec(views=3, seed=1, **SMALL))
    render_rotating(root / "trip" / "day2", RotatingSpec(views=4, seed=2, **SMALL))
    render_rotating(root / WEIRD, RotatingSpec(views=2, seed=3, **SMALL))
    (root / "corrupt").mkdir()
    for name in ("a.jpg", "b.jpg"):
        (root / "corrupt" / name).write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    (root / "single").mkdir()
    shutil.copy(next((root / "trip" / "day1").glob("*.png")), root / "single")
    (root / "empty").mkdir()
    return root


def _pixels(out: Path) -> dict[str, np.ndarray]:
    return {p.relative_to(out).as_posix(): iio.imread(p) for p in sorted(out.rglob("panorama*.jpg"))}


@pytest.fixture(scope="module")
def reference_run(tree, tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    summary = stitch_batch(tree, out, workers=2)
    return out, summary


def test_every_folder_is_a_job_and_one_bad_folder_stops_nothing(tree, reference_run):
    out, summary = reference_run
    assert summary.counts == {"done": 3, "failed": 1, "skipped": 0} and not summary.ok
    by = {r.rel: r for r in summary.results}
    assert set(by) == {"trip/day1", "trip/day2", WEIRD, "corrupt"}, "single and empty are no jobs"
    assert "a.jpg" in by["corrupt"].message and "cannot be read" in by["corrupt"].message
    assert not (out / "corrupt").exists(), "a failed folder leaves no empty output folder"
    for rel in ("trip/day1", "trip/day2", WEIRD):
        for name in ("panorama.jpg", "panorama.json", "panorama.thumb.jpg"):
            assert (out / rel / name).is_file()
        rep = json.loads((out / rel / "panorama.json").read_text())
        assert rep["output"].endswith("panorama.jpg") and all(i["included"] for i in rep["images"])
        card = by[rel].panoramas[0]["fidelity"]  # the page names the photo that came out worst
        assert card["worst"] in by[rel].panoramas[0]["included"] and card["worst_ssim"] <= card["mean_ssim"]
        assert card["worst_ssim"] == pytest.approx(rep["fidelity"]["worst_ssim"], abs=1e-3)
    s = json.loads((out / "summary.json").read_text())
    assert s["counts"]["failed"] == 1 and s["failures"][0]["folder"] == "corrupt"
    m = json.loads((out / "manifest.json").read_text())["jobs"]
    assert m["trip/day2"]["status"] == "done" and m["corrupt"]["status"] == "failed"
    assert not [p for p in out.rglob("*") if batch.TEMP_MARK in p.name], "no temporary files left"


def test_rerun_skips_the_unchanged_and_redoes_what_changed(tree, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(tree / "trip", root / "trip")
    out = tmp_path / "out"
    first = stitch_batch(root, out, workers=2)
    assert first.counts["done"] == 2
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("panorama*")}
    again = stitch_batch(root, out, workers=2)
    assert again.counts == {"done": 0, "failed": 0, "skipped": 2}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("panorama*")} == stamp, "nothing was written again"
    victim = next((root / "trip" / "day2").glob("*.png"))
    os.utime(victim, ns=(time.time_ns(), time.time_ns()))
    third = stitch_batch(root, out, workers=2)
    assert {r.rel: r.status for r in third.results} == {"trip/day1": "skipped", "trip/day2": "done"}
    assert (out / "trip/day1/panorama.jpg").stat().st_mtime_ns == stamp[out / "trip/day1/panorama.jpg"]
    forced = stitch_batch(root, out, workers=2, force=True)
    assert forced.counts["done"] == 2
    changed = stitch_batch(root, out, StitchConfig(projection="cylindrical"), workers=2)
    assert changed.counts["done"] == 2, "other settings redo every job"


def test_a_second_batch_on_the_same_folder_is_refused(tree, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = batch._Lock(out)
    try:
        with pytest.raises(BatchLockedError, match=f"another batch \\(process {os.getpid()}\\) is writing to"):
            stitch_batch(tree, out)
    finally:
        holder.release()


def test_sigkill_of_the_whole_batch_loses_nothing(tree, reference_run, tmp_path):
    """The batch is killed (SIGKILL of its process group) once some jobs have finished: no file
    under a final name is partial, the manifest stays readable, and the rerun completes the rest;
    every output then equals the uninterrupted run's and no temporary file remains."""
    ref_out, _ = reference_run
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "stitcher", "batch", str(tree), "-o", str(out), "--workers", "1", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            jobs = json.loads((out / "manifest.json").read_text())["jobs"]
        except (OSError, ValueError):
            jobs = {}
        if sum(j["status"] == "done" for j in jobs.values()) >= 1:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    for p in out.rglob("panorama*.jpg"):
        iio.imread(p)  # whatever exists under a final name decodes
    json.loads((out / "manifest.json").read_text())
    assert main(["batch", str(tree), "-o", str(out), "-q"]) == 1  # the corrupt folder fails again
    assert _pixels(out).keys() == _pixels(ref_out).keys()
    for k, a in _pixels(out).items():
        assert np.array_equal(a, _pixels(ref_out)[k]), k
    assert not [p for p in out.rglob("*") if batch.TEMP_MARK in p.name], "no temporary files left"


_REAL_RUN_JOB = batch.run_job


def _crashing_run_job(job, out_root, config, ext):
    """run_job, but stitching trip/day1 kills the worker process (module level: workers unpickle it)."""
    if job.rel == "trip/day1":
        os.kill(os.getpid(), signal.SIGKILL)
    return _REAL_RUN_JOB(job, out_root, config, ext)


def test_a_job_that_crashes_its_worker_is_recorded_not_lost(tree, tmp_path, monkeypatch):
    """A folder whose stitching kills its worker process: it is run again alone, recorded as
    failed, and every other job still completes."""
    monkeypatch.setattr(batch, "run_job", _crashing_run_job)
    summary = stitch_batch(tree, tmp_path / "out", workers=2)
    by = {r.rel: r for r in summary.results}
    assert by["trip/day1"].status == "failed" and "crashed" in by["trip/day1"].message
    assert by["trip/day2"].status == "done" and by[WEIRD].status == "done"


def test_the_memory_budget_limits_jobs_at_once(tree, tmp_path, monkeypatch):
    running, peak = [0], [0]
    real = batch.run_job

    def counted(job, out_root, config, ext):
        running[0] += 1
        peak[0] = max(peak[0], running[0])
        try:
            time.sleep(0.2)
            return real(job, out_root, config, ext)
        finally:
            running[0] -= 1

    monkeypatch.setattr(batch, "run_job", counted)
    with ThreadPoolExecutor(4) as pool:
        roomy = stitch_batch(tree, tmp_path / "a", executor=pool, workers=4)
    assert peak[0] >= 2 and roomy.counts["done"] == 3
    peak[0] = 0
    one_job = batch.job_memory(batch.discover(tree)[0])
    with ThreadPoolExecutor(4) as pool:
        stitch_batch(tree, tmp_path / "b", executor=pool, workers=4, memory_budget=one_job + 1)
    assert peak[0] == 1, "the budget holds about one job: they run one at a time"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc tunables")
def test_a_job_takes_its_arrays_from_the_heap_where_dask_froze_the_mmap_threshold():
    """Under MALLOC_TRIM_THRESHOLD_ (as Dask's nanny sets it) every 1 MB array is a fresh mmap
    whose pages fault in again; inside a job's context they come from the heap and are reused.
    Counted as page faults (not time), in a child process with that environment."""
    code = """
import resource, numpy as np
from stitcher.run.parallel import arrays_from_the_heap
def faults():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(100):
        a = np.ones(1 << 17)  # 1 MiB, written
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
outside = faults()
with arrays_from_the_heap():
    faults()  # the heap grows once
    inside = faults()
after = faults()
print(outside, inside, after)
"""
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")
    env.pop("MALLOC_MMAP_THRESHOLD_", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    outside, inside, after = map(int, out.split())
    assert outside >= 100 * 200, "each fresh mmap faults in its 256 pages"
    assert inside * 20 < outside
    assert after >= 100 * 200, "the threshold is restored after the job"


def test_a_dask_cluster_gives_the_same_outputs(tree, reference_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    ref_out, _ = reference_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        summary = stitch_batch(tree, tmp_path / "out", executor=client.get_executor())
    assert summary.counts == {"done": 3, "failed": 1, "skipped": 0}
    got, want = _pixels(tmp_path / "out"), _pixels(ref_out)
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)


def test_the_command_line(tree, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["batch", str(tree), "-o", str(out), "--json", "--pattern", "*.png"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert sorted(x["rel"] for x in lines) == sorted(["trip/day1", "trip/day2", WEIRD])  # *.png: no corrupt jpgs
    assert all(x["status"] == "done" for x in lines)
    assert main(["batch", str(tree), "-o", str(out), "-q", "--pattern", "*.png"]) == 0
    assert "3 skipped (unchanged)" in capsys.readouterr().out
    assert main(["batch", str(tmp_path / "nope"), "-o", str(out), "-q"]) == 1
    assert "not a folder" in capsys.readouterr().err


def test_the_results_page_escapes_everything_and_links_relatively(reference_run):
    out, _ = reference_run
    page = (out / "index.html").read_text()
    assert WEIRD not in page and "&lt;img src=x onerror=alert(1)&gt;" in page
    assert page.index("Failed") < page.index("Panoramas"), "failures come first"
    import re

    links = re.findall(r'(?:href|src)="([^"]+)"', page)
    assert links and all(not l.startswith(("/", "http", "file:")) for l in links), links
    assert "<script" not in page.lower()
    assert page.count("worst: ") == 3, "every panorama's card names its worst photo"


def _browser(webgl: bool = False):
    """Headless Chromium under ChromeDriver; ``webgl``: with WebGL drawn in software (SwiftShader)."""
    chromium, driver = shutil.which("chromium") or shutil.which("chromium-browser"), shutil.which("chromedriver")
    if not chromium or not driver:
        pytest.skip("no Chromium and ChromeDriver installed (Debian: apt-get install chromium chromium-driver; "
                    ".ci/run installs them)")
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = chromium
    gl = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader") if webgl else ("--disable-gpu",)
    for flag in ("--headless=new", "--no-sandbox", *gl, "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--window-size=1300,1000"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(driver), options=opts)


def test_the_results_page_in_a_real_browser(reference_run, tmp_path):
    """Opened from the file system in headless Chromium: every thumbnail loaded, the attacking
    folder name shows as text and ran nothing, and the screenshot is not blank."""
    out, _ = reference_run
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)  # relative links: the folder works wherever it is
    driver = _browser()
    try:
        driver.get((moved / "index.html").as_uri())
        time.sleep(0.5)
        imgs = driver.execute_script(
            "return [...document.images].map(i => [i.complete, i.naturalWidth, i.getAttribute('src')])")
        assert len(imgs) == 3 and all(done and width > 0 for done, width, _ in imgs), imgs
        text = driver.find_element("tag name", "body").text
        assert WEIRD in text, "the folder name is shown as text"
        assert driver.execute_script("return document.querySelectorAll('img[onerror]').length") == 0
        shot = tmp_path / "page.png"
        driver.save_screenshot(str(shot))
    finally:
        driver.quit()
    img = iio.imread(shot)
    assert img.std() > 20, "the page rendered (not a blank screenshot)"


@pytest.fixture
def small_file_system(tmp_path):
    """A folder on a file system of 48 KiB (tmpfs) to fill up; skipped where one cannot be
    mounted (mounting needs root)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    got = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if got.returncode != 0:
        pytest.skip(f"cannot mount a small file system here ({got.stderr.strip() or got.returncode})")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_output_file_system_fails_cleanly(tree, small_file_system, capsys):
    """OUTDIR on a file system that fills up after a folder or two: the job that cannot write
    fails with the system's reason (code no_space), no job starts after it, the manifest stays
    readable JSON, and the command exits 1 with a message naming OUTDIR, no traceback."""
    out = small_file_system / "out"
    rc = main(["batch", str(tree / "trip"), "-o", str(out), "--workers", "1", "-q"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" not in err and f"could not write to {out}" in err and "No space left on device" in err, err
    with pytest.raises(batch.OutputError) as caught:
        stitch_batch(tree, out, workers=1)
    assert caught.value.code == "no_space" and str(out) in str(caught.value)
    manifest = out / "manifest.json"
    if manifest.exists():  # written while there was room: whole, never half a file
        jobs = json.loads(manifest.read_text())["jobs"]
        assert all(j["status"] in ("done", "failed") for j in jobs.values())
    assert not [p for p in out.rglob("*") if batch.TEMP_MARK in p.name], "no temporary files left"

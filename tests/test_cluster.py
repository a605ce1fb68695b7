"""One panorama composited on a Dask cluster (stitcher.run.cluster): the same pixels as one process,
whichever worker renders which strip, and still the same when a worker dies mid-compose."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from stitcher import StitchConfig, compose, stitch
from stitcher.cli import main
from stitcher.errors import ClusterError, InputError, StitchError

distributed = pytest.importorskip("distributed")

#: Small tiles, one task each: a 4-view panorama becomes dozens of tasks, so both workers take
#: part and a worker killed after the first strip still has tasks in hand.
TUNING = {"tile": 128}


@pytest.fixture(autouse=True)
def one_tile_a_task(monkeypatch):
    import stitcher.run.cluster

    monkeypatch.setattr(stitcher.run.cluster, "TASK_PIXELS", TUNING["tile"] ** 2)


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c, distributed.Client(c) as client:
        yield c, client


@pytest.fixture(scope="module")
def four(rendered):
    _, files, _ = rendered(views=4, step_deg=18.0, seed=3)
    pano = stitch(files)
    return files, pano


def _same(a, b) -> bool:
    return a.shape == b.shape and np.array_equal(a, b)


def test_two_workers_give_the_pixels_of_one_process(four, cluster, tmp_path):
    files, pano = four
    _, client = cluster
    cfg = StitchConfig(projection="cylindrical")
    one = compose(files, pano.alignment, cfg, tuning=TUNING)
    spread = compose(files, pano.alignment, cfg, tuning=TUNING, client=client)
    assert _same(one.image, spread.image) and _same(one.mask, spread.mask)
    assert one.image.shape[0] > 3 * TUNING["tile"] and one.image.shape[1] > 6 * TUNING["tile"], \
        "several strips, several parts each"
    # both workers rendered strips: each one's cache holds images
    held = client.run(lambda: len(__import__("stitcher.run.cluster", fromlist=["_sources"])._sources))
    assert len(held) == 2 and all(n > 0 for n in held.values()), held
    # arrays instead of files: sent to the cluster, the same pixels
    arrays = [np.asarray(__import__("imageio.v3", fromlist=["imread"]).imread(f)) for f in files]
    again = compose(arrays, pano.alignment, cfg, tuning=TUNING, client=client)
    assert _same(one.image, again.image)


def test_a_stitch_on_the_cluster_finds_the_same_features_geometry_and_pixels(four, cluster):
    files, pano = four
    _, client = cluster
    spread = stitch(files, client=client)
    assert all(np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.descriptors, b.descriptors)
               for a, b in zip(pano.features, spread.features))
    assert spread.alignment.members == pano.alignment.members
    assert all(np.allclose(spread.alignment.transforms[k].R, pano.alignment.transforms[k].R, atol=1e-12)
               for k in pano.alignment.members)
    assert _same(pano.image, spread.image)


def test_a_large_set_s_pairs_verified_on_the_cluster_are_the_pairs_of_one_machine(rendered, cluster):
    _, files, _ = rendered(views=6, step_deg=18.0, seed=7)  # a scene where 4 pairs are chosen
    _, client = cluster
    cfg = StitchConfig(candidate_pairs=1)  # past 3 images the pairs are chosen: the path of a large set
    one, spread = stitch(files, cfg), stitch(files, cfg, client=client)
    assert [(p.i, p.j, p.verified, p.matches, len(p.pairs)) for p in one.pairs] == \
        [(p.i, p.j, p.verified, p.matches, len(p.pairs)) for p in spread.pairs]
    assert all((p.H is None and q.H is None) or np.array_equal(p.H, q.H) for p, q in zip(one.pairs, spread.pairs))
    assert len(one.pairs) >= 4 and sum(p.verified for p in one.pairs) >= 3
    assert _same(one.image, spread.image)


def test_a_grid_s_neighbours_verified_on_the_cluster_are_those_of_one_machine(cluster, tmp_path):
    """A stage grid on a cluster: features detected and the neighbour pairs verified by the
    workers (phase correlation stays here): the same pairs, maps and pixels as on one machine."""
    from datasets_synth.grids import GridSpec, render_grid

    render_grid(tmp_path, GridSpec(rows=2, cols=3, tile=(200, 200), seed=3))
    files = sorted(tmp_path.glob("*.png"))
    _, client = cluster
    cfg = StitchConfig(grid=(2, 3), grid_overlap=0.15)
    one, spread = stitch(files, cfg), stitch(files, cfg, client=client)
    assert [(p.i, p.j, p.verified, len(p.pairs)) for p in one.pairs] == \
        [(p.i, p.j, p.verified, len(p.pairs)) for p in spread.pairs]
    assert sum(p.verified for p in one.pairs) >= 5
    assert all(np.allclose(np.asarray(one.alignment.transforms[k].linear), np.asarray(spread.alignment.transforms[k].linear),
                           atol=1e-9) for k in one.alignment.members)
    assert _same(one.image, spread.image)


def test_a_pyramid_and_a_tiff_written_from_the_cluster(four, cluster, tmp_path):
    import tifffile

    files, pano = four
    _, client = cluster
    compose(files, pano.alignment, output=tmp_path / "one.tif", tuning=TUNING)
    compose(files, pano.alignment, output=tmp_path / "two.tif", tuning=TUNING, client=client)
    assert _same(tifffile.imread(tmp_path / "one.tif"), tifffile.imread(tmp_path / "two.tif"))
    compose(files, pano.alignment, output=tmp_path / "one.dzi", tuning=TUNING)
    compose(files, pano.alignment, output=tmp_path / "two.dzi", tuning=TUNING, client=client)
    a = sorted(p.relative_to(tmp_path / "one_files") for p in (tmp_path / "one_files").rglob("*.jpg"))
    b = sorted(p.relative_to(tmp_path / "two_files") for p in (tmp_path / "two_files").rglob("*.jpg"))
    assert a == b and len(a) > 10
    assert all((tmp_path / "one_files" / p).read_bytes() == (tmp_path / "two_files" / p).read_bytes() for p in a)


def test_a_worker_killed_mid_compose_loses_only_its_tasks(four, tmp_path):
    files, pano = four
    reference = compose(files, pano.alignment, tuning=TUNING)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c, distributed.Client(c) as client:
        pids = client.run(os.getpid)
        killed = []

        def progress(stage, done, total):
            # after the first strip arrives, one worker dies with strips of its own still to do
            if stage == "blending" and done == 1 and not killed:
                victim = sorted(pids)[0]
                os.kill(pids[victim], signal.SIGKILL)
                killed.append(victim)

        got = compose(files, pano.alignment, tuning=TUNING, client=client, progress=progress)
        assert killed, "the worker was killed during the compose"
        now = client.run(os.getpid)
        assert pids[killed[0]] not in now.values(), "that worker process is gone"
    assert _same(reference.image, got.image) and _same(reference.mask, got.mask)


def test_a_cluster_failure_is_a_stitch_error(four, tmp_path, monkeypatch):
    files, pano = four
    gone = tmp_path / "moved.png"
    gone.write_bytes(files[0].read_bytes())
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c, distributed.Client(c) as client:
        # the image is gone from where the workers read it (a path only the driver saw)
        items = [gone, *files[1:]]
        import stitcher.run.pipeline as pipeline

        real = pipeline._worker_source

        def elsewhere(item, image):
            source = real(item, image)
            return str(tmp_path / "nowhere.png") if source == str(gone) else source

        monkeypatch.setattr(pipeline, "_worker_source", elsewhere)
        with pytest.raises(StitchError) as err:
            compose(items, pano.alignment, tuning=TUNING, client=client)
    assert "nowhere.png" in str(err.value)


def test_the_scheduler_flag(four, tmp_path, capsys):
    files, pano = four
    out = tmp_path / "pano.tif"
    assert main(["stitch", *map(str, files), "-o", str(out), "--report", str(tmp_path / "r.json"), "-q",
                 "--scheduler", "local:2"]) == 0
    assert out.is_file()
    assert main(["compose", "--from-report", str(tmp_path / "r.json"), "-o", str(tmp_path / "again.tif"), "-q",
                 "--scheduler", "local:1"]) == 0
    import tifffile

    assert _same(tifffile.imread(out), tifffile.imread(tmp_path / "again.tif"))
    capsys.readouterr()
    assert main(["compose", "--from-report", str(tmp_path / "r.json"), "-o", str(tmp_path / "x.tif"), "-q",
                 "--scheduler", "local:0"]) != 0
    assert "local:N" in capsys.readouterr().err
    assert main(["compose", "--from-report", str(tmp_path / "r.json"), "-o", str(tmp_path / "x.tif"), "-q",
                 "--scheduler", "tcp://127.0.0.1:9"]) != 0
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not (tmp_path / "x.tif").exists()
    assert issubclass(ClusterError, StitchError) and not issubclass(ClusterError, InputError)


def test_a_cluster_that_goes_away_mid_compose_is_a_cluster_error(four):
    files, pano = four
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as c, distributed.Client(c) as client:
        def progress(stage, done, total):
            if stage == "blending" and done == 1:
                c.close()  # the scheduler and its workers gone, strips still to come

        with pytest.raises(ClusterError) as err:
            compose(files, pano.alignment, tuning=TUNING, client=client, progress=progress)
    assert "compose without --scheduler" in str(err.value) and err.value.code == "cluster_failed"

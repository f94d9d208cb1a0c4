"""Sharded runs on a local Ray cluster (two CPUs): four shards as Ray tasks give the single-process run's bits,
and a task whose worker is killed midway is retried by Ray and resumes from its checkpoint."""

import numpy as np
import pytest
from test_shard import EVERY, FRAMES, assert_same_copies, single, sweep_scene  # noqa: F401 - single: a fixture

import cloth_warp as cw
from cloth_warp.scaleout import run_sharded
from cloth_warp.scaleout.zarr_store import read_store

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def test_four_ray_tasks_give_the_single_run(cluster, single, tmp_path):  # noqa: F811
    result = run_sharded(sweep_scene(), tmp_path / "run.usda", shards=4, ray=True, checkpoint_every=EVERY)
    assert (result.copies, result.shards) == (8, 4) and result.devices[0].startswith("Ray (1 node, 2 CPUs)")
    assert {r["device"] for r in result.results} == {"cpu"}
    assert_same_copies(single, tmp_path / "run.usda")


def test_a_killed_ray_worker_is_retried_from_its_checkpoint(cluster, single, tmp_path, monkeypatch):  # noqa: F811
    marker = tmp_path / "died"
    monkeypatch.setenv("CLOTH_WARP_SHARD_FAULT", f"1:9:{marker}")
    result = run_sharded(sweep_scene(), tmp_path / "run.usdc", shards=4, ray=True, checkpoint_every=EVERY)
    assert marker.exists()
    assert [r["resumed_at"] for r in result.results] == [0, 8, 0, 0]
    assert_same_copies(single, tmp_path / "run.usdc")


def test_a_shard_that_blows_up_on_ray_is_not_retried(cluster, tmp_path):
    scene = sweep_scene()
    scene.simulation.substeps, scene.simulation.allow_unstable = 20, True
    scene.batch.vary["cloth.sheet.stretch.ke"] = [1e9] + [1000.0] * 7
    with pytest.raises(cw.SimulationError, match=r"shard 0 \(copies 0-1\).*batch copy 0"):
        run_sharded(scene, tmp_path / "run.usda", shards=4, ray=True, checkpoint_every=0)


def test_ray_zarr_store_round_trip(cluster, tmp_path):
    scene = sweep_scene()
    sim = cw.Simulator.from_scene(scene, device="cpu")
    expected = [sim.positions(copy=True)] + [f.positions.reshape(8, -1, 3).copy() for f in sim.frames(FRAMES)]
    run_sharded(scene, tmp_path / "run.zarr", shards=4, ray=True, checkpoint_every=EVERY)
    data = read_store(tmp_path / "run.zarr")
    assert np.array_equal(data["positions"], np.stack(expected))
    assert data["attrs"]["complete"] and list(data["frames_written"]) == [FRAMES + 1] * 4

"""Sharded runs (cloth_warp.scaleout): a batch split into shards on local worker processes or Ray tasks gives
the single-process run's bits, copy by copy, through a dead worker too; bad input is refused before anything
is written."""

import os

import numpy as np
import pytest
from helpers import run_cli, validate_usd

import cloth_warp as cw
from cloth_warp.scaleout import run_sharded

FRAMES = 10
# Checkpoints every 4 frames: shards write clip layers, and a retried one resumes at frame 4 or 8.
EVERY = 4


# Stiffness swept over the copies: a shard's own auto substeps (19 for copies 0-1, 26 for 6-7) differ from the
# batch's (26), so only a shard run at the batch's count gives its bits. The sphere moves from frame 3 on: its
# translate is time-sampled across a clip and checkpoint boundary.
KE = [200.0, 5000.0]
KEYFRAMES = [[0.0, [0.0, 0.5, 0.0]], [0.05, [0.0, 0.5, 0.0]], [0.15, [0.2, 0.6, 0.0]]]
SCENE_TOML = (
    "[simulation]\nfps = 60\nframes = 10\n"
    '[[cloth]]\nname = "sheet"\nresolution = [6, 6]\nsize = [1.0, 1.0]\ncenter = [0.0, 1.0, 0.0]\n'
    'mass = 0.2\npin = "top-corners"\n'
    f"[[sphere]]\ncenter = [0.0, 0.5, 0.0]\nradius = 0.3\nkeyframes = {KEYFRAMES}\n[[plane]]\n"
    '[batch]\ncount = 8\nspacing = [2.0, 0.0, 0.0]\n[batch.vary]\n"sphere.0.radius" = { linspace = [0.2, 0.4] }\n'
    f'"cloth.sheet.stretch.ke" = {{ linspace = {KE} }}\n'
)


def sweep_scene(copies=8, frames=FRAMES):
    return cw.Scene(
        simulation=cw.Simulation(fps=60, frames=frames),
        cloths=[cw.Cloth(name="sheet", resolution=(6, 6), size=(1, 1), center=(0, 1, 0), mass=0.2, pin="top-corners")],
        spheres=[cw.Sphere(center=(0, 0.5, 0), radius=0.3, keyframes=KEYFRAMES)],
        planes=[cw.Plane()],
        batch=cw.Batch(
            count=copies,
            spacing=(2.0, 0, 0),
            vary={"sphere.0.radius": {"linspace": [0.2, 0.4]}, "cloth.sheet.stretch.ke": {"linspace": KE}},
        ),
    )


def stage_copies(path):
    """{mesh prim path: (points (frames, n, 3), velocities (frames, n, 3), copy translate, sphere translates
    (frames, 3), sphere radii (frames,))} of a cloth-warp stage, every time code of it."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    times = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)
    copies = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh) and prim.GetCustomDataByKey("cloth_warp:role") == "cloth":
            mesh = UsdGeom.Mesh(prim)
            points = np.array([np.asarray(mesh.GetPointsAttr().Get(t)) for t in times])
            velocities = np.array([np.asarray(mesh.GetVelocitiesAttr().Get(t)) for t in times])
            translate = prim.GetParent().GetAttribute("xformOp:translate").Get()
            sphere = prim.GetParent().GetChild("sphere_0")
            centers = np.array([tuple(sphere.GetAttribute("xformOp:translate").Get(t)) for t in times])
            radii = np.array([sphere.GetAttribute("radius").Get(t) for t in times])
            copies[str(prim.GetPath())] = (points, velocities, tuple(translate), centers, radii)
    return copies


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """The single-process run of the batch: its USD file's copies."""
    scene = sweep_scene()
    path = tmp_path_factory.mktemp("single") / "single.usda"
    sim = cw.Simulator.from_scene(scene, device="cpu")
    cw.simulate_to_usd(sim, str(path), frames=FRAMES, spacing=scene.batch.spacing, scene=scene)
    return stage_copies(path)


def assert_same_copies(expected, path):
    got = stage_copies(path)
    assert sorted(got) == sorted(expected) and len(got) == 8
    for prim, (points, velocities, translate, centers, radii) in expected.items():
        assert len(points) == FRAMES + 1, prim
        assert np.array_equal(got[prim][0], points), prim  # bitwise: the same float32s, every frame
        assert np.array_equal(got[prim][1], velocities), prim
        assert got[prim][2] == translate, prim
        assert np.array_equal(got[prim][3], centers) and np.array_equal(got[prim][4], radii), prim


def test_split_is_contiguous_and_checked():
    shards = cw.scaleout.split(8, 3)
    assert [(s.start, s.stop) for s in shards] == [(0, 3), (3, 6), (6, 8)]
    for bad in (0, 9):
        with pytest.raises(cw.SceneError, match="--shards"):
            cw.scaleout.split(8, bad)


def test_two_local_processes_give_the_single_run(single, tmp_path):
    out = tmp_path / "run.usda"
    result = run_sharded(sweep_scene(), out, shards=4, devices="cpu,cpu", checkpoint_every=EVERY)
    assert (result.copies, result.shards, result.devices) == (8, 4, ["cpu", "cpu"])
    assert sorted(os.listdir(tmp_path / "run.shards"))[:4] == [
        "shard_0000.clips",
        "shard_0000.manifest.usdc",
        "shard_0000.topology.usdc",
        "shard_0000.usdc",
    ]
    validate_usd(out)  # usd-core's validators on the composed stage, and every mesh sample checked
    assert_same_copies(single, out)


def test_a_killed_local_worker_resumes_from_its_checkpoint(single, tmp_path, monkeypatch):
    marker = tmp_path / "died"
    monkeypatch.setenv("CLOTH_WARP_SHARD_FAULT", f"2:6:{marker}")
    # It dies while sending: through a queue the workers shared, the others then blocked for ever on its lock.
    monkeypatch.setenv("CLOTH_WARP_SHARD_FAULT_REPORTS", "20000")
    result = run_sharded(sweep_scene(), tmp_path / "run.usdc", shards=4, devices="cpu,cpu", checkpoint_every=EVERY)
    assert marker.exists()
    assert [r["resumed_at"] for r in result.results] == [0, 0, 4, 0]
    assert_same_copies(single, tmp_path / "run.usdc")


def blow_up_scene():
    """The sweep with batch copy 5 far beyond its stability limit: it turns non-finite in frame 1."""
    scene = sweep_scene()
    scene.simulation.substeps, scene.simulation.allow_unstable = 20, True
    scene.batch.vary["cloth.sheet.stretch.ke"] = [1000.0] * 5 + [1e9] + [1000.0] * 2
    return scene


def test_a_shard_that_blows_up_is_named_and_not_retried(tmp_path):
    with pytest.raises(cw.SimulationError, match=r"shard 2 \(copies 4-5\).*batch copy 5") as info:
        run_sharded(blow_up_scene(), tmp_path / "run.usda", shards=4, devices="cpu,cpu", checkpoint_every=0)
    assert str(info.value).count("kept in") == 1 and str(info.value).endswith(f"kept in {tmp_path / 'run.usda'}")
    # The finished shards' copies and the failed shard's frames before the blow-up, in one valid stage.
    stage = validate_usd(tmp_path / "run.usda")
    samples = {
        k: stage.GetPrimAtPath(f"/World/copy_{k:04d}/sheet").GetAttribute("points").GetTimeSamples() for k in range(8)
    }
    assert samples == {k: [0.0] if k in (4, 5) else [float(t) for t in range(FRAMES + 1)] for k in range(8)}


def test_a_failed_rerun_leaves_the_earlier_output_as_it_was(tmp_path):
    out = tmp_path / "run.usda"
    run_sharded(sweep_scene(), out, shards=2, devices="cpu,cpu", checkpoint_every=EVERY)
    before = stage_copies(out)
    with pytest.raises(cw.SimulationError, match=f"kept in {tmp_path / 'run.partial.usda'}$"):
        run_sharded(blow_up_scene(), out, shards=2, devices="cpu,cpu", checkpoint_every=EVERY)
    assert_same_copies(before, out)  # its shard layers (run.shards/) untouched
    validate_usd(tmp_path / "run.partial.usda")  # the failed run's, under run.partial.shards/
    assert sorted(os.listdir(tmp_path)) == ["run.partial.shards", "run.partial.usda", "run.shards", "run.usda"]


def test_in_memory_shards_give_the_single_simulator(tmp_path):
    scene = sweep_scene()
    sim = cw.Simulator.from_scene(scene, device="cpu")
    with cw.ShardedSimulator(scene, ["cpu", "cpu"], shards=3) as sharded:
        assert sharded.substeps == sim.substeps
        for _ in range(3):
            sim.step()
            sharded.step()
            assert np.array_equal(sharded.positions(), sim.positions())
            assert np.array_equal(sharded.velocities(), sim.velocities().reshape(8, -1, 3))
        assert [a.shape[0] for a in sharded.positions_device()] == [3 * 36, 3 * 36, 2 * 36]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--shards", "0"], "--shards: must be >= 1, got 0"),
        (["--shards", "9"], "--shards: 9 shards for 8 copies"),
        (["--devices", "cpu,gpu7"], "--devices: unknown device 'gpu7'"),
        (["--shards", "2", "--checkpoint", "ck.npz"], "--checkpoint: a sharded run checkpoints each shard"),
        # Ray itself retries an address where nothing answers for minutes, printing as it goes:
        (["--shards", "2", "--ray", "127.0.0.1:1"], "--ray: nothing answers at '127.0.0.1:1'"),
        (["--shards", "2", "--ray", "nonsense"], "--ray: 'nonsense' is no Ray address"),
    ],
)
def test_bad_options_are_one_line_and_write_nothing(tmp_path, args, message):
    scene = tmp_path / "scene.toml"
    scene.write_text('[simulation]\nframes = 2\n[[cloth]]\nname = "sheet"\nresolution = [4, 4]\n[batch]\ncount = 8\n')
    result = run_cli("run", str(scene), "--out", str(tmp_path / "run.usda"), *args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert sorted(os.listdir(tmp_path)) == ["scene.toml"]


def test_ray_missing_is_named(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(cw.SceneError, match=r'--ray: Ray is not installed; pip install "cloth-warp\[ray\]"'):
        run_sharded(sweep_scene(), tmp_path / "run.usda", shards=2, ray=True)
    assert os.listdir(tmp_path) == []


def test_command_line_devices_cpu_cpu(single, tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    result = run_cli("run", str(scene), "--out", "run.usda", "--devices", "cpu,cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "8 copies in 2 shards on cpu, cpu" in result.stderr.splitlines()[-1]
    assert_same_copies(single, tmp_path / "run.usda")

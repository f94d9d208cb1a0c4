"""Sharded runs (cloth_warp.scaleout): a batch split into shards on local worker processes or Ray tasks gives
the single-process run's bits, copy by copy, through a dead worker too; bad input is refused before anything
is written."""

import os
import re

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


def kept_ends(summary: str, copies: int) -> list:
    """Each copy's last kept frame (None: none) from a run's account of what it kept, e.g. ``frames 0-10 of copies
    0-3, frames 0-0 of copies 4-5, no frame of copies 6-7``."""
    import re

    ends = ["?"] * copies
    for part in summary.split(", "):
        found = re.fullmatch(r"(?:frames 0-(\d+)|no frame) of cop(?:y (\d+)|ies (\d+)-(\d+))", part)
        assert found, summary
        last, one, lo, hi = found.groups()
        lo, hi = (int(one), int(one)) if one is not None else (int(lo), int(hi))
        ends[lo : hi + 1] = [None if last is None else int(last)] * (hi + 1 - lo)
    assert "?" not in ends, summary
    return ends


def test_a_shard_that_blows_up_is_named_and_not_retried(tmp_path):
    with pytest.raises(cw.SimulationError, match=r"shard 2 \(copies 4-5\).*batch copy 5") as info:
        run_sharded(blow_up_scene(), tmp_path / "run.usda", shards=4, devices="cpu,cpu", checkpoint_every=0)
    message = str(info.value)
    kept = re.search(rf"kept in {re.escape(str(tmp_path / 'run.usda'))} \((.*)\)$", message)
    assert message.count("kept in") == 1 and kept, message
    # The finished shards' copies, the failed shard's frames before the blow-up and the frames so far of shard 3
    # (running beside it, then stopped: none yet where the machine is busy and it had not finished its first frame),
    # in one valid stage, as the message says.
    ends = kept_ends(kept[1], 8)
    assert ends[:6] == [FRAMES] * 4 + [0, 0] and ends[6] == ends[7], ends
    assert ends[6] is None or ends[6] <= FRAMES, ends
    stage = validate_usd(tmp_path / "run.usda")
    for k in range(8):
        prim = stage.GetPrimAtPath(f"/World/copy_{k:04d}/sheet")
        if ends[k] is None:  # a shard without a frame has no layer in the stage
            assert not prim.IsValid() or not prim.GetAttribute("points").GetTimeSamples(), k
        else:
            assert prim.GetAttribute("points").GetTimeSamples() == [float(t) for t in range(ends[k] + 1)], k


def test_a_failed_rerun_leaves_the_earlier_output_as_it_was(tmp_path):
    out = tmp_path / "run.usda"
    run_sharded(sweep_scene(), out, shards=2, devices="cpu,cpu", checkpoint_every=EVERY)
    before = stage_copies(out)
    with pytest.raises(cw.SimulationError) as info:
        run_sharded(blow_up_scene(), out, shards=2, devices="cpu,cpu", checkpoint_every=EVERY)
    kept = re.search(rf"kept in {re.escape(str(tmp_path / 'run.partial.usda'))} \((.*)\)$", str(info.value))
    assert kept, info.value
    # Copy 5's shard kept its frame 0; the shard beside it, stopped, its frames so far: none where the machine is busy
    # and it had not finished its first frame when copy 5 blew up (seen once, in a cold suite on two cores).
    ends = kept_ends(kept[1], 8)
    assert ends[4:] == [0] * 4 and len(set(ends[:4])) == 1, ends  # the other shard's copies alike, frames or none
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
            assert np.array_equal(sharded.velocities(), sim.velocities(flat=False))
        assert [a.shape[0] for a in sharded.positions_device()] == [3 * 36, 3 * 36, 2 * 36]


BAD_SCENE = '[simulation]\nframes = 2\n[[cloth]]\nname = "sheet"\nresolution = [4, 4]\n[batch]\ncount = 8\n'


@pytest.mark.parametrize(
    "args, message",
    [
        (["--shards", "0"], "--shards: must be >= 1, got 0"),
        (["--shards", "9"], "--shards: 9 shards for 8 copies"),
        (["--devices", "cpu,gpu7"], "--devices: unknown device 'gpu7'"),
        (["--shards", "2", "--checkpoint", "ck.npz"], "--checkpoint: a sharded run checkpoints each shard"),
    ],
)
def test_bad_options_are_one_line_and_write_nothing(tmp_path, capsys, args, message):
    """In this process (``cli.main``, as the console script calls it); the Ray cases below in a fresh one."""
    from cloth_warp import cli

    scene = tmp_path / "scene.toml"
    scene.write_text(BAD_SCENE)
    capsys.readouterr()
    assert cli.main(["run", str(scene), "--out", str(tmp_path / "run.usda"), *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert sorted(os.listdir(tmp_path)) == ["scene.toml"]


@pytest.mark.parametrize(
    "args, message",
    [
        # Ray itself retries an address where nothing answers for minutes, printing as it goes:
        (["--shards", "2", "--ray", "127.0.0.1:1"], "--ray: nothing answers at '127.0.0.1:1'"),
        (["--shards", "2", "--ray", "nonsense"], "--ray: 'nonsense' is no Ray address"),
    ],
)
def test_bad_ray_options_are_one_line_and_write_nothing(tmp_path, args, message):
    """A fresh process: what Ray starts or prints must not stay in the test's."""
    scene = tmp_path / "scene.toml"
    scene.write_text(BAD_SCENE)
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
    with pytest.raises(cw.SceneError, match=r'--ray: Ray is not installed; pip install "ray>=2.40" \(in a checkout'):
        run_sharded(sweep_scene(), tmp_path / "run.usda", shards=2, ray=True)
    assert os.listdir(tmp_path) == []


def test_command_line_devices_cpu_cpu(single, tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE_TOML)
    result = run_cli("run", str(scene), "--out", "run.usda", "--devices", "cpu,cpu", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "8 copies in 2 shards on cpu, cpu" in result.stderr.splitlines()[-1]
    assert_same_copies(single, tmp_path / "run.usda")


def _copy_points(path, copy, end):
    """Copy ``copy``'s cloth points at time codes 0..end of the stage at ``path``, (end + 1, n, 3)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))  # held: the prim is valid only while its stage lives
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/copy_{copy:04d}/sheet"))
    return np.array([np.asarray(mesh.GetPointsAttr().Get(t)) for t in range(end + 1)])


def interrupt_sharded_run(tmp_path, out: str, sig: str, group: bool):
    """Runs the sweep for 100000 frames in two shards on two CPU workers from the command line, and once both
    shards are past frame 20 sends ``sig``: to the command's process group (a terminal's Ctrl-C) or to the command
    alone (a scheduler's ``kill``). Returns (exit status, stderr)."""
    import signal
    import subprocess
    import sys
    import time

    (tmp_path / "scene.toml").write_text(SCENE_TOML.replace("frames = 10", "frames = 100000"))
    command = [sys.executable, "-m", "cloth_warp", "run", "scene.toml", "--out", out, "--shards", "2",
               "--devices", "cpu,cpu", "--checkpoint-every", "20", "--quiet"]  # fmt: skip
    # Its own process group, as a terminal gives a command (SIGINT is reset: see test_reliability).
    proc = subprocess.Popen(command, cwd=tmp_path, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not _past_frame_20(tmp_path, out):
            time.sleep(0.05)
        number = getattr(signal, sig)
        os.killpg(proc.pid, number) if group else proc.send_signal(number)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    return proc.returncode, err


def _past_frame_20(tmp_path, out: str) -> bool:
    if out.endswith(".zarr"):
        stores = [f for f in os.listdir(tmp_path) if f.endswith(".zarr")]
        if not stores:
            return False
        from cloth_warp.scaleout.zarr_store import frames_written

        try:
            return min(frames_written(str(tmp_path / stores[0]))) >= 20
        except Exception:  # noqa: BLE001 - made but not written yet
            return False
    work = [f for f in os.listdir(tmp_path) if f.endswith(".shards")]
    chunks = [f"shard_000{k}.chunks/chunk_00000.usdc" for k in (0, 1)]
    return bool(work) and all(os.path.exists(tmp_path / work[0] / c) for c in chunks)


@pytest.mark.parametrize("sig, status, group", [("SIGINT", 130, True), ("SIGTERM", 143, False)])
def test_an_interrupted_sharded_run_keeps_every_shards_frames(tmp_path, sig, status, group):
    """Ctrl-C at a terminal (SIGINT to the command and its workers) or a scheduler's SIGTERM to the command alone:
    every shard stops after its frame and keeps its frames so far, composed in one valid stage whose copies are the
    single run's first frames, bit for bit; the message says which frames of which copies were kept."""
    import re

    code, err = interrupt_sharded_run(tmp_path, "run.usda", sig, group)
    assert code == status, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # one line; if not, what else was said
    (line,) = lines
    what = "interrupted" if sig == "SIGINT" else r"terminated \(SIGTERM\)"
    kept = re.fullmatch(rf"cloth-warp: error: {what}; kept in run\.usda: (.*)", line)
    assert kept, line
    ends = kept_ends(kept[1], 8)
    assert ends[0] == ends[3] and ends[4] == ends[7]  # a shard's copies go together
    assert min(ends) >= 20 and max(ends) < 100000
    validate_usd(tmp_path / "run.usda")
    assert sorted(os.listdir(tmp_path)) == ["run.shards", "run.usda", "scene.toml"]  # no work folder, no checkpoint
    assert not [f for f in os.listdir(tmp_path / "run.shards") if "checkpoint" in f or f.endswith(".chunks")]
    sim = cw.Simulator.from_scene(sweep_scene(), device="cpu")
    single = [sim.positions(copy=True)]
    for _ in range(max(ends)):
        sim.step()
        single.append(sim.positions(copy=True))
    single = np.stack(single)
    for copy in range(8):
        end = ends[copy]
        assert np.array_equal(_copy_points(tmp_path / "run.usda", copy, end), single[: end + 1, copy]), copy


@pytest.mark.parametrize("out", ["run.usda", "run.zarr"])
def test_run_sharded_at_a_scripts_top_level_names_the_guard(tmp_path, out):
    """Without ``if __name__ == "__main__":`` every spawned worker imports the script again and would start a run of
    its own (multiprocessing refuses with a RuntimeError in each, and the shards were retried 4 times, each worker
    leaving a hidden work folder and a zarr run a temporary store): one line names the fix, at once, and nothing is
    left."""
    import subprocess
    import sys

    script = tmp_path / "sweep.py"
    script.write_text(
        "import cloth_warp as cw\n"
        "scene = cw.Scene(cloths=[cw.Cloth(name='c', resolution=(4, 4))], batch=cw.Batch(count=2))\n"
        f"cw.run_sharded(scene, {out!r}, shards=2, devices='cpu,cpu', frames=2)\n"
    )
    result = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    assert "RuntimeError" not in result.stderr and "Retriable" not in result.stderr, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last == (
        f"cloth_warp.scaleout.worker.ShardError: run_sharded() was called at the top level of the script {script}: "
        'each worker process imports the script again (multiprocessing starts them with "spawn"), so put the call '
        'under if __name__ == "__main__":'
    ), result.stderr
    assert os.listdir(tmp_path) == ["sweep.py"]


def test_a_worker_stopped_while_it_starts_prints_no_traceback(tmp_path):
    """The parent stops the workers still running once a shard has failed; one of them still importing the script
    then took the SIGINT as a KeyboardInterrupt and printed its traceback among the run's message (seen in a CI run
    of the test above, on a loaded machine). Here the first worker to import the script is held 3 s: the other ends
    the run at once (the missing main guard), and the held one is stopped in the middle of its start."""
    import signal
    import subprocess
    import sys

    script = tmp_path / "sweep.py"
    script.write_text(
        "import multiprocessing, os, time\n"
        "if getattr(multiprocessing.current_process(), '_inheriting', False):\n"
        "    try:\n"
        "        os.close(os.open('first', os.O_CREAT | os.O_EXCL))\n"
        "        time.sleep(3.0)  # the first worker here: still starting when the second has ended the run\n"
        "    except FileExistsError:\n"
        "        pass\n"
        "import cloth_warp as cw\n"
        "scene = cw.Scene(cloths=[cw.Cloth(name='c', resolution=(4, 4))], batch=cw.Batch(count=2))\n"
        "cw.run_sharded(scene, 'run.usda', shards=2, devices='cpu,cpu', frames=2)\n"
    )
    # SIGINT as a terminal's command has it (pytest's may start with it ignored: see test_reliability).
    result = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    assert result.returncode == 1
    assert "KeyboardInterrupt" not in result.stderr and result.stderr.count("Traceback") == 1, result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("cloth_warp.scaleout.worker.ShardError: run_sharded()")
    assert sorted(os.listdir(tmp_path)) == ["first", "sweep.py"]


def test_a_shard_out_of_retries_keeps_its_frames_stitched(single, tmp_path, monkeypatch):
    """Shard 1 fails at frame 6 at every attempt (its fault marker cannot be made): after its retries its clip
    layers of the frames before its checkpoint (frame 4) are stitched into its partial layer, none left loose."""
    monkeypatch.setenv("CLOTH_WARP_SHARD_FAULT", f"1:6:{tmp_path / 'missing' / 'marker'}")
    with pytest.raises(cw.RetriableShardError, match=r"shard 1 \(copies 4-7\).*after 2 attempts"):
        run_sharded(sweep_scene(), tmp_path / "run.usda", shards=2, devices="cpu,cpu", checkpoint_every=EVERY,
                    max_retries=1)  # fmt: skip
    files = sorted(os.listdir(tmp_path / "run.shards"))
    assert "shard_0001.partial.usdc" in files and not [f for f in files if "chunks" in f or "checkpoint" in f], files
    validate_usd(tmp_path / "run.usda")
    for prim, (points, *_) in single.items():
        copy = int(prim.split("copy_")[1][:4])
        end = 3 if copy >= 4 else FRAMES
        assert np.array_equal(_copy_points(tmp_path / "run.usda", copy, end), points[: end + 1]), prim


def test_a_final_error_stops_the_running_shards(tmp_path):
    """One behaviour, local and on Ray: after a shard's final error the shards still running stop after their frame
    and keep their frames so far, and no other shard starts. Three shards on two workers: shard 1 blows up in its
    first frame, shard 0 (100000 frames to go) stops midway, shard 2 never starts."""
    import time

    scene = blow_up_scene()
    scene.simulation.frames = 100000
    scene.batch.vary["cloth.sheet.stretch.ke"] = [1000.0] * 3 + [1e9] + [1000.0] * 4  # copy 3: shard 1
    started = time.perf_counter()
    with pytest.raises(cw.SimulationError, match=r"shard 1 \(copies 3-5\).*batch copy 3.*kept in .*frames 0-\d+ of"):
        run_sharded(scene, tmp_path / "run.usda", shards=3, devices="cpu,cpu", checkpoint_every=0)
    assert time.perf_counter() - started < 120
    stage = validate_usd(tmp_path / "run.usda")
    samples = [len(stage.GetPrimAtPath(f"/World/copy_{k:04d}/sheet").GetAttribute("points").GetTimeSamples())
               for k in range(6)]  # fmt: skip
    assert samples[3:] == [1, 1, 1] and 1 < samples[0] == samples[2] < 100001, samples  # shard 0 stopped midway
    assert not stage.GetPrimAtPath("/World/copy_0006")  # shard 2 never started


def test_progress_counts_whole_frames():
    """The bar across shards is the copies' mean frame, in whole frames (it showed "0.5/30")."""
    from cloth_warp.scaleout.api import _Progress
    from cloth_warp.scaleout.plan import split

    bar = _Progress(split(3, 2), 30, enabled=False)  # shards of 2 copies and 1 copy
    bar(1, 1)
    assert bar.bar.n == 0 and isinstance(bar.bar.n, int)  # a third of a frame: none yet
    bar(0, 2)
    assert bar.bar.n == 1  # (2 * 2 + 1) / 3
    bar.close()


def test_a_solver_note_is_said_once_however_the_batch_is_split(tmp_path):
    """A note of the solver (a flat fan whose hub has 30 neighbours, more than the implicit solve's coarse stencil
    takes) is what the single run's ``Simulator.notes()`` says, and the sharded run's warnings say it once, as it is,
    however the copies are split (3 shards, 2 + 1 + 1), not once a shard."""
    a = 2.0 * np.pi * np.arange(30) / 30
    vertices = np.concatenate([[[0.0, 1.0, 0.0]], np.stack([0.1 * np.cos(a), 1.0 + 0.0 * a, 0.1 * np.sin(a)], 1)])
    faces = [[0, 1 + k, 1 + (k + 1) % 30] for k in range(30)]
    fan = cw.Cloth(name="fan", vertices=vertices, faces=faces, stretch=cw.Springs(ke=3000.0, kd=1.0), pin=[[16]],
                   mass=0.1)  # fmt: skip
    scene = cw.Scene(
        simulation=cw.Simulation(fps=60, frames=2, integrator="implicit"),
        cloths=[fan],
        batch=cw.Batch(count=4, vary={"cloth.fan.stretch.ke": [1000.0, 2000.0, 3000.0, 4000.0]}),
    )
    (note,) = cw.Simulator.from_scene(scene, device="cpu").notes()
    assert note.startswith("mesh cloth 'fan': vertex 0 is coupled to 30 vertices")
    result = run_sharded(scene, tmp_path / "run.usdc", shards=3, devices="cpu,cpu")
    assert result.warnings == [note]

"""Faults while running: a blow-up is caught within a frame and named; the frames so far survive as a valid
file that never clobbers an existing one; Ctrl-C keeps them too."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import run_cli, validate_usd

UNSTABLE = """
[simulation]
frames = 200
substeps = 1
allow_unstable = true
[[cloth]]
name = "flag"
resolution = [8, 8]
pin = "top-edge"
orientation = "xy"
stretch = { ke = 5000.0, kd = 0.0 }
"""


def _time_codes(path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    return stage.GetStartTimeCode(), stage.GetEndTimeCode()


def test_blow_up_is_named_and_frames_so_far_are_kept(tmp_path):
    (tmp_path / "bad.toml").write_text(UNSTABLE)
    result = run_cli("run", "bad.toml", "--out", "out.usda", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 1
    message = result.stderr.strip().splitlines()[-1]
    assert "cloth 'flag' became non-finite or ran away" in message and "stability limit" in message
    frame = int(message.split("frame ")[1].split(":")[0])
    assert 1 <= frame < 200
    assert f"frames 0-{frame - 1} kept in" in message
    # The file holds exactly the good frames, all finite, and is valid.
    validate_usd(tmp_path / "out.usda", expected_samples=frame)
    assert _time_codes(tmp_path / "out.usda") == (0.0, frame - 1)
    assert sorted(os.listdir(tmp_path)) == ["bad.toml", "out.usda"]  # no temporary file left


def test_failed_run_never_clobbers_an_existing_file(tmp_path):
    (tmp_path / "bad.toml").write_text(UNSTABLE)
    (tmp_path / "out.usda").write_text("#usda 1.0\n")
    result = run_cli("run", "bad.toml", "--out", "out.usda", "--device", "cpu", cwd=tmp_path)
    assert result.returncode == 1 and "out.partial.usda" in result.stderr
    assert (tmp_path / "out.usda").read_text() == "#usda 1.0\n"
    validate_usd(tmp_path / "out.partial.usda")


def test_a_second_failed_run_never_replaces_the_first_ones_frames(tmp_path):
    """Each failed run's frames get a file of their own: a 6-frame partial is not replaced by a 2-frame one."""
    from cloth_warp import Simulator, demo_scene, run

    out = tmp_path / "d.usda"
    out.write_text("#usda 1.0\n")

    def stop_at(frame):
        def hook(sim):
            if sim.frame == frame:
                raise KeyboardInterrupt

        return hook

    kept = []
    for frame in (6, 2):
        sim = Simulator.from_scene(demo_scene(), device="cpu")
        with pytest.raises(KeyboardInterrupt) as info:
            run.simulate_to_usd(sim, str(out), frames=20, on_frame=stop_at(frame))
        kept.append(info.value.partial_output)
    assert kept == [str(tmp_path / "d.partial.usda"), str(tmp_path / "d.partial.2.usda")]
    assert _time_codes(kept[0]) == (0.0, 6.0) and _time_codes(kept[1]) == (0.0, 2.0)
    assert out.read_text() == "#usda 1.0\n"


@pytest.mark.parametrize(
    "sig, status, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
def test_ctrl_c_keeps_the_frames_so_far(tmp_path, sig, status, word):
    """Ctrl-C, or SIGTERM (a batch scheduler's time limit), keeps the frames so far in a valid file."""
    scene = tmp_path / "long.toml"
    scene.write_text('[simulation]\nframes = 100000\n[[cloth]]\nname = "c"\nresolution = [16, 16]\npin = "corners"\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "cloth_warp", "run", str(scene), "--out", "long.usdc", "--device", "cpu", "--quiet"],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
        # A shell without job control starts background commands with SIGINT ignored, and children inherit
        # that: under such a CI runner the signal below would never arrive. Ctrl-C as at a terminal.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    # Wait until it is simulating (the temporary file appears), then interrupt.
    deadline = time.time() + 120
    while time.time() < deadline and not any(".tmp" in f for f in os.listdir(tmp_path)):
        time.sleep(0.1)
    time.sleep(1.0)
    t0 = time.time()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()  # a run that ignored the signal must not outlive the test (a no-op once it has exited)
    assert proc.returncode == status, err
    # Within a few seconds: 1.5-3.2 s on an idle 2-core machine (the partial file's last clip is saved and its
    # writer processes end), up to 5.6 s with both cores busy, as under the parallel suite.
    assert time.time() - t0 < 10.0
    assert f"{word}" in err and "at frame" in err and "kept in" in err
    start, end = _time_codes(tmp_path / "long.usdc")
    assert start == 0.0 and end >= 1
    validate_usd(tmp_path / "long.usdc", expected_samples=int(end) + 1)
    assert not [f for f in os.listdir(tmp_path) if ".tmp" in f]


def test_ctrl_c_before_the_first_frame_writes_nothing(tmp_path, monkeypatch, capsys):
    """Ctrl-C while the simulation is prepared (kernels compiling, the stability estimate: Python sees the
    signal only when they return) ends with 130 and one line, and no file appears."""
    from cloth_warp import cli
    from cloth_warp.simulator import Simulator

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Simulator, "from_scene", interrupted)
    out = tmp_path / "demo.usda"
    assert cli.main(["demo", "--out", str(out), "--device", "cpu", "--quiet"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "cloth-warp: error: interrupted before the first frame (while preparing the simulation); nothing written"
    ]
    assert os.listdir(tmp_path) == []


def test_an_interrupt_names_the_frames_the_file_holds(tmp_path, monkeypatch, capsys):
    """An interruption that lands after a frame was simulated and before it was handed to the writer (once in 8
    by hand): the message gives the file's last time code, not the simulator's frame."""
    from cloth_warp import cli
    from cloth_warp.simulator import Simulator

    step = Simulator.step

    def step_then_interrupt(self, frames=1):
        step(self, frames)
        if self.frame == 5:
            raise KeyboardInterrupt

    monkeypatch.setattr(Simulator, "step", step_then_interrupt)
    out = tmp_path / "demo.usda"
    assert cli.main(["demo", "--out", str(out), "--device", "cpu", "--quiet", "--frames", "20"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"cloth-warp: error: interrupted at frame 5; frames 0-4 kept in {out}"]
    assert _time_codes(out) == (0.0, 4.0)


def test_kernels_compile_before_the_output_file_exists(tmp_path, monkeypatch):
    """simulate_to_usd loads every kernel module of the method first: a Ctrl-C during a first-time compile
    then finds no file half made, and from the first frame on it is answered at once."""
    from cloth_warp import demo_scene, run
    from cloth_warp.simulator import Simulator

    sim = Simulator.from_scene(demo_scene(), device="cpu")
    seen = []
    monkeypatch.setattr(sim, "load_kernels", lambda: seen.append(os.listdir(tmp_path)))
    run.simulate_to_usd(sim, str(tmp_path / "d.usdc"), frames=1)
    assert seen == [[]]


def test_error_names_the_batch_copy():
    import pytest

    from cloth_warp import Cloth, Scene, SimulationError, Simulator
    from cloth_warp.scene import Batch, Simulation

    scene = Scene(
        simulation=Simulation(substeps=4, allow_unstable=True),
        cloths=[Cloth(name="c", resolution=(6, 6), pin="top-corners")],
        batch=Batch(count=3, vary={"cloth.c.stretch.ke": [10.0, 10.0, 1e6]}),
    )
    sim = Simulator.from_scene(scene, device="cpu")
    with pytest.raises(SimulationError, match=r"cloth 'c' \(batch copy 2\)"):
        sim.step(50)
    assert np.isfinite(sim.positions("c")[0]).all()

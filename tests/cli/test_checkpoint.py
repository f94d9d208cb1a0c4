"""Checkpoint and resume: bitwise identical on the CPU, refused for another scene or a corrupted file."""

import shutil
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import run_cli

SCENE = """
[simulation]
frames = 12
[[cloth]]
name = "sheet"
resolution = [10, 10]
center = [0.0, 0.8, 0.0]
pin = "top-corners"
[[sphere]]
center = [0.0, 0.4, 0.1]
radius = 0.25
keyframes = [[0.0, [0.0, 0.4, 0.1]], [0.2, [0.1, 0.45, 0.1]]]
[[plane]]
"""


_cli = run_cli


def _points(path, t):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet")).GetPointsAttr().Get(t))


@pytest.fixture(scope="module")
def first_part(tmp_path_factory):
    """A folder with the scene run whole (``full.usdc``) and its first 6 frames with checkpoints every 3
    (``first.usdc``, ``ck.npz`` at frame 6): made once, each test works on a copy of it."""
    folder = tmp_path_factory.mktemp("first_part")
    (folder / "s.toml").write_text(SCENE)
    assert _cli("run", "s.toml", "--out", "full.usdc", "--device", "cpu", "--quiet", cwd=folder).returncode == 0
    first = _cli(
        "run", "s.toml", "--out", "first.usdc", "--frames", "6", "--checkpoint", "ck.npz", "--checkpoint-every", "3",
        "--device", "cpu", "--quiet", cwd=folder,
    )  # fmt: skip
    assert first.returncode == 0, first.stderr
    return folder


def test_resume_is_bitwise_identical_on_cpu(first_part, tmp_path):
    shutil.copytree(first_part, tmp_path, dirs_exist_ok=True)
    resumed = _cli("resume", "ck.npz", "--out", "rest.usdc", "--device", "cpu", "--quiet", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / "rest.usdc"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (6.0, 12.0)
    for t in (6, 9, 12):
        assert np.array_equal(_points(tmp_path / "rest.usdc", t), _points(tmp_path / "full.usdc", t))


def _member_data_end(path, name: str) -> int:
    """Where the data of member ``name`` of the zip (an ``.npz``) ends in the file: a byte before it is the array's,
    not a header's (a byte flipped in a header's date field goes unnoticed)."""
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(name)
    raw = Path(path).read_bytes()
    name_length, extra_length = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    return info.header_offset + 30 + name_length + extra_length + info.compress_size


def test_checkpoint_of_another_scene_or_corrupted_is_refused(first_part, tmp_path):
    shutil.copytree(first_part, tmp_path, dirs_exist_ok=True)
    (tmp_path / "other.toml").write_text(SCENE.replace("radius = 0.25", "radius = 0.3"))
    result = _cli("resume", "ck.npz", "--scene", "other.toml", "--out", "b.usda", cwd=tmp_path)
    assert result.returncode == 2 and "was made from another scene than 'other.toml'" in result.stderr
    assert (
        _cli(
            "resume", "ck.npz", "--scene", "s.toml", "--out", "b.usda", "--device", "cpu", "--quiet", cwd=tmp_path
        ).returncode
        == 0
    )
    data = bytearray((tmp_path / "ck.npz").read_bytes())
    data[_member_data_end(tmp_path / "ck.npz", "particle_q.npy") - 5] ^= 0xFF  # a byte of a position
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    result = _cli("resume", "bad.npz", "--out", "c.usda", cwd=tmp_path)
    assert result.returncode == 2 and ("corrupted" in result.stderr)
    (tmp_path / "junk.npz").write_text("not a checkpoint")
    result = _cli("resume", "junk.npz", "--out", "c.usda", cwd=tmp_path)
    assert result.returncode == 2 and "is not a cloth-warp checkpoint or is corrupted" in result.stderr
    result = _cli("resume", "ck.npz", "--out", "c.usda", "--frames", "1", cwd=tmp_path)
    assert result.returncode == 2 and "the checkpoint is at frame 6" in result.stderr
    assert not (tmp_path / "c.usda").exists()


def test_runs_are_bitwise_reproducible_across_processes(tmp_path):
    """deterministic = true: two separate processes write byte-identical output."""
    (tmp_path / "s.toml").write_text(SCENE.replace("frames = 12", "frames = 8\ndeterministic = true"))
    for name in ("one.usdc", "two.usdc"):
        assert _cli("run", "s.toml", "--out", name, "--device", "cpu", "--quiet", cwd=tmp_path).returncode == 0
    assert (tmp_path / "one.usdc").read_bytes() == (tmp_path / "two.usdc").read_bytes()


STRAINED = """
[simulation]
frames = 10
[[cloth]]
name = "c"
resolution = [10, 10]
size = [0.4, 0.4]
center = [0.0, 1.0, 0.0]
orientation = "xy"
pin = "top-corners"
mass = 0.1
max_strain = 0.01
stretch = { ke = 50.0, kd = 0.1 }
shear = { ke = 50.0, kd = 0.1 }
bend = { ke = 0.1, kd = 0.0 }
"""


def test_a_checkpoint_keeps_what_the_run_counted(tmp_path):
    """Strain limiting's frames at its cap (and frames redone with more substeps) are in the checkpoint: the
    resumed run warns about the frames before it too."""
    import cloth_warp as cw
    from cloth_warp.checkpoint import read_checkpoint, restore, save_checkpoint
    from cloth_warp.scene import scene_from_dict, tomllib

    def make():
        sim = cw.Simulator.from_scene(scene_from_dict(tomllib.loads(STRAINED)), device="cpu")
        sim.solver.passes[0].max_rounds = 1  # the loop stops at its first check: frames end at the cap
        return sim

    sim = make()
    sim.step(3)
    capped = sim.solver.passes[0].capped_frames
    assert capped > 0 and sim.warnings()
    sim.redone = [(2, sim.substeps, sim.substeps)]  # as a redo records it (the count itself is the snapshot's)
    save_checkpoint(str(tmp_path / "ck.npz"), sim, STRAINED)
    resumed = make()
    restore(resumed, *read_checkpoint(str(tmp_path / "ck.npz")))
    assert resumed.solver.passes[0].capped_frames == capped
    assert resumed.redone == sim.redone and resumed.warnings() == sim.warnings()

"""USD output: reopens, passes usd-core's validators, one sample per frame plus the initial state,
the last sample equals the simulator's final state, in a flat file or stitched value clips."""

import os

import numpy as np
import pytest
from helpers import grid_cloth, model_of, validate_usd

from cloth_warp import Box, Plane, Simulator, Sphere, simulate_to_usd


def _scene_sim(worlds=1):
    cloths = [grid_cloth(6, name="a", center=(0.0, 1.0, 0.0)), grid_cloth(5, name="b", center=(0.3, 1.4, 0.0))]
    spheres = [
        Sphere(center=(0.0, 0.5, 0.0), radius=0.3),
        Sphere(center=(0.5, 0.3, 0.0), radius=0.1, keyframes=[[0.0, [0.5, 0.3, 0.0]], [0.2, [0.6, 0.3, 0.0]]]),
    ]
    model = model_of(
        cloths, "cpu", spheres=spheres, planes=[Plane()], box=Box(min=(-2, 0, -2), max=(2, 3, 2)), worlds=worlds
    )
    return Simulator(model, fps=30.0)


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_flat_file_reopens_valid_with_every_frame(tmp_path, ext):
    from pxr import UsdGeom

    sim = _scene_sim()
    out = tmp_path / f"run{ext}"
    frames = 8
    path = simulate_to_usd(sim, out, frames)
    assert path == str(out) and out.is_file()
    stage = validate_usd(out, expected_samples=frames + 1)
    assert stage.GetTimeCodesPerSecond() == 30.0 and stage.GetFramesPerSecond() == 30.0
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == frames
    final = sim.positions()
    for name, start, count in (("a", 0, 36), ("b", 36, 25)):
        pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/{name}")).GetPointsAttr().Get(frames))
        np.testing.assert_array_equal(pts, final[start : start + count])
        first = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/{name}")).GetPointsAttr().Get(0))
        np.testing.assert_array_equal(first, sim.model.initial_q[start : start + count])
    moving = UsdGeom.Xformable(stage.GetPrimAtPath("/World/sphere_1")).GetOrderedXformOps()[0].GetAttr()
    assert moving.Get(frames)[0] == pytest.approx(0.6)
    assert moving.Get(3)[0] == pytest.approx(0.55)
    assert stage.GetPrimAtPath("/World/box").IsA(UsdGeom.Mesh)
    with open(out, "rb") as f:
        assert f.read(8).startswith(b"PXR-USDC" if ext == ".usdc" else b"#usda")
    assert sorted(os.listdir(tmp_path)) == [f"run{ext}"]  # no temporary file left behind


def test_long_run_streams_value_clips(tmp_path):
    from pxr import Usd, UsdGeom

    sim = _scene_sim()
    out = tmp_path / "long.usda"
    frames = 10
    path = simulate_to_usd(sim, out, frames, chunk_frames=4)
    clips = sorted(os.listdir(tmp_path / "long.clips"))
    assert clips == ["chunk_00000.usdc", "chunk_00001.usdc", "chunk_00002.usdc"]  # 11 samples: 4 + 4 + 3
    stage = validate_usd(path, expected_samples=frames + 1)
    # StitchClips leaves 24; the writer sets the real rate.
    assert stage.GetTimeCodesPerSecond() == 30.0
    assert Usd.ClipsAPI(stage.GetPrimAtPath("/World")).GetClipAssetPaths()
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/a")).GetPointsAttr().Get(frames))
    np.testing.assert_array_equal(pts, sim.positions()[:36])
    assert not [f for f in os.listdir(tmp_path) if ".tmp" in f]


def test_clip_chunks_are_on_disk_while_running(tmp_path):
    """Memory does not grow with the run: each full chunk is saved and dropped as soon as it fills."""
    from cloth_warp.usd import UsdWriter

    sim = _scene_sim()
    writer = UsdWriter(tmp_path / "s.usda", sim.model, fps=sim.fps, chunk_frames=2)
    for t in range(5):
        writer.write_frame(t, sim.positions(), velocities=sim.velocities())
        sim.step()
    assert len(writer.clip_files) == 2 and all(os.path.getsize(f) > 0 for f in writer.clip_files)
    writer.close()
    validate_usd(tmp_path / "s.usda", expected_samples=5)


def _write(writer, frames, start=0):
    for t, (q, v, c) in enumerate(frames[start:], start):
        writer.write_frame(t, q, c, velocities=v)


def test_a_writer_of_some_copies_resumed_at_a_clip_boundary_writes_the_same_files(tmp_path):
    """The interface a shard writer uses: ``first_copy``/``batch_copies`` give copy 3's prim paths and translate of
    an 8-copy batch to a one-world model; ``state``/``abandon``/``adopt`` on one ``clip_dir`` resume at frame 4
    (the keyframed sphere moving since frame 1) and write byte-identical files."""
    from pxr import Usd

    from cloth_warp.usd import UsdWriter

    sim = _scene_sim()
    frames = []
    for _ in range(7):
        frames.append(
            (
                sim.positions(copy=True),
                sim.velocities(copy=True),
                [[s.center_at(sim.frame / sim.fps) for s in sim.model.spheres]],
            )
        )
        sim.step()
    options = dict(fps=sim.fps, spacing=(2.0, 0.0, 0.0), chunk_frames=2, first_copy=3, batch_copies=8)
    whole = UsdWriter(tmp_path / "whole.usdc", sim.model, clip_dir=tmp_path / "whole.chunks", **options)
    _write(whole, frames)
    whole.close()

    first = UsdWriter(tmp_path / "split.usdc", sim.model, clip_dir=tmp_path / "split.chunks", **options)
    _write(first, frames[:5])  # frame 4 starts the third clip
    first.sync()
    state = first.state()
    first.abandon()
    second = UsdWriter(tmp_path / "split.usdc", sim.model, clip_dir=tmp_path / "split.chunks", **options)
    second.adopt(state, 4)
    _write(second, frames, start=4)
    second.close()
    for name in ["", ".topology", ".manifest"] + [f".clips/chunk_{k:05d}" for k in range(4)]:
        whole_bytes = (tmp_path / f"whole{name}.usdc").read_bytes()
        assert (tmp_path / f"split{name}.usdc").read_bytes() == whole_bytes.replace(b"whole", b"split"), name
    stage = Usd.Stage.Open(str(tmp_path / "whole.usdc"))
    assert stage.GetPrimAtPath("/World/copy_0003/a").IsValid()
    assert tuple(stage.GetPrimAtPath("/World/copy_0003").GetAttribute("xformOp:translate").Get()) == (6.0, 0.0, 0.0)
    other = UsdWriter(tmp_path / "other.usdc", sim.model, **options)
    with pytest.raises(ValueError, match="clip boundary"):
        other.adopt(state, 3)
    other.discard()


def test_batch_copies_are_laid_out_by_spacing(tmp_path):
    from pxr import UsdGeom

    sim = _scene_sim(worlds=3)
    out = tmp_path / "batch.usdc"
    simulate_to_usd(sim, out, 2, spacing=(5.0, 0.0, 0.0))
    stage = validate_usd(out, expected_samples=3)
    for w in range(3):
        prim = stage.GetPrimAtPath(f"/World/copy_{w:04d}/a")
        assert prim.IsA(UsdGeom.Mesh)
        world = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(2).ExtractTranslation()
        assert world[0] == pytest.approx(5.0 * w)


def test_vec3f_array_copies_points_exactly():
    """The memmove path of the exporter (not USD's element-wise FromNumpy) gives the same array, owns its
    data (a later array does not change an earlier one), and takes strided and empty input."""
    from pxr import Vt

    from cloth_warp.usd import vec3f_array

    rng = np.random.default_rng(0)
    a = rng.normal(size=(1000, 3)).astype(np.float32)
    first = vec3f_array(a)
    assert isinstance(first, Vt.Vec3fArray) and len(first) == 1000
    np.testing.assert_array_equal(np.asarray(first), np.asarray(Vt.Vec3fArray.FromNumpy(a)))
    second = vec3f_array(a[::-1] * 2.0)
    np.testing.assert_array_equal(np.asarray(first), a)
    np.testing.assert_array_equal(np.asarray(second), a[::-1] * 2.0)
    np.testing.assert_array_equal(np.asarray(vec3f_array(a[::2])), a[::2])
    assert len(vec3f_array(np.zeros((0, 3), np.float32))) == 0

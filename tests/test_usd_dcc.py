"""USD that renders right in a DCC, read back with pxr: every copy's colliders as its control had them (batch
sweeps and live changes, flat files and value clips), velocities at the points' time codes, UVs, a
UsdPreviewSurface material, per-copy planes, byte-identical output from the serial and the parallel writer."""

import os

import numpy as np
import pytest
from helpers import grid_cloth, model_of, validate_usd

from cloth_warp import Batch, Cloth, Plane, Scene, Simulation, Simulator, Sphere, Springs, simulate_to_usd
from cloth_warp.usd import UsdWriter, grid_uvs

# Contact tolerance [m] of a draped cloth over its sphere: the collision keeps particles at radius + thickness,
# and the grid's triangles sag between particles by well under a centimetre at this resolution.
CONTACT_TOL = 0.02


def _stage(path):
    from pxr import Usd

    return Usd.Stage.Open(str(path))


def _sphere(stage, path):
    from pxr import UsdGeom

    return UsdGeom.Sphere(stage.GetPrimAtPath(path))


def _center(stage, path, t):
    from pxr import UsdGeom

    return np.array(UsdGeom.Xformable(stage.GetPrimAtPath(path)).GetOrderedXformOps()[0].GetAttr().Get(t))


def _drape_scene(count=3, vary=None, frames=40):
    return Scene(
        simulation=Simulation(fps=60.0, frames=frames),
        cloths=[
            Cloth(
                name="sheet",
                resolution=(12, 12),
                size=(1.4, 1.4),
                center=(0.0, 1.0, 0.0),
                mass=0.2,
                stretch=Springs(ke=200.0, kd=0.01),
                shear=Springs(ke=100.0, kd=0.01),
                bend=Springs(ke=2.0, kd=0.001),
                thickness=0.01,
            )
        ],
        spheres=[Sphere(center=(0.0, 0.5, 0.0), radius=0.3, friction=0.5)],
        batch=Batch(count=count, spacing=(3.0, 0.0, 0.0), vary=vary or {}),
    )


@pytest.mark.parametrize("clips", [False, True])
def test_batch_sweep_writes_each_copys_sphere(tmp_path, clips):
    """The issue's bug: every copy's sphere had the model's radius. Each copy's sphere is now its own, and it
    is the one its cloth lies on: the draped cloth's nearest particle sits at that radius plus the thickness."""
    radii = [0.2, 0.3, 0.4]
    centers = [[0.0, 0.5, 0.0], [0.1, 0.45, 0.0], [-0.1, 0.55, 0.05]]
    scene = _drape_scene(vary={"sphere.0.radius": radii, "sphere.0.center": centers})
    sim = Simulator.from_scene(scene, device="cpu")
    out = tmp_path / "sweep.usdc"
    simulate_to_usd(sim, out, 40, spacing=scene.batch.spacing, chunk_frames=16 if clips else 0)
    stage = validate_usd(out, expected_samples=41)
    assert bool(stage.GetPrimAtPath("/World").GetMetadata("clips")) == clips
    from pxr import UsdGeom

    for w in range(3):
        path = f"/World/copy_{w:04d}/sphere_0"
        for t in (0, 20, 40):
            assert _sphere(stage, path).GetRadiusAttr().Get(t) == pytest.approx(radii[w])
            np.testing.assert_allclose(_center(stage, path, t), centers[w])
        extent = np.asarray(_sphere(stage, path).GetExtentAttr().Get(40))
        np.testing.assert_allclose(extent, [[-radii[w]] * 3, [radii[w]] * 3], rtol=1e-6)
        cloth = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/copy_{w:04d}/sheet")).GetPointsAttr().Get(40))
        distance = np.linalg.norm(cloth - np.array(centers[w]), axis=1).min()
        assert distance == pytest.approx(radii[w] + 0.01, abs=CONTACT_TOL)


@pytest.mark.parametrize("chunk_frames", [0, 2, 5])
def test_live_set_is_time_sampled_from_then_on(tmp_path, chunk_frames):
    """``sim.set`` while writing: the sphere's radius and centre are sampled from the last frame before the change
    on, hold their old value before (in a value-clip file, through the manifest's default for the clips written
    before the change), and the copy that was not changed stays a constant."""
    scene = _drape_scene(count=2, frames=10)
    sim = Simulator.from_scene(scene, device="cpu")

    def change(s):
        if s.frame == 3:
            s.set("sphere.0.radius", 0.25, world=1)
        if s.frame == 6:
            s.set("sphere.0.center", [0.2, 0.4, 0.0], world=0)

    out = tmp_path / "live.usda"
    simulate_to_usd(sim, out, 10, spacing=(3.0, 0.0, 0.0), on_frame=change, chunk_frames=chunk_frames)
    stage = validate_usd(out, expected_samples=11)
    radius = _sphere(stage, "/World/copy_0001/sphere_0").GetRadiusAttr()
    assert [radius.Get(t) for t in range(11)] == pytest.approx([0.3] * 4 + [0.25] * 7)
    if not chunk_frames:
        assert radius.GetTimeSamples() == [float(t) for t in range(3, 11)]
        assert not _sphere(stage, "/World/copy_0000/sphere_0").GetRadiusAttr().GetTimeSamples()
    for t in range(11):
        expected = [0.0, 0.5, 0.0] if t <= 6 else [0.2, 0.4, 0.0]
        np.testing.assert_allclose(_center(stage, "/World/copy_0000/sphere_0", t), expected)
        np.testing.assert_allclose(_center(stage, "/World/copy_0001/sphere_0", t), [0.0, 0.5, 0.0])
        r = _sphere(stage, "/World/copy_0001/sphere_0").GetExtentAttr().Get(t)
        assert r[1][0] == pytest.approx(0.3 if t <= 3 else 0.25)
        assert _sphere(stage, "/World/copy_0000/sphere_0").GetRadiusAttr().Get(t) == pytest.approx(0.3)


def test_set_before_writing_is_the_written_value(tmp_path):
    sim = Simulator.from_scene(_drape_scene(count=2, frames=2), device="cpu")
    sim.set("sphere.0.radius", 0.35, world=0)
    out = tmp_path / "before.usda"
    simulate_to_usd(sim, out, 2, spacing=(3.0, 0.0, 0.0))
    stage = _stage(out)
    assert _sphere(stage, "/World/copy_0000/sphere_0").GetRadiusAttr().Get(1) == pytest.approx(0.35)
    assert _sphere(stage, "/World/copy_0001/sphere_0").GetRadiusAttr().Get(1) == pytest.approx(0.3)
    assert not _sphere(stage, "/World/copy_0000/sphere_0").GetRadiusAttr().GetTimeSamples()


@pytest.mark.parametrize("chunk_frames", [0, 3])
def test_velocities_at_the_points_time_codes(tmp_path, chunk_frames):
    """``velocities`` [m/s] as UsdGeomPointBased defines them: one per point, at every time code of the points;
    the initial state's is the cloth's initial velocity, the last the simulator's own."""
    from pxr import UsdGeom

    cloth = grid_cloth(6, velocity=(0.5, 0.0, -0.25), pin="top-corners")
    sim = Simulator(model_of([cloth], "cpu", planes=[Plane()]), fps=30.0)
    out = tmp_path / "v.usdc"
    simulate_to_usd(sim, out, 7, chunk_frames=chunk_frames)
    stage = validate_usd(out, expected_samples=8)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet"))
    assert mesh.GetVelocitiesAttr().GetTimeSamples() == mesh.GetPointsAttr().GetTimeSamples()
    first = np.asarray(mesh.GetVelocitiesAttr().Get(0))
    free = ~sim.model.pinned
    np.testing.assert_allclose(first[free], np.tile([0.5, 0.0, -0.25], (free.sum(), 1)), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(first[~free], 0.0)
    np.testing.assert_array_equal(np.asarray(mesh.GetVelocitiesAttr().Get(7)), np.array(sim.velocities()))


def test_no_velocities_when_asked(tmp_path):
    from pxr import UsdGeom

    sim = Simulator(model_of([grid_cloth(5)], "cpu"), fps=30.0)
    simulate_to_usd(sim, tmp_path / "nv.usda", 2, velocities=False)
    stage = _stage(tmp_path / "nv.usda")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/sheet"))
    assert not mesh.GetVelocitiesAttr().HasAuthoredValue()


def test_grid_uvs_material_and_display_color(tmp_path):
    """Grid UVs from the grid coordinates in [0, 1]; one UsdPreviewSurface material per cloth, bound, with the
    preview's front colour (and its back colour on the material's interface); displayColor kept."""
    from pxr import UsdGeom, UsdShade

    from cloth_warp.colors import CLOTH_BACK, CLOTH_FRONT

    cloths = [grid_cloth(6, name="a"), grid_cloth(4, name="b", center=(0.3, 1.4, 0.0))]
    sim = Simulator(model_of(cloths, "cpu", worlds=2), fps=30.0)
    out = tmp_path / "look.usda"
    simulate_to_usd(sim, out, 2)
    stage = validate_usd(out, expected_samples=3)
    for w in range(2):
        for name, n in (("a", 6), ("b", 4)):
            prim = stage.GetPrimAtPath(f"/World/copy_{w:04d}/{name}")
            st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
            assert st.GetTypeName() == "texCoord2f[]" and st.GetInterpolation() == UsdGeom.Tokens.vertex
            values = np.asarray(st.Get())
            np.testing.assert_array_equal(values, grid_uvs((n, n)))
            assert tuple(values[0]) == (0.0, 0.0) and tuple(values[-1]) == (1.0, 1.0)
            material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
            assert material.GetPath() == f"/World/Looks/{name}"
            shader = material.ComputeSurfaceSource()[0]
            assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
            assert tuple(shader.GetInput("diffuseColor").Get()) == pytest.approx(CLOTH_FRONT)
            assert tuple(material.GetInput("backColor").Get()) == pytest.approx(CLOTH_BACK)
            assert UsdGeom.Mesh(prim).GetDisplayColorAttr().HasAuthoredValue()
            assert not UsdGeom.Mesh(prim).GetNormalsAttr().HasAuthoredValue()  # DCCs compute them (README)


def _quad_mesh_file(path, interpolation):
    """Two quads side by side in a USD file, with ``st`` of ``interpolation`` (indexed when face-varying)."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Garment")
    mesh.CreatePointsAttr([(0, 1, 0), (0.5, 1, 0), (1, 1, 0), (0, 1, 0.5), (0.5, 1, 0.5), (1, 1, 0.5)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 3, 4, 1, 1, 4, 5, 2])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
    if interpolation == UsdGeom.Tokens.faceVarying:
        st.Set(Vt.Vec2fArray([(0.0, 0.0), (0.0, 1.0), (0.5, 1.0), (0.5, 0.0), (1.0, 1.0), (1.0, 0.0)]))
        st.SetIndices(Vt.IntArray([0, 1, 2, 3, 3, 2, 4, 5]))
    else:
        st.Set(Vt.Vec2fArray([(k / 5.0, 1.0 - k / 5.0) for k in range(6)]))
    stage.Save()
    return [(0.0, 0.0), (0.0, 1.0), (0.5, 1.0), (0.5, 0.0), (0.5, 0.0), (0.5, 1.0), (1.0, 1.0), (1.0, 0.0)]


@pytest.mark.parametrize("interpolation", ["faceVarying", "vertex"])
def test_mesh_uvs_come_from_the_input_mesh(tmp_path, interpolation):
    """A mesh cloth read from USD keeps its ``st``, laid out for the triangles the builder makes (a fan per
    polygon: corners 0, k, k + 1)."""
    from pxr import UsdGeom

    corner_uv = _quad_mesh_file(tmp_path / "garment.usda", interpolation)
    scene = Scene(cloths=[Cloth(name="g", mesh="garment.usda", mass=0.05)], base_dir=str(tmp_path))
    sim = Simulator.from_scene(scene, device="cpu")
    simulate_to_usd(sim, tmp_path / "g.usda", 2, scene=scene)
    stage = validate_usd(tmp_path / "g.usda", expected_samples=3)
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/g")).GetPrimvar("st")
    values = np.asarray(st.ComputeFlattened())
    if interpolation == "faceVarying":
        assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
        fan = [0, 1, 2, 0, 2, 3, 4, 5, 6, 4, 6, 7]  # the two quads' corners, two triangles each
        np.testing.assert_array_equal(values, np.asarray(corner_uv, np.float32)[fan])
    else:
        assert st.GetInterpolation() == UsdGeom.Tokens.vertex
        np.testing.assert_allclose(values, [(k / 5.0, 1.0 - k / 5.0) for k in range(6)])


def test_uniform_uvs_are_written_from_the_model_per_triangle(tmp_path):
    """The UVs come with the model (read when the mesh is built), so a run given no scene writes them: a uniform
    ``st`` once per triangle of each polygon's fan."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    _quad_mesh_file(tmp_path / "garment.usda", UsdGeom.Tokens.vertex)
    stage = Usd.Stage.Open(str(tmp_path / "garment.usda"))
    prim = stage.GetPrimAtPath("/Garment")
    prim.RemoveProperty("primvars:st")
    st = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.uniform)
    st.Set(Vt.Vec2fArray([(0.25, 0.5), (0.75, 0.5)]))
    stage.Save()
    scene = Scene(cloths=[Cloth(name="g", mesh="garment.usda", mass=0.05)], base_dir=str(tmp_path))
    sim = Simulator.from_scene(scene, device="cpu")
    simulate_to_usd(sim, tmp_path / "u.usda", 1)
    written = _stage(tmp_path / "u.usda")
    out = UsdGeom.PrimvarsAPI(written.GetPrimAtPath("/World/g")).GetPrimvar("st")
    assert out.GetInterpolation() == UsdGeom.Tokens.uniform
    np.testing.assert_array_equal(np.asarray(out.Get()), [(0.25, 0.5), (0.25, 0.5), (0.75, 0.5), (0.75, 0.5)])


def test_array_mesh_has_no_uvs(tmp_path):
    from pxr import UsdGeom

    vertices = np.array([[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    cloth = Cloth(name="tri", vertices=vertices, faces=np.array([[0, 2, 1]]), mass=0.01)
    sim = Simulator(model_of([cloth], "cpu"), fps=30.0)
    simulate_to_usd(sim, tmp_path / "t.usda", 1)
    stage = _stage(tmp_path / "t.usda")
    prim = stage.GetPrimAtPath("/World/tri")
    assert not UsdGeom.PrimvarsAPI(prim).HasPrimvar("st")


def _batch_sim(worlds=3):
    cloths = [grid_cloth(7, name="a"), grid_cloth(5, name="b", center=(0.3, 1.4, 0.0))]
    spheres = [
        Sphere(center=(0.0, 0.5, 0.0), radius=0.3),
        Sphere(center=(0.5, 0.3, 0.0), radius=0.1, keyframes=[[0.0, [0.5, 0.3, 0.0]], [0.2, [0.6, 0.3, 0.0]]]),
    ]
    from cloth_warp import Box

    model = model_of(
        cloths, "cpu", spheres=spheres, planes=[Plane()], box=Box(min=(-2, 0, -2), max=(2, 3, 2)), worlds=worlds
    )
    return Simulator(model, fps=30.0)


def test_parallel_writer_output_is_byte_identical_to_the_serial_one(tmp_path):
    """Clip layers built on worker processes: every file (root, manifest, topology, each chunk) is the serial
    writer's, byte for byte, with a live change in the middle."""

    def run(folder, workers):
        os.makedirs(folder)
        sim = _batch_sim()

        def change(s):
            if s.frame == 4:
                s.set("sphere.0.radius", 0.2, world=2)

        simulate_to_usd(sim, folder / "o.usdc", 11, chunk_frames=3, workers=workers, on_frame=change, spacing=(4, 0, 0))
        return {
            os.path.relpath(os.path.join(d, f), folder): open(os.path.join(d, f), "rb").read()
            for d, _, files in os.walk(folder)
            for f in files
        }

    serial, parallel = run(tmp_path / "serial", 0), run(tmp_path / "parallel", 2)
    assert (
        sorted(serial)
        == sorted(parallel)
        == sorted(["o.usdc", "o.manifest.usdc", "o.topology.usdc"] + [f"o.clips/chunk_0000{k}.usdc" for k in range(4)])
    )  # the .usdc companions carry the .usdc extension (README)
    for name in serial:
        assert serial[name] == parallel[name], name
    validate_usd(tmp_path / "parallel" / "o.usdc", expected_samples=12)


def test_a_worker_that_dies_has_its_chunks_built_by_the_writer(tmp_path):
    sim = _batch_sim(worlds=1)
    writer = UsdWriter(tmp_path / "w.usdc", sim.model, fps=sim.fps, chunk_frames=2, workers=1)
    writer.wait_for_workers()
    writer._workers.procs[0].kill()  # noqa: SLF001 - the failure under test
    for t in range(7):
        writer.write_frame(t, np.array(sim.positions()), velocities=np.array(sim.velocities()))
        sim.step()
    writer.close()
    stage = validate_usd(tmp_path / "w.usdc", expected_samples=7)
    assert stage.GetEndTimeCode() == 6
    assert not [f for f in os.listdir(tmp_path) if ".tmp" in f]


def test_planes_and_box_per_copy_only_when_they_differ(tmp_path):
    """Planes and the box are shared at /World when every copy has the same; a copy whose planes differ gets its
    own, under its copy (moved with it), and cloth-warp render reads them in world space."""
    from cloth_warp.render import load_usd_frames

    sim = _batch_sim(worlds=2)
    q, v = np.array(sim.positions(flat=True)), np.array(sim.velocities(flat=True))
    shared = UsdWriter(tmp_path / "shared.usda", sim.model, fps=30.0, spacing=(4.0, 0.0, 0.0))
    shared.write_frame(0, q, velocities=v)
    shared.close()
    stage = _stage(tmp_path / "shared.usda")
    assert stage.GetPrimAtPath("/World/plane_0") and stage.GetPrimAtPath("/World/box")
    assert not stage.GetPrimAtPath("/World/copy_0001/plane_0")

    planes = [list(sim.control.planes[0]), list(sim.control.planes[1])]
    planes[1][0] = Plane(point=(0.0, 0.25, 0.0), normal=(0.0, 1.0, 0.0))
    own = UsdWriter(tmp_path / "own.usda", sim.model, fps=30.0, spacing=(4.0, 0.0, 0.0), planes=planes)
    own.write_frame(0, q, velocities=v)
    own.write_frame(1, q + 0.01, velocities=v)
    own.close()
    stage = validate_usd(tmp_path / "own.usda")
    assert not stage.GetPrimAtPath("/World/plane_0")
    for w in range(2):
        assert stage.GetPrimAtPath(f"/World/copy_{w:04d}/plane_0") and stage.GetPrimAtPath(f"/World/copy_{w:04d}/box")
    frames = load_usd_frames(str(tmp_path / "own.usda"), "0", copy=1)
    # Copy 1's floor at y = 0.25 and its box's x walls moved by the copy's offset of 4 m.
    assert any(np.allclose(p, [0.0, 1.0, 0.0, 0.25]) for p in frames.planes)
    assert any(np.allclose(p, [1.0, 0.0, 0.0, -2.0 + 4.0]) for p in frames.planes)
    assert any(np.allclose(p, [-1.0, 0.0, 0.0, -(2.0 + 4.0)]) for p in frames.planes)


def test_render_reads_each_frames_sphere_radius(tmp_path):
    from cloth_warp.render import load_usd_frames

    sim = Simulator.from_scene(_drape_scene(count=1, frames=4), device="cpu")

    def grow(s):
        if s.frame == 2:
            s.set("sphere.0.radius", 0.4)

    simulate_to_usd(sim, tmp_path / "r.usda", 4, on_frame=grow)
    frames = load_usd_frames(str(tmp_path / "r.usda"))
    assert [float(r[0]) for r in frames.sphere_radii] == pytest.approx([0.3, 0.3, 0.3, 0.4, 0.4])

"""Topology: grid springs and pins, triangle-mesh springs, lumped masses, meshes read from USD."""

import numpy as np
import pytest
from helpers import model_of

from cloth_warp import Cloth, ModelBuilder, SceneError, read_usd_mesh
from cloth_warp.builder import (
    BEND,
    SHEAR,
    STRETCH,
    grid_pins,
    grid_springs,
    grid_triangles,
    grid_vertices,
    mesh_springs,
)


def test_grid_spring_counts_and_rest_lengths():
    n0, n1 = 5, 4
    pairs, kinds = grid_springs((n0, n1))
    assert (kinds == STRETCH).sum() == n0 * (n1 - 1) + n1 * (n0 - 1)
    assert (kinds == SHEAR).sum() == 2 * (n0 - 1) * (n1 - 1)
    assert (kinds == BEND).sum() == n0 * (n1 - 2) + n1 * (n0 - 2)
    x = grid_vertices((n0, n1), (0.4, 0.3), (0, 0, 0), "xz")
    length = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    assert set(np.round(length[kinds == STRETCH], 9)) == {0.1}
    assert np.allclose(length[kinds == SHEAR], np.hypot(0.1, 0.1))
    assert set(np.round(length[kinds == BEND], 9)) == {0.2}
    assert len(np.unique(np.sort(pairs, 1), axis=0)) == len(pairs)  # no duplicate spring


@pytest.mark.parametrize("orientation, axis", [("xz", 1), ("xy", 2)])
def test_grid_geometry_and_winding(orientation, axis):
    x = grid_vertices((3, 3), (2.0, 2.0), (1.0, 2.0, 3.0), orientation)
    assert np.allclose(x.mean(0), (1.0, 2.0, 3.0))
    assert np.ptp(x[:, axis]) == 0.0  # flat, normal to the axis
    tris = grid_triangles((3, 3), orientation)
    normals = np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]])
    assert (normals[:, axis] > 0).all()  # +y for a horizontal cloth, +z for a vertical one


def test_pins():
    assert list(grid_pins((4, 3), "corners")) == [0, 3, 8, 11]
    assert list(grid_pins((4, 3), "top-corners")) == [8, 11]
    assert list(grid_pins((4, 3), "top-edge")) == [8, 9, 10, 11]
    assert list(grid_pins((4, 3), [(1, 2), (0, 0)])) == [0, 9]
    model = model_of([Cloth(resolution=(4, 3), pin="top-edge")], "cpu")
    assert list(np.flatnonzero(model.pinned)) == [8, 9, 10, 11]


def test_mesh_springs_of_a_quad():
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    pairs, kinds = mesh_springs(faces)
    structural = {tuple(sorted(p)) for p in pairs[kinds == STRETCH]}
    assert structural == {(0, 1), (1, 2), (2, 3), (0, 3), (0, 2)}
    assert [tuple(sorted(p)) for p in pairs[kinds == BEND]] == [(1, 3)]  # across the shared edge 0-2


def test_mesh_masses_sum_to_total_and_follow_area():
    vertices = np.array([[0, 0, 0], [2, 0, 0], [2, 0, 1], [0, 0, 1], [3, 0, 0]], float)
    faces = np.array([[0, 2, 1], [0, 3, 2], [1, 2, 4]])
    model = model_of([Cloth(vertices=vertices, faces=faces, mass=0.6)], "cpu")
    masses = 1.0 / model.default_inv_mass
    assert masses.sum() == pytest.approx(0.6, rel=1e-6)
    assert masses[4] < masses[0]  # vertex 4 belongs to the small triangle only


def test_read_usd_mesh_triangulates_and_applies_transform(tmp_path):
    from pxr import Gf, Usd, UsdGeom

    path = tmp_path / "garment.usda"
    stage = Usd.Stage.CreateNew(str(path))
    xf = UsdGeom.Xform.Define(stage, "/Root")
    xf.AddTranslateOp().Set(Gf.Vec3d(0.0, 2.0, 0.0))
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Shirt")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1), (2, 0, 0.5)])
    mesh.CreateFaceVertexCountsAttr([4, 3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 2])
    stage.Save()
    vertices, faces = read_usd_mesh(str(path))
    assert faces.shape == (3, 3)
    assert np.allclose(vertices[:, 1], 2.0)
    builder = ModelBuilder()
    info = builder.add_cloth(Cloth(name="shirt", mesh=str(path), prim="/Root/Shirt"))
    assert info.particle_count == 5 and len(info.triangles) == 3


def test_bad_usd_meshes_are_reported(tmp_path):
    from pxr import Usd, UsdGeom

    empty = tmp_path / "empty.usda"
    Usd.Stage.CreateNew(str(empty)).Save()
    with pytest.raises(SceneError, match="contains no UsdGeom.Mesh"):
        read_usd_mesh(str(empty))
    lines = tmp_path / "lines.usda"
    stage = Usd.Stage.CreateNew(str(lines))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([2, 1])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    with pytest.raises(SceneError, match="cannot be triangulated"):
        read_usd_mesh(str(lines))
    with pytest.raises(SceneError, match="'/Nope' is not a UsdGeom.Mesh"):
        read_usd_mesh(str(lines), "/Nope")
    pointless = tmp_path / "pointless.usda"
    stage = Usd.Stage.CreateNew(str(pointless))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    with pytest.raises(SceneError, match=r"^mesh: mesh /M in .* has 1 face\(s\) but no points: a triangle needs 3$"):
        read_usd_mesh(str(pointless))  # it said "has no faces"
    flat = tmp_path / "flat.usda"
    stage = Usd.Stage.CreateNew(str(flat))
    mesh = UsdGeom.Mesh.Define(stage, "/M")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    with pytest.raises(SceneError, match="degenerate"):
        ModelBuilder().add_cloth(Cloth(mesh=str(flat)))


def test_zero_length_spring_gives_no_nan():
    """Two particles on top of each other joined by a spring: no direction, no force, no NaN."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0]], float)
    faces = np.array([[0, 2, 1], [3, 1, 2]])
    from cloth_warp import Simulator

    model = model_of([Cloth(vertices=vertices, faces=faces, mass=0.1)], "cpu")
    sim = Simulator(model, fps=60.0, substeps=10, allow_unstable=True)
    sim.step(3)
    assert np.isfinite(sim.positions()).all()


@pytest.mark.parametrize("interpolation", ["faceVarying", "uniform", "vertex", "varying", "constant", "none"])
def test_a_usd_mesh_cloth_brings_its_uvs_into_the_model(tmp_path, interpolation):
    """The builder reads a mesh cloth's ``st`` with the mesh (the output takes it from ``ClothInfo.uvs``), laid out
    for the fans it makes of the polygons: face-varying values per triangle corner, uniform ones per triangle,
    varying ones as vertex ones; grids and array meshes have none."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    path = tmp_path / "garment.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Garment")
    mesh.CreatePointsAttr([(0, 1, 0), (1, 1, 0), (1, 1, 1), (0, 1, 1), (2, 1, 0.5)])
    mesh.CreateFaceVertexCountsAttr([4, 3])  # a quad (two triangles), a triangle
    mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1, 1, 2, 4])
    values = {
        "faceVarying": [(k / 8.0, 1.0 - k / 8.0) for k in range(7)],
        "uniform": [(0.1, 0.2), (0.3, 0.4)],
        "vertex": [(k / 4.0, 0.5) for k in range(5)],
        "varying": [(k / 4.0, 0.5) for k in range(5)],
        "constant": [(0.25, 0.75)],
    }
    if interpolation != "none":
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
        st.Set(Vt.Vec2fArray(values[interpolation]))
    stage.Save()
    grid = Cloth(name="grid", resolution=(3, 3), center=(0.0, 2.0, 0.0))
    tri = Cloth(name="tri", vertices=np.eye(3), faces=np.array([[0, 1, 2]]))
    model = model_of([Cloth(name="g", mesh=str(path)), grid, tri], "cpu")
    assert model.cloths[1].uvs is None and model.cloths[2].uvs is None
    uvs = model.cloths[0].uvs
    if interpolation == "none":
        assert uvs is None
        return
    expected = np.asarray(values[interpolation], np.float32)
    if interpolation == "faceVarying":
        expected = expected[[0, 1, 2, 0, 2, 3, 4, 5, 6]]  # the quad's fan: corners (0, 1, 2), (0, 2, 3)
    elif interpolation == "uniform":
        expected = expected[[0, 0, 1]]
    assert uvs[1] == ("vertex" if interpolation == "varying" else interpolation)
    assert uvs[0].dtype == np.float32
    np.testing.assert_array_equal(uvs[0], expected)

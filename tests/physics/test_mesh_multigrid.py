"""The implicit solver's coarse correction for a mesh cloth: a grid laid over its flat rest shape as level 1 of the
multigrid hierarchy (``cloth_warp.solvers.multigrid.mesh_layout``), where it had only its translation before. The
step it reaches is checked against the dense backward Euler solve (``dense_implicit``), as the grid cloth's is."""

import numpy as np
import pytest
from dense_implicit import model_step
from helpers import model_of

import cloth_warp.solvers.multigrid as multigrid
from cloth_warp import Cloth, Simulator, Sphere, Springs


def _sheet(n, y=0.0, bend=0.0):
    """A unit square of ``n`` x ``n`` vertices cut into triangles, as a mesh (no grid layout); ``bend`` [m] lifts it
    into a cylinder's arc of that sagitta across the first direction."""
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    u = i.ravel() / (n - 1)
    vertices = np.stack([u, y + bend * 4.0 * u * (1.0 - u), j.ravel() / (n - 1)], 1)
    faces = []
    for b in range(n - 1):
        for a in range(n - 1):
            k = b * n + a
            faces += [[k, k + 1, k + n + 1], [k, k + n + 1, k + n]]
    return vertices, np.array(faces)


def _stiff_sheet(n=8, **kwargs):
    vertices, faces = _sheet(n, **kwargs)
    return Cloth(name="m", vertices=vertices, faces=faces, stretch=Springs(ke=3000.0, kd=1.0), pin=[[0], [n - 1]],
                 mass=0.1)  # fmt: skip


def test_a_flat_mesh_cloth_reaches_the_dense_step_through_its_grid(monkeypatch):
    """One step of a stiff 8x8 triangulated sheet (springs on its edges and across them, two corners pinned) from a
    moving start, against a dense Newton solve of the same backward Euler equation: with the grid over the mesh the
    error falls with the tolerance to float32's resolution (measured 7.5e-7 m of a 13 mm motion at 3e-5), and at
    every tolerance it is smaller than with the cloth's translation alone, the correction a mesh cloth had before
    (measured 1.4x to 29x; 2.2e-5 m at 3e-5, where the sweeps' local residual misses the smooth error), in fewer
    sweeps at the tightest (32 against 56)."""
    model = model_of([_stiff_sheet()], "cpu")
    dq = np.zeros_like(model.initial_q)
    dq[:, 1] = -0.01
    dq[model.pinned] = 0.0
    ref = model_step(model, dq)
    assert np.abs(ref - model.initial_q).max() > 0.01  # the step really moved the cloth
    layout = multigrid.mesh_layout
    errors, sweeps = {}, {}
    for mode in ("grid", "translation"):
        monkeypatch.setattr(multigrid, "mesh_layout", layout if mode == "grid" else lambda *_args: None)
        for tolerance in (1e-1, 1e-2, 1e-3, 3e-5):
            sim = Simulator(model, fps=60.0, substeps=1, integrator="implicit", tolerance=tolerance, iterations=5000,
                            scheme="euler")  # fmt: skip
            assert sim.solver.multigrid.mesh == (mode == "grid")
            sim.states[0].particle_dq.assign(dq.astype(np.float32))
            sim.step()
            c = sim.convergence()
            assert c.steps == 1 and c.capped == 0 and c.last_residual <= tolerance
            errors[mode, tolerance] = float(np.abs(sim.positions() - ref).max())
            sweeps[mode, tolerance] = c.mean_sweeps
    grid = [errors["grid", t] for t in (1e-1, 1e-2, 1e-3, 3e-5)]
    assert grid == sorted(grid, reverse=True), errors
    assert errors["grid", 3e-5] < 3e-6, errors
    for t in (1e-1, 1e-2, 1e-3, 3e-5):
        assert errors["grid", t] < errors["translation", t], errors
    assert sweeps["grid", 3e-5] < sweeps["translation", 3e-5], sweeps


def test_the_grid_over_a_mesh_covers_every_coupling():
    """The layout of a flat mesh: every vertex's bilinear weights are a partition of unity that reproduces its rest
    position on the grid, the nodes of any two coupled vertices (springs, bending) lie within the stencil's reach of
    each other, each node lists exactly the vertices that interpolate it, and every row entry has its neighbour's
    slot; a curved rest shape, or more than one cloth, gets none (the translation stays)."""
    vertices, faces = _sheet(9)
    model = model_of([Cloth(name="m", vertices=vertices, faces=faces, material="cotton", pin=[[0]])], "cpu")
    rows = [(np.asarray(o), np.asarray(nb)) for o, nb in _rows(model)]
    assert len(rows) == 2  # the edges' springs and the bending operator's 2-ring
    layout = multigrid.mesh_layout(model, rows)
    assert layout is not None
    n0, n1 = layout["size"]
    nodes, weights = layout["nodes"], layout["weights"]
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)
    assert (weights >= 0.0).all() and (nodes >= 0).all() and (nodes < n0 * n1).all()
    # Interpolating the nodes' positions gives back each vertex's rest position (bilinear reproduces linear).
    ij = np.stack([nodes % n0, nodes // n0], axis=2).astype(np.float64)
    at = layout["origin"] + layout["spacing"] * np.einsum("vk,vkd->vd", weights, ij)
    np.testing.assert_allclose(layout["centre"] + at @ layout["axes"], model.initial_q, atol=1e-6)
    for offsets, neighbor in rows:
        for v in range(len(offsets) - 1):
            for w in neighbor[offsets[v] : offsets[v + 1]]:
                d = np.abs(ij[v][:, None, :] - ij[w][None, :, :]).max()
                assert d <= 2
    fine_start, fine = layout["fine_start"], layout["fine"]
    for k in range(n0 * n1):
        members = sorted(fine[fine_start[k] : fine_start[k + 1]])
        assert members == sorted(np.flatnonzero(((nodes == k) & (weights > 0)).any(axis=1)))
    slot_vertex = layout["slot_vertex"]
    for (offsets, neighbor), slots in zip(rows, layout["slots"], strict=True):
        owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        np.testing.assert_array_equal(slot_vertex[owner, slots], neighbor)
    curved = model_of([_stiff_sheet(9, bend=0.2)], "cpu")
    assert multigrid.mesh_layout(curved, _rows(curved)) is None
    two = model_of([_stiff_sheet(5), Cloth(name="n", **_mesh_kwargs(5, 2.0))], "cpu")
    assert multigrid.mesh_layout(two, _rows(two)) is None


def _fan(spokes, long_spoke=1.0, hub=0):
    """A flat fan: a hub vertex (index ``hub``) joined to a ring of ``spokes`` (its triangles' edges: as many
    neighbours, and each ring vertex's bending 2-ring), the first ring vertex at ``long_spoke`` times the ring's
    radius (0.1 m)."""
    a = 2.0 * np.pi * np.arange(spokes) / spokes
    r = np.full(spokes, 0.1)
    r[0] *= long_spoke
    ring = np.stack([r * np.cos(a), 0.0 * a, r * np.sin(a)], 1)
    vertices = np.insert(ring, hub, [0.0, 0.0, 0.0], axis=0)
    index = np.delete(np.arange(spokes + 1), hub)  # ring vertex k's index
    faces = np.array([[hub, index[k], index[(k + 1) % spokes]] for k in range(spokes)])
    pin = [[int(index[spokes // 2])]]
    return Cloth(name="fan", vertices=vertices, faces=faces, stretch=Springs(ke=3000.0, kd=1.0), pin=pin, mass=0.1)


@pytest.mark.parametrize("spokes", [24, 25, 30])
def test_a_mesh_cloth_without_a_useful_grid_is_reported(spokes):
    """A flat mesh the grid cannot take says so in the run's warnings (``Simulator.notes``), naming the cloth, the
    vertex and the cause, where it once fell back to the translation alone in silence: a hub (vertex 3) with 25 or
    30 neighbours, one more than the stencil's 24 slots or more, gets no grid; with 24 it gets its grid and no note."""
    notes = []
    model = model_of([_fan(spokes, hub=3)], "cpu")
    layout = multigrid.mesh_layout(model, _rows(model), notes)
    sim = Simulator(model, fps=60.0, integrator="implicit")
    sim.step()
    if spokes <= 24:
        assert layout is not None and notes == [] and sim.warnings() == []
        return
    assert layout is None
    (note,) = notes
    assert note.startswith(f"mesh cloth 'fan': vertex 3 is coupled to {spokes} vertices") and "(24)" in note
    assert sim.notes() == notes and sim.warnings() == notes


def test_a_mesh_cloth_with_a_sparse_grid_is_reported():
    """A fan whose one long spoke (5x the others) stretches the grid's spacing past four median edges says so with
    the spacing and its ratio to the median edge, in the run's warnings; a plain sheet reports nothing."""
    notes = []
    sparse = model_of([_fan(12, long_spoke=5.0)], "cpu")
    layout = multigrid.mesh_layout(sparse, _rows(sparse), notes)
    assert layout is not None
    (note,) = notes
    edge = float(np.median(sparse.rest_length_local))
    ratio = layout["spacing"] / edge
    assert ratio > multigrid.SPARSE_GRID
    spacing = layout["spacing"]
    assert note.startswith(f"mesh cloth 'fan': its coarse grid's spacing is {spacing:.3g} m, {ratio:.1f} times")
    assert Simulator(sparse, fps=60.0, integrator="implicit").warnings() == notes
    notes = []
    sheet = model_of([_stiff_sheet()], "cpu")
    assert multigrid.mesh_layout(sheet, _rows(sheet), notes) is not None and notes == []
    sim = Simulator(sheet, fps=60.0, integrator="implicit")
    sim.step()
    assert sim.warnings() == []


def test_the_mesh_grid_level_is_the_galerkin_product():
    """Level 1 of a mesh cloth's hierarchy, as the solver assembled it, is ``P^T A_0 P``: ``A_0`` the mesh's fine
    system read back from its stencil rows (springs and bending of cotton, a sphere's contact; pinned vertices' rows
    and columns dropped), ``P`` the bilinear interpolation from the grid, both rebuilt here in dense numpy from the
    layout; the sheet jittered, turned out of the axes and pinned at one corner, after 15 frames (measured: 4.4e-7 of
    the largest block, float32's rounding; symmetric to 1.6e-7)."""
    vertices, faces = _sheet(12)
    rng = np.random.default_rng(0)
    vertices[:, [0, 2]] += rng.uniform(-0.02, 0.02, (len(vertices), 2))
    t, p = 0.7, 0.4
    turn = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    tilt = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    vertices = (vertices - 0.5) @ turn.T @ tilt.T + [0.0, 1.0, 0.0]
    cloth = Cloth(name="m", vertices=vertices, faces=faces, material="cotton", pin=[[0]])
    model = model_of([cloth], "cpu", spheres=[Sphere(center=(0.0, 0.6, 0.0), radius=0.3)])
    sim = Simulator(model, fps=60.0, substeps=2, integrator="implicit", tolerance=1e-3, iterations=60)
    mg = sim.solver.multigrid
    assert mg.mesh and model.bending is not None
    sim.step(15)
    h = mg.hierarchy
    a, start = h.a.numpy(), h.start.numpy()
    slot_vertex, nodes, weights = h.slot_vertex.numpy(), h.vertex_node.numpy(), h.vertex_weight.numpy()
    n = model.particles_per_world
    (n0, n1) = mg.sizes[1]
    free = model.default_inv_mass[:n] != 0.0
    a0 = np.zeros((3 * n, 3 * n))
    for i in range(n):
        for k in range(25):
            if slot_vertex[i, k] >= 0:
                j = slot_vertex[i, k]
                a0[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] += a[i, k]
    keep = np.repeat(free, 3).astype(float)
    a0 *= keep[:, None] * keep[None, :]
    interp = np.zeros((3 * n, 3 * n0 * n1))
    for i in np.flatnonzero(free):
        for q in range(4):
            interp[3 * i : 3 * i + 3, 3 * nodes[i, q] : 3 * nodes[i, q] + 3] += weights[i, q] * np.eye(3)
    a1 = np.zeros((3 * n0 * n1, 3 * n0 * n1))
    for k in range(n0 * n1):
        ci, cj = k % n0, k // n0
        for s in range(25):
            bi, bj = ci + s % 5 - 2, cj + s // 5 - 2
            if 0 <= bi < n0 and 0 <= bj < n1:
                a1[3 * k : 3 * k + 3, 3 * (bj * n0 + bi) : 3 * (bj * n0 + bi) + 3] += a[start[1] + k, s]
            else:
                assert not a[start[1] + k, s].any()  # nothing assembled into a slot off the grid
    scale = np.abs(a1).max()
    assert scale > 0.0
    np.testing.assert_allclose(a1, interp.T @ a0 @ interp, rtol=0.0, atol=1e-5 * scale)
    np.testing.assert_allclose(a1, a1.T, rtol=0.0, atol=1e-5 * scale)


def _mesh_kwargs(n, y):
    vertices, faces = _sheet(n, y=y)
    return {"vertices": vertices, "faces": faces, "stretch": Springs(ke=3000.0, kd=1.0), "mass": 0.1}


def _rows(model):
    """Every coupling of world 0 as compressed rows, as the solver passes them (its spring rows, and the bending
    operator's where the cloth has one)."""
    sim = Simulator(model, fps=60.0, integrator="implicit")
    a = sim.solver.adjacency
    rows = [(a.offsets.numpy(), a.neighbor.numpy())]
    return rows + ([tuple(np.asarray(r) for r in model.bending[:2])] if model.bending is not None else [])


@pytest.mark.parametrize("self_collision", [False, True])
def test_a_mesh_frame_in_one_launch_equals_the_stage_launches(self_collision):
    """The CPU device's one-launch frame runs the mesh's correction (its grid's assembly, V-cycle and line search)
    in the launches' order: the same bits as a launch a stage, with a sphere and a strain limit in the solve."""
    runs = []
    for one_launch in (True, False):
        vertices, faces = _sheet(8, y=1.0)
        cloth = Cloth(name="m", vertices=vertices - [0.5, 0.0, 0.5], faces=faces, material="cotton",
                      pin=[[0], [7]], max_strain=0.05)  # fmt: skip
        model = model_of([cloth], "cpu", spheres=[Sphere(center=(0.0, 0.5, 0.0), radius=0.25)])
        sim = Simulator(model, fps=60.0, integrator="implicit", self_collision=self_collision)
        assert sim.solver.multigrid.mesh
        sim.solver.serial = one_launch
        sim.step(20)
        runs.append(sim.positions())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[0] - model.initial_q).max() > 0.1

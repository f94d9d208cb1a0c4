"""A mesh material cloth's membrane (``kernels/membrane.py``) against physics computed here, outside the code: the
forces are the negative gradient of the orthotropic membrane energy (written below in float64 numpy, differentiated
by central differences); a homogeneous strain of any triangulation gives the material's tensile
stiffness S and shear stiffness G exactly (virtual work); the stability estimate sees the membrane; and the implicit
integrator's step is the dense backward Euler step of the same energy."""

import numpy as np
import pytest
from cloth_warp.kernels.energy import LIMIT_SLACK
from helpers import model_of

from cloth_warp import Cloth, Material, Scene, Simulation, Simulator
from cloth_warp.solvers.implicit_setup import strain_bounds
from cloth_warp.solvers.verlet import AtomicSolver
from cloth_warp.stability import analyze

FABRIC = Material(density=0.2, stretch_stiffness=300.0, shear_stiffness=12.0, bending_stiffness=2e-4, damping=0.0)


def _flat_mesh(n=5, size=0.4, seed=0, y=1.0):
    """A flat n x n mesh in the x-z plane (the material's warp along x, weft along z), its interior vertices moved
    off the grid and its cells' diagonals chosen at random: no two triangles alike."""
    rng = np.random.default_rng(seed)
    h = size / (n - 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    x = np.stack([i.ravel() * h, np.full(n * n, y), j.ravel() * h], 1)
    inner = (i.ravel() > 0) & (i.ravel() < n - 1) & (j.ravel() > 0) & (j.ravel() < n - 1)
    x[inner, 0] += rng.uniform(-0.25, 0.25, inner.sum()) * h
    x[inner, 2] += rng.uniform(-0.25, 0.25, inner.sum()) * h
    faces = []
    for b in range(n - 1):
        for a in range(n - 1):
            p, q, r, e = b * n + a, b * n + a + 1, (b + 1) * n + a + 1, (b + 1) * n + a
            faces += [(p, q, r), (p, r, e)] if rng.random() < 0.5 else [(p, q, e), (q, r, e)]
    return x, np.array(faces)


def _strain(x, x0, faces):
    """``(F, eps, area, Dinv)`` of each triangle: the deformation gradient from the rest x-z frame, the warp's and the
    weft's stretch and the shear ``(|f1| - 1, |f2| - 1, f1 . f2)``, the rest area."""
    f = faces
    dm = np.stack([x0[f[:, 1]] - x0[f[:, 0]], x0[f[:, 2]] - x0[f[:, 0]]], 2)[:, [0, 2], :]  # (t, 2, 2) in (x, z)
    big_f = np.stack([x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]], 2) @ np.linalg.inv(dm)  # (t, 3, 2)
    f1, f2 = big_f[:, :, 0], big_f[:, :, 1]
    eps = np.stack([np.linalg.norm(f1, axis=1) - 1.0, np.linalg.norm(f2, axis=1) - 1.0, np.sum(f1 * f2, 1)], 1)
    return big_f, eps, 0.5 * np.abs(np.linalg.det(dm)), np.linalg.inv(dm)


def _energy(x, x0, faces, s, g):
    """The membrane's energy [J]: sum over triangles of A/2 eps^T D eps, D = [[s, g, 0], [g, s, 0], [0, 0, g]]."""
    _f, e, area, _dinv = _strain(x, x0, faces)
    return float(
        np.sum(0.5 * area * (s * (e[:, 0] ** 2 + e[:, 1] ** 2) + 2.0 * g * e[:, 0] * e[:, 1] + g * e[:, 2] ** 2))
    )


def _membrane_forces(model, positions, solver=AtomicSolver):
    """The explicit solver's forces at ``positions`` (at rest velocity), the bending operator switched off."""
    control = model.control()
    control.bend_ke_host[:] = 0.0
    control.bend_kd_host[:] = 0.0
    control.upload()
    state = model.state()
    state.particle_q.assign(positions.astype(np.float32))
    return solver(model, control).forces(state, 1e-3).astype(np.float64)


def _mesh_model(x, faces, material=FABRIC, pin=None):
    cloth = Cloth(name="panel", vertices=x, faces=faces, material=material, pin=pin or [])
    return model_of([cloth], "cpu")


def test_forces_are_the_negative_gradient_of_the_orthotropic_energy():
    """At a large, non-homogeneous 3D deformation (stretch, shear, compression, a fold), each vertex's force is
    ``-dW/dx`` of the energy above, by central differences in float64. 2e-4 of the largest force: float32 kernels."""
    x0, faces = _flat_mesh()
    rng = np.random.default_rng(1)
    u, w = x0[:, 0], x0[:, 2]
    x = np.stack([1.1 * u + 0.2 * w, 1.0 + 0.3 * np.sin(6.0 * u) * w, 0.15 * u + 0.85 * w], 1)
    x += rng.normal(0.0, 0.005, x.shape)
    model = _mesh_model(x0, faces)
    s, g = FABRIC.stretch_stiffness, FABRIC.shear_stiffness
    grad = np.zeros_like(x)
    step = 1e-6
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = step
        e = e.reshape(x.shape)
        grad.flat[k] = (_energy(x + e, x0, faces, s, g) - _energy(x - e, x0, faces, s, g)) / (2 * step)
    f = _membrane_forces(model, x)
    assert np.abs(f + grad).max() <= 2e-4 * np.abs(grad).max()
    # The other explicit methods integrate the same forces: one step from rest without gravity moves each vertex by
    # (f / m) dt^2.
    dt = 1e-4
    state = model.state()
    state.particle_q.assign(x.astype(np.float32))
    for method in ("gather", "serial"):
        sim = Simulator(model, fps=1.0 / dt, substeps=1, gravity=(0.0, 0.0, 0.0), allow_unstable=True, method=method)
        sim.control.bend_ke_host[:] = 0.0
        sim.control.upload()
        out = model.state()
        sim.solver.step(state, out, sim.control, sim.contacts, dt)
        moved = out.particle_dq.numpy().astype(np.float64) / (dt * dt) / model.default_inv_mass[:, None]
        assert np.abs(moved + grad).max() <= 2e-3 * np.abs(grad).max(), method


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("plane", ["xz", "xy"])
def test_a_homogeneous_strain_gives_the_materials_s_and_g(seed, plane):
    """Any triangulation under a homogeneous strain: the virtual work of the forces, ``-sum f . dx/dt``, is the
    energy's rate ``A dW/dt`` of the continuum, for uniaxial strain along the warp (lateral held: ``S e``), along
    the weft, and shear (``G gamma``, to ``S gamma^2 / 2 G``). ``plane = "xy"``: the panel hanging vertical
    (its warp still along x, its weft along y). 1e-4 relative: float32 forces of a strain of 1e-3."""
    x0, faces = _flat_mesh(seed=seed)
    if plane == "xy":
        x0 = x0[:, [0, 2, 1]]
    model = _mesh_model(x0, faces)
    s, g = FABRIC.stretch_stiffness, FABRIC.shear_stiffness
    area = 0.4 * 0.4
    a, b = (0, 2) if plane == "xz" else (0, 1)
    eps = 1e-3
    for along in (a, b):
        x = x0.copy()
        x[:, along] = x0[:, along] * (1.0 + eps)
        rate = np.zeros_like(x0)
        rate[:, along] = x0[:, along]
        work = -np.sum(_membrane_forces(model, x) * rate)
        assert work == pytest.approx(area * s * eps, rel=1e-4)
    x = x0.copy()
    x[:, a] += eps * x0[:, b]
    rate = np.zeros_like(x0)
    rate[:, a] = x0[:, b]
    work = -np.sum(_membrane_forces(model, x) * rate)
    assert work == pytest.approx(area * g * eps, rel=1e-3)


def test_the_stability_limit_sees_the_membrane():
    """The explicit limit of a mesh material cloth falls as ``1 / sqrt(S)`` (its membrane sets it): four times S,
    half the step, within 10% (the bending operator's and the estimate's share)."""
    x0, faces = _flat_mesh(n=6)
    soft = analyze(_mesh_model(x0, faces, FABRIC), 1.0 / 60.0).h_max
    stiff = analyze(_mesh_model(x0, faces, FABRIC.replace(stretch_stiffness=1200.0)), 1.0 / 60.0).h_max
    assert stiff / soft == pytest.approx(0.5, rel=0.1)


def _membrane_gradient(x, x0, eps_ref, faces, s, g, beta_h):
    """The gradient of the membrane's energy plus its damping potential ``beta_h`` times the same form in the
    strain's change from ``eps_ref`` (float64 numpy, analytic: ``dW/df1 = A (sigma11 u1 + sigma12 f2)``,
    ``dW/df2 = A (sigma22 u2 + sigma12 f1)``, corner ``a``'s ``b_a1 dW/df1 + b_a2 dW/df2``)."""
    f = faces
    big_f, eps, area, dm_inv = _strain(x, x0, faces)
    e = eps + beta_h * (eps - eps_ref)
    s11, s22, s12 = s * e[:, 0] + g * e[:, 1], g * e[:, 0] + s * e[:, 1], g * e[:, 2]
    f1, f2 = big_f[:, :, 0], big_f[:, :, 1]
    u1 = f1 / np.linalg.norm(f1, axis=1)[:, None]
    u2 = f2 / np.linalg.norm(f2, axis=1)[:, None]
    d_f = np.stack([s11[:, None] * u1 + s12[:, None] * f2, s22[:, None] * u2 + s12[:, None] * f1], 2)  # (t, 3, 2)
    corner = area[:, None, None] * (d_f @ np.transpose(dm_inv, (0, 2, 1)))  # (t, 3, 2): corners 1, 2
    grad = np.zeros_like(x)
    np.add.at(grad, f[:, 1], corner[:, :, 0])
    np.add.at(grad, f[:, 2], corner[:, :, 1])
    np.add.at(grad, f[:, 0], -corner[:, :, 0] - corner[:, :, 1])
    return grad


def _dense_step(model, x0, faces, dq, h, material, dq_p=None):
    """One backward Euler step by Newton's method on the dense system ``M (x - y) / h^2 + grad = 0`` (finite-
    difference Jacobian of the analytic gradient), pinned vertices held; with ``dq_p``, one BDF2 step:
    ``2 M (x - y) / h^2 + grad = 0``, ``y = x_n + (3 dq - dq_p) / 2 + g h^2 / 2``, the damping on the strain rate
    ``(3 eps - 4 eps_n + eps_{n-1}) / (2 h)``."""
    free = model.default_inv_mass > 0
    mass = np.where(free, 1.0 / np.where(free, model.default_inv_mass, 1.0), 0.0).astype(np.float64)
    x_n = model.initial_q.astype(np.float64)
    gravity = np.array([0.0, -9.81, 0.0])
    s, g = material.stretch_stiffness, material.shear_stiffness
    eps_n = _strain(x_n, x0, faces)[1]
    if dq_p is None:
        weight, y, eps_ref, beta_h = 1.0, x_n + dq + gravity * h * h, eps_n, material.damping / h
    else:
        weight, y = 2.0, x_n + 1.5 * dq - 0.5 * dq_p + gravity * h * h / 2.0
        eps_ref = (4.0 * eps_n - _strain(x_n - dq, x0, faces)[1]) / 3.0
        beta_h = 1.5 * material.damping / h
    y[~free] = x_n[~free]

    def residual(x):
        r = weight * mass[:, None] / h**2 * (x - y) + _membrane_gradient(x, x0, eps_ref, faces, s, g, beta_h)
        r[~free] = 0.0
        return r.ravel()

    x = y.copy()
    fixed = np.repeat(~free, 3)
    for _ in range(30):
        r = residual(x)
        if np.abs(r).max() < 1e-11:
            break
        jac = np.zeros((r.size, r.size))
        for k in range(r.size):
            e = np.zeros(r.size)
            e[k] = 1e-7
            jac[:, k] = (residual(x + e.reshape(-1, 3)) - residual(x - e.reshape(-1, 3))) / 2e-7
        jac[fixed, :] = 0.0
        jac[:, fixed] = 0.0
        jac[fixed, fixed] = 1.0
        x = x - np.linalg.solve(jac, r).reshape(-1, 3)
    return x


@pytest.mark.parametrize("scheme", ["euler", "bdf2"])
def test_implicit_step_is_the_dense_implicit_step(scheme):
    """One implicit step of a cotton-like panel (S / G = 250, damped) falling from a moving start, two corners
    pinned, against the dense Newton solve above (backward Euler, or BDF2 from a history that accelerates and turns):
    within 2e-5 m of a motion of over 1 cm at tolerance 1e-4 (measured 1.5e-5 backward Euler; 4.3e-6 at 1e-5,
    float32's floor), through the grid over the mesh."""
    cotton = Material(density=0.125, stretch_stiffness=7380.0, shear_stiffness=29.2, bending_stiffness=1e-12,
                      damping=0.002)  # fmt: skip
    x0, faces = _flat_mesh(n=6, size=0.3)
    model = _mesh_model(x0, faces, cotton, pin=[[0], [5]])
    dq = np.zeros_like(model.initial_q)
    dq[:, 1] = -0.01
    dq[:, 0] = 0.004 * model.initial_q[:, 2]
    dq[model.pinned] = 0.0
    dq_p = None
    if scheme == "bdf2":
        dq_p = 0.5 * dq
        dq_p[:, 2] = 0.003 * model.initial_q[:, 0]
        dq_p[model.pinned] = 0.0
    h = 1.0 / 60.0
    ref = _dense_step(model, x0, faces, dq.astype(np.float64), h, cotton, dq_p)
    assert np.abs(ref - model.initial_q).max() > 0.01
    sim = Simulator(model, fps=60.0, substeps=1, integrator="implicit", tolerance=1e-4, iterations=5000,
                    scheme=scheme)  # fmt: skip
    assert sim.solver.multigrid.mesh
    sim.states[0].particle_dq.assign(dq.astype(np.float32))
    if dq_p is not None:
        sim.states[0].particle_dq_prev.assign(dq_p.astype(np.float32))
    sim.step()
    c = sim.convergence()
    assert c.capped == 0 and c.last_residual <= 1e-4
    assert np.abs(sim.positions() - ref).max() < 2e-5


def test_strain_bounds_of_a_mesh_material_cloth_scale_with_its_s():
    """A mesh material cloth's edges carry no stiffness of their own: the penalty of its strain bounds takes its
    membrane's S (the grid's takes its stretch springs'), and a heavy panel hanging from one edge holds the bound in
    the implicit integrator (within its slack, 2% of the bound)."""
    x0, faces = _flat_mesh(n=6, size=0.3)
    x0 = x0[:, [0, 2, 1]]  # hanging in the x-y plane
    x0[:, 1] += 1.0
    heavy = Material(density=5.0, stretch_stiffness=100.0, shear_stiffness=4.0, bending_stiffness=1e-6)
    cloth = Cloth(name="panel", vertices=x0, faces=faces, material=heavy, pin=[[k] for k in range(30, 36)],
                  max_strain=0.01)  # fmt: skip
    model = model_of([cloth], "cpu")
    ke = model.control().material_ke_host
    material = strain_bounds(model, "cpu").edge_material.numpy()
    assert np.all(ke[material] == np.float32(heavy.stretch_stiffness))
    sim = Simulator(model, fps=60.0, integrator="implicit")
    sim.step(30)
    q = sim.positions().astype(np.float64)
    pairs, rest = model.springs_local, model.rest_length_local
    stretch = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1) / rest - 1.0
    free = Simulator(model_of([Cloth(**{**cloth.__dict__, "max_strain": None})], "cpu"), fps=60.0,
                     integrator="implicit")  # fmt: skip
    free.step(30)
    q_free = free.positions().astype(np.float64)
    assert (np.linalg.norm(q_free[pairs[:, 0]] - q_free[pairs[:, 1]], axis=1) / rest - 1.0).max() > 0.05
    assert stretch.max() <= 0.01 * (1.0 + float(LIMIT_SLACK)) + 1e-4


def test_a_cotton_panel_settles_alike_in_both_integrators():
    """A 30 cm cotton panel on an irregular triangulation, held at the two corners of one edge, falls and settles
    (drag 3, 4 s): the implicit integrator at its default step comes to rest (under 5 mm of motion in the last
    0.5 s, measured 2.4; with Green's strain, St. Venant-Kirchhoff, it still moved 53 mm and lay 45 mm from the
    explicit drape), within 1 mm RMS of itself at four times the substeps (measured 0.29 mm), and within 8 mm RMS of
    the explicit drape (measured 4.3 mm; the explicit panel still creeps 1.9 mm in its last 0.5 s)."""
    x0, faces = _flat_mesh(n=11, size=0.3, seed=2)
    edge = np.flatnonzero(np.isclose(x0[:, 2], 0.0))
    corners = [[int(edge[np.argmin(x0[edge, 0])])], [int(edge[np.argmax(x0[edge, 0])])]]

    def settle(integrator, **simulation):
        cloth = Cloth(name="panel", vertices=x0, faces=faces, material="cotton", pin=corners)
        scene = Scene(simulation=Simulation(fps=60, integrator=integrator, drag=3.0, **simulation), cloths=[cloth])
        sim = Simulator.from_scene(scene, device="cpu")
        sim.step(210)
        before = sim.positions().astype(np.float64)
        sim.step(30)
        q = sim.positions().astype(np.float64)
        return q, np.abs(q - before).max()

    implicit, moved = settle("implicit")
    assert moved < 5e-3
    finer, _ = settle("implicit", substeps=24)
    explicit, _ = settle("verlet")

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))

    assert rms(implicit, x0) > 0.1  # it fell
    assert rms(implicit, finer) < 1e-3
    assert rms(implicit, explicit) < 8e-3


@pytest.mark.parametrize("integrator", ["verlet", "implicit"])
def test_a_batch_copy_with_its_own_material_is_the_single_run_of_it(integrator):
    """World 1 of a batch whose copies differ in S and G (``Simulator.set`` of the material fields) moves as a
    one-world run of world 1's material: the membrane reads each world's own slots (to float32 rounding: 1e-6 m)."""
    x0, faces = _flat_mesh(n=6, size=0.3)
    pins = [[0], [5]]
    soft = FABRIC.replace(stretch_stiffness=150.0, shear_stiffness=3.0)

    def run(material, worlds, change=None):
        cloth = Cloth(name="panel", vertices=x0, faces=faces, material=material, pin=pins)
        scene = Scene(simulation=Simulation(fps=60, integrator=integrator, substeps=40), cloths=[cloth])
        sim = Simulator.from_scene(scene, device="cpu", worlds=worlds)
        if change:
            for field, value in change.items():
                sim.set(f"cloth.panel.material.{field}", value, world=1)
        sim.step(10)
        return sim.positions().reshape(worlds, -1, 3)

    batch = run(FABRIC, 2, {"stretch_stiffness": 150.0, "shear_stiffness": 3.0})
    single = run(soft, 1)[0]
    assert np.abs(batch[1] - single).max() < 1e-6
    assert np.abs(batch[0] - batch[1]).max() > 1e-3  # the copies really differ


def test_a_checkpoint_with_other_material_slots_is_refused(tmp_path):
    """A checkpoint whose material slots do not match the model (one written when a mesh material cloth had a slot
    per edge spring) is refused with one line naming the checkpoint, not a numpy broadcast error."""
    from cloth_warp.checkpoint import read_checkpoint, restore, save_checkpoint
    from cloth_warp.errors import SceneError

    x0, faces = _flat_mesh(n=4, size=0.3)
    sim = Simulator(model_of([Cloth(name="panel", vertices=x0, faces=faces, material=FABRIC, pin=[[0]])], "cpu"))
    path = str(tmp_path / "run.ckpt")
    save_checkpoint(path, sim, "")
    meta, arrays = read_checkpoint(path)
    restore(sim, meta, arrays)  # its own is taken
    edges = len(sim.model.springs_local)
    arrays = {**arrays, "material_ke": np.ones(edges, np.float32), "material_kd": np.zeros(edges, np.float32)}
    with pytest.raises(SceneError, match=f"checkpoint: it has {edges} material slots where this model has 3"):
        restore(sim, meta, arrays)


def test_a_mesh_cloth_after_a_grid_cloth_in_one_world_moves_as_it_does_alone():
    """A grid material cloth and a mesh material cloth in one world (the mesh's particles and material slots
    after the grid's), apart, explicit: each moves as it does alone (to float32 rounding: 1e-6 m for the mesh; 1e-5 m
    for the grid, which alone walks its grid and beside the mesh its rows, another order of the same sums), so the
    membrane reads the mesh's own offsets and the grid's cloth has none."""
    x0, faces = _flat_mesh(n=6, size=0.3)
    mesh = Cloth(name="panel", vertices=x0, faces=faces, material=FABRIC, pin=[[0], [5]])
    grid = Cloth(name="sheet", resolution=(6, 6), size=(0.3, 0.3), center=(2.0, 1.0, 0.0), material=FABRIC,
                 pin="top-corners")  # fmt: skip

    def run(cloths):
        scene = Scene(simulation=Simulation(fps=60, substeps=60), cloths=cloths)
        sim = Simulator.from_scene(scene, device="cpu")
        sim.step(10)
        return sim.positions()

    both = run([grid, mesh])
    assert np.abs(both[36:] - run([mesh])).max() < 1e-6
    assert np.abs(both[:36] - run([grid])).max() < 1e-5
    assert np.abs(both[36:] - x0).max() > 1e-3  # the mesh moved


@pytest.mark.parametrize("interpolation", ["vertex", "faceVarying"])
def test_the_grain_follows_the_meshs_uvs(tmp_path, interpolation):
    """A panel turned 45 degrees about the vertical, its UVs the unturned coordinates (as a DCC keeps a pattern's):
    strained along its u direction it has the material's S (virtual work, as above), its warp from the UVs; the
    same panel given as arrays (no UVs) takes its warp from the world x axis, and the same strain is then along its
    bias: ``S / 2 + 3 G / 2``, 0.56 of S here."""
    from pxr import Sdf, Usd, UsdGeom

    flat, faces = _flat_mesh(seed=3)
    uv = flat[:, [0, 2]].copy()
    c, s_ = np.cos(np.pi / 4), np.sin(np.pi / 4)
    turned = flat.copy()
    turned[:, 0], turned[:, 2] = c * flat[:, 0] - s_ * flat[:, 2], s_ * flat[:, 0] + c * flat[:, 2]
    path = str(tmp_path / "panel.usda")
    stage = Usd.Stage.CreateNew(path)
    mesh = UsdGeom.Mesh.Define(stage, "/panel")
    mesh.CreatePointsAttr([tuple(p) for p in turned])
    mesh.CreateFaceVertexCountsAttr([3] * len(faces))
    mesh.CreateFaceVertexIndicesAttr(faces.ravel().tolist())
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
    st.Set([tuple(q) for q in (uv if interpolation == "vertex" else uv[faces.ravel()])])
    stage.Save()
    u_dir = np.array([c, 0.0, s_])  # the panel's u axis in the world
    eps, area = 1e-3, 0.4 * 0.4

    def work(cloth):
        model = model_of([cloth], "cpu")
        x0 = model.initial_q.astype(np.float64)
        along = x0 @ u_dir
        x = x0 + eps * along[:, None] * u_dir
        return -np.sum(_membrane_forces(model, x) * (along[:, None] * u_dir))

    with_uvs = work(Cloth(name="panel", mesh=path, material=FABRIC))
    assert with_uvs == pytest.approx(area * FABRIC.stretch_stiffness * eps, rel=1e-4)
    without = work(Cloth(name="panel", vertices=turned, faces=faces, material=FABRIC))
    # Along the bias: e11 = e22 = eps / 2, gamma = eps, so the stiffness is S / 2 + 3 G / 2 (to the strain's second
    # order: 2e-3 relative at eps = 1e-3).
    bias = FABRIC.stretch_stiffness / 2 + 1.5 * FABRIC.shear_stiffness
    assert without == pytest.approx(area * bias * eps, rel=2e-3)

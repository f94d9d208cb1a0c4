"""The implicit integrator (backward Euler, vertex block descent with a multigrid correction, iterated to a
tolerance): it reaches the exact backward Euler step (a dense numpy Newton solve) to its tolerance, gives real fabric
the explicit solver's stretch, settles where the explicit solver settles, brings a very stiff cloth to rest at one
step a frame, holds and lets go on an incline as Coulomb friction does, keeps batch copies apart and runs
deterministic, and reports how it converged."""

import numpy as np
import pytest
from dense_implicit import model_step
from helpers import grid_cloth, model_of

import cloth_warp as cw
from cloth_warp import Cloth, Plane, Scene, SceneError, Simulation, Simulator, Sphere, Springs
from cloth_warp.builder import grid_springs


def _one_step(model, tolerance, dq, dq_p=None, **kwargs):
    sim = Simulator(model, fps=60.0, substeps=1, integrator="implicit", tolerance=tolerance, **kwargs)
    sim.states[0].particle_dq.assign(dq.astype(np.float32))
    if dq_p is not None:
        sim.states[0].particle_dq_prev.assign(dq_p.astype(np.float32))
    sim.step()
    return sim


@pytest.mark.parametrize("scheme", ["euler", "bdf2"])
def test_reaches_the_dense_implicit_step_to_its_tolerance(device, scheme):
    """One step of a small cloth from a moving start against a dense Newton solve of the same backward Euler or BDF2
    equation (finite-difference Jacobian, float64; BDF2's from a history that accelerates, ``dq_p`` half of
    ``dq_n`` and turned): the error falls with the tolerance, to float32's resolution (1e-6 m of a 13 mm motion) at
    3e-5 of the motion; the report says the tolerance was met."""
    cloth = grid_cloth(
        4,
        pin="top-corners",
        stretch=Springs(ke=1000.0, kd=1.0),
        shear=Springs(ke=50.0, kd=0.1),
        bend=Springs(ke=5.0, kd=0.01),
    )
    model = model_of([cloth], device)
    dq = np.zeros_like(model.initial_q)
    dq[:, 1] = -0.01
    dq[model.pinned] = 0.0
    dq_p = None
    if scheme == "bdf2":
        dq_p = 0.5 * dq
        dq_p[:, 0] = 0.002 * model.initial_q[:, 2]
        dq_p[model.pinned] = 0.0
    ref = model_step(model, dq, dq_p=dq_p)
    errors = []
    for tolerance in (1e-1, 1e-3, 3e-5):
        sim = _one_step(model, tolerance, dq, dq_p, iterations=2000, scheme=scheme)
        errors.append(np.abs(sim.positions() - ref).max())
        c = sim.convergence()
        assert c.steps == 1 and c.capped == 0 and c.last_residual <= tolerance
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 3e-6
    assert np.abs(ref - model.initial_q).max() > 0.01  # the step really moved the cloth


def _strain(sim, n, size=1.0):
    pairs, kinds = grid_springs((n, n), bend=False)
    pairs = pairs[kinds == 0]
    q = sim.positions().astype(np.float64)
    return float((np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1) / (size / (n - 1)) - 1.0).max())


def _cotton_over_sphere(integrator, n=32, frames=240, friction=0.4, pin="top-corners", **simulation):
    """The issue's scene: the cotton preset, 1 m, pinned at two corners, over a sphere onto the floor, drag 1."""
    cloth = Cloth(
        name="sheet",
        resolution=(n, n),
        size=(1.0, 1.0),
        center=(0.0, 1.1, 0.0),
        orientation="xz",
        material="cotton",
        pin=pin,
        thickness=0.01,
    )
    scene = Scene(
        simulation=Simulation(fps=60.0, integrator=integrator, drag=1.0, **simulation),
        cloths=[cloth],
        spheres=[Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=friction)],
        planes=[Plane(friction=0.6 if friction else 0.0)],
    )
    sim = Simulator.from_scene(scene, device="cpu")
    worst = 0.0
    for _ in range(frames):
        sim.step()
        worst = max(worst, _strain(sim, n))
    return sim, worst


@pytest.fixture(scope="module")
def cotton_runs():
    return {integrator: _cotton_over_sphere(integrator) for integrator in ("verlet", "implicit")}


def test_cotton_stretches_as_it_does_explicitly(cotton_runs):
    """The cotton preset at 32^2 draped over a sphere (issue 20's (1)): the implicit integrator's largest structural
    strain at the last frame (4 s) is within 1.5x of the explicit solver's (both measured from positions), where 30
    fixed sweeps from the inertial target gave 7.4% against 0.21%; at every frame too; and at most 1% of the
    substeps stopped at the sweep cap."""
    (explicit, explicit_worst), (implicit, implicit_worst) = cotton_runs["verlet"], cotton_runs["implicit"]
    ratio = _strain(implicit, 32) / _strain(explicit, 32)
    assert ratio <= 1.5, ratio
    assert implicit_worst <= 1.5 * explicit_worst, (implicit_worst, explicit_worst)
    c = implicit.convergence()
    assert c.capped <= 0.01 * c.steps, c
    assert _strain(explicit, 32) > 1e-3  # the cloth is loaded: 0.2% to compare


def test_cotton_settles_on_the_sphere_as_it_does_explicitly(cotton_runs):
    """Both settle on the sphere and the floor, held by friction: the mean height agrees within 5 mm. (The shapes
    themselves differ by about 40 mm RMS, the issue's bound 5 mm: where friction holds a cloth depends on its path,
    which backward Euler's damping changes; the explicit solver's own shape moves 6.9 and 10.4 mm RMS from 209 to 600
    and 1000 substeps a frame, and at 600 substeps both ways the two are 16.3 mm apart (benchmarks/results/
    2026-12-18-cpu-implicit-fabric/substeps.txt). ``test_settled_shape_without_friction`` compares shapes where the
    rest state is unique.)"""
    explicit, implicit = cotton_runs["verlet"][0], cotton_runs["implicit"][0]
    assert abs(explicit.positions()[:, 1].mean() - implicit.positions()[:, 1].mean()) < 5e-3
    assert np.abs(implicit.velocities()).max() < np.abs(explicit.velocities()).max() + 0.05


def test_settled_shape_without_friction():
    """Cotton hung by its top edge, pressed by a sideways gravity (2 m/s^2 along z) against a frictionless sphere: one
    rest state, no path dependence. After 5 s at drag 3 the implicit integrator's shape is within 5 mm RMS of the
    explicit one's (issue 20's bound), and the sphere deflected the sheet."""
    runs = {}
    for integrator in ("verlet", "implicit"):
        cloth = Cloth(name="sheet", resolution=(16, 16), size=(1.0, 1.0), center=(0.0, 1.0, 0.0), orientation="xy",
                      material="cotton", pin="top-edge", thickness=0.01)  # fmt: skip
        scene = Scene(
            simulation=Simulation(fps=60.0, integrator=integrator, drag=3.0, gravity=(0.0, -9.8, 2.0)),
            cloths=[cloth],
            spheres=[Sphere(center=(0.0, 0.75, 0.25), radius=0.2, friction=0.0)],
        )
        sim = Simulator.from_scene(scene, device="cpu")
        sim.step(300)
        runs[integrator] = sim.positions().astype(np.float64)
    rms = np.sqrt(((runs["verlet"] - runs["implicit"]) ** 2).sum(1).mean())
    assert rms < 5e-3, rms
    q = runs["verlet"]
    gap = np.linalg.norm(q - [0.0, 0.75, 0.25], axis=1).min() - 0.2
    assert gap < 0.02  # it rests on the sphere
    assert q[:, 2].max() > 0.1  # and around it, not flat in its plane


def _stiff_cloth(integrator, sphere=False, drag=1.0, frames=150, **simulation):
    """Issue 20's (3) at 12^2: ke 1e5 N/m, kd 10 N s/m, 0.2 kg, hung from two corners (over a sphere and the floor);
    how far its particles moved over the last 0.5 s [m]."""
    stiff = Springs(ke=1e5, kd=10.0)
    cloth = Cloth(
        name="s",
        resolution=(12, 12),
        size=(1.0, 1.0),
        center=(0.0, 1.1, 0.0),
        orientation="xz",
        pin="top-corners",
        mass=0.2,
        stretch=stiff,
        shear=stiff,
        bend=Springs(ke=10.0, kd=0.01),
        thickness=0.01,
    )
    scene = Scene(
        simulation=Simulation(fps=60.0, integrator=integrator, drag=drag, **simulation),
        cloths=[cloth],
        spheres=[Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)] if sphere else [],
        planes=[Plane(friction=0.6)] if sphere else [],
    )
    sim = Simulator.from_scene(scene, device="cpu")
    sim.step(frames - 30)
    before = sim.positions(copy=True)
    sim.step(30)
    return float(np.linalg.norm(sim.positions() - before, axis=1).max()), sim


def test_stiff_cloth_comes_to_rest_at_one_step_a_frame():
    """ke 1e5 at one implicit step a frame (explicit integration needs about 600 substeps), hung from two corners at
    drag 2: over the last 0.5 s of 2.5 s it moves no more than the explicit cloth (+10 mm, the issue's bound; measured
    98.8 mm against 247), and its converged result does not depend on the cap (200 or 1000 sweeps: the same bits).
    Over a sphere and the floor at drag 1 it rests after 4 s like the explicit cloth (+10 mm; measured 2.45 mm against
    2.15), whatever the cap, and a larger cap never makes it worse (before issue 20: 20 mm at 30 sweeps, 239 mm at
    100)."""
    explicit, sim = _stiff_cloth("verlet", drag=2.0)
    assert sim.substeps > 500
    moved, a = _stiff_cloth("implicit", drag=2.0, substeps=1, iterations=200)
    _, b = _stiff_cloth("implicit", drag=2.0, substeps=1, iterations=1000)
    assert moved <= explicit + 0.010, (moved, explicit)
    np.testing.assert_array_equal(a.positions(), b.positions())
    explicit, _ = _stiff_cloth("verlet", sphere=True, frames=270)
    on_sphere = [
        _stiff_cloth("implicit", sphere=True, frames=270, substeps=1, iterations=cap)[0] for cap in (30, 100, 1000)
    ]
    assert max(on_sphere) <= explicit + 0.010, (on_sphere, explicit)
    assert on_sphere[2] <= on_sphere[1] + 1e-4 and on_sphere[1] <= on_sphere[0] + 1e-4, on_sphere


def test_stiff_cloth_rests_without_jitter_or_energy_growth():
    """ke 1e6 N/m and kd 10 N s/m with one step a 60 Hz frame (explicit integration would need ~1000 substeps):
    1000 frames hanging from its top edge. After the first 50 frames (the settling) the total energy never
    exceeds its value then by more than 1e-3 J (the solve's residual; the cloth holds 2.6 J of potential
    energy) and no particle moves faster than 1 mm/s."""
    stiff = Springs(ke=1e6, kd=10.0)
    cloth = Cloth(
        name="s",
        resolution=(10, 10),
        size=(1.0, 1.0),
        center=(0.0, 1.5, 0.0),
        orientation="xy",
        pin="top-edge",
        mass=0.2,
        stretch=stiff,
        shear=stiff,
        bend=Springs(ke=1e3, kd=1.0),
    )
    scene = Scene(simulation=Simulation(fps=60.0, substeps=1, integrator="implicit"), cloths=[cloth])
    sim = Simulator.from_scene(scene, device="cpu")
    m = sim.model
    mass = np.where(m.pinned, 0.0, 1.0 / np.maximum(m.default_inv_mass, 1e-30))
    pairs, rest = m.springs_local, m.rest_length_local
    ke = sim.control.material_ke_host[m.materials_local]

    def energy():
        q, v = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
        length = np.linalg.norm(q[pairs[:, 0]] - q[pairs[:, 1]], axis=1)
        return (
            0.5 * (mass * (v * v).sum(1)).sum() + 0.5 * (ke * (length - rest) ** 2).sum() + 9.8 * (mass * q[:, 1]).sum()
        )

    sim.step(50)
    settled = energy()
    worst, fastest = -np.inf, 0.0
    for _ in range(19):
        sim.step(50)
        worst = max(worst, energy() - settled)
        fastest = max(fastest, float(np.abs(sim.velocities()).max()))
    assert worst <= 1e-3, worst
    assert fastest < 1e-3, fastest
    assert sim.substeps == 1


def _incline(integrator, degrees, mu=0.5, seconds=1.0, kind="mesh"):
    """A small sheet on a plane tilted by ``degrees`` about z (Coulomb friction ``mu``): how far its centre slid down
    the slope in ``seconds`` [m]. ``kind="mesh"``: a triangle mesh laid on the tilted plane; ``"grid"``: a grid cloth
    on a level plane, gravity tilted by ``degrees`` instead (the same incline; a grid cloth lies along the axes)."""
    t = np.radians(degrees)
    thickness = 0.005
    n = 6
    if kind == "grid":
        normal, down = (0.0, 1.0, 0.0), np.array([1.0, 0.0, 0.0])
        gravity = (9.8 * np.sin(t), -9.8 * np.cos(t), 0.0)
        cloth = Cloth(name="patch", resolution=(n, n), size=(0.2, 0.2), center=(0.0, thickness + 1e-4, 0.0),
                      orientation="xz", material="cotton", thickness=thickness)  # fmt: skip
    else:
        normal = (-np.sin(t), np.cos(t), 0.0)
        down = np.array([-np.cos(t), -np.sin(t), 0.0])  # down the slope
        gravity = (0.0, -9.8, 0.0)
        centre = np.array(normal) * (thickness + 1e-4)
        # The sheet in the plane: spanned by the slope's direction and z.
        u, w = np.meshgrid(np.linspace(-0.1, 0.1, n), np.linspace(-0.1, 0.1, n))
        vertices = centre + u.reshape(-1, 1) * (-down) + w.reshape(-1, 1) * np.array([0.0, 0.0, 1.0])
        faces = []
        for j in range(n - 1):
            for i in range(n - 1):
                a = j * n + i
                faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
        cloth = Cloth(name="patch", vertices=vertices, faces=np.array(faces), material="cotton", thickness=thickness)
    scene = Scene(
        simulation=Simulation(fps=60.0, integrator=integrator, gravity=gravity),
        cloths=[cloth],
        planes=[Plane(point=(0.0, 0.0, 0.0), normal=normal, friction=mu)],
    )
    sim = Simulator.from_scene(scene, device="cpu")
    assert (sim.model.grid is not None) == (kind == "grid")
    start = sim.positions(copy=True).mean(0)
    sim.step(round(60 * seconds))
    return float(np.dot(sim.positions().mean(0) - start, down))


@pytest.mark.parametrize("kind", ["mesh", "grid"])
@pytest.mark.parametrize("integrator", ["verlet", "implicit"])
def test_friction_holds_below_the_friction_angle_and_lets_go_above(integrator, kind):
    """A patch of cotton on an incline with mu 0.5 (friction angle 26.6 degrees): at 20 degrees it stays (under
    2 mm in a second: the implicit integrator's friction is IPC's, which lets a static contact creep at most 1 mm/s);
    at 35 degrees it slides as Coulomb friction has it, ``g (sin t - mu cos t) t^2 / 2`` = 0.80 m in a second, within
    15% (the patch's own drag-free slide; the start settles onto the plane). A mesh patch and a grid one: the grid's
    multigrid correction solves a free cloth's translation on its coarsest grid (without it the implicit grid patch
    slid 0.12 m)."""
    assert abs(_incline(integrator, 20.0, kind=kind)) < 2e-3
    slid = _incline(integrator, 35.0, kind=kind)
    t = np.radians(35.0)
    expected = 0.5 * 9.8 * (np.sin(t) - 0.5 * np.cos(t))
    assert slid == pytest.approx(expected, rel=0.15), (slid, expected)


def test_a_mesh_cloth_falls_freely():
    """A mesh cloth (no grid of particles: its correction between sweeps is the V-cycle on a grid laid over its flat
    rest shape, ``test_mesh_multigrid.py``) of stiff cotton in free fall for half a second falls as far as the explicit
    solver's (backward Euler's first step lags gravity by one step of motion, 2% here), within 1 cm; a residual of the
    sweeps alone let it hover, falling a quarter as far."""
    n = 12
    x, w = np.meshgrid(np.linspace(-0.5, 0.5, n), np.linspace(-0.5, 0.5, n))
    vertices = np.stack([x.ravel(), np.full(n * n, 2.0), w.ravel()], 1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    fell = {}
    for integrator in ("verlet", "implicit"):
        cloth = Cloth(name="m", vertices=vertices, faces=np.array(faces), material="cotton")
        sim = Simulator.from_scene(Scene(simulation=Simulation(integrator=integrator), cloths=[cloth]), device="cpu")
        assert sim.model.grid is None
        y0 = sim.positions()[:, 1].mean()
        sim.step(30)
        fell[integrator] = float(y0 - sim.positions()[:, 1].mean())
    assert fell["verlet"] == pytest.approx(0.5 * 9.8 * 0.25, rel=0.02)
    assert abs(fell["implicit"] - fell["verlet"]) < 0.01 + 0.02 * fell["verlet"], fell


def _free_fall(scheme: str, steps: int, h: float, g: float = 9.8) -> float:
    """How far a scheme's ``steps`` steps of length ``h`` fall from rest (at rest before, too): backward Euler's
    ``x_{n+1} - 2 x_n + x_{n-1} = g h^2``, BDF2's ``2 x_{n+1} - 5 x_n + 4 x_{n-1} - x_{n-2} = g h^2`` (float64)."""
    x = [0.0, 0.0, 0.0]
    for _ in range(steps):
        if scheme == "euler":
            x.append(2.0 * x[-1] - x[-2] + g * h * h)
        else:
            x.append((5.0 * x[-1] - 4.0 * x[-2] + x[-3] + g * h * h) / 2.0)
    return x[-1]


@pytest.mark.parametrize("scheme", ["euler", "bdf2"])
def test_short_substeps_keep_their_motion(scheme):
    """A substep's motion below float32's resolution of the cloth's coordinates is kept in its velocity: cotton at 2 m
    in free fall at 1000 substeps a frame (gravity's ``g h^2`` is 2.7 nm a substep, a ninetieth of the resolution at
    2 m) falls in 0.1 s what the scheme's N steps give (backward Euler's ``g t^2 / 2 (1 + 1/N)``; BDF2's, from rest,
    about half a step late), within 0.2%, as at 4 substeps (backward Euler measured 4e-6 and 3.7e-4 short; at 1000
    substeps the positions trail the displacements by about a step's gravity, since a sweep's sub-ulp step is kept in
    the displacement, not in the position); with the target and the motion taken as differences of positions it
    stood still (0.0 m)."""
    fell = {}
    for substeps in (4, 1000):
        cloth = Cloth(name="sheet", resolution=(6, 6), size=(1.0, 1.0), center=(0.0, 2.0, 0.0), orientation="xz",
                      material="cotton")  # fmt: skip
        scene = Scene(simulation=Simulation(integrator="implicit", substeps=substeps, scheme=scheme), cloths=[cloth])
        sim = Simulator.from_scene(scene, device="cpu")
        y0 = sim.positions()[:, 1].mean()
        sim.step(6)
        fell[substeps] = float(y0 - sim.positions()[:, 1].mean())
    assert _free_fall("euler", 24, 0.1 / 24) == pytest.approx(0.5 * 9.8 * 0.1**2 * (1.0 + 1.0 / 24))
    for substeps, distance in fell.items():
        assert distance == pytest.approx(_free_fall(scheme, 6 * substeps, 0.1 / (6 * substeps)), rel=2e-3), fell


def _settled(integrator, device, worlds=1, colliders=False, **kwargs):
    # Vertical and pinned along its top edge: one equilibrium (a sheet hung from two corners can buckle
    # either way along its free top edge).
    cloth = grid_cloth(10, pin="top-edge", orientation="xy", center=(0.0, 1.0, 0.0))
    spheres = [Sphere(center=(0.0, 0.5, 0.0), radius=0.25)] if colliders else []
    model = model_of([cloth], device, spheres=spheres, planes=[Plane()] if colliders else [], worlds=worlds)
    sim = Simulator(model, fps=60.0, drag=2.0, integrator=integrator, **kwargs)
    sim.step(300)
    return sim


def test_settles_where_the_explicit_solver_settles(device):
    """A static equilibrium does not depend on the integrator: a sheet hanging from its top edge settles to the
    explicit solver's shape within 1 mm (frictionless and with one equilibrium: with friction the rest state
    depends on the path, which backward Euler's damping changes). At tolerance 1e-3 the shapes agree to 0.01 mm on
    the CPU; 1e-4 is below float32's floor at rest (567 of 600 substeps stopped at the sweep cap, 12 s for the same
    shape)."""
    explicit = _settled("verlet", device).positions()
    implicit = _settled("implicit", device, tolerance=1e-3).positions()
    assert np.abs(implicit - explicit).max() < 1e-3
    model = model_of([grid_cloth(10, pin="top-edge", orientation="xy", center=(0.0, 1.0, 0.0))], device)
    assert np.abs(explicit - model.initial_q).max() > 2e-3  # gravity stretched it (3 mm): an equilibrium to match


def test_no_particle_ends_inside_a_collider(device):
    """Dropped onto a sphere and the floor, one step a frame: every particle ends every frame outside both by
    its thickness (float32 slack 1e-5 m)."""
    cloth = grid_cloth(10, center=(0.0, 0.9, 0.0))
    model = model_of([cloth], device, spheres=[Sphere(center=(0.0, 0.5, 0.0), radius=0.25)], planes=[Plane()])
    sim = Simulator(model, fps=60.0, integrator="implicit")
    for _ in range(60):
        sim.step()
        q = sim.positions()
        assert np.linalg.norm(q - [0.0, 0.5, 0.0], axis=1).min() >= 0.26 - 1e-5
        assert q[:, 1].min() >= 0.01 - 1e-5
    assert q[:, 1].max() < 0.85  # it fell from 0.9 m onto the sphere (top at 0.75 m): edges droop, flaps may stand


def test_batch_copies_are_independent_and_deterministic():
    """Copy 0 of a batch equals the single run bitwise (copies share no work, and each stops sweeping at its own
    tolerance), and two runs are identical."""
    single = _settled("implicit", "cpu").positions()
    batch = _settled("implicit", "cpu", worlds=3).positions().reshape(3, -1, 3)
    np.testing.assert_array_equal(batch[0], single)
    np.testing.assert_array_equal(batch[2], single)
    np.testing.assert_array_equal(_settled("implicit", "cpu").positions(), single)


def test_a_stiffer_copy_sweeps_longer_without_changing_the_others():
    """Two copies, one stiff: each converges on its own (sweeps counted per copy), and the soft copy's bits are the
    single soft run's."""
    cloth = grid_cloth(8, pin="top-corners")

    def run(ke):
        model = model_of([cloth], "cpu", worlds=len(ke))
        sim = Simulator(model, fps=60.0, integrator="implicit", per_world={"cloth.sheet.stretch.ke": ke})
        sim.step(20)
        return sim

    single = run([1000.0]).positions()
    batch = run([1000.0, 1e5])
    np.testing.assert_array_equal(batch.positions()[0], single)
    counters = batch.solver.solve.counters.numpy()
    assert counters[1, 1] > counters[0, 1]  # the stiff copy took more sweeps


def test_integrator_choice_is_checked():
    model = model_of([grid_cloth(4)], "cpu")
    with pytest.raises(SceneError, match="integrator: must be one of verlet, implicit"):
        Simulator(model, integrator="euler")
    with pytest.raises(SceneError, match="'gather' is not a solver of the 'implicit' integrator"):
        Simulator(model, integrator="implicit", method="gather")
    with pytest.raises(SceneError, match="simulation.integrator"):
        from cloth_warp.scene import scene_from_dict

        scene_from_dict({"simulation": {"integrator": "rk4"}, "cloth": [{"name": "c"}]})
    with pytest.raises(SceneError, match="tolerance"):
        Simulator(model, integrator="implicit", tolerance=0.0)
    with pytest.raises(SceneError, match="simulation.tolerance"):
        from cloth_warp.scene import scene_from_dict

        scene_from_dict({"simulation": {"tolerance": -1}, "cloth": [{"name": "c"}]})
    with pytest.raises(SceneError, match="scheme"):
        Simulator(model, integrator="implicit", scheme="bdf3")
    with pytest.raises(SceneError, match="simulation.scheme"):
        from cloth_warp.scene import scene_from_dict

        scene_from_dict({"simulation": {"scheme": "rk4"}, "cloth": [{"name": "c"}]})
    summary = Simulator(model, integrator="implicit", substeps=1).stability_summary()
    assert "no stability limit" in summary and "auto keeps backward Euler's under 5%" in summary
    assert "of the step's motion" in summary and "(backward Euler by" in summary
    assert "(BDF2 by" in Simulator(model, integrator="implicit", substeps=1, scheme="bdf2").stability_summary()


def test_convergence_is_reported_and_the_cap_warned_about():
    """``convergence()`` counts the substeps and sweeps and the residual each ended at; a cap too low to reach the
    tolerance is counted and warned about (as strain limiting's cap is)."""
    model = model_of([grid_cloth(8, pin="top-corners")], "cpu")
    sim = Simulator(model, fps=60.0, substeps=2, integrator="implicit")
    sim.step(10)
    c = sim.convergence()
    assert c.steps == 20 and c.capped == 0 and c.sweeps >= 20
    assert c.worst_residual <= c.tolerance and not sim.warnings()
    assert "sweeps a substep" in c.describe()
    capped = Simulator(model, fps=60.0, substeps=2, integrator="implicit", iterations=1, tolerance=1e-9)
    capped.step(5)
    assert capped.convergence().capped == 10
    assert any("stopped at its cap (1 sweeps) in 10 of 10 substeps" in w for w in capped.warnings())
    assert Simulator(model, fps=60.0).convergence() is None  # explicit: nothing to report


def test_auto_substeps_keep_the_swing_loss_under_five_percent_a_second():
    """substeps = "auto" for the implicit integrator is chosen by accuracy: backward Euler's damping of a whole-
    cloth swing (w^2 = g / L) stays under 5% a second, checked on the damped oscillator's exact per-step ratio
    1 / sqrt(1 + (w h)^2) raised to the steps of a second."""

    for size in (0.25, 1.0, 4.0):
        model = model_of([grid_cloth(4, size=(size, size))], "cpu")
        sim = Simulator(model, fps=60.0, integrator="implicit")
        w2 = 9.8 / size
        h = sim.dt
        per_second = (1.0 + w2 * h * h) ** (-0.5 / h)
        assert 1.0 - per_second <= 0.05
        if sim.substeps > 1:  # and one substep fewer would not do
            h = sim.frame_dt / (sim.substeps - 1)
            assert 1.0 - (1.0 + w2 * h * h) ** (-0.5 / h) > 0.05 * 0.99


def test_auto_substeps_follow_the_cloths_reach_from_its_pins():
    """The swing's length is the cloth's reach from its pins where that is shorter than its extent: a 1 m sheet held
    along its middle row swings as a 0.5 m pendulum (its free edges 0.5 m from the row), an unpinned one and one held
    at its top corners (its bottom centre 1.12 m from them) by their 1 m extent; each count is the fewest substeps
    that keep the loss of that swing under 5% a second."""
    from cloth_warp.solvers.implicit import SWING_LOSS, reach_from_pins

    n = 9
    u, w = np.meshgrid(np.linspace(0.0, 1.0, n), np.linspace(0.0, 1.0, n))
    vertices = np.stack([u.ravel(), np.full(n * n, 1.0), w.ravel()], 1)
    faces = [[a, a + 1, a + n + 1] for a in range(n * n - n) if a % n < n - 1]
    faces += [[a, a + n + 1, a + n] for a in range(n * n - n) if a % n < n - 1]
    middle = [[k] for k in range(n * n) if k // n == n // 2]
    corners = [[n * n - n], [n * n - 1]]
    for pin, length in ((middle, 0.5), ([], 1.0), (corners, 1.0)):
        cloth = Cloth(name="c", vertices=vertices, faces=np.array(faces), material="cotton", pin=pin)
        sim = Simulator.from_scene(Scene(simulation=Simulation(integrator="implicit"), cloths=[cloth]), device="cpu")
        report = sim.solver.analyze(sim.control, sim.frame_dt, None)
        assert report.swing_length == pytest.approx(length, rel=1e-6), (pin, report.swing_length)
        h = 2.0 * -np.log(1.0 - SWING_LOSS) * length / 9.8
        assert sim.substeps == report.auto_substeps == int(np.ceil(sim.frame_dt / h - 1e-9))
    pinned = np.zeros(n * n, bool)
    pinned[[k[0] for k in corners]] = True
    assert reach_from_pins(vertices, pinned) == pytest.approx(np.hypot(0.5, 1.0), rel=1e-9)


@pytest.mark.parametrize("self_collision", [False, True])
def test_cpu_frame_in_one_launch_equals_the_stage_launches(self_collision):
    """On the CPU device a frame (a substep, or a round of sweeps with self-contact) runs in one launch, looping over
    the same stage functions as the launches (begin, colour sweeps, multiplier updates, the multigrid correction and
    its line search, checks, end) in the same order: the same bits as a launch a stage."""
    runs = []
    for one_launch in (True, False):
        cloth = grid_cloth(8, pin="top-corners", max_strain=0.05)
        model = model_of([cloth], "cpu", spheres=[Sphere(center=(0.0, 0.5, 0.0), radius=0.25)], planes=[Plane()])
        sim = Simulator(model, fps=60.0, integrator="implicit", self_collision=self_collision)
        sim.solver.serial = one_launch
        sim.step(20)
        runs.append(sim.positions())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[0] - model.initial_q).max() > 0.1


def test_tolerance_from_a_scene_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[simulation]\nintegrator = "implicit"\ntolerance = 1e-3\niterations = 50\n[[cloth]]\nname = "c"\n')
    sim = Simulator.from_scene(cw.load_scene(str(path)), device="cpu")
    assert sim.solver.tolerance == 1e-3 and sim.solver.iterations == 50

"""Every way of computing a substep gives the same motion: atomic (reference design), gather, serial (CPU)."""

import numpy as np
import pytest
from helpers import grid_cloth, model_of

import cloth_warp as cw
from cloth_warp import Plane, SceneError, Simulator, Sphere
from cloth_warp.solvers.verlet import AtomicSolver


def _methods(device):
    return ["atomic", "gather"] + ([] if device.startswith("cuda") else ["serial"])


def _run(device, method, frames, collide):
    spheres = [Sphere(center=(0.0, 0.4, 0.0), radius=0.3)] if collide else []
    planes = [Plane()] if collide else []
    cloth = grid_cloth(12, center=(0.0, 1.0, 0.0), pin="top-corners", thickness=0.01)
    sim = Simulator(model_of([cloth], device, spheres=spheres, planes=planes, worlds=3), fps=60.0, method=method)
    sim.step(frames)
    return sim.positions()


@pytest.mark.parametrize("collide", [False, True])
def test_methods_agree(device, collide):
    # The methods add the same spring forces in different orders: float32 rounding differs at 1e-7 and
    # grows, slowly while the cloth swings freely, fast once contacts branch. Compare after 20 frames
    # free and 8 with contacts (the cloth reaches the sphere at frame ~6), at 1e-4 m.
    frames = 8 if collide else 20
    results = {m: _run(device, m, frames, collide) for m in _methods(device)}
    first = results["atomic"]
    assert np.abs(first - _run(device, "atomic", 0, collide)).max() > 0.01  # it moved
    for method, q in results.items():
        np.testing.assert_allclose(q, first, atol=1e-4, err_msg=method)


def test_gather_forces_equal_atomic_forces(device):
    """One force evaluation, no integration: gather and atomic give the same forces."""
    cloth = grid_cloth(8)
    model = model_of([cloth], device, worlds=2)
    rng = np.random.default_rng(3)
    state = model.state()
    state.particle_q.assign(model.initial_q + rng.normal(0, 0.01, model.initial_q.shape).astype(np.float32))
    state.particle_dq.assign(rng.normal(0, 1e-4, model.initial_q.shape).astype(np.float32))
    dt = 1e-3
    # Gather with zero gravity: the displacement change is (f / m) dt^2.
    sim = Simulator(model, fps=1.0 / dt, substeps=1, gravity=(0.0, 0.0, 0.0), allow_unstable=True, method="gather")
    f_atomic = AtomicSolver(model, sim.control).forces(state, dt)
    out = model.state()
    sim.solver.step(state, out, sim.control, sim.contacts, dt)
    dq0 = state.particle_dq.numpy()
    f_gather = (out.particle_dq.numpy() - dq0) / (dt * dt) / model.default_inv_mass[:, None]
    np.testing.assert_allclose(f_gather, f_atomic, rtol=1e-3, atol=1e-3 * np.abs(f_atomic).max())


def test_method_choice_is_checked():
    model = model_of([grid_cloth(4)], "cpu")
    with pytest.raises(SceneError, match="method: must be one of"):
        Simulator(model, method="fast")
    assert Simulator(model).method == "serial"


@pytest.mark.parametrize("resolution", [(9, 7), (2, 5)])
def test_grid_layout_matches_rows(device, resolution):
    """The implicit grid layout gives the motion of the spring lists. The gather kernels visit a particle's
    springs in the order of its rows either way, so they agree to the last bit where the compiler keeps
    the order (1e-6 m allows for fused multiply-adds differing between the two code paths). The serial CPU
    kernel adds the springs in another order with the grid (particle by particle, not spring by spring):
    float32 rounding then differs: 1.3e-7 m measured after 12 frames with contacts, checked at 1e-5 m."""

    def run(method, layout):
        # Three spring kinds of different stiffness, unequal spacing along i and j: six rest lengths.
        cloth = grid_cloth(resolution=resolution, size=(0.8, 0.6), pin="top-corners", center=(0.0, 0.8, 0.0))
        model = model_of([cloth], device, spheres=[Sphere(center=(0.0, 0.4, 0.0), radius=0.3)], worlds=2)
        sim = Simulator(model, fps=60.0, method=method, layout=layout)
        sim.step(12)
        return sim.solver.layout == "grid", sim.positions()

    grid, q_grid = run("gather", "auto")
    rows, q_rows = run("gather", "rows")
    assert grid and not rows
    np.testing.assert_allclose(q_grid, q_rows, rtol=0, atol=1e-6)
    assert np.abs(q_rows[0] - q_rows[0, 0]).max() > 0.1  # it moved and deformed
    if device == "cpu":
        np.testing.assert_allclose(run("serial", "auto")[1], run("serial", "rows")[1], rtol=0, atol=1e-5)
        np.testing.assert_allclose(run("serial", "auto")[1], q_rows, rtol=0, atol=1e-5)


def test_grid_layout_needs_one_uniform_grid(device):
    cloth = grid_cloth(6)
    assert Simulator(model_of([cloth], device), method="gather").solver.layout == "grid"
    two = model_of([grid_cloth(4, name="a"), grid_cloth(4, name="b", center=(0, 2, 0))], device)
    assert two.grid is None
    assert Simulator(two, method="gather").solver.layout == "rows"  # two cloths a world


def test_serial_grid_frame_makes_no_spring_lists():
    """The serial CPU frame of a grid cloth reads the grid's fixed neighbours, so the per-spring arrays are
    never made; a world of two cloths reads them. Both still move (the serial kernels ran)."""
    grid = model_of([grid_cloth(6)], "cpu")
    two = model_of([grid_cloth(4, name="a"), grid_cloth(4, name="b", center=(0, 2, 0))], "cpu")
    for model, lists in ((grid, False), (two, True)):
        sim = Simulator(model, fps=60.0)
        sim.step(3)
        assert sim.method == "serial"
        assert (sim.solver.springs.lists.indices.shape[0] > 0) == lists
        assert np.abs(sim.positions() - model.initial_q).max() > 1e-3


def test_serial_frame_equals_the_stage_launches():
    """The serial frame (one launch a frame) and the atomic solver (a launch a stage) run the same list of stages,
    so on the CPU device, whose launches run their threads in order, they give the same bits: spring lists (two
    cloths a world), the bending operator (a material), wind with gusts, a handle, a sphere and a floor, two worlds.
    The substep count is a power of two: ``dt`` computed on the host (the launches) and in the kernel (the frame) is
    then the same float32."""

    def run(method):
        handle = cw.Handle(name="h", vertices=[[0, 5], [5, 5]], keyframes=[[0.0, [0, 0, 0]], [0.1, [0.05, -0.1, 0]]])
        cloths = [
            cw.Cloth(name="a", resolution=(6, 6), size=(0.5, 0.5), center=(0.0, 0.9, 0.0), orientation="xy",
                     material="cotton", handles=[handle], thickness=0.01),
            cw.Cloth(name="b", resolution=(5, 4), size=(0.4, 0.3), center=(0.1, 1.3, 0.1), pin="corners",
                     thickness=0.01),
        ]  # fmt: skip
        scene = cw.Scene(
            simulation=cw.Simulation(fps=60, substeps=128, wind=(0.5, 0.0, -3.0), turbulence=0.3, drag=0.2),
            cloths=cloths,
            spheres=[cw.Sphere(center=(0.0, 0.5, 0.05), radius=0.25, friction=0.4)],
            planes=[cw.Plane(friction=0.5)],
        )
        sim = cw.Simulator.from_scene(scene, device="cpu", worlds=2, method=method)
        sim.set("simulation.wind", (0.0, 0.0, 0.0), world=1)  # a calm copy beside a windy one
        sim.step(4)
        return sim, sim.positions(), sim.velocities(flat=True)

    serial, q_serial, v_serial = run("serial")
    atomic, q_atomic, v_atomic = run("atomic")
    assert serial.solver.layout == atomic.solver.layout == "springs" and serial.solver.fuses_frames(serial.contacts)
    assert np.abs(q_serial - serial.model.initial_q.reshape(q_serial.shape)).max() > 0.01  # it moved
    np.testing.assert_array_equal(q_serial, q_atomic)
    np.testing.assert_array_equal(v_serial, v_atomic)

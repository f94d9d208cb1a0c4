"""Handles: held vertices follow their path exactly, a released cloth falls freely, Python moves them frame by frame.

References: the path is the scene's keyframes, evaluated here in float64 (``Keyframes``, rotation about the pivot
then translation) and rounded to float32 as the device holds it; free fall is ``g`` (9.8 m/s^2) with no drag and no
collider, the springs' forces summing to zero over the cloth (``FALL_TOL``: float32 sums of opposite spring forces,
measured 3e-6 relative).
"""

import numpy as np
import pytest

from cloth_warp import Cloth, Handle, Scene, SceneError, Simulation, Simulator, Springs
from cloth_warp.motion import Keyframes, quat_from_euler, quat_rotate
from cloth_warp.scene import Batch

FALL_TOL = 1e-3
"""Relative: the centre of mass's acceleration after the release against g."""
IMPLICIT_FALL_TOL = 1e-3
"""The same for the implicit integrator at the tolerances of ``IMPLICIT_TOLERANCE`` (measured 9.7998 m/s^2 backward
Euler, 9.8003 BDF2); its solve stops at its tolerance, where the springs' forces sum to zero only as far as it
converged."""
IMPLICIT_TOLERANCE = {"euler": 0.01, "bdf2": 0.003}
"""BDF2 to a tighter tolerance: its gravity adds ``g h^2 / 2`` a step, half backward Euler's, and the tolerance is
relative to the step's motion, so the same tolerance leaves about twice the shortfall of the fall (at 0.01: 9.7899
m/s^2, 0.103%)."""

PATH = [[0.0, [0.0, 0.0, 0.0]], [0.5, [0.3, 0.2, 0.0]], [1.0, [0.6, 0.0, 0.3], [0.0, 45.0, 0.0]]]


def _methods(device):
    return ["gather"] if device.startswith("cuda") else ["serial", "gather", "atomic"]


def _carried(n=12, release=1.2, keyframes=PATH, **handle):
    return Cloth(
        name="sheet",
        resolution=(n, n),
        size=(0.5, 0.5),
        center=(0.0, 1.0, 0.0),
        orientation="xy",
        mass=0.05,
        thickness=0.01,
        stretch=Springs(ke=200.0, kd=0.01),
        shear=Springs(ke=100.0, kd=0.01),
        bend=Springs(ke=0.5, kd=0.001),
        handles=[
            Handle(name="grip", vertices=[[0, n - 1], [n - 1, n - 1]], keyframes=keyframes, release=release, **handle)
        ],
    )


def test_carried_by_two_corners_along_a_path_then_let_go(device):
    """Two corners carried along a path (translating, then turning 45 degrees about their midpoint): at the end of
    every frame they are exactly at the path's point, moving at its velocity; released at 1.2 s the cloth falls at g."""
    for method in _methods(device):
        sim = Simulator.from_scene(
            Scene(simulation=Simulation(fps=60.0), cloths=[_carried()]), device=device, method=method
        )
        rest = sim.model.initial_q[[11 * 12, 11 * 12 + 11]].astype(np.float64)
        pivot = rest.mean(axis=0)
        path = Keyframes([(k[0], k[1], k[2] if len(k) > 2 else None) for k in PATH])
        com = []
        for _ in range(120):
            sim.step()
            q = sim.positions()
            if sim.time <= 1.2 + 1e-9:
                translation, rotation = path.at(sim.time)
                expected = (pivot + quat_rotate(rotation, rest - pivot) + translation).astype(np.float32)
                assert np.array_equal(q[[132, 143]], expected), (method, sim.frame)
                if 0.55 < sim.time < 0.95:  # on the second leg: constant velocity of the translation and the turn
                    v = sim.velocities()[[132, 143]]
                    t1 = sim.time
                    ahead = pivot + quat_rotate(path.at(t1 + 1e-4)[1], rest - pivot) + path.at(t1 + 1e-4)[0]
                    behind = pivot + quat_rotate(path.at(t1 - 1e-4)[1], rest - pivot) + path.at(t1 - 1e-4)[0]
                    np.testing.assert_allclose(v, (ahead - behind) / 2e-4, atol=2e-2)
            com.append(q[:, 1].mean())
        # After the release the centre of mass falls at g: its second differences over 10 frames (frames 100-120).
        h = 10 / 60.0
        acceleration = (com[-1] - 2 * com[-11] + com[-21]) / h**2
        assert abs(acceleration + 9.8) < FALL_TOL * 9.8, (method, acceleration)


@pytest.mark.parametrize("scheme", ["euler", "bdf2"])
def test_implicit_handles_follow_the_path(device, scheme):
    """The implicit integrator holds a handle's vertices at the target of each substep's end: on the path, bit for
    bit, at every frame, moving at its velocity; released, the cloth's centre of mass falls at g (either scheme's
    momentum is exact where the solve converges: at ``IMPLICIT_TOLERANCE``, ``IMPLICIT_FALL_TOL``; at the default 0.03
    the sweeps stop with about 2% of each substep's ``g h^2`` still to go, README "The implicit integrator")."""
    simulation = Simulation(fps=60.0, integrator="implicit", tolerance=IMPLICIT_TOLERANCE[scheme], scheme=scheme)
    scene = Scene(simulation=simulation, cloths=[_carried(8, release=0.5)])
    sim = Simulator.from_scene(scene, device=device)
    held = sim.model.handles[0]
    com = []
    for _ in range(60):
        before = sim.time
        sim.step()
        if sim.time <= 0.5 + 1e-9:
            np.testing.assert_array_equal(sim.positions()[held.particles], held.targets(sim.time).astype(np.float32))
            path_velocity = (held.targets(sim.time) - held.targets(before)) / (sim.time - before)
            np.testing.assert_allclose(sim.velocities()[held.particles], path_velocity, rtol=1e-3, atol=1e-3)
        else:
            com.append(sim.positions().astype(np.float64).mean(axis=0))
    acceleration = np.diff(np.array(com)[-12:, 1], 2).mean() * 60.0**2
    assert abs(acceleration + 9.8) < IMPLICIT_FALL_TOL * 9.8, acceleration


def test_python_moves_a_handle_frame_by_frame(device):
    """A control loop: set_handle sends the corners somewhere at each frame's end; set_handle_targets each corner to
    a point of its own; the frame in between moves them linearly, no jump."""
    sim = Simulator.from_scene(
        Scene(simulation=Simulation(fps=60.0), cloths=[_carried(8, release=None, keyframes=None)]), device=device
    )
    held = sim.model.handles[0].particles
    rest = sim.model.initial_q[held].astype(np.float64)
    for k in range(1, 11):
        sim.set_handle("sheet", "grip", (0.01 * k, 0.0, 0.0))
        sim.step()
        np.testing.assert_array_equal(sim.positions()[held], (rest + [0.01 * k, 0.0, 0.0]).astype(np.float32))
        np.testing.assert_allclose(sim.velocities()[held][:, 0], 0.6, rtol=1e-3)  # 1 cm a frame at 60 fps
    targets = rest + [[0.1, 0.1, 0.0], [0.2, -0.1, 0.05]]
    sim.set_handle_targets("sheet", "grip", targets)
    sim.step()
    np.testing.assert_array_equal(sim.positions()[held], targets.astype(np.float32))
    np.testing.assert_array_equal(sim.handle_targets("sheet", "grip"), targets)
    # Turned 90 degrees about the pivot (the corners' midpoint) and moved up.
    sim.set_handle("sheet", "grip", (0.0, 0.1, 0.0), rotation=(0.0, 90.0, 0.0))
    sim.step()
    pivot = rest.mean(axis=0)
    turned = pivot + quat_rotate(quat_from_euler((0.0, 90.0, 0.0)), rest - pivot) + [0.0, 0.1, 0.0]
    np.testing.assert_allclose(sim.positions()[held], turned, atol=1e-6)
    with pytest.raises(SceneError, match="no handle 'nope'"):
        sim.set_handle("sheet", "nope", (0.0, 0.0, 0.0))
    with pytest.raises(SceneError, match="targets"):
        sim.set_handle_targets("sheet", "grip", np.zeros((3, 3)))


def test_handles_vary_per_copy(device):
    """A batch's copies carry their handles with their own offsets and let go at their own times."""
    vary = {
        "cloth.sheet.handle.grip.translate": [[0.0, 0.0, 0.0], [0.0, 0.3, 0.0]],
        "cloth.sheet.handle.grip.release": [0.5, 2.0],
    }
    scene = Scene(simulation=Simulation(fps=60.0), cloths=[_carried(8)], batch=Batch(count=2, vary=vary))
    sim = Simulator.from_scene(scene, device=device)
    sim.step(20)
    q = sim.positions("sheet")
    held = sim.model.handles[0]
    np.testing.assert_array_equal(q[0][held.particles], held.targets(sim.time).astype(np.float32))
    np.testing.assert_array_equal(q[1][held.particles], held.targets(sim.time, (0.0, 0.3, 0.0)).astype(np.float32))
    sim.step(40)  # copy 0 let go at 0.5 s, copy 1 holds until 2 s
    q = sim.positions("sheet")
    assert not np.array_equal(q[0][held.particles], held.targets(sim.time).astype(np.float32))
    np.testing.assert_array_equal(q[1][held.particles], held.targets(sim.time, (0.0, 0.3, 0.0)).astype(np.float32))

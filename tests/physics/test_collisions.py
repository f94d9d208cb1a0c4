"""Collisions: nothing ends a substep inside a collider; cloth comes to rest on a sphere; a box holds it."""

import numpy as np
from helpers import grid_cloth, model_of, per_substep_simulator

from cloth_warp import Box, Plane, Simulator, Sphere

# Positions are float32 near 1 m: a particle pushed exactly to the surface may sit one rounding step
# (about 1e-7 m) inside it; 1e-6 m leaves room for the sqrt in the distance.
SURFACE_TOL = 1e-6


def _sphere_gap(q, center, radius, thickness):
    return np.linalg.norm(q - np.asarray(center), axis=1) - (radius + thickness)


def test_nothing_inside_sphere_or_behind_plane_after_any_substep(device):
    cloth = grid_cloth(12, center=(0.0, 0.9, 0.0), thickness=0.01)
    sphere = Sphere(center=(0.1, 0.5, 0.0), radius=0.25, friction=0.3)
    floor = Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0))
    tilted = Plane(point=(0.0, 0.1, 0.0), normal=(0.3, 1.0, 0.0))
    model = model_of([cloth], device, spheres=[sphere], planes=[floor, tilted])
    sim = per_substep_simulator(model, 20)
    n_tilted = np.asarray(tilted.normal)
    touched = 0
    for _ in range(20 * 90):  # 1.5 s, every substep
        sim.step()
        q = sim.positions()
        gap = _sphere_gap(q, sphere.center, sphere.radius, 0.01)
        assert gap.min() >= -SURFACE_TOL
        assert (q[:, 1] - 0.01).min() >= -SURFACE_TOL
        assert ((q - tilted.point) @ n_tilted - 0.01).min() >= -SURFACE_TOL
        touched += int((gap < 1e-3).any())
    assert touched > 100  # the cloth really lay on the sphere


def test_cloth_dropped_on_sphere_comes_to_rest_on_it(device):
    cloth = grid_cloth(12, center=(0.0, 0.9, 0.0), size=(0.8, 0.8), thickness=0.01)
    sphere = Sphere(center=(0.0, 0.4, 0.0), radius=0.3, friction=0.8)
    model = model_of([cloth], device, spheres=[sphere])
    sim = Simulator(model, fps=60.0, drag=1.0)
    sim.step(240)  # 4 s
    q = sim.positions()
    v = sim.velocities()
    # At rest: drag and friction have taken out the fall (the cloth hit at ~2 m/s); 1 cm/s RMS is still.
    assert np.sqrt((v**2).sum(1).mean()) < 0.01
    # Resting on the sphere: the middle sits on top of it, at radius + thickness.
    top = q[np.argmax(q[:, 1])]
    assert np.linalg.norm(top - sphere.center) - 0.31 < 2e-3
    assert np.abs(top[[0, 2]]).max() < 0.1
    # Draped: the edges hang below the sphere's equator, and nothing went inside it.
    assert q[:, 1].min() < sphere.center[1]
    assert _sphere_gap(q, sphere.center, sphere.radius, 0.01).min() >= -SURFACE_TOL


def test_cloth_dropped_into_box_stays_inside(device):
    box = Box(min=(-0.5, 0.0, -0.5), max=(0.5, 1.5, 0.5), friction=0.5, restitution=0.2)
    cloth = grid_cloth(12, center=(0.2, 1.0, 0.0), size=(1.2, 1.2), thickness=0.01, velocity=(1.0, 0.0, 0.5))
    model = model_of([cloth], device, box=box)
    sim = per_substep_simulator(model, 20)
    for _ in range(20 * 60):
        sim.step()
        q = sim.positions()
        assert (q - np.asarray(box.min) - 0.01).min() >= -SURFACE_TOL
        assert (np.asarray(box.max) - q - 0.01).min() >= -SURFACE_TOL
    # It fell to the floor (wider than the box, it leans on the walls, held up there by friction).
    assert q[:, 1].min() <= 0.01 + 1e-4
    assert q[:, 1].mean() < 0.6


def test_restitution_bounces_and_friction_stops_sliding(device):
    """A falling cloth keeps `restitution` of its impact speed; friction stops a sliding one within mu g t."""
    speeds = {}
    for e in (0.0, 0.8):
        cloth = grid_cloth(4, center=(0.0, 0.5, 0.0), thickness=0.0)
        floor = Plane(restitution=e, friction=0.0)
        sim = per_substep_simulator(model_of([cloth], device, planes=[floor]), 20, gravity=(0.0, -9.8, 0.0))
        vy = []
        for _ in range(20 * 30):
            sim.step()
            vy.append(sim.velocities()[:, 1].mean())
        speeds[e] = max(vy)
    impact = np.sqrt(2 * 9.8 * 0.5)
    assert speeds[0.0] < 0.05 * impact
    # The bounce keeps e times the impact speed; the substep that hits loses up to g dt on the way.
    assert abs(speeds[0.8] - 0.8 * impact) < 0.03 * impact

    cloth = grid_cloth(4, center=(0.0, 0.0, 0.0), thickness=0.0, velocity=(1.0, 0.0, 0.0))
    floor = Plane(friction=0.5)
    sim = Simulator(model_of([cloth], device, planes=[floor]), fps=60.0)
    sim.step(6)  # 0.1 s of sliding at mu g = 4.9 m/s^2 takes 0.49 m/s off
    vx = sim.velocities()[:, 0].mean()
    assert abs(vx - (1.0 - 0.5 * 9.8 * 0.1)) < 0.03
    sim.step(30)
    assert abs(sim.velocities()[:, 0]).max() < 1e-3


def test_moving_sphere_follows_keyframes_and_pushes_cloth(device):
    """A sphere on keyframes sweeps through a hanging curtain: it pushes the cloth, never enters it."""
    curtain = grid_cloth(10, center=(0.0, 1.0, 0.0), orientation="xy", pin="top-edge", thickness=0.01)
    path = [[0.0, [0.0, 0.9, -1.0]], [1.0, [0.0, 0.9, 1.0]]]
    sphere = Sphere(center=(0.0, 0.9, -1.0), radius=0.2, friction=0.2, keyframes=path)
    sim = per_substep_simulator(model_of([curtain], device, spheres=[sphere]), 10)
    pushed = 0.0
    for _ in range(10 * 75):
        sim.step()
        c = np.asarray(sim.sphere_centers()[0])
        assert _sphere_gap(sim.positions(), c, 0.2, 0.01).min() >= -SURFACE_TOL
        pushed = max(pushed, float(sim.positions()[:, 2].max()))
    np.testing.assert_allclose(sim.sphere_centers()[0], (0.0, 0.9, 1.0))
    assert pushed > 0.15  # the sweep carried the curtain well forward

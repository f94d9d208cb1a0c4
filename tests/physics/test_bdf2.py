"""The implicit integrator's second-order scheme (``scheme = "bdf2"``): a swing loses what the scheme's recurrence
says it loses, far less than with backward Euler; an impact on a floor of restitution 0 does not bounce; a resumed
run continues bit for bit (the state's two steps of history are in the checkpoint's snapshot). The dense one-step
checks are in ``test_implicit.py`` and ``test_membrane.py``."""

import numpy as np
import pytest
from helpers import grid_cloth, model_of

import cloth_warp as cw
from cloth_warp import Springs

K = 400.0
"""Each vertical spring of the oscillator [N/m]."""
MASS = 0.2
"""Of the 2x2 sheet: 0.05 kg a vertex."""


SUBSTEPS = 5
"""A step of 1/300 s: ``w h = 0.298`` with ``w = sqrt(K / m)`` of a bottom vertex (0.05 kg), 89.4 rad/s."""


def _recurrence(scheme: str, wh: float, steps: int, x0: float) -> np.ndarray:
    """The scheme applied to ``x'' = -w^2 x`` from ``x0`` at rest (at rest before it too), ``w h = wh``: every step's
    ``x`` (numpy, float64): backward Euler ``(1 + z^2) x_{n+1} = 2 x_n - x_{n-1}``, BDF2 ``(2 + z^2) x_{n+1} =
    5 x_n - 4 x_{n-1} + x_{n-2}``."""
    z2 = wh * wh
    x = [x0, x0, x0]
    for _ in range(steps):
        if scheme == "euler":
            x.append((2.0 * x[-1] - x[-2]) / (1.0 + z2))
        else:
            x.append((5.0 * x[-1] - 4.0 * x[-2] + x[-3]) / (2.0 + z2))
    return np.array(x[3:])


def _oscillator(scheme: str, frames: int):
    """A 2x2 sheet hung by its top edge on two vertical springs of ``K`` (nothing else: shear and bending off, no
    gravity, no damping), its bottom edge pulled down 5 mm and let go at rest (its history too): the bottom edge's
    displacement at every frame, and the substep."""
    off = Springs(ke=0.0, kd=0.0)
    cloth = grid_cloth(2, mass=MASS, size=(0.1, 0.1), orientation="xy", pin="top-edge",
                       stretch=Springs(ke=K, kd=0.0), shear=off, bend=off)  # fmt: skip
    model = model_of([cloth], "cpu")
    sim = cw.Simulator(model, fps=60.0, substeps=SUBSTEPS, integrator="implicit", scheme=scheme, tolerance=1e-6,
                       iterations=500, gravity=(0.0, 0.0, 0.0))  # fmt: skip
    bottom = np.flatnonzero(model.initial_q[:, 1] < model.initial_q[:, 1].max() - 1e-6)
    q = model.initial_q.copy()
    q[bottom, 1] -= 5e-3
    sim.states[0].particle_q.assign(q.astype(np.float32))
    rest = model.initial_q[bottom, 1].astype(np.float64).mean()
    heights = []
    for _ in range(frames):
        sim.step()
        heights.append(sim.positions()[bottom, 1].astype(np.float64).mean() - rest)
    return np.array(heights), sim.dt


@pytest.mark.parametrize("scheme", ["euler", "bdf2"])
def test_a_swing_follows_the_schemes_recurrence(scheme):
    """The oscillator for 1 s (300 steps at ``w h = 0.298``) against the scheme's own recurrence from the same start
    (numpy, an independent statement of the scheme): within 2% of the 5 mm amplitude at every frame. So the
    numerical damping is the scheme's: backward Euler keeps 2e-6 of the amplitude after the second (its roots'
    ``0.958`` a step), BDF2 0.41 (``0.997``)."""
    frames = 60
    measured, dt = _oscillator(scheme, frames)
    wh = float(np.sqrt(K / (MASS / 4.0)) * dt)
    assert wh == pytest.approx(0.298, rel=0.01)
    expected = _recurrence(scheme, wh, frames * SUBSTEPS, -5e-3)[SUBSTEPS - 1 :: SUBSTEPS]
    assert np.abs(measured - expected).max() < 1e-4, np.abs(measured - expected).max()
    kept = np.abs(expected[-12:]).max() / 5e-3
    assert kept < 1e-3 if scheme == "euler" else kept > 0.3, kept


def _dropped(scheme: str, substeps: int):
    """A 0.5 m cotton sheet dropped flat from 0.3 m onto a floor of restitution 0: the highest any vertex rises and
    the fastest it moves up after the first touch."""
    cloth = cw.Cloth(name="sheet", resolution=(8, 8), size=(0.5, 0.5), center=(0.0, 0.3, 0.0), orientation="xz",
                     material="cotton", thickness=0.01)  # fmt: skip
    scene = cw.Scene(simulation=cw.Simulation(fps=60.0, integrator="implicit", scheme=scheme, substeps=substeps),
                     cloths=[cloth], planes=[cw.Plane(friction=0.5, restitution=0.0)])  # fmt: skip
    sim = cw.Simulator.from_scene(scene, device="cpu")
    touched, highest, rising = False, 0.0, 0.0
    for _ in range(40):
        sim.step()
        q, v = sim.positions(), sim.velocities()
        touched = touched or q[:, 1].min() < 0.011
        if touched:
            highest, rising = max(highest, float(q[:, 1].max())), max(rising, float(v[:, 1].max()))
    return highest, rising


@pytest.mark.parametrize("substeps", [1, 2])
def test_bdf2_lands_on_a_floor_without_bouncing(substeps):
    """Restitution 0: the sheet stays on the floor (no vertex above 11 mm, the thickness and a millimetre; none
    rising faster than 2 cm/s), as with backward Euler (measured 10.1 mm, 1-10 mm/s for both). BDF2's extrapolation
    from its history alone would carry the fall back out: with the normal part of the history not reset at the
    impact it bounced to 0.22 m at 1 substep and 0.13 m at 2 (1.5 and 1.2 m/s up)."""
    for scheme in ("euler", "bdf2"):
        highest, rising = _dropped(scheme, substeps)
        assert highest < 0.011 and rising < 0.02, (scheme, highest, rising)


def test_a_resumed_bdf2_run_continues_bit_for_bit():
    """A snapshot holds the state's two steps of history: restored into a new simulator, the run goes on exactly as
    the one that never stopped (cotton swinging on two pins, mid-swing); restored without the history (as from an
    older checkpoint: a steady motion) it does not."""
    cloth = grid_cloth(8, material=None, pin="top-corners")
    scene = cw.Scene(simulation=cw.Simulation(fps=60.0, integrator="implicit", scheme="bdf2", substeps=4),
                     cloths=[cloth])  # fmt: skip
    first = cw.Simulator.from_scene(scene, device="cpu")
    first.step(10)
    snap = first.snapshot()
    first.step(10)
    again = cw.Simulator.from_scene(scene, device="cpu")
    again.restore(snap)
    again.step(10)
    assert np.array_equal(again.positions(), first.positions())
    older = cw.Simulator.from_scene(scene, device="cpu")
    snap.particle_dq_prev = None
    older.restore(snap)
    older.step(10)
    assert not np.array_equal(older.positions(), first.positions())

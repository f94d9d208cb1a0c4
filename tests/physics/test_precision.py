"""Why the state keeps the displacement q - q_prev rather than q_prev: float32 far from the origin.

Both forms are the same position Verlet in exact arithmetic. In float32, ``q - q_prev`` of two nearly
equal coordinates near 1 km keeps only the few bits that differ (the spacing of float32 there is 6e-5 m),
so the velocity used for damping, and the damped motion itself, fall apart; the displacement form stores
those bits directly.
"""

import numpy as np
from helpers import grid_cloth, model_of

from cloth_warp import Simulator


def _damped_oscillator(offset, store_displacement, steps=2000, h=1e-3, k=400.0, c=4.0, dtype=np.float32):
    """A unit mass on a damped spring anchored at ``offset``, released 1 cm away; returns the trajectory."""
    f = dtype
    anchor = f(offset)
    x = f(offset + 0.01)
    prev_or_dq = x if not store_displacement else f(0.0)  # starts at rest
    out = []
    for _ in range(steps):
        dq = (x - prev_or_dq) if not store_displacement else prev_or_dq
        v = dq / f(h)
        a = -f(k) * (x - anchor) - f(c) * v
        dq_new = dq + a * f(h * h)
        x_new = x + dq_new
        prev_or_dq = x if not store_displacement else dq_new
        x = x_new
        out.append(float(x) - offset)
    return np.array(out)


def test_displacement_form_keeps_precision_far_from_origin():
    exact = _damped_oscillator(0.0, True, dtype=np.float64)
    # Measured worst errors over the run (1 cm amplitude), q_prev form vs displacement form:
    #   at 100 m: 1.2e-2 vs 1.5e-4;  at 1 km: 1.7e-2 vs 1.4e-3.
    # What the displacement form has left is the rounding of the position itself. The bounds below
    # sit about 2x above the measured displacement-form errors and well under the q_prev ones.
    for offset, bound, ratio in ((100.0, 3e-4, 30.0), (1000.0, 3e-3, 5.0)):
        previous = np.abs(_damped_oscillator(offset, False) - exact).max()
        displacement = np.abs(_damped_oscillator(offset, True) - exact).max()
        assert displacement < bound
        assert previous > ratio * displacement


def test_simulator_velocity_is_exact_far_from_origin(device):
    """The real kernels: a cloth 1 km from the origin falls with drag at the analytic velocity."""
    cloth = grid_cloth(4, center=(1000.0, 1000.0, -1000.0))
    sim = Simulator(model_of([cloth], device), fps=60.0, substeps=20, drag=0.5)
    sim.step(60)
    # v(t) = g (1 - exp(-drag t)) / drag for the discrete scheme up to O(dt): 1e-3 relative here, while a
    # q_prev state would quantise the velocity to 6e-5 m / 0.83 ms = 0.07 m/s steps.
    expected = -9.8 * (1 - np.exp(-0.5)) / 0.5
    vy = sim.velocities()[:, 1]
    np.testing.assert_allclose(vy, expected, rtol=2e-3)

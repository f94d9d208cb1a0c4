"""An independent reference for one backward Euler step of a mass-spring cloth: Newton's method on the dense
nonlinear system, in float64 numpy, with a finite-difference Jacobian. Nothing here uses cloth_warp's kernels.

    M (x - y) / h^2 + grad E(x) + C(x) (x - x_n) / h = 0,   y = x_n + dq_n + g h^2,

``E`` the springs' energy ``sum ke/2 (|x_i - x_j| - L)^2`` and their damping: with ``damping="length"`` (the
implicit integrator's) the force ``kd (l - l_n) / h`` along each spring on the change of its length ``l`` over the
step (``l_n`` at its start: the potential ``kd / (2 h) (l - l_n)^2``), with ``"direction"`` ``kd d d^T (x - x_n) / h``
along its current direction ``d`` (issue 11's candidate study); pinned particles (inverse mass 0) stay at ``x_n``.
"""

import numpy as np


def backward_euler_step(
    x_n, dq_n, inv_mass, gravity, pairs, rest, ke, kd, h, *, tol=1e-12, max_iter=50, damping="length", decay=1.0,
    dq_p=None,
):  # fmt: skip
    """Positions after one backward Euler step of length ``h`` (float64 arrays; returns (n, 3)); ``decay`` scales
    ``dq_n`` (air drag's ``exp(-drag h)``).

    With ``dq_p`` (the displacement over the step before ``dq_n``'s), one BDF2 step instead: the acceleration is the
    second-order backward difference ``(2 x_{n+1} - 5 x_n + 4 x_{n-1} - x_{n-2}) / h^2`` and a spring's rate of
    change of length ``(3 l_{n+1} - 4 l_n + l_{n-1}) / (2 h)`` (damping "length" only)."""
    x_n = np.asarray(x_n, np.float64)
    free = np.asarray(inv_mass) > 0
    m = np.where(free, 1.0 / np.where(free, inv_mass, 1.0), 0.0)
    g = np.asarray(gravity, np.float64)
    length_n = np.linalg.norm(x_n[pairs[:, 0]] - x_n[pairs[:, 1]], axis=1)
    if dq_p is None:
        weight, rate, y, length_ref = 1.0, 1.0 / h, x_n + dq_n * decay + g * h * h, length_n
    else:
        # 2 (x - x_n) - 3 dq_n + dq_p = h^2 a: x = x_n + (3 dq_n - dq_p) / 2 + h^2 a / 2.
        weight, rate = 2.0, 1.5 / h
        y = x_n + (1.5 * dq_n - 0.5 * dq_p) * decay + g * h * h / 2.0
        x_p = x_n - dq_n
        length_ref = (4.0 * length_n - np.linalg.norm(x_p[pairs[:, 0]] - x_p[pairs[:, 1]], axis=1)) / 3.0
    y[~free] = x_n[~free]

    def residual(x):
        r = (weight * m[:, None] / h**2) * (x - y)
        d = x[pairs[:, 0]] - x[pairs[:, 1]]
        length = np.linalg.norm(d, axis=1)
        u = d / length[:, None]
        if damping == "length":
            rel = length - length_ref
        else:
            dx = x - x_n
            rel = np.sum((dx[pairs[:, 0]] - dx[pairs[:, 1]]) * u, axis=1)
        f = (ke * (length - rest) + kd * rate * rel)[:, None] * u
        np.add.at(r, pairs[:, 0], f)
        np.add.at(r, pairs[:, 1], -f)
        r[~free] = 0.0
        return r.ravel()

    x = y.copy()
    fixed = np.repeat(~free, 3)
    for _ in range(max_iter):
        r = residual(x)
        if np.abs(r).max() < tol:
            break
        jac = np.zeros((r.size, r.size))
        eps = 1e-7
        for k in range(r.size):
            e = np.zeros(r.size)
            e[k] = eps
            jac[:, k] = (residual(x + e.reshape(-1, 3)) - residual(x - e.reshape(-1, 3))) / (2 * eps)
        jac[fixed, :] = 0.0
        jac[:, fixed] = 0.0
        jac[fixed, fixed] = 1.0
        x = x - np.linalg.solve(jac, r).reshape(-1, 3)
    return x


def model_step(model, dq_n, h=1.0 / 60.0, dq_p=None):
    """:func:`backward_euler_step` of world 0 of a cloth_warp ``Model`` of springs from its initial positions with the
    displacement ``dq_n`` (and ``dq_p`` before it: a BDF2 step): its masses, pins, gravity, springs, rest lengths and
    spring constants as built."""
    control = model.control()
    return backward_euler_step(
        model.initial_q,
        dq_n,
        model.default_inv_mass,
        control.gravity_host[0],
        model.springs_local,
        model.rest_length_local.astype(np.float64),
        control.material_ke_host[model.materials_local],
        control.material_kd_host[model.materials_local],
        h,
        dq_p=dq_p,
    )

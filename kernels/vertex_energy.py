"""A vertex's block of the substep's energy, the others held, as the implicit solver's sweeps and the multigrid's
fine system take it: ``vertex_system`` (its gradient and positive definite Hessian, by term) and ``local_change``
(the change of its non-quadratic terms for a step, the line search's). The terms are those of
``kernels/energy.py`` and ``kernels/contact_energy.py``; the arguments the solver's structs
(``kernels/implicit_types.py``), inlined where called (Warp copies a struct passed to an out-of-line function).
"""

import warp as wp

from .collide import collider_count
from .contact_energy import collider_blocks, collider_change, self_contact_blocks, self_contact_change
from .energy import LIMIT_STIFFNESS, edge_penalty, limit_blocks, limit_change, spring_block, spring_change
from .implicit_types import (
    ControlIn,
    Substep,
    Sweeps,
    contact_clock,
    damping_offset,
    damping_rate,
    inertia_weight,
    reference_length,
)
from .membrane import membrane_change, membrane_vertex

# Functions only (compiled into the modules that call them, with their options).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})


@wp.func(inline=True)
def local_change(
    m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, m_h2: float, step: wp.vec3, load: wp.vec3
):
    """The change of the non-quadratic terms of vertex ``local``'s energy (springs, membrane, contacts, strain
    bounds) when it moves by ``step`` from the iterate ``s.x``, each computed as a difference (float32 cannot
    resolve a converging step's change as the difference of two energies)."""
    base = world * c.params.particles_per_world
    i = base + local
    xi = s.x[i]
    dxi = s.u[i]
    rate = damping_rate(s)
    mb = world * c.params.materials_per_world
    change = float(0.0)  # noqa: UP018 - a Warp variable the loops change, not a constant
    for k in range(m.adjacency.offsets[local], m.adjacency.offsets[local + 1]):
        j = base + m.adjacency.neighbor[k]
        mat = mb + m.adjacency.material[k]
        change += spring_change(xi - s.x[j], step, m.adjacency.rest[k], reference_length(s, i, j),
                                c.params.material_ke[mat], c.params.material_kd[mat] * rate)  # fmt: skip
    if m.bending.membrane.offsets.shape[0] > 1:
        change += membrane_change(m.bending.membrane, c.params, s.x, s.x_n, s.dq_n, s.order, world, local, rate,
                                  step)  # fmt: skip
    if collider_count(c.colliders, world) > 0:
        clock = contact_clock(s)
        mass = m_h2 * s.dt * s.dt / inertia_weight(s)
        change += collider_change(c.colliders, clock, i, xi, dxi, step, c.params.radius[i], mass, world, load)
    if m.air.enabled != 0:
        ca = m.air.c[i]
        change += wp.dot(ca * (dxi - damping_offset(s, i)) * rate - m.air.b[i], step) + 0.5 * rate * wp.dot(
            step, ca * step
        )
    if m.limits.edges_per_world > 0:
        eb = world * m.limits.edges_per_world
        for k in range(m.limits.offsets[local], m.limits.offsets[local + 1]):
            e = m.limits.edge[k]
            change += limit_change(xi - s.x[base + m.limits.other[k]], step, m.limits.edge_rest[e],
                                   m.limits.edge_limit[e], m.limits.edge_lambda[eb + e],
                                   edge_penalty(m.limits, c.params, e, mb, m_h2))  # fmt: skip
    if m.limits.tethers_per_world > 0:
        tb = world * m.limits.tethers_per_world
        for k in range(m.limits.tether_offsets[local], m.limits.tether_offsets[local + 1]):
            pin = s.x[base + m.limits.tether_pin[k]]
            lam = m.limits.tether_lambda[tb + k]
            change += limit_change(xi - pin, step, m.limits.tether_rest[k], m.limits.tether_limit[k], lam,
                                   LIMIT_STIFFNESS * m_h2)  # fmt: skip
    if m.sc.enabled != 0:
        change += self_contact_change(m.sc, c.params, s.x, s.u, s.dt, inertia_weight(s), i, step)
    return change


@wp.func(inline=True)
def vertex_system(m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, m_h2: float):
    """Vertex ``local``'s block of the substep's energy at the iterate ``s.x``, the others held: ``(g, H, g_q, h_q,
    touching, load)``, the gradient and (positive definite) Hessian of every term, the quadratic terms' part of them
    (inertia, bending and its damping: gradient ``g_q`` and Hessian ``h_q I``, exact for any step), whether the vertex
    is in a collider's contact band, and the gradient of its terms but the colliders' (their friction's load)."""
    base = world * c.params.particles_per_world
    i = base + local
    rate = damping_rate(s)
    xi = s.x[i]
    dxi = s.u[i]
    g_q = m_h2 * (dxi - s.y[i])
    h_q = m_h2
    g = wp.vec3(0.0)
    hess = wp.mat33(0.0)
    mb = world * c.params.materials_per_world
    for k in range(m.adjacency.offsets[local], m.adjacency.offsets[local + 1]):
        j = base + m.adjacency.neighbor[k]
        mat = mb + m.adjacency.material[k]
        gs, hs = spring_block(xi, s.x[j], m.adjacency.rest[k], reference_length(s, i, j), c.params.material_ke[mat],
                              c.params.material_kd[mat] * rate)  # fmt: skip
        g += gs
        hess += hs
    if m.bending.membrane.offsets.shape[0] > 1:
        gm, hm = membrane_vertex(m.bending.membrane, c.params, s.x, s.x_n, s.dq_n, s.order, world, local, rate)
        g += gm
        hess += hm
    if m.bending.offsets.shape[0] > 1:
        cb = world * c.params.cloths_per_world + m.bending.cloth[local]
        kb = c.params.bend_ke[cb]
        kb_h = c.params.bend_kd[cb] * rate
        di = dxi - damping_offset(s, i)
        diag = float(0.0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
        for k in range(m.bending.offsets[local], m.bending.offsets[local + 1]):
            j = base + m.bending.neighbor[k]
            qij = m.bending.weight[k]
            # (Q z)_i = sum_j Q_ij (z_j - z_i): bending of x, Rayleigh damping of the displacement (from its
            # reference: the scheme's velocity is rate times it).
            g_q += qij * (kb * (s.x[j] - xi) + kb_h * ((s.u[j] - damping_offset(s, j)) - di))
            diag -= qij
        h_q += (kb + kb_h) * diag
    if m.limits.edges_per_world + m.limits.tethers_per_world > 0:
        gl, hl = limit_blocks(m.limits, c.params, s.x, world, local, m_h2)
        g += gl
        hess += hl
    if m.sc.enabled != 0:
        gp, hp = self_contact_blocks(m.sc, c.params, s.x, s.u, s.dt, inertia_weight(s), i)
        g += gp
        hess += hp
    if m.air.enabled != 0:
        ca = m.air.c[i]
        g += ca * (dxi - damping_offset(s, i)) * rate - m.air.b[i]
        hess += ca * rate
    # The colliders last: their friction's normal force is the inward part of every other term's force.
    load = g + g_q
    touching = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    if collider_count(c.colliders, world) > 0:
        clock = contact_clock(s)
        mass = m_h2 * s.dt * s.dt / inertia_weight(s)
        gc, hc, touching = collider_blocks(c.colliders, clock, i, xi, dxi, c.params.radius[i], mass, world, load)
        g += gc
        hess += hc
    g += g_q
    hess += h_q * wp.identity(n=3, dtype=float)
    return g, hess, g_q, h_q, touching, load

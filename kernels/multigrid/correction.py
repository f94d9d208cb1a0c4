"""The correction's line search: each vertex's share of the coarse correction (``propose_vertex``: bounded, kept out
of the colliders and within the self-contact bounds), the change of the substep's energy for three fractions of it
(``change_vertex`` for the whole correction, ``change_rest_vertex`` for the smaller fractions where the whole one is
not taken, summed per world in fixed point), the largest fraction that lowers the energy enough (``accept_first``,
``accept_world``, Armijo), added to the iterate (``apply_vertex``).

Stages (``stages.py``): each over a world's vertices, ``accept_world`` once a world.
"""

import warp as wp
from cloth_warp.kernels.collide import collider_count, project_out_particle
from cloth_warp.kernels.energy import (
    LIMIT_STIFFNESS,
    collider_change,
    contact_band,
    contact_depth,
    edge_penalty,
    limit_change,
    pair_change,
    slide_on_contacts,
    spring_change,
)
from cloth_warp.kernels.implicit_types import (
    ControlIn,
    Substep,
    Sweeps,
    contact_clock,
    damping_offset,
    damping_rate,
    inertia_weight,
    moved_to,
    reference_length,
)
from cloth_warp.kernels.membrane import deformation, energy_change, triangle_state
from cloth_warp.kernels.self_collide import pair_members, planar_bounded

from .hierarchy import (
    CORRECTION_ARMIJO,
    ENERGY_UNIT,
    MAX_CORRECTION,
    STEPS,
    Hierarchy,
    interpolated,
    mesh_interpolated,
    node_index,
    step_fraction,
)

# Functions only (see hierarchy.py).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})


@wp.func(inline=True)
def propose_vertex(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """Vertex ``local``'s share of the correction (into level 0's ``h.e``): level 1's, interpolated (or its cloth's
    translation), at most ``MAX_CORRECTION`` of its spacing, never into a collider it was clear of and within its
    self-contact bounds; the share over the spacing goes into the world's ``solve.residual`` (the sweeps' own
    residual misses a smooth error: against its stiff neighbours a vertex's local step is small however far the
    whole cloth is off)."""
    if m.solve.active[world] == 0:
        return 0
    i = world * c.params.particles_per_world + local
    row = node_index(h, 0, world, local)
    h.e[row] = wp.vec3(0.0)
    if c.params.inv_mass[i] == 0.0:
        return 0
    add = wp.vec3(0.0)
    if h.translation != 0:
        add = h.t_move[world * h.cloths + h.vertex_cloth[local]]
    elif h.mesh != 0:
        add = mesh_interpolated(h, world, local)
    else:
        n0 = h.n0[0]
        add = interpolated(h, 1, world, local % n0, local // n0)
    length = wp.length(add)
    limit = MAX_CORRECTION * m.solve.spacing[local]
    if length > limit:
        add = add * (limit / length)
    xi = s.x[i]
    move = add
    if collider_count(c.colliders, world) > 0:
        # A smooth correction moves a vertex as its coarse nodes move, which the free vertices around it pull into
        # a collider it rests on: in contact it only slides or leaves (else the next sweep undoes it, and the two
        # cycle); clear of the colliders, it never enters a contact band (as a sweep's step).
        r = c.params.radius[i]
        if contact_depth(c.colliders, i, xi, r, world, s.alpha) > 0.0:
            move = slide_on_contacts(c.colliders, i, xi, r, world, s.alpha, add)
        else:
            p = xi + move
            move = moved_to(xi, move, p, project_out_particle(c.colliders, i, p, r + 0.5 * contact_band(r), world,
                                                              s.alpha))  # fmt: skip
    if m.sc.enabled != 0:
        p = xi + move
        move = moved_to(xi, move, p, planar_bounded(m.sc.topo, m.sc.lists, m.sc.pairs, c.params, m.sc.gamma, i, p))
    wp.atomic_max(m.solve.residual, world, wp.length(move) / m.solve.spacing[local])
    h.e[row] = move
    return 0


@wp.func
def add_change(h: Hierarchy, world: int, k: int, value: float):
    """Adds ``value`` [J] to a world's sum, clamped to the fixed point's range (a step onto a collider's thickness
    changes the energy by infinity: it must still read as a rise)."""
    wp.atomic_add(h.change, world, k, wp.int64(wp.clamp(value, -1.0e6, 1.0e6) * ENERGY_UNIT))
    return 0


def _change_stage(k0: int, k1: int):
    """The stage of fractions ``k0 .. k1 - 1`` of ``STEPS`` (``change_vertex``, ``change_rest_vertex``): vertex
    ``local``'s part of the change of the substep's energy when every vertex moves by ``t`` times its share ``e`` of the
    correction, for each of those ``t``, where its world still sweeps and has not yet accepted a larger fraction: its
    own terms (``own_change``) and those of the springs, membrane triangles, limited edges and self-contact pairs it
    owns (the springs and edges to a later vertex, the triangles of its corner 0, the pairs whose first member it is,
    every member moving); summed per world in fixed point
    (exact, so the same in any order) into ``h.change``; with ``k0 = 0`` the slope ``grad . e`` too."""

    @wp.func(inline=True)
    def change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
        if m.solve.active[world] == 0:
            return 0
        if wp.static(k0) > 0 and h.accepted[world] > 0.0:
            return 0
        own_change(h, m, c, s, world, local, wp.static(k0), wp.static(k1))
        owned_springs_change(h, m, c, s, world, local, wp.static(k0), wp.static(k1))
        if m.bending.membrane.offsets.shape[0] > 1:
            owned_triangles_change(h, m, c, s, world, local, wp.static(k0), wp.static(k1))
        if m.limits.edges_per_world > 0:
            owned_edges_change(h, m, c, s, world, local, wp.static(k0), wp.static(k1))
        if m.sc.enabled != 0:
            owned_pairs_change(h, m, c, s, world, local, wp.static(k0), wp.static(k1))
        return 0

    return change


change_vertex = _change_stage(0, 1)
"""The whole correction's change (``t = 1``) and the slope: most corrections are taken whole (``accept_first``)."""
change_rest_vertex = _change_stage(1, STEPS)
"""The smaller fractions' changes, in a world that did not take the whole correction."""


@wp.func(inline=True)
def own_change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, k0: int, k1: int):
    """Vertex ``local``'s own terms' change (inertia, bending, wind, colliders, tethers) for each fraction of its
    share (fractions ``k0 .. k1 - 1``), and with ``k0 = 0`` its part of the slope ``grad . e``."""
    dt = s.dt
    ppw = c.params.particles_per_world
    base = world * ppw
    i = base + local
    w = c.params.inv_mass[i]
    row = node_index(h, 0, world, local)
    e = h.e[row]
    xi = s.x[i]
    dxi = s.u[i]
    inv_h = 1.0 / dt
    rate = damping_rate(s)
    if w != 0.0:
        m_h2 = inertia_weight(s) * inv_h * inv_h / w
        if k0 == 0:
            add_change(h, world, STEPS, -wp.dot(h.r[row], e))  # h.r holds -grad
        g_b = wp.vec3(0.0)
        he = wp.vec3(0.0)
        if m.bending.offsets.shape[0] > 1:
            cb = world * c.params.cloths_per_world + m.bending.cloth[local]
            kb = c.params.bend_ke[cb]
            kb_h = c.params.bend_kd[cb] * rate
            di = dxi - damping_offset(s, i)
            for k in range(m.bending.offsets[local], m.bending.offsets[local + 1]):
                j = base + m.bending.neighbor[k]
                qij = m.bending.weight[k]
                g_b += qij * (kb * (s.x[j] - xi) + kb_h * ((s.u[j] - damping_offset(s, j)) - di))
                he += (h.e[node_index(h, 0, world, m.bending.neighbor[k])] - e) * (qij * (kb + kb_h))
        g_i = m_h2 * (dxi - s.y[i]) + g_b
        quad = m_h2 * wp.dot(e, e) + wp.dot(e, he)
        clock = contact_clock(s)
        for k in range(k0, k1):
            t = step_fraction(k)
            change = t * wp.dot(g_i, e) + 0.5 * t * t * quad
            if m.air.enabled != 0:
                ce = m.air.c[i] * e
                va = (dxi - damping_offset(s, i)) * rate
                change += t * wp.dot(m.air.c[i] * va - m.air.b[i], e) + 0.5 * t * t * rate * wp.dot(e, ce)
            if collider_count(c.colliders, world) > 0:
                change += collider_change(c.colliders, clock, i, xi, dxi, e * t, c.params.radius[i], 1.0 / w,
                                          world, h.load[i])  # fmt: skip
            if m.limits.tethers_per_world > 0:
                tb = world * m.limits.tethers_per_world
                for q in range(m.limits.tether_offsets[local], m.limits.tether_offsets[local + 1]):
                    pin = s.x[base + m.limits.tether_pin[q]]
                    change += limit_change(xi - pin, e * t, m.limits.tether_rest[q], m.limits.tether_limit[q],
                                           m.limits.tether_lambda[tb + q], LIMIT_STIFFNESS * m_h2)  # fmt: skip
            add_change(h, world, k, change)
    return 0


@wp.func(inline=True)
def owned_springs_change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, k0: int, k1: int):
    """The change of vertex ``local``'s springs to a later vertex, both ends moving by their shares of ``e``."""
    base = world * c.params.particles_per_world
    i = base + local
    e = h.e[node_index(h, 0, world, local)]
    mb = world * c.params.materials_per_world
    for k in range(m.adjacency.offsets[local], m.adjacency.offsets[local + 1]):
        jl = m.adjacency.neighbor[k]
        if jl > local:
            j = base + jl
            mat = mb + m.adjacency.material[k]
            rel = e - h.e[node_index(h, 0, world, jl)]
            if wp.length_sq(rel) > 0.0:
                for q in range(k0, k1):
                    change = spring_change(s.x[i] - s.x[j], rel * step_fraction(q), m.adjacency.rest[k],
                                           reference_length(s, i, j), c.params.material_ke[mat],
                                           c.params.material_kd[mat] * damping_rate(s))  # fmt: skip
                    add_change(h, world, q, change)
    return 0


@wp.func(inline=True)
def owned_triangles_change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, k0: int, k1: int):
    """The change of the membrane triangles whose corner 0 is vertex ``local``, every corner moving by its share (the
    triangle's state at ``x`` taken once for all the fractions)."""
    mem = m.bending.membrane
    rate = damping_rate(s)
    base = world * c.params.particles_per_world
    mb = world * c.params.materials_per_world
    for k in range(mem.offsets[local], mem.offsets[local + 1]):
        if mem.corner[k] == 0:
            t = mem.tri[k]
            tv = mem.vertices[t]
            e0 = h.e[node_index(h, 0, world, tv[0])]
            e1 = h.e[node_index(h, 0, world, tv[1])]
            e2 = h.e[node_index(h, 0, world, tv[2])]
            f1, f2, sigma, ks, kg = triangle_state(mem, c.params, s.x, s.x_n, s.dq_n, s.order, base, mb, t, rate)
            dinv = mem.dinv[t]
            area = mem.area[t]
            for q in range(k0, k1):
                r = step_fraction(q)
                d1, d2 = deformation(e0 * r, e1 * r, e2 * r, dinv)
                add_change(h, world, q, energy_change(f1, f2, d1, d2, sigma, ks, kg) * area)
    return 0


@wp.func(inline=True)
def owned_edges_change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, k0: int, k1: int):
    """The change of vertex ``local``'s limited edges to a later vertex (their augmented Lagrangian terms)."""
    base = world * c.params.particles_per_world
    i = base + local
    e = h.e[node_index(h, 0, world, local)]
    mb = world * c.params.materials_per_world
    eb = world * m.limits.edges_per_world
    w = c.params.inv_mass[i]
    for k in range(m.limits.offsets[local], m.limits.offsets[local + 1]):
        jl = m.limits.other[k]
        if jl > local:
            j = base + jl
            ed = m.limits.edge[k]
            wa = wp.max(w, c.params.inv_mass[j])
            if wa > 0.0:
                rel = e - h.e[node_index(h, 0, world, jl)]
                inv_h = 1.0 / s.dt
                m_h2e = inertia_weight(s) * inv_h * inv_h / wa
                for q in range(k0, k1):
                    change = limit_change(s.x[i] - s.x[j], rel * step_fraction(q), m.limits.edge_rest[ed],
                                          m.limits.edge_limit[ed], m.limits.edge_lambda[eb + ed],
                                          edge_penalty(m.limits, c.params, ed, mb, m_h2e))  # fmt: skip
                    add_change(h, world, q, change)
    return 0


@wp.func(inline=True)
def owned_pairs_change(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, k0: int, k1: int):
    """The change of the self-contact pairs whose first member is vertex ``local``, every member moving."""
    base = world * c.params.particles_per_world
    i = base + local
    for k in range(m.sc.pairs.count[i]):
        pid = m.sc.pairs.pair[i, k]
        idx, is_vt = pair_members(m.sc.topo, m.sc.lists, m.sc.pairs, pid)
        if wp.min(wp.min(idx[0], idx[1]), wp.min(idx[2], idx[3])) == i:
            e0 = h.e[node_index(h, 0, world, idx[0] - base)]
            e1 = h.e[node_index(h, 0, world, idx[1] - base)]
            e2 = h.e[node_index(h, 0, world, idx[2] - base)]
            e3 = h.e[node_index(h, 0, world, idx[3] - base)]
            for q in range(k0, k1):
                t = step_fraction(q)
                move = wp.matrix_from_rows(e0 * t, e1 * t, e2 * t, e3 * t)
                change = pair_change(m.sc, c.params, s.x, s.u, s.dt, inertia_weight(s), idx, is_vt, move)
                add_change(h, world, q, change)
    return 0


@wp.func(inline=True)
def correction_slope(h: Hierarchy, world: int):
    """``grad . e`` of the world's correction [J], from its fixed-point sum."""
    return float(h.change[world, STEPS]) / ENERGY_UNIT


@wp.func(inline=True)
def decreases_enough(h: Hierarchy, world: int, k: int, slope: float):
    """Whether fraction ``k`` of ``STEPS`` lowers the world's energy enough (Armijo, against ``slope``)."""
    return float(h.change[world, k]) / ENERGY_UNIT <= CORRECTION_ARMIJO * step_fraction(k) * slope


@wp.func(inline=True)
def accept_first(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, item: int):
    """Whether the whole correction lowers the world's energy enough (Armijo) into ``h.accepted`` (1, else 0): where
    it does, the smaller fractions are not evaluated (``change_rest_vertex``); they would not be taken."""
    t_ok = float(0.0)  # noqa: UP018 - a Warp variable the branch changes, not a constant
    if m.solve.active[world] != 0:
        slope = correction_slope(h, world)
        if slope < 0.0 and decreases_enough(h, world, 0, slope):
            t_ok = step_fraction(0)
    h.accepted[world] = t_ok
    return 0


@wp.func(inline=True)
def accept_world(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, item: int):
    """The largest fraction of the correction that lowers the world's energy enough (Armijo; 0 if none, and in a
    world that no longer sweeps) into ``h.accepted``: the whole one if ``accept_first`` took it, else the largest of
    the smaller ones; its sums are reset. A smooth correction from the linearised energy can raise the energy where
    the linearisation fails (contacts, folds), and the sweeps would undo it and the two cycle."""
    t_ok = h.accepted[world]
    if m.solve.active[world] != 0 and t_ok == 0.0:
        slope = correction_slope(h, world)
        if slope < 0.0:
            for k in range(STEPS - 1):
                if decreases_enough(h, world, STEPS - 1 - k, slope):
                    t_ok = step_fraction(STEPS - 1 - k)
    h.accepted[world] = t_ok
    for k in range(STEPS + 1):
        h.change[world, k] = wp.int64(0)
    return 0


@wp.func(inline=True)
def apply_vertex(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """Vertex ``local`` moved by the accepted fraction of its share (``x``)."""
    if m.solve.active[world] == 0:
        return 0
    t = h.accepted[world]
    if t > 0.0:
        i = world * c.params.particles_per_world + local
        move = h.e[node_index(h, 0, world, local)] * t
        s.x[i] = s.x[i] + move
        s.u[i] = s.u[i] + move
    return 0

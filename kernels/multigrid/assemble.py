"""The correction's linear systems: each vertex's row of the fine system (the energy's PSD Hessian blocks on the
grid's stencil, and ``-grad``), the coarse levels' stencils ``P^T A P`` (Galerkin), and the translation's system of
a world without a grid (one node a cloth).

Stages (``stages.py``): ``prepare_vertex`` and ``translation_vertex``, ``translation_cloth`` over a world's vertices
or cloths; ``coarsen_node`` over a level's nodes.
"""

import warp as wp
from cloth_warp.kernels.energy import edge_penalty, limit_block, spring_block
from cloth_warp.kernels.implicit_types import (
    ControlIn,
    Solve,
    Substep,
    Sweeps,
    damping_rate,
    inertia_weight,
    reference_length,
)
from cloth_warp.kernels.membrane import membrane_coupling
from cloth_warp.kernels.params import Params
from cloth_warp.kernels.vertex_energy import vertex_system

from .hierarchy import (
    BLOCK_UNIT,
    CENTRE,
    FORCE_UNIT,
    SLOTS,
    Hierarchy,
    assembles,
    fine_weight,
    fine_window,
    interpolation_at,
    node_index,
    slot_of,
)

# Functions only (see hierarchy.py).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})


@wp.func(inline=True)
def couplings(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int, m_h2: float, row: int):
    """The Hessian blocks coupling vertex ``local`` to its free neighbours (springs, membrane, bending, limited
    edges; pinned neighbours do not move, so their columns drop out): into its stencil row ``row`` of level 0
    (``h.a``), or, with ``row < 0``, summed and returned (the translation's, ``translation_vertex``)."""
    base = world * c.params.particles_per_world
    i = base + local
    rate = damping_rate(s)
    xi = s.x[i]
    mb = world * c.params.materials_per_world
    total = wp.mat33(0.0)
    for k in range(m.adjacency.offsets[local], m.adjacency.offsets[local + 1]):
        j = base + m.adjacency.neighbor[k]
        if c.params.inv_mass[j] != 0.0:
            mat = mb + m.adjacency.material[k]
            _gs, hs = spring_block(xi, s.x[j], m.adjacency.rest[k], reference_length(s, i, j),
                                   c.params.material_ke[mat], c.params.material_kd[mat] * rate)  # fmt: skip
            if row >= 0:
                slot = h.spring_slot[k]
                h.a[row, slot] = h.a[row, slot] - hs
            else:
                total -= hs
    if m.bending.membrane.offsets.shape[0] > 1:
        mem = m.bending.membrane
        for k in range(mem.offsets[local], mem.offsets[local + 1]):
            hb, hc, vb, vc = membrane_coupling(mem, c.params, s.x, s.x_n, s.dq_n, s.order, world, k, rate)
            if c.params.inv_mass[base + vb] != 0.0:
                if row >= 0:
                    slot = h.membrane_slot[2 * k]
                    h.a[row, slot] = h.a[row, slot] + hb
                else:
                    total += hb
            if c.params.inv_mass[base + vc] != 0.0:
                if row >= 0:
                    slot = h.membrane_slot[2 * k + 1]
                    h.a[row, slot] = h.a[row, slot] + hc
                else:
                    total += hc
    if m.bending.offsets.shape[0] > 1:
        cb = world * c.params.cloths_per_world + m.bending.cloth[local]
        kb = c.params.bend_ke[cb] + c.params.bend_kd[cb] * rate
        for k in range(m.bending.offsets[local], m.bending.offsets[local + 1]):
            if c.params.inv_mass[base + m.bending.neighbor[k]] != 0.0:
                block = wp.identity(n=3, dtype=float) * (kb * m.bending.weight[k])
                if row >= 0:
                    slot = h.bend_slot[k]
                    h.a[row, slot] = h.a[row, slot] + block
                else:
                    total += block
    if m.limits.edges_per_world > 0:
        eb = world * m.limits.edges_per_world
        for k in range(m.limits.offsets[local], m.limits.offsets[local + 1]):
            j = base + m.limits.other[k]
            if c.params.inv_mass[j] != 0.0:
                e = m.limits.edge[k]
                lam = m.limits.edge_lambda[eb + e]
                k_al = edge_penalty(m.limits, c.params, e, mb, m_h2)
                _gl, hl = limit_block(xi, s.x[j], m.limits.edge_rest[e], m.limits.edge_limit[e], lam, k_al)
                if row >= 0:
                    slot = h.limit_slot[k]
                    h.a[row, slot] = h.a[row, slot] - hl
                else:
                    total -= hl
    return total


@wp.func(inline=True)
def fine_gradient(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """Vertex ``local``'s block of the energy at ``x`` (``vertex_system``), its ``-grad`` into level 0's ``h.r`` (0 for
    a pinned vertex, which does not move): ``(free, g, H, m / h^2)``."""
    i = world * c.params.particles_per_world + local
    row = node_index(h, 0, world, local)
    w = c.params.inv_mass[i]
    if w == 0.0:
        h.r[row] = wp.vec3(0.0)
        return 0, wp.vec3(0.0), wp.mat33(0.0), 0.0
    m_h2 = inertia_weight(s) / (w * s.dt * s.dt)
    g, hess, _g_q, _h_q, _t, _l = vertex_system(m, c, s, world, local, m_h2)
    h.r[row] = -g
    return 1, g, hess, m_h2


@wp.func(inline=True)
def prepare_vertex(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """Vertex ``local``'s row of the fine system at ``x`` where its world assembles this time (its blocks into
    ``h.a``, columns of pinned vertices dropped, a pinned vertex's row the identity), and its ``-grad`` into ``h.r``
    (the blocks kept from their last assembly otherwise)."""
    if m.solve.active[world] == 0:
        return 0
    if assembles(m.solve.sweeps, world):
        row = node_index(h, 0, world, local)
        for slot in range(SLOTS):
            h.a[row, slot] = wp.mat33(0.0)
        free, _g, hess, m_h2 = fine_gradient(h, m, c, s, world, local)
        if free == 0:
            h.a[row, CENTRE] = wp.identity(n=3, dtype=float)
        else:
            h.a[row, CENTRE] = hess
            couplings(h, m, c, s, world, local, m_h2, row)
    else:
        fine_gradient(h, m, c, s, world, local)
    return 0


@wp.func(inline=True)
def coarsen_node(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, local: int):
    """Node ``local`` of level ``l``'s stencil, ``(P^T A P)``, from level ``l - 1`` (whose pinned vertices, on level
    0, take no part), and the inverse of its diagonal block, where its world assembles this time."""
    if solve.active[world] == 0 or not assembles(solve.sweeps, world):
        return 0
    row = node_index(h, l, world, local)
    for s in range(SLOTS):
        h.a[row, s] = wp.mat33(0.0)
    if h.mesh != 0 and l == 1:
        coarsen_mesh_node(h, params, world, local, row)
    else:
        coarsen_grid_node(h, params, l, world, local, row)
    d = h.a[row, CENTRE]
    if wp.abs(wp.determinant(d)) > 1.0e-30:
        h.dinv[row] = wp.inverse(d)
    else:
        h.dinv[row] = wp.mat33(0.0)
    return 0


@wp.func(inline=True)
def coarsen_grid_node(h: Hierarchy, params: Params, l: int, world: int, local: int, row: int):
    """Node ``local`` of level ``l``'s stencil row ``row`` from level ``l - 1``, a grid's (``P`` bilinear along each
    of the grids' directions)."""
    f = l - 1
    nf0 = h.n0[f]
    nf1 = h.n1[f]
    ci, cj, window = fine_window(h, l, local)
    base = world * params.particles_per_world
    for aj in range(window[2], window[3]):
        for ai in range(window[0], window[1]):
            wa = fine_weight(h, l, ai, aj, ci, cj)
            a_local = aj * nf0 + ai
            if wa > 0.0 and (f > 0 or params.inv_mass[base + a_local] != 0.0):
                arow = node_index(h, f, world, a_local)
                for s in range(SLOTS):
                    bi = ai + s % 5 - 2
                    bj = aj + s // 5 - 2
                    if bi >= 0 and bi < nf0 and bj >= 0 and bj < nf1:
                        block = h.a[arow, s] * wa
                        m0, w0, m1, w1 = interpolation_at(h, l, bi, bj)
                        for q in range(2):
                            for p in range(2):
                                wb = w0[p] * w1[q]
                                di = m0[p] - ci
                                dj = m1[q] - cj
                                if wb > 0.0 and di >= -2 and di <= 2 and dj >= -2 and dj <= 2:
                                    t = slot_of(di, dj)
                                    h.a[row, t] = h.a[row, t] + block * wb
    return 0


@wp.func(inline=True)
def coarsen_mesh_node(h: Hierarchy, params: Params, world: int, local: int, row: int):
    """Node ``local`` of a mesh cloth's level 1, its stencil row ``row`` from the vertices it interpolates
    (``node_fine``) and their neighbours' nodes (``P`` bilinear from the grid over the rest shape; the host checked
    that every coupled pair's nodes lie within the stencil)."""
    nc0 = h.n0[1]
    ci = local % nc0
    cj = local // nc0
    base = world * params.particles_per_world
    for k in range(h.node_fine_start[local], h.node_fine_start[local + 1]):
        a = h.node_fine[k]
        if params.inv_mass[base + a] != 0.0:
            wa = h.node_fine_weight[k]
            arow = node_index(h, 0, world, a)
            for s in range(SLOTS):
                b = h.slot_vertex[a, s]
                if b >= 0:
                    block = h.a[arow, s] * wa
                    nodes = h.vertex_node[b]
                    weights = h.vertex_weight[b]
                    for q in range(4):
                        wb = weights[q]
                        if wb > 0.0:
                            t = slot_of(nodes[q] % nc0 - ci, nodes[q] // nc0 - cj)
                            h.a[row, t] = h.a[row, t] + block * wb
    return 0


@wp.func(inline=True)
def translation_vertex(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """Vertex ``local``'s share of its cloth's translation system (``P^T A P`` and ``P^T r`` with ``P`` moving every
    free vertex of the cloth alike): its diagonal block plus its couplings to free neighbours (springs between two of
    them do not stretch under a translation), and its ``-grad``, into the cloth's sums ``h.t_sum`` (its ``-grad``
    into ``h.r`` too)."""
    if m.solve.active[world] == 0:
        return 0
    free, g, hess, m_h2 = fine_gradient(h, m, c, s, world, local)
    if free != 0:
        block = hess + couplings(h, m, c, s, world, local, m_h2, -1)
        tc = world * h.cloths + h.vertex_cloth[local]
        for a in range(3):
            for b in range(3):
                wp.atomic_add(h.t_sum, tc, a * 3 + b, wp.int64(block[a, b] * BLOCK_UNIT))
            wp.atomic_add(h.t_sum, tc, 9 + a, wp.int64(-g[a] * FORCE_UNIT))
    return 0


@wp.func(inline=True)
def translation_cloth(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, world: int, cloth: int):
    """Cloth ``cloth`` of ``world``: its translation (``h.t_move``) from its sums, which are reset."""
    if m.solve.active[world] == 0:
        return 0
    tc = world * h.cloths + cloth
    block = wp.mat33(0.0)
    rhs = wp.vec3(0.0)
    for a in range(3):
        for b in range(3):
            block[a, b] = float(h.t_sum[tc, a * 3 + b]) / BLOCK_UNIT
        rhs[a] = float(h.t_sum[tc, 9 + a]) / FORCE_UNIT
    move = wp.vec3(0.0)
    if wp.abs(wp.determinant(block)) > 1.0e-30:
        move = wp.inverse(block) * rhs
    h.t_move[tc] = move
    for k in range(12):
        h.t_sum[tc, k] = wp.int64(0)
    return 0

"""The correction's linear systems: each vertex's row of the fine system (the energy's PSD Hessian blocks on the
grid's stencil, and ``-grad``), the coarse levels' stencils ``P^T A P`` (Galerkin), and the translation's system of
a world without a grid (one node a cloth).

Stages (``stages.py``): ``prepare_vertex`` and ``translation_vertex``, ``translation_cloth`` over a world's vertices
or cloths; ``coarsen_node`` over a level's nodes.
"""

import warp as wp
from cloth_warp.kernels.energy import edge_penalty, limit_block, spring_block, vertex_system
from cloth_warp.kernels.implicit import Solve
from cloth_warp.kernels.params import Params

from .hierarchy import (
    BLOCK_UNIT,
    CENTRE,
    FORCE_UNIT,
    SLOTS,
    Energy,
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


@wp.func
def couplings(h: Hierarchy, en: Energy, x: wp.array[wp.vec3], world: int, local: int, m_h2: float, row: int):
    """The Hessian blocks coupling vertex ``local`` to its free neighbours (springs, bending, limited edges; pinned
    neighbours do not move, so their columns drop out): into its stencil row ``row`` of level 0 (``h.a``), or, with
    ``row < 0``, summed and returned (the translation's, ``translation_vertex``)."""
    base = world * en.params.particles_per_world
    i = base + local
    inv_h = 1.0 / en.dt
    xi = x[i]
    xni = en.x_n[i]
    mb = world * en.params.materials_per_world
    total = wp.mat33(0.0)
    for k in range(en.adjacency.offsets[local], en.adjacency.offsets[local + 1]):
        j = base + en.adjacency.neighbor[k]
        if en.params.inv_mass[j] != 0.0:
            mat = mb + en.adjacency.material[k]
            _gs, hs = spring_block(xi, x[j], en.adjacency.rest[k], wp.length(xni - en.x_n[j]),
                                   en.params.material_ke[mat], en.params.material_kd[mat] * inv_h)  # fmt: skip
            if row >= 0:
                s = h.spring_slot[k]
                h.a[row, s] = h.a[row, s] - hs
            else:
                total -= hs
    if en.bending.offsets.shape[0] > 1:
        c = world * en.params.cloths_per_world + en.bending.cloth[local]
        kb = en.params.bend_ke[c] + en.params.bend_kd[c] * inv_h
        for k in range(en.bending.offsets[local], en.bending.offsets[local + 1]):
            if en.params.inv_mass[base + en.bending.neighbor[k]] != 0.0:
                block = wp.identity(n=3, dtype=float) * (kb * en.bending.weight[k])
                if row >= 0:
                    s = h.bend_slot[k]
                    h.a[row, s] = h.a[row, s] + block
                else:
                    total += block
    if en.limits.edges_per_world > 0:
        eb = world * en.limits.edges_per_world
        for k in range(en.limits.offsets[local], en.limits.offsets[local + 1]):
            j = base + en.limits.other[k]
            if en.params.inv_mass[j] != 0.0:
                e = en.limits.edge[k]
                lam = en.limits.edge_lambda[eb + e]
                k_al = edge_penalty(en.limits, en.params, e, mb, m_h2)
                _gl, hl = limit_block(xi, x[j], en.limits.edge_rest[e], en.limits.edge_limit[e], lam, k_al)
                if row >= 0:
                    s = h.limit_slot[k]
                    h.a[row, s] = h.a[row, s] - hl
                else:
                    total -= hl
    return total


@wp.func
def fine_gradient(h: Hierarchy, en: Energy, x: wp.array[wp.vec3], world: int, local: int):
    """Vertex ``local``'s block of the energy at ``x`` (``vertex_system``), its ``-grad`` into level 0's ``h.r`` (0 for
    a pinned vertex, which does not move): ``(free, g, H, m / h^2)``."""
    i = world * en.params.particles_per_world + local
    row = node_index(h, 0, world, local)
    w = en.params.inv_mass[i]
    if w == 0.0:
        h.r[row] = wp.vec3(0.0)
        return 0, wp.vec3(0.0), wp.mat33(0.0), 0.0
    m_h2 = 1.0 / (w * en.dt * en.dt)
    g, hess, _g_q, _h_q, _t, _l = vertex_system(en.adjacency, en.bending, en.limits, en.sc, en.air, en.params,
                                                en.colliders, en.x_n, en.y, en.alpha, en.frame_dt, en.dt, x, world,
                                                local, m_h2)  # fmt: skip
    h.r[row] = -g
    return 1, g, hess, m_h2


@wp.func
def prepare_vertex(h: Hierarchy, en: Energy, solve: Solve, x: wp.array[wp.vec3], world: int, local: int):
    """Vertex ``local``'s row of the fine system at ``x`` where its world assembles this time (its blocks into
    ``h.a``, columns of pinned vertices dropped, a pinned vertex's row the identity), and its ``-grad`` into ``h.r``
    (the blocks kept from their last assembly otherwise)."""
    if solve.active[world] == 0:
        return 0
    if assembles(solve.sweeps, world):
        row = node_index(h, 0, world, local)
        for s in range(SLOTS):
            h.a[row, s] = wp.mat33(0.0)
        free, _g, hess, m_h2 = fine_gradient(h, en, x, world, local)
        if free == 0:
            h.a[row, CENTRE] = wp.identity(n=3, dtype=float)
        else:
            h.a[row, CENTRE] = hess
            couplings(h, en, x, world, local, m_h2, row)
    else:
        fine_gradient(h, en, x, world, local)
    return 0


@wp.func
def coarsen_node(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, local: int):
    """Node ``local`` of level ``l``'s stencil, ``(P^T A P)``, from level ``l - 1`` (whose pinned vertices, on level
    0, take no part), and the inverse of its diagonal block, where its world assembles this time."""
    if solve.active[world] == 0 or not assembles(solve.sweeps, world):
        return 0
    f = l - 1
    nf0 = h.n0[f]
    nf1 = h.n1[f]
    row = node_index(h, l, world, local)
    for s in range(SLOTS):
        h.a[row, s] = wp.mat33(0.0)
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
    d = h.a[row, CENTRE]
    if wp.abs(wp.determinant(d)) > 1.0e-30:
        h.dinv[row] = wp.inverse(d)
    else:
        h.dinv[row] = wp.mat33(0.0)
    return 0


@wp.func
def translation_vertex(h: Hierarchy, en: Energy, solve: Solve, x: wp.array[wp.vec3], world: int, local: int):
    """Vertex ``local``'s share of its cloth's translation system (``P^T A P`` and ``P^T r`` with ``P`` moving every
    free vertex of the cloth alike): its diagonal block plus its couplings to free neighbours (springs between two of
    them do not stretch under a translation), and its ``-grad``, into the cloth's sums ``h.t_sum`` (its ``-grad``
    into ``h.r`` too)."""
    if solve.active[world] == 0:
        return 0
    free, g, hess, m_h2 = fine_gradient(h, en, x, world, local)
    if free != 0:
        block = hess + couplings(h, en, x, world, local, m_h2, -1)
        c = world * h.cloths + h.vertex_cloth[local]
        for a in range(3):
            for b in range(3):
                wp.atomic_add(h.t_sum, c, a * 3 + b, wp.int64(block[a, b] * BLOCK_UNIT))
            wp.atomic_add(h.t_sum, c, 9 + a, wp.int64(-g[a] * FORCE_UNIT))
    return 0


@wp.func
def translation_cloth(h: Hierarchy, en: Energy, solve: Solve, x: wp.array[wp.vec3], world: int, cloth: int):
    """Cloth ``cloth`` of ``world``: its translation (``h.t_move``) from its sums, which are reset."""
    if solve.active[world] == 0:
        return 0
    c = world * h.cloths + cloth
    block = wp.mat33(0.0)
    rhs = wp.vec3(0.0)
    for a in range(3):
        for b in range(3):
            block[a, b] = float(h.t_sum[c, a * 3 + b]) / BLOCK_UNIT
        rhs[a] = float(h.t_sum[c, 9 + a]) / FORCE_UNIT
    move = wp.vec3(0.0)
    if wp.abs(wp.determinant(block)) > 1.0e-30:
        move = wp.inverse(block) * rhs
    h.t_move[c] = move
    for k in range(12):
        h.t_sum[c, k] = wp.int64(0)
    return 0

"""The V-cycle on the coarse levels: block Gauss-Seidel in 9 colours, the residual restricted down (``P^T``), the
correction prolonged up (``P``). Level 0's correction is not solved for (the sweeps smooth it): the V-cycle's result
is level 1's ``e``, which ``correction.propose_vertex`` interpolates to the vertices.

Stages (``stages.py``), each over a level's nodes: ``restrict_node``, ``smooth_node`` (over one colour's),
``prolong_node``; and ``translate_level``, once a world on the coarsest level.
"""

import warp as wp
from cloth_warp.kernels.implicit_types import Solve
from cloth_warp.kernels.params import Params

from .hierarchy import CENTRE, Hierarchy, fine_weight, fine_window, interpolated, level_nodes, node_index

# Functions only (see hierarchy.py).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})


@wp.func(inline=True)
def stencil_product(h: Hierarchy, l: int, world: int, local: int, skip_centre: int):
    """``(A e)`` at node ``local`` of level ``l`` (without the diagonal block when ``skip_centre``)."""
    n0 = h.n0[l]
    n1 = h.n1[l]
    i = local % n0
    j = local // n0
    row = node_index(h, l, world, local)
    base = node_index(h, l, world, 0)
    out = wp.vec3(0.0)
    # The slots in order, a stencil row at a time, its bounds checked once: the CPU frame's module unrolls these
    # loops of 5 (one loop of SLOTS the C++ compiler unrolled or not depending on what it was inlined into).
    for dj in range(5):
        bj = j + dj - 2
        if bj >= 0 and bj < n1:
            for di in range(5):
                bi = i + di - 2
                s = dj * 5 + di
                if bi >= 0 and bi < n0 and (s != CENTRE or skip_centre == 0):
                    out += h.a[row, s] * h.e[base + bj * n0 + bi]
    return out


@wp.func(inline=True)
def stencil_sum(h: Hierarchy, l: int, world: int, local: int):
    """The sum of node ``local``'s stencil blocks (its row of ``A`` times a uniform shift)."""
    n0 = h.n0[l]
    n1 = h.n1[l]
    i = local % n0
    j = local // n0
    row = node_index(h, l, world, local)
    out = wp.mat33(0.0)
    for dj in range(5):
        bj = j + dj - 2
        if bj >= 0 and bj < n1:
            for di in range(5):
                bi = i + di - 2
                if bi >= 0 and bi < n0:
                    out += h.a[row, dj * 5 + di]
    return out


@wp.func(inline=True)
def translate_level(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, item: int):
    """The best uniform shift of level ``l``'s correction (``h.e``), added to it: ``t`` minimising the level's
    quadratic model along ``e + t 1``, ``(1^T A 1) t = 1^T (r - A e)``; one thread a world, over the level's nodes
    in order. On the coarsest level of a world with no pinned particle, where the translation is soft (only inertia
    and friction resist it) and a few Gauss-Seidel sweeps against the stiff springs leave most of it: without it a
    grid cloth sliding down an incline slid a seventh as far as Coulomb's law has it."""
    if solve.active[world] == 0:
        return 0
    block = wp.mat33(0.0)
    rhs = wp.vec3(0.0)
    for local in range(level_nodes(h, l)):
        row = node_index(h, l, world, local)
        rhs += h.r[row] - stencil_product(h, l, world, local, 0)
        block += stencil_sum(h, l, world, local)
    if wp.abs(wp.determinant(block)) > 1.0e-30:
        t = wp.inverse(block) * rhs
        for local in range(level_nodes(h, l)):
            row = node_index(h, l, world, local)
            h.e[row] = h.e[row] + t
    return 0


@wp.func(inline=True)
def smooth_node(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, item: int):
    """One block Gauss-Seidel update of node ``color_node[start + item]`` of level ``l`` (``h.e``)."""
    if solve.active[world] == 0:
        return 0
    local = h.color_node[start + item]
    row = node_index(h, l, world, local)
    h.e[row] = h.dinv[row] * (h.r[row] - stencil_product(h, l, world, local, 1))
    return 0


@wp.func(inline=True)
def restrict_node(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, local: int):
    """Node ``local`` of level ``l``'s right-hand side (``h.r``): level ``l - 1``'s residual ``r - A e`` restricted
    (``P^T``); its correction (``h.e``) starts at zero. Level 0's correction is zero (the sweeps smooth it), and its
    pinned vertices take no part."""
    if solve.active[world] == 0:
        return 0
    f = l - 1
    nf0 = h.n0[f]
    base = world * params.particles_per_world
    total = wp.vec3(0.0)
    if h.mesh != 0 and l == 1:
        for k in range(h.node_fine_start[local], h.node_fine_start[local + 1]):
            a_local = h.node_fine[k]
            if params.inv_mass[base + a_local] != 0.0:
                total += h.r[node_index(h, 0, world, a_local)] * h.node_fine_weight[k]
    else:
        ci, cj, window = fine_window(h, l, local)
        for aj in range(window[2], window[3]):
            for ai in range(window[0], window[1]):
                wa = fine_weight(h, l, ai, aj, ci, cj)
                a_local = aj * nf0 + ai
                if wa > 0.0:
                    if f == 0:
                        if params.inv_mass[base + a_local] != 0.0:
                            total += h.r[node_index(h, 0, world, a_local)] * wa
                    else:
                        res = h.r[node_index(h, f, world, a_local)] - stencil_product(h, f, world, a_local, 0)
                        total += res * wa
    row = node_index(h, l, world, local)
    h.r[row] = total
    h.e[row] = wp.vec3(0.0)
    return 0


@wp.func(inline=True)
def prolong_node(h: Hierarchy, params: Params, solve: Solve, l: int, start: int, world: int, local: int):
    """Adds level ``l + 1``'s correction, interpolated, to node ``local`` of level ``l`` (``l >= 1``)."""
    if solve.active[world] == 0:
        return 0
    n0 = h.n0[l]
    row = node_index(h, l, world, local)
    h.e[row] = h.e[row] + interpolated(h, l + 1, world, local % n0, local // n0)
    return 0

"""What every stage of the correction reads: the method's constants, the ``Hierarchy`` (the grids, the maps between
them and their linear systems, flat over levels and worlds), and the index and interpolation helpers. (The stages
read the substep's energy from the implicit solver's structs, ``Sweeps``, ``ControlIn`` and ``Substep``.)

Levels are stored flat: level ``l``'s nodes of world ``w`` are ``start[l] + w * nodes(l) + j * n0[l] + i``. A mesh
cloth's level 0 is its vertices (``n0[0]`` of them, ``n1[0] = 1``), each with its own list of neighbours in the
stencil's slots (``slot_vertex``), and level 1 a grid laid over its flat rest shape, from which each vertex is
interpolated bilinearly (``vertex_node``, ``vertex_weight``); the levels above are grids as for a grid cloth.
"""

import warp as wp

# Functions and structs only (compiled into the package's kernels, and into implicit_serial's one-thread frame, with
# those modules' options); the option is for any kernel added here (see the package's).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})

SLOTS = 25
"""A node's stencil: the offsets ``(di, dj)`` in ``[-2, 2]^2``, slot ``(dj + 2) * 5 + di + 2`` (the centre is 12)."""
CENTRE = 12
BLOCK_UNIT = wp.constant(1048576.0)
"""Fixed-point units per N/m of the translation's block sums (2^20)."""
FORCE_UNIT = wp.constant(4294967296.0)
"""Fixed-point units per N of the translation's right-hand side sums (2^32)."""
STEPS = wp.constant(3)
"""Fractions of a correction tried (1, 1/2, 1/4), all evaluated in one pass."""
ENERGY_UNIT = wp.constant(1099511627776.0)
"""Fixed-point units per joule of the energy-change sums (2^40: resolution 9e-13 J, range 8e6 J)."""
CORRECTION_ARMIJO = wp.constant(1.0e-4)
MAX_CORRECTION = wp.constant(0.5)
"""Largest share of a coarse-grid correction a vertex takes, per its rest spacing."""
COARSEST_SWEEPS = 16
"""Gauss-Seidel sweeps on the coarsest grid (alternating the colours' order)."""
REASSEMBLE = wp.constant(4)
"""The linear systems are assembled at the correction after a step's first sweep and then after every this many
sweeps; between, only the right-hand side follows the iterate (the blocks change little from sweep to sweep)."""


@wp.struct
class Hierarchy:
    """The grids of a multigrid hierarchy (level 0: the cloth's vertices) and their linear systems, flat over levels
    and worlds."""

    levels: int
    """Grids, the cloth's included (0: no hierarchy)."""
    n0: wp.array[int]
    """Nodes along the grid's first direction per level."""
    n1: wp.array[int]
    start: wp.array[int]
    """First node of each level in the flat arrays (every world's nodes of a level are contiguous)."""
    map_start0: wp.array[int]
    """Where level ``l``'s entries of ``down0`` start (indexed by the fine level's ``i``), shape (levels,)."""
    down0: wp.array[wp.vec2i]
    """For a node ``i`` of level ``l - 1`` along the first direction: the two nodes of level ``l`` it interpolates."""
    weight0: wp.array[wp.vec2]
    """Their weights (the second 0 where the node lies on a coarse node)."""
    map_start1: wp.array[int]
    down1: wp.array[wp.vec2i]
    weight1: wp.array[wp.vec2]
    centre_start0: wp.array[int]
    """Where level ``l``'s entries of ``centre0`` start (indexed by its own ``i``)."""
    centre0: wp.array[int]
    """The fine index (on level ``l - 1``) of each node of level ``l`` along the first direction."""
    centre_start1: wp.array[int]
    centre1: wp.array[int]
    color_start: wp.array[int]
    """Level ``l``'s colour ``c`` is ``color_node[color_start[9 l + c]:color_start[9 l + c + 1]]``."""
    color_node: wp.array[int]
    """A level's nodes (local to a world) by colour."""
    schedule: wp.array2d[int]
    """The correction's stages in order, a row each: ``(stage, level, start, count)`` (``stages.schedule``): the
    launches of ``cloth_warp.solvers.multigrid`` and the loops of ``correction_serial`` both run it."""
    a: wp.array2d[wp.mat33]
    """Each node's stencil of 3x3 blocks, shape (nodes, SLOTS)."""
    dinv: wp.array[wp.mat33]
    """The inverse of each node's diagonal block (0 where it has none: a node of pinned vertices only)."""
    r: wp.array[wp.vec3]
    """Right-hand side [N] of each node."""
    e: wp.array[wp.vec3]
    """Correction [m] of each node (level 0: each vertex's share, as the line search tries it)."""
    change: wp.array2d[wp.int64]
    """Per world: the energy change of each fraction of the correction, then its slope (fixed point, ``ENERGY_UNIT``),
    shape (worlds, STEPS + 1)."""
    accepted: wp.array[float]
    """Per world: the fraction of the correction taken."""
    translation: int
    """1 where the world has no grid hierarchy: the correction is then each cloth's best translation (the coarsest
    level of any hierarchy, one node a cloth), which the sweeps alone find slowest of all (a stiff sheet in free fall
    fell a quarter as far as it should at a loose tolerance)."""
    cloths: int
    vertex_cloth: wp.array[int]
    """The cloth of each vertex of world 0."""
    t_sum: wp.array2d[wp.int64]
    """Per (world, cloth): its translation's 3x3 block and right-hand side, summed in fixed point, shape (worlds *
    cloths, 12)."""
    t_move: wp.array[wp.vec3]
    """Per (world, cloth): the translation [m]."""
    load: wp.array[wp.vec3]
    """The solver's ``Solve.load`` (the friction's normal force of each particle's last sweep)."""
    spring_slot: wp.array[int]
    """The slot of each of the fine level's spring rows (``Adjacency``) entries."""
    bend_slot: wp.array[int]
    """The slot of each bending row entry."""
    limit_slot: wp.array[int]
    """The slot of each limited-edge row entry."""
    membrane_slot: wp.array[int]
    """The slots of each membrane row entry's two other corners (``2 k``, ``2 k + 1``: corners ``a + 1``, ``a + 2``)."""
    mesh: int
    """1 where level 0 is a mesh cloth's vertices under a grid laid over its rest shape (level 1)."""
    slot_vertex: wp.array2d[int]
    """A mesh cloth's level 0: the vertex in each slot of a vertex's stencil row (itself in the centre; -1 for an
    empty slot), shape (vertices, SLOTS)."""
    vertex_node: wp.array[wp.vec4i]
    """A mesh cloth's level 0: the four nodes of level 1 (local) that each vertex interpolates."""
    vertex_weight: wp.array[wp.vec4]
    """Their bilinear weights."""
    node_fine_start: wp.array[int]
    """A mesh cloth's level 1: node ``k``'s vertices are ``node_fine[node_fine_start[k]:node_fine_start[k + 1]]``."""
    node_fine: wp.array[int]
    """The vertices (local) whose interpolation each node of level 1 takes part in."""
    node_fine_weight: wp.array[float]
    """The node's weight in each of those interpolations."""


@wp.func
def assembles(sweeps: wp.array[int], world: int):
    """Whether this sweep's correction of ``world`` assembles its systems (``sweeps``: the sweeps before this one)."""
    return sweeps[world] % REASSEMBLE == 0


@wp.func
def level_nodes(h: Hierarchy, l: int):
    return h.n0[l] * h.n1[l]


@wp.func
def node_index(h: Hierarchy, l: int, world: int, local: int):
    return h.start[l] + world * level_nodes(h, l) + local


@wp.func
def slot_of(di: int, dj: int):
    return (dj + 2) * 5 + di + 2


@wp.func
def step_fraction(k: int):
    """The ``k``-th fraction of the correction tried: 1, 1/2, 1/4."""
    return 1.0 / float(1 << k)


@wp.func
def interpolation_at(h: Hierarchy, c: int, i: int, j: int):
    """For node ``(i, j)`` of level ``c - 1``: the two nodes of level ``c`` it interpolates along each direction and
    their weights, ``(down0, weight0, down1, weight1)``."""
    m0 = h.down0[h.map_start0[c] + i]
    w0 = h.weight0[h.map_start0[c] + i]
    m1 = h.down1[h.map_start1[c] + j]
    w1 = h.weight1[h.map_start1[c] + j]
    return m0, w0, m1, w1


@wp.func
def fine_weight(h: Hierarchy, l: int, fi: int, fj: int, ci: int, cj: int):
    """The weight of node ``(ci, cj)`` of level ``l`` in the interpolation of node ``(fi, fj)`` of level ``l - 1``."""
    m0, w0, m1, w1 = interpolation_at(h, l, fi, fj)
    wi = float(0.0)  # noqa: UP018 - a Warp variable the branches change, not a constant
    if m0[0] == ci:
        wi = w0[0]
    elif m0[1] == ci:
        wi = w0[1]
    wj = float(0.0)  # noqa: UP018
    if m1[0] == cj:
        wj = w1[0]
    elif m1[1] == cj:
        wj = w1[1]
    return wi * wj


@wp.func
def interpolated(h: Hierarchy, c: int, world: int, i: int, j: int):
    """Level ``c``'s correction interpolated at node ``(i, j)`` of level ``c - 1`` (``P e``)."""
    m0, w0, m1, w1 = interpolation_at(h, c, i, j)
    base = node_index(h, c, world, 0)
    nc0 = h.n0[c]
    add = wp.vec3(0.0)
    for q in range(2):
        for p in range(2):
            wb = w0[p] * w1[q]
            if wb > 0.0:
                add += h.e[base + m1[q] * nc0 + m0[p]] * wb
    return add


@wp.func
def mesh_interpolated(h: Hierarchy, world: int, local: int):
    """Level 1's correction interpolated at vertex ``local`` of a mesh cloth (``P e``)."""
    nodes = h.vertex_node[local]
    weights = h.vertex_weight[local]
    base = node_index(h, 1, world, 0)
    add = wp.vec3(0.0)
    for q in range(4):
        if weights[q] > 0.0:
            add += h.e[base + nodes[q]] * weights[q]
    return add


@wp.func
def fine_window(h: Hierarchy, l: int, local: int):
    """Node ``local`` of level ``l``: its ``(ci, cj)``, and the nodes of level ``l - 1`` whose interpolation it may
    take part in (the fine nodes around its own), ``(i_begin, i_end, j_begin, j_end)``."""
    nc0 = h.n0[l]
    ci = local % nc0
    cj = local // nc0
    f = l - 1
    centre_i = h.centre0[h.centre_start0[l] + ci]
    centre_j = h.centre1[h.centre_start1[l] + cj]
    window = wp.vec4i(
        wp.max(centre_i - 1, 0), wp.min(centre_i + 2, h.n0[f]), wp.max(centre_j - 1, 0), wp.min(centre_j + 2, h.n1[f])
    )
    return ci, cj, window

"""Spring forces: the one spring-force formula every method uses, the two ways a particle finds its springs
(an implicit regular grid, walked gathering or scattering, or compressed rows), the flat spring lists, the bending
operator, and the linearised operators of the stability estimate. Kernels and functions take a state's arrays as
:class:`Motion` and a grid world's constants as :class:`GridWorld`.

The force on particle 1 of a spring is ``F1 = -(ke (|P1-P2| - L) + kd (v1-v2)·d) d`` with
``d = (P1-P2)/|P1-P2|``; particle 2 receives ``-F1``. Velocities are not stored: the state keeps the
displacement over the last substep, so ``v = dq / dt``. Where the damping term is computed differs by
method (the relative velocity, or the relative displacement with ``kd / dt`` folded into the coefficient, three
multiplies a spring fewer), so :func:`spring_tension` takes the relative motion and its coefficient as given.
"""

import warp as wp

from .membrane import Membrane, membrane_force
from .params import Params

wp.set_module_options({"enable_backward": False})

# Below this length [m] a spring has no defined direction; it contributes no force instead of a NaN.
MIN_SPRING_LENGTH = 1.0e-9

vec6 = wp.types.vector(length=6, dtype=float)

# The six grid neighbours (di, dj) a particle is the first particle of a spring with, in the order
# ``builder.grid_springs`` lists the spring kinds: stretch along i and j, the two shear diagonals, bend along
# i and j. The springs where it is the second particle are the same offsets negated.
GRID_OFFSETS = wp.constant(wp.types.matrix(shape=(6, 2), dtype=int)(1, 0, 0, 1, 1, 1, -1, 1, 2, 0, 0, 2))


@wp.func
def spring_tension(q: wp.vec3, qj: wp.vec3, relative: wp.vec3, rest: float, ke: float, kd: float):
    """``T = (ke (|xij| - rest) + kd relative·d) d`` of one spring between the particles at ``q`` and ``qj``
    (``xij = q - qj``, ``d = xij / |xij|``): the force on the particle at ``qj``, and minus the force on the one
    at ``q``. ``relative`` is the relative motion (velocity, or displacement with ``kd`` already divided by the
    substep)."""
    xij = q - qj
    length = wp.length(xij)
    # Branch-free guard: a zero-length spring has xij = 0, so d = 0 and it adds no force (no NaN).
    d = xij * (1.0 / wp.max(length, MIN_SPRING_LENGTH))
    return (ke * (length - rest) + kd * wp.dot(relative, d)) * d


@wp.struct
class Adjacency:
    """Springs seen from each particle of world 0: compressed rows, or implicit for a regular grid.

    A world that is one grid cloth (``grid_nx > 0``) needs no lists at all: its springs are the grid's
    fixed neighbour offsets with one rest length per direction, so a substep reads only the particles'
    own state (~52 bytes a particle instead of ~200 with the lists of a 12-spring particle). The rows are
    then one-element placeholders. Both layouts visit a particle's springs in the same order, so they give
    the same bits. Which one a kernel reads is fixed when it is compiled (see ``verlet.step_gather_kernel``).
    """

    offsets: wp.array[int]
    """Row starts, shape (particles_per_world + 1,)."""
    neighbor: wp.array[int]
    """The other particle of each spring, local to its world."""
    rest: wp.array[float]
    """Rest length [m]."""
    material: wp.array[int]
    """Material index local to the world."""
    grid_nx: int
    """Grid particles along a row (0: use the rows above); particle (i, j) is ``j * grid_nx + i``."""
    grid_ny: int
    """Grid rows."""
    grid_rest: vec6
    """Rest lengths [m] in the order of ``GRID_OFFSETS``."""
    grid_material: wp.vec3i
    """Material index local to the world of the stretch, shear and bend springs."""


@wp.struct
class Motion:
    """A state's arrays as kernels take them: positions and the displacements over the last substep."""

    q: wp.array[wp.vec3]
    """Positions [m], shape (particle_count,)."""
    dq: wp.array[wp.vec3]
    """Displacements [m] over the last substep (``v = dq / dt``), shape (particle_count,)."""


@wp.struct
class GridWorld:
    """What a grid walk reads of one world beside the particles' motion: the grid's size, rest lengths and the
    world's spring coefficients (small values, cheap to pass per particle)."""

    nx: int
    ny: int
    rest: vec6
    """Rest lengths [m] in the order of ``GRID_OFFSETS``."""
    coef: vec6
    """(ke, kd) of the stretch, shear and bend springs, interleaved; kd per unit of the relative motion the walk
    uses (``grid_world``'s ``kd_scale``)."""


@wp.func
def grid_world(adjacency: Adjacency, params: Params, world: int, kd_scale: float):
    """The grid of ``adjacency`` with ``world``'s spring coefficients, its damping times ``kd_scale`` (1: the
    relative velocity is used; ``1 / dt``: the relative displacement, three multiplies a spring fewer)."""
    g = GridWorld()
    g.nx = adjacency.grid_nx
    g.ny = adjacency.grid_ny
    g.rest = adjacency.grid_rest
    m = adjacency.grid_material
    base = world * params.materials_per_world
    ke = params.material_ke
    kd = params.material_kd
    g.coef = vec6(
        ke[base + m[0]],
        kd[base + m[0]] * kd_scale,
        ke[base + m[1]],
        kd[base + m[1]] * kd_scale,
        ke[base + m[2]],
        kd[base + m[2]] * kd_scale,
    )
    return g


@wp.func(inline=True)
def on_grid(grid: GridWorld, i: int, j: int, di: int, dj: int):
    """Whether grid particle (i, j) has a neighbour at (i + di, j + dj). Inlined where the offsets are constants
    (an unrolled walk), one comparison remains per nonzero offset."""
    return (
        (di <= 0 or i + di < grid.nx)
        and (di >= 0 or i + di >= 0)
        and (dj <= 0 or j + dj < grid.ny)
        and (dj >= 0 or j + dj >= 0)
    )


@wp.func(inline=True)
def grid_tension(grid: GridWorld, k: int, q: wp.vec3, qn: wp.vec3, relative: wp.vec3):
    """``spring_tension`` of the grid spring of offset ``k`` (``GRID_OFFSETS``) from the particle at ``q`` to its
    neighbour at ``qn``, ``relative`` their relative motion."""
    kind = k // 2
    return spring_tension(q, qn, relative, grid.rest[k], grid.coef[2 * kind], grid.coef[2 * kind + 1])


def _grid_gather(sign: int, kinds: int):
    """The walk over a grid particle's springs to its neighbours at ``sign * GRID_OFFSETS`` (``+1``: the springs
    where it comes first; ``-1``: second), ``kinds = 6`` all, ``4`` stretch and shear only (a grid without bend
    springs), fixed when it is compiled."""

    def walk(
        f: wp.vec3, grid: GridWorld, state_in: Motion, p: int, i: int, j: int, q: wp.vec3, dq: wp.vec3, inv_dt: float
    ):
        """``f`` plus the forces on grid particle (i, j), stored at ``p`` with motion ``q, dq``, of its springs to
        these neighbours, added one by one in the order the builder lists them (so that both halves of a gather sum
        as one walk would); the relative motion is the relative velocity ``(dq - dq_j) * inv_dt``."""
        for k in range(wp.static(kinds)):
            di = GRID_OFFSETS[k, 0] * wp.static(sign)
            dj = GRID_OFFSETS[k, 1] * wp.static(sign)
            if on_grid(grid, i, j, di, dj):
                n = p + dj * grid.nx + di
                f -= grid_tension(grid, k, q, state_in.q[n], (dq - state_in.dq[n]) * inv_dt)
        return f

    return wp.func(walk, name=f"grid_gather_{'forward' if sign > 0 else 'backward'}_{kinds}")


def _grid_scatter(kinds: int):
    """The walk over the springs where a grid particle comes first that also hands each spring's force to the
    other particle (the serial CPU frame visits every spring once), ``kinds`` as in ``_grid_gather``."""

    def walk(
        f: wp.vec3, grid: GridWorld, state_in: Motion, p: int, i: int, j: int, q: wp.vec3, dq: wp.vec3,
        f_acc: wp.array[wp.vec3],
    ):  # fmt: skip
        """``f`` plus the forces on grid particle (i, j) of its springs to the neighbours after it; each spring's
        force on the neighbour is added to its entry of the accumulator ``f_acc``. The relative motion is the
        relative displacement (``grid.coef``'s damping has ``1 / dt`` folded in)."""
        for k in range(wp.static(kinds)):
            di = GRID_OFFSETS[k, 0]
            dj = GRID_OFFSETS[k, 1]
            if on_grid(grid, i, j, di, dj):
                n = p + dj * grid.nx + di
                t = grid_tension(grid, k, q, state_in.q[n], dq - state_in.dq[n])
                f -= t
                wp.atomic_add(f_acc, n, t)
        return f

    return wp.func(walk, name=f"grid_scatter_{kinds}", inline=True)


# (direction, kinds) -> the gather walk (a gather reads both directions); kinds -> the scatter walk (the serial
# frame's, forward only); grids with and without bend springs.
GRID_GATHER = {(s, k): _grid_gather(s, k) for s in (1, -1) for k in (6, 4)}
GRID_SCATTER = {k: _grid_scatter(k) for k in (6, 4)}


@wp.func
def rows_spring_force(
    adjacency: Adjacency, params: Params, state_in: Motion, p: int, world: int, q: wp.vec3, dq: wp.vec3, inv_dt: float
):
    """Sum of the spring forces on particle ``p`` of ``world`` (motion ``q, dq``) from its compressed row."""
    base = world * params.particles_per_world
    local = p - base
    material_base = world * params.materials_per_world
    f = wp.vec3(0.0)
    for k in range(adjacency.offsets[local], adjacency.offsets[local + 1]):
        j = base + adjacency.neighbor[k]
        mat = material_base + adjacency.material[k]
        relative = (dq - state_in.dq[j]) * inv_dt
        f -= spring_tension(
            q, state_in.q[j], relative, adjacency.rest[k], params.material_ke[mat], params.material_kd[mat]
        )
    return f


@wp.struct
class SpringList:
    """Every world's springs as flat lists, for the kernels that run spring by spring."""

    indices: wp.array[wp.vec2i]
    """Particle pairs, shape (spring_count,)."""
    rest: wp.array[float]
    """Rest lengths [m], shape (spring_count,)."""
    ke: wp.array[float]
    """Stiffness [N/m] per spring (a copy of its material's: the indirection costs ~15% on the CPU)."""
    kd: wp.array[float]
    """Damping [N s/m] per spring."""


@wp.struct
class ModelSprings:
    """The model's springs as the stability estimate reads them: pairs, rest lengths and each one's material."""

    indices: wp.array[wp.vec2i]
    """Particle pairs, shape (spring_count,)."""
    rest: wp.array[float]
    """Rest lengths [m], shape (spring_count,)."""
    material: wp.array[int]
    """Each spring's material (row of ``ke`` and ``kd``)."""
    ke: wp.array[float]
    """Stiffness [N/m] per material."""
    kd: wp.array[float]
    """Damping [N s/m] per material."""


@wp.kernel
def apply_spring_operator(
    # Model:
    springs: ModelSprings,
    particle_sqrt_inv_mass: wp.array[float],
    particle_q: wp.array[wp.vec3],
    # In:
    a: float,
    b: float,
    x: wp.array[wp.vec3],
    # Out:
    y: wp.array[wp.vec3],
):
    """y += W^1/2 (a K + b C) W^1/2 x, with K and C the stiffness and damping matrices of the springs
    linearised about ``particle_q``. A spring stretched past its rest length adds its geometric stiffness
    ``ke (1 - rest / length) (I - d d^T)`` (the pull of its tension across it); a compressed one's, negative,
    is left out, which can only raise the estimate."""
    tid = wp.tid()
    ij = springs.indices[tid]
    i = ij[0]
    j = ij[1]
    xij = particle_q[i] - particle_q[j]
    length = wp.length(xij)
    if length < MIN_SPRING_LENGTH:
        return
    d = xij / length
    mat = springs.material[tid]
    ke = a * springs.ke[mat]
    geometric = ke * wp.max(0.0, 1.0 - springs.rest[tid] / length)
    si = particle_sqrt_inv_mass[i]
    sj = particle_sqrt_inv_mass[j]
    u = si * x[i] - sj * x[j]
    along = wp.dot(d, u)
    t = (ke + b * springs.kd[mat]) * along * d + geometric * (u - along * d)
    wp.atomic_add(y, i, si * t)
    wp.atomic_sub(y, j, sj * t)


@wp.struct
class Bending:
    """World 0's bending operator ``Q`` per unit flexural rigidity as compressed rows of its off-diagonal
    entries (``cloth_warp.bending.bending_operator``), read by every world with its own particle offset."""

    offsets: wp.array[int]
    """Row starts, shape (particles_per_world + 1,)."""
    neighbor: wp.array[int]
    """Column (a particle local to the world) of each entry."""
    weight: wp.array[float]
    """``Q_ij`` [1/m^2]."""
    cloth: wp.array[int]
    """The cloth of each particle of world 0, shape (particles_per_world,): its flexural rigidity's index."""
    membrane: Membrane
    """The mesh material cloths' membrane triangles (``kernels/membrane.py``): with the bending operator, the
    material cloths' continuum terms."""


@wp.func
def bending_force(
    bending: Bending, params: Params, state_in: Motion, p: int, world: int, q: wp.vec3, dq: wp.vec3, inv_dt: float
):
    """``-B sum_j Q_ij ((x_j - x_i) + beta (v_j - v_i))`` [N] on particle ``p`` of ``world`` (motion ``q, dq``):
    the quadratic bending force (linear in the positions) with its Rayleigh damping; plus, on a mesh material
    cloth, its membrane's force (``kernels/membrane.py``)."""
    base = world * params.particles_per_world
    local = p - base
    c = world * params.cloths_per_world + bending.cloth[local]
    ke = params.bend_ke[c]
    kd = params.bend_kd[c] * inv_dt
    s = wp.vec3(0.0)
    for k in range(bending.offsets[local], bending.offsets[local + 1]):
        j = base + bending.neighbor[k]
        s += bending.weight[k] * (ke * (state_in.q[j] - q) + kd * (state_in.dq[j] - dq))
    if bending.membrane.offsets.shape[0] > 1:
        return membrane_force(bending.membrane, params, state_in.q, state_in.dq, p, world, q, dq, inv_dt) - s
    return -s


@wp.kernel
def eval_bending(
    # Model:
    bending: Bending,
    # Control:
    params: Params,
    # State in:
    state_in: Motion,
    inv_dt: float,
    # Accumulator:
    f_acc: wp.array[wp.vec3],
):
    """Adds each particle's bending force to its entry of ``f_acc`` (no sharing, no atomics)."""
    p = wp.tid()
    world = p // params.particles_per_world
    f_acc[p] = f_acc[p] + bending_force(bending, params, state_in, p, world, state_in.q[p], state_in.dq[p], inv_dt)


def launch_eval_bending(bending: Bending, params, state_in: Motion, dt: float, f_acc):
    """Adds the bending forces of ``state_in`` (a :class:`Motion`) with substep ``dt`` to ``f_acc``."""
    count = f_acc.shape[0]
    if count == 0:
        return
    wp.launch(
        eval_bending,
        dim=count,
        inputs=[bending, params, state_in, 1.0 / dt],
        outputs=[f_acc],
        device=f_acc.device,
    )


@wp.kernel
def apply_bending_operator(
    # Model:
    offsets: wp.array[int],
    neighbor: wp.array[int],
    weight: wp.array[float],
    particle_coef: wp.array[float],
    particle_sqrt_inv_mass: wp.array[float],
    particles_per_world: int,
    # In:
    x: wp.array[wp.vec3],
    # Out:
    y: wp.array[wp.vec3],
):
    """y += W^1/2 (c Q) W^1/2 x for the bending operator, ``c`` per particle (``a B + b beta B`` of its cloth):
    the bending part of the stability estimate's operator. ``Q``'s rows sum to zero, so its diagonal is
    ``-sum_j Q_ij``; ``c`` is one value over a cloth, and a row never leaves its cloth, so ``c Q`` stays
    symmetric."""
    tid = wp.tid()
    world = tid // particles_per_world
    base = world * particles_per_world
    local = tid - base
    si = particle_sqrt_inv_mass[tid]
    xi = si * x[tid]
    s = wp.vec3(0.0)
    for k in range(offsets[local], offsets[local + 1]):
        j = base + neighbor[k]
        s += weight[k] * (particle_sqrt_inv_mass[j] * x[j] - xi)
    y[tid] = y[tid] + particle_coef[tid] * si * s

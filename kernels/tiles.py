"""Several substeps per launch for grid cloths too large for one thread block: tiles with a halo.

A grid world larger than a block (``kernels/block.py``) is cut into tiles of ``TILE_OWNED`` x ``TILE_OWNED``
particles. A block loads its tile plus a halo of ``TILE_HALO`` rows and columns around it (at most
``TILE`` x ``TILE`` = 1024 particles) into shared memory and runs up to ``TILE_SUBSTEPS`` substeps there,
treating the loaded rectangle as if it were the whole cloth. Its outer rows and columns are then wrong
where the rectangle's edge is not the cloth's: a particle's springs reach two particles (bend springs), so
each substep spoils two more rings inwards. After ``TILE_SUBSTEPS`` substeps the spoiled rings are exactly
the halo; the block writes back only its own tile, which is exact. The halo is computed redundantly
(1024 particles for 256 kept), in exchange for one launch per ``TILE_SUBSTEPS`` substeps instead of one per
substep: that is what bounds cloths of 64^2 to 256^2, whose launches cost more than their arithmetic.

A kept particle sees the same neighbour states as in ``step_gather`` and runs the same arithmetic
(``grid_spring_force``, ``advance_and_collide``), so both give the same motion. CUDA only.
"""

import warp as wp

from .block import BLOCK_THREADS, MAX_BLOCK, sync_block
from .collide import Colliders
from .fused import Adjacency, advance_and_collide, grid_spring_force

wp.set_module_options({"enable_backward": False})

TILE = 32
"""Edge of the loaded rectangle: TILE * TILE = MAX_BLOCK particles, two per thread of BLOCK_THREADS."""
TILE_SUBSTEPS = 4
"""Substeps a launch."""
TILE_HALO = 2 * TILE_SUBSTEPS
"""Rows spoiled by TILE_SUBSTEPS substeps: two a substep (the bend springs' reach)."""
TILE_OWNED = TILE - 2 * TILE_HALO
"""Edge of the tile a block writes back."""

assert TILE * TILE == MAX_BLOCK == 2 * BLOCK_THREADS and TILE_OWNED > 0


@wp.func_native(f"__shared__ float tile_state[{2 * 3 * MAX_BLOCK}];\nreturn (wp::uint64)tile_state;")
def tile_state_address() -> wp.uint64:
    """The address of this block's shared buffer: positions, then velocities, of MAX_BLOCK particles."""
    ...


@wp.func
def tile_particle(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    gravity: wp.vec3,
    drag: float,
    colliders: Colliders,
    tid: int,
    cell: int,
    width: int,
    height: int,
    world: int,
    materials_per_world: int,
    sq: wp.array[wp.vec3],
    sdq: wp.array[wp.vec3],
    alpha: float,
    frame_dt: float,
    dt: float,
):
    """Position and velocity after one substep of particle ``tid``, element ``cell`` of a ``width`` x
    ``height`` rectangle of its grid held in ``sq``, ``sdq``."""
    q = sq[cell]
    dq = wp.vec3(0.0)
    w = particle_inv_mass[tid]
    if w != 0.0:
        dq = sdq[cell]
        f = grid_spring_force(
            adjacency, material_ke, material_kd, sq, sdq, cell % width, cell // width, width, height, cell,
            world * materials_per_world, q, dq, 1.0 / dt,
        )  # fmt: skip
        q, dq = advance_and_collide(q, dq, f, w, gravity, drag, colliders, particle_radius[tid], world, alpha,
                                    frame_dt, dt)  # fmt: skip
    return q, dq


# launch_bounds: at most 65536 / 512 = 128 registers a thread, or a launch fails (CUDA error 701).
@wp.kernel(grid_stride=False, launch_bounds=BLOCK_THREADS)
def simulate_tiles(
    # Model:
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    tiles_x: int,
    tiles_y: int,
    # Control:
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    colliders: Colliders,
    # Scalars: substeps first_substep .. first_substep + steps - 1 of a frame of `substeps`.
    first_substep: int,
    steps: int,
    substeps: int,
    frame_dt: float,
    dt: float,
    # State in, out:
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    thread = wp.tid()
    block = thread // BLOCK_THREADS
    first = thread - block * BLOCK_THREADS
    second = first + BLOCK_THREADS
    world = block // (tiles_x * tiles_y)
    tile = block - world * tiles_x * tiles_y
    nx = adjacency.grid_nx
    ny = adjacency.grid_ny
    # The tile this block keeps, [i0, i1) x [j0, j1), and the rectangle it loads, [li0, li1) x [lj0, lj1).
    i0 = (tile % tiles_x) * TILE_OWNED
    j0 = (tile // tiles_x) * TILE_OWNED
    i1 = wp.min(i0 + TILE_OWNED, nx)
    j1 = wp.min(j0 + TILE_OWNED, ny)
    li0 = wp.max(i0 - TILE_HALO, 0)
    lj0 = wp.max(j0 - TILE_HALO, 0)
    width = wp.min(i1 + TILE_HALO, nx) - li0
    height = wp.min(j1 + TILE_HALO, ny) - lj0
    cells = width * height
    base = world * particles_per_world
    # Model index of the two cells of this thread (-1: none).
    g0 = -1
    g1 = -1
    if first < cells:
        g0 = base + (lj0 + first // width) * nx + li0 + first % width
    if second < cells:
        g1 = base + (lj0 + second // width) * nx + li0 + second % width

    address = tile_state_address()
    sq = wp.array(ptr=address, shape=(cells,), dtype=wp.vec3)
    sdq = wp.array(ptr=address + wp.uint64(MAX_BLOCK * 12), shape=(cells,), dtype=wp.vec3)
    if g0 >= 0:
        sq[first] = q_in[g0]
        sdq[first] = dq_in[g0]
    if g1 >= 0:
        sq[second] = q_in[g1]
        sdq[second] = dq_in[g1]
    gravity = world_gravity[world]
    drag = world_drag[world]
    q0 = wp.vec3(0.0)
    dq0 = wp.vec3(0.0)
    q1 = wp.vec3(0.0)
    dq1 = wp.vec3(0.0)
    for k in range(steps):
        alpha = float(first_substep + k + 1) / float(substeps)
        sync_block()  # the rectangle's state of the substep before is complete
        if g0 >= 0:
            q0, dq0 = tile_particle(
                adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag, colliders,
                g0, first, width, height, world, materials_per_world, sq, sdq, alpha, frame_dt, dt,
            )  # fmt: skip
        if g1 >= 0:
            q1, dq1 = tile_particle(
                adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag, colliders,
                g1, second, width, height, world, materials_per_world, sq, sdq, alpha, frame_dt, dt,
            )  # fmt: skip
        sync_block()  # every thread has read the states it needed
        if g0 >= 0:
            sq[first] = q0
            sdq[first] = dq0
        if g1 >= 0:
            sq[second] = q1
            sdq[second] = dq1
    # Write back the kept tile only.
    if g0 >= 0:
        i = li0 + first % width
        j = lj0 + first // width
        if i >= i0 and i < i1 and j >= j0 and j < j1:
            q_out[g0] = q0
            dq_out[g0] = dq0
    if g1 >= 0:
        i = li0 + second % width
        j = lj0 + second // width
        if i >= i0 and i < i1 and j >= j0 and j < j1:
            q_out[g1] = q1
            dq_out[g1] = dq1


def tile_counts(model) -> tuple[int, int]:
    """Tiles along a grid world's rows and columns."""
    a = model.adjacency
    return -(-a.grid_nx // TILE_OWNED), -(-a.grid_ny // TILE_OWNED)


def launch_tiles(model, control, state_in, state_out, first_substep: int, steps: int, substeps: int,
                 frame_dt: float, dt: float):  # fmt: skip
    """Substeps ``first_substep`` .. ``first_substep + steps - 1`` (at most TILE_SUBSTEPS) from ``state_in``
    into ``state_out``."""
    tx, ty = tile_counts(model)
    wp.launch(
        simulate_tiles,
        dim=model.world_count * tx * ty * BLOCK_THREADS,
        block_dim=BLOCK_THREADS,
        inputs=[
            model.adjacency, model.material_ke, model.material_kd, model.particle_inv_mass, model.particle_radius,
            model.particles_per_world, model.materials_per_world, tx, ty, control.world_gravity,
            control.world_drag, control.colliders, first_substep, steps, substeps, frame_dt, dt,
            state_in.particle_q, state_in.particle_dq,
        ],
        outputs=[state_out.particle_q, state_out.particle_dq],
        device=model.device,
    )  # fmt: skip

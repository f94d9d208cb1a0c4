"""A whole frame in one launch on CUDA: one thread block per batch copy ("world"), its state in shared memory.

When a world's particles fit in one thread block (at most 1024, a 32 x 32 cloth), its threads can run
every substep of a frame without leaving the kernel. The block loads the world's positions and velocities
into shared memory once, runs every substep between two shared buffers (each substep gathers forces from
one into the other, then the block synchronises), and writes the result back once. A frame then costs one
launch instead of one per substep, which is what bounds small cloths and large batches of them, and a
substep reads its neighbours from shared memory instead of the L1/L2 caches: on an H100 the same kernel
with its state in global memory took 10 us a substep for one 32 x 32 cloth. CUDA only: this module is never
loaded on the CPU.
"""

import warp as wp

from .collide import Colliders
from .fused import Adjacency, gather_particle

wp.set_module_options({"enable_backward": False})

# Worlds of up to MAX_BLOCK particles run in one block of at most BLOCK_THREADS threads, each thread
# looping over particles BLOCK_THREADS apart: a block of 1024 threads asks for more registers than an SM
# has (CUDA error 701 on an H100).
MAX_BLOCK = 1024
BLOCK_THREADS = 512


@wp.func_native("__syncthreads();")
def sync_block(): ...


# One state (positions and velocities) of MAX_BLOCK particles: 2 * 1024 * 12 bytes = 24 KiB. Two states would
# be 48 KiB, more than a block may declare statically next to Warp's own shared memory; so a substep computes
# its particles' new states into registers (at most PER_THREAD each), and the block overwrites the shared
# state between two barriers.
SHARED_VEC3 = 2 * MAX_BLOCK
PER_THREAD = MAX_BLOCK // BLOCK_THREADS


@wp.func_native(f"__shared__ float block_state[{3 * SHARED_VEC3}];\nreturn (wp::uint64)block_state;")
def block_state_address() -> wp.uint64:
    """The address of this block's shared buffer of ``SHARED_VEC3`` vec3 values."""
    ...


# launch_bounds: at most 65536 / 512 = 128 registers a thread, or a launch fails (CUDA error 701).
@wp.kernel(grid_stride=False, launch_bounds=BLOCK_THREADS)
def simulate_frame_block(
    # Model:
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    block: int,
    # Control:
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    colliders: Colliders,
    # Scalars:
    substeps: int,
    frame_dt: float,
    # State in/out: the frame starts in (q_a, dq_a) and ends there after an even number of substeps, in
    # (q_b, dq_b) after an odd one, as if each substep wrote the other pair.
    q_a: wp.array[wp.vec3],
    dq_a: wp.array[wp.vec3],
    q_b: wp.array[wp.vec3],
    dq_b: wp.array[wp.vec3],
):
    thread = wp.tid()
    world = thread // block
    first = thread - world * block
    second = first + block  # PER_THREAD = 2: a thread has at most these two particles
    n = particles_per_world
    base = world * n
    address = block_state_address()
    sq = wp.array(ptr=address, shape=(n,), dtype=wp.vec3)
    sdq = wp.array(ptr=address + wp.uint64(MAX_BLOCK * 12), shape=(n,), dtype=wp.vec3)
    if first < n:
        sq[first] = q_a[base + first]
        sdq[first] = dq_a[base + first]
    if second < n:
        sq[second] = q_a[base + second]
        sdq[second] = dq_a[base + second]
    gravity = world_gravity[world]
    drag = world_drag[world]
    dt = frame_dt / float(substeps)
    q0 = wp.vec3(0.0)
    dq0 = wp.vec3(0.0)
    q1 = wp.vec3(0.0)
    dq1 = wp.vec3(0.0)
    for k in range(substeps):
        alpha = float(k + 1) / float(substeps)
        sync_block()  # the state of the substep before is complete
        # Every thread of the block reaches every barrier, with or without particles of its own.
        if first < n:
            q0, dq0 = gather_particle(
                adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag, colliders,
                base + first, first, world, 0, materials_per_world, sq, sdq, alpha, frame_dt, dt,
            )  # fmt: skip
        if second < n:
            q1, dq1 = gather_particle(
                adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag, colliders,
                base + second, second, world, 0, materials_per_world, sq, sdq, alpha, frame_dt, dt,
            )  # fmt: skip
        sync_block()  # every thread has read the state it needed
        if first < n:
            sq[first] = q0
            sdq[first] = dq0
        if second < n:
            sq[second] = q1
            sdq[second] = dq1
    # The global pair that one launch a substep would end in; each thread writes what it computed last.
    if substeps % 2 == 0:
        if first < n:
            q_a[base + first] = q0
            dq_a[base + first] = dq0
        if second < n:
            q_a[base + second] = q1
            dq_a[base + second] = dq1
    else:
        if first < n:
            q_b[base + first] = q0
            dq_b[base + first] = dq0
        if second < n:
            q_b[base + second] = q1
            dq_b[base + second] = dq1

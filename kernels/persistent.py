"""A whole frame in one launch on CUDA, spread over several thread blocks that wait for each other.

Small cloths are bound by launches, not arithmetic: one gather launch a substep costs ~7 us on an H100
whatever the size up to ~64k particles. A frame per thread block (one block a world, the state in shared
memory) was tried and measured slower than gather on an H100 (0.149 against 0.132 ms a frame at 32^2): it
leaves all but one SM idle, and one SM's arithmetic then bounds the substep. Here every thread owns one
particle and runs every substep of the frame; between substeps all blocks meet at a grid-wide barrier (an
arrival counter and a generation number in global memory, the scheme of CUDA's cooperative-groups
``grid.sync()``: fences around the arrival make each substep's writes visible to every block before the
next substep reads them).

A grid barrier needs every block resident at once, or the first ones wait forever for blocks that cannot
start. The simulator launches at most one block of ``PERSISTENT_THREADS`` threads per SM, which always
fits (no shared memory, at most 255 registers a thread by ``launch_bounds``), so this method serves worlds
of up to ``sm_count * PERSISTENT_THREADS`` particles in all. Should a barrier still wait more than about
two seconds (another process holding SMs for that long), it gives up, records ``BARRIER_TIMEOUT`` in
``first_bad`` and the simulator raises an error instead of hanging.

Each particle is computed by ``gather_particle``, as in ``step_gather``, so the methods agree; the last
substep also does the bad-state check of ``find_bad_particle``, which then needs no launch of its own.
CUDA only.
"""

import warp as wp

from .collide import Colliders
from .fused import Adjacency, gather_particle
from .integrate import bad_particle

wp.set_module_options({"enable_backward": False})

PERSISTENT_THREADS = 256
BARRIER_TIMEOUT = -1
"""``first_bad`` value of a grid barrier that timed out."""

_BARRIER = f"""
__syncthreads();
if (threadIdx.x == 0) {{
    volatile int* generation = barrier.data + 1;
    const int seen = *generation;
    __threadfence();
    if (atomicAdd(barrier.data, 1) == blocks - 1) {{
        atomicExch(barrier.data, 0);
        __threadfence();
        atomicAdd(barrier.data + 1, 1);
    }} else {{
        // After one timeout every later barrier of the launch returns at once: the frame is lost anyway.
        volatile int* bad = first_bad.data;
        const long long start = clock64();
        while (*generation == seen && *bad != {BARRIER_TIMEOUT}) {{
            if (clock64() - start > 4000000000LL) {{
                atomicMin(first_bad.data, {BARRIER_TIMEOUT});
                break;
            }}
        }}
    }}
    __threadfence();
}}
__syncthreads();
"""


@wp.func_native(_BARRIER)
def grid_barrier(barrier: wp.array[int], blocks: int, first_bad: wp.array[int]):
    """Returns once every thread of all ``blocks`` blocks has called it (``barrier``: two ints, zero at
    first; they are back at a state that works for the next call when it returns)."""
    ...


# launch_bounds: one block always fits an SM (256 threads of at most 255 registers), see above.
@wp.kernel(grid_stride=False, launch_bounds=PERSISTENT_THREADS)
def simulate_frame_persistent(
    # Model:
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    # Control:
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    colliders: Colliders,
    # Scalars:
    substeps: int,
    frame_dt: float,
    dt: float,
    max_dq: float,
    blocks: int,
    barrier: wp.array[int],
    # State in/out: the frame starts in (q_a, dq_a); odd substeps write (q_b, dq_b), even ones (q_a, dq_a).
    q_a: wp.array[wp.vec3],
    dq_a: wp.array[wp.vec3],
    q_b: wp.array[wp.vec3],
    dq_b: wp.array[wp.vec3],
    # Out:
    first_bad: wp.array[int],
):
    p = wp.tid()
    n = q_a.shape[0]
    world = p // particles_per_world
    local = p - world * particles_per_world
    gravity = wp.vec3(0.0)
    drag = 0.0
    if p < n:
        gravity = world_gravity[world]
        drag = world_drag[world]
    q = wp.vec3(0.0)
    dq = wp.vec3(0.0)
    for k in range(substeps):
        alpha = float(k + 1) / float(substeps)
        if p < n:
            if k % 2 == 0:
                q, dq = gather_particle(
                    adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag,
                    colliders, p, local, world, world * particles_per_world, materials_per_world, q_a, dq_a, alpha,
                    frame_dt, dt,
                )  # fmt: skip
                q_b[p] = q
                dq_b[p] = dq
            else:
                q, dq = gather_particle(
                    adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag,
                    colliders, p, local, world, world * particles_per_world, materials_per_world, q_b, dq_b, alpha,
                    frame_dt, dt,
                )  # fmt: skip
                q_a[p] = q
                dq_a[p] = dq
        if k + 1 < substeps:
            grid_barrier(barrier, blocks, first_bad)  # every thread, with or without a particle
    if p < n and substeps > 0:
        if bad_particle(q, dq, max_dq):
            wp.atomic_min(first_bad, 0, p)

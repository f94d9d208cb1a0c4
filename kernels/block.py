"""A whole frame in one launch on CUDA: one thread block per batch copy ("world").

When a world's particles fit in one thread block (at most 1024, a 32 x 32 cloth), its threads can run
every substep of a frame without leaving the kernel: each substep gathers forces from one pair of state
buffers into the other, then the block synchronises (``__syncthreads`` also orders the global-memory
writes of the block). A frame then costs one launch instead of one per substep, which is what bounds small
cloths and large batches of them. CUDA only: this module is never loaded on the CPU.
"""

import warp as wp

from .collide import Colliders
from .fused import Adjacency, gather_substep

wp.set_module_options({"enable_backward": False})

# Worlds of up to MAX_BLOCK particles run in one block of at most BLOCK_THREADS threads, each thread
# looping over particles BLOCK_THREADS apart: a block of 1024 threads asks for more registers than an SM
# has (CUDA error 701 on an H100).
MAX_BLOCK = 1024
BLOCK_THREADS = 512


@wp.func_native("__syncthreads();")
def sync_block(): ...


@wp.kernel(grid_stride=False)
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
    # State in/out: the frame starts in (q_a, dq_a); odd substeps write (q_b, dq_b), even ones (q_a, dq_a).
    q_a: wp.array[wp.vec3],
    dq_a: wp.array[wp.vec3],
    q_b: wp.array[wp.vec3],
    dq_b: wp.array[wp.vec3],
):
    thread = wp.tid()
    world = thread // block
    first = thread - world * block
    gravity = world_gravity[world]
    drag = world_drag[world]
    dt = frame_dt / float(substeps)
    for k in range(substeps):
        alpha = float(k + 1) / float(substeps)
        # Every thread of the block reaches every barrier, with or without particles of its own.
        for local in range(first, particles_per_world, block):
            tid = world * particles_per_world + local
            if k % 2 == 0:
                gather_substep(
                    adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag,
                    colliders, tid, local, world, particles_per_world, materials_per_world, q_a, dq_a, alpha,
                    frame_dt, dt, q_b, dq_b,
                )  # fmt: skip
            else:
                gather_substep(
                    adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, gravity, drag,
                    colliders, tid, local, world, particles_per_world, materials_per_world, q_b, dq_b, alpha,
                    frame_dt, dt, q_a, dq_a,
                )  # fmt: skip
        sync_block()

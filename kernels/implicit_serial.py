"""The implicit solver's substeps and frames in one thread, for Warp's CPU device (``kernels/implicit.py``'s stages
looped over in the order of their launches: the same functions, so the same bits).

A module of its own: a kernel that inlines a whole frame (sweeps, the multigrid V-cycle, the multipliers, the
checks) is large, and a module is compiled whole for each device it is loaded on, so on CUDA these are never built.
"""

import warp as wp

from .collide import Colliders
from .energy import Air, Limits, SelfContacts
from .forces import Forces
from .handles import Handles
from .implicit import (
    SWEEPS_PER_ITERATION,
    Colors,
    Solve,
    begin_step_item,
    check_world,
    end_vertex,
    finish_check,
    update_edge,
    update_tethers,
    vbd_vertex,
)
from .multigrid import Hierarchy, correction_serial
from .params import Params
from .springs import Adjacency, Bending

# Only the CPU builds this module, so Warp's default unrolling stays (the CUDA modules keep their loops: see
# kernels/implicit.py); unrolled, the CPU frame ran about 20% faster at 32^2 (7.4 against 9.1 ms a sweep).
wp.set_module_options({"enable_backward": False})

CPU_ONLY = True
"""Built by the CPU device only (tests/test_cuda_compile.py leaves it out)."""


@wp.func
def serial_substep(
    adjacency: Adjacency,
    bending: Bending,
    limits: Limits,
    colors: Colors,
    hierarchy: Hierarchy,
    sc: SelfContacts,
    air: Air,
    params: Params,
    colliders: Colliders,
    handles: Handles,
    forces: Forces,
    solve: Solve,
    alpha: float,
    frame_dt: float,
    dt: float,
    begin: int,
    rounds: int,
    end: int,
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    y: wp.array[wp.vec3],
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    """A substep, or part of one, in one thread: the launches of the parallel form (``begin_step`` with ``begin``;
    iterations of ``SWEEPS_PER_ITERATION`` sweeps of ``vbd_color``, then a coarse correction, ``update_limits`` (the
    multipliers, and the bounds' violation at the iteration's end), ``check_worlds`` and ``finish_checks``, while a
    world sweeps, at most ``rounds`` of them unless it is 0, none if it is negative; ``end_step`` with ``end``) as
    loops over the same functions in the same order; vertices of one colour are independent, so the bits are the
    same."""
    n = q_in.shape[0]
    worlds = n // params.particles_per_world
    if begin != 0:
        span = wp.max(n, wp.max(limits.edge_lambda.shape[0], limits.tether_lambda.shape[0]))
        for i in range(span):
            begin_step_item(params, colliders, handles, forces, air, q_in, dq_in, dt, alpha, frame_dt, worlds, solve,
                            limits, y, q_out, i)  # fmt: skip
    done = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    while solve.remaining[0] > 0 and rounds >= 0 and (rounds == 0 or done < rounds):
        done += 1
        for _s in range(SWEEPS_PER_ITERATION):
            for c in range(colors.offsets.shape[0] - 1):
                for world in range(worlds):
                    for v in range(colors.offsets[c], colors.offsets[c + 1]):
                        vbd_vertex(adjacency, bending, limits, sc, air, params, colliders, solve, q_in, y,
                                   alpha, frame_dt, dt, q_out, world, colors.vertex[v])  # fmt: skip
        if hierarchy.levels > 1 or hierarchy.translation != 0:
            correction_serial(hierarchy, adjacency, bending, limits, sc, air, params, colliders, solve.active,
                              solve.sweeps, solve.spacing, solve.residual, q_in, y, alpha, frame_dt, dt,
                              q_out)  # fmt: skip
        if limits.edges_per_world + limits.tethers_per_world > 0:
            edges = limits.edges_per_world * worlds
            for t in range(edges + n):
                if t < edges:
                    update_edge(limits, params, solve, q_out, dt, t)
                else:
                    update_tethers(limits, params, solve, q_out, dt, t - edges)
        for world in range(worlds):
            check_world(solve, world)
        finish_check(solve)
    if end != 0:
        for i in range(n):
            end_vertex(params, colliders, handles, q_in, dq_in, alpha, frame_dt, dt, i, q_out, dq_out)
    return 0


@wp.kernel
def implicit_substep_serial(
    # Model:
    adjacency: Adjacency,
    bending: Bending,
    limits: Limits,
    colors: Colors,
    hierarchy: Hierarchy,
    sc: SelfContacts,
    air: Air,
    # Control:
    params: Params,
    colliders: Colliders,
    handles: Handles,
    forces: Forces,
    # Scratch:
    solve: Solve,
    y: wp.array[wp.vec3],
    # Scalars:
    alpha: float,
    frame_dt: float,
    dt: float,
    begin: int,
    rounds: int,
    end: int,
    # State in:
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    # Out:
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    """An implicit substep, or part of one (``serial_substep``'s ``begin``, ``rounds`` and ``end``), in one launch:
    the CPU device, where detection runs between substeps, or between rounds of sweeps with self-contact."""
    serial_substep(adjacency, bending, limits, colors, hierarchy, sc, air, params, colliders, handles,
                   forces, solve, alpha, frame_dt, dt, begin, rounds, end, q_in, dq_in, y, q_out, dq_out)  # fmt: skip


@wp.kernel
def implicit_frame_serial(
    # Model:
    adjacency: Adjacency,
    bending: Bending,
    limits: Limits,
    colors: Colors,
    hierarchy: Hierarchy,
    sc: SelfContacts,
    air: Air,
    # Control:
    params: Params,
    colliders: Colliders,
    handles: Handles,
    forces: Forces,
    # Scratch:
    solve: Solve,
    y: wp.array[wp.vec3],
    # Scalars:
    substeps: int,
    frame_dt: float,
    # State in/out: the frame starts in (q_a, dq_a); odd substeps write (q_b, dq_b), even ones (q_a, dq_a).
    q_a: wp.array[wp.vec3],
    dq_a: wp.array[wp.vec3],
    q_b: wp.array[wp.vec3],
    dq_b: wp.array[wp.vec3],
):
    """A whole implicit frame in one launch: Warp's CPU device runs a kernel on one thread, where a frame of
    colour sweeps would be hundreds of launches."""
    dt = frame_dt / float(substeps)
    for k in range(substeps):
        alpha = float(k + 1) / float(substeps)
        if k % 2 == 0:
            serial_substep(adjacency, bending, limits, colors, hierarchy, sc, air, params, colliders,
                           handles, forces, solve, alpha, frame_dt, dt, 1, 0, 1, q_a, dq_a, y, q_b, dq_b)  # fmt: skip
        else:
            serial_substep(adjacency, bending, limits, colors, hierarchy, sc, air, params, colliders,
                           handles, forces, solve, alpha, frame_dt, dt, 1, 0, 1, q_b, dq_b, y, q_a, dq_a)  # fmt: skip

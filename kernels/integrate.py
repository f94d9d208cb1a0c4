"""Position Verlet integration of the particles.

``q_next = q + (q - q_prev) exp(-drag dt) + a dt^2``. The state keeps the displacement
``dq = q - q_prev`` rather than ``q_prev`` itself: in float32 far from the origin, ``q - q_prev`` of two
large, nearly equal numbers loses most of its digits, while ``dq`` keeps them (measured in
``tests/physics/test_precision.py``). Pinned particles (inverse mass 0) never move.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel(grid_stride=False)
def integrate_verlet(
    # Model:
    particle_inv_mass: wp.array[float],
    particle_world: wp.array[int],
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    # State in:
    particle_q_in: wp.array[wp.vec3],
    particle_dq_in: wp.array[wp.vec3],
    particle_f_in: wp.array[wp.vec3],
    dt: float,
    # Out:
    particle_q_out: wp.array[wp.vec3],
    particle_dq_out: wp.array[wp.vec3],
):
    tid = wp.tid()
    f = particle_f_in[tid]
    # The forces are consumed here, so the buffer is ready for the next accumulation.
    particle_f_in[tid] = wp.vec3(0.0)

    w = particle_inv_mass[tid]
    q = particle_q_in[tid]
    if w == 0.0:
        particle_q_out[tid] = q
        particle_dq_out[tid] = wp.vec3(0.0)
        return

    world = particle_world[tid]
    a = f * w + world_gravity[world]
    decay = 1.0
    drag = world_drag[world]
    if drag > 0.0:  # exp costs as much as the rest of this kernel on the CPU; skip it without drag
        decay = wp.exp(-drag * dt)
    dq = particle_dq_in[tid] * decay + a * (dt * dt)
    particle_q_out[tid] = q + dq
    particle_dq_out[tid] = dq


def launch_integrate(model, control, state_in, state_out, dt: float):
    """Advances ``state_in`` by one substep into ``state_out`` and zeroes ``state_in.particle_f``."""
    if model.particle_count == 0:
        return
    wp.launch(
        integrate_verlet,
        dim=model.particle_count,
        inputs=[
            model.particle_inv_mass,
            model.particle_world,
            control.world_gravity,
            control.world_drag,
            state_in.particle_q,
            state_in.particle_dq,
            state_in.particle_f,
            dt,
        ],
        outputs=[state_out.particle_q, state_out.particle_dq],
        device=model.device,
    )


# Speed [m/s] above which a particle counts as running away: no cloth scene gets near it (free fall
# needs 17 minutes to reach it), while an unstable explicit step exceeds it within a few substeps.
RUNAWAY_SPEED = 1.0e4


@wp.func
def bad_particle(q: wp.vec3, dq: wp.vec3, max_dq: float):
    """Whether a particle's state is non-finite or runs away (moves more than ``max_dq`` a substep)."""
    s = q[0] + q[1] + q[2] + dq[0] + dq[1] + dq[2]
    # A NaN fails every comparison, so "not (x <= max)" catches NaN and Inf alike.
    return not (wp.abs(s - s) <= 0.0) or not (wp.length(dq) <= max_dq)


@wp.kernel(grid_stride=False)
def find_bad_particle(
    # State in:
    particle_q: wp.array[wp.vec3],
    particle_dq: wp.array[wp.vec3],
    max_dq: float,
    # Out:
    first_bad: wp.array[int],
):
    """Records in ``first_bad[0]`` the lowest index of a particle that is non-finite or runs away."""
    tid = wp.tid()
    if bad_particle(particle_q[tid], particle_dq[tid], max_dq):
        wp.atomic_min(first_bad, 0, tid)


def launch_find_bad_particle(model, state, dt: float, first_bad, record_cmd: bool = False):
    """Sets ``first_bad[0]`` to the first bad particle's index, if it is lower than its current value
    (with ``record_cmd``: returns that launch, not run yet; None without particles)."""
    if model.particle_count == 0:
        return None
    return wp.launch(
        find_bad_particle,
        dim=model.particle_count,
        inputs=[state.particle_q, state.particle_dq, RUNAWAY_SPEED * dt],
        outputs=[first_bad],
        device=model.device,
        record_cmd=record_cmd,
    )

"""Spring forces of the mass-spring cloth, and the linearised spring operator for the stability limit.

The force on particle 1 of a spring is ``F1 = -(ke (|P1-P2| - L) + kd (v1-v2)·d) d`` with
``d = (P1-P2)/|P1-P2|``; particle 2 receives ``-F1``. Forces are accumulated with atomics, one thread per
spring. Velocities are not stored: the integrator keeps the displacement over the last substep, so
``v = dq / dt``.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

# Below this length [m] a spring has no defined direction; it contributes no force instead of a NaN.
MIN_SPRING_LENGTH = 1.0e-9


@wp.kernel
def eval_springs(
    # Model:
    spring_indices: wp.array[wp.vec2i],
    spring_rest_length: wp.array[float],
    spring_ke: wp.array[float],
    spring_kd: wp.array[float],
    # State in:
    particle_q: wp.array[wp.vec3],
    particle_dq: wp.array[wp.vec3],
    inv_dt: float,
    # Out:
    particle_f: wp.array[wp.vec3],
):
    tid = wp.tid()
    ij = spring_indices[tid]
    i = ij[0]
    j = ij[1]

    xij = particle_q[i] - particle_q[j]
    length = wp.length(xij)
    # Branch-free guard: a zero-length spring has xij = 0, so d = 0 and it adds no force (no NaN).
    d = xij * (1.0 / wp.max(length, MIN_SPRING_LENGTH))
    vij = (particle_dq[i] - particle_dq[j]) * inv_dt
    fs = (spring_ke[tid] * (length - spring_rest_length[tid]) + spring_kd[tid] * wp.dot(vij, d)) * d

    wp.atomic_sub(particle_f, i, fs)
    wp.atomic_add(particle_f, j, fs)


def launch_eval_springs(model, state, dt: float):
    """Accumulates spring forces of ``state`` into ``state.particle_f`` (which must start zeroed)."""
    if model.spring_count == 0:
        return
    wp.launch(
        eval_springs,
        dim=model.spring_count,
        inputs=[
            model.spring_indices,
            model.spring_rest_length,
            model.spring_ke,
            model.spring_kd,
            state.particle_q,
            state.particle_dq,
            1.0 / dt,
        ],
        outputs=[state.particle_f],
        device=model.device,
    )


@wp.kernel
def apply_spring_operator(
    # Model:
    spring_indices: wp.array[wp.vec2i],
    spring_material: wp.array[int],
    material_ke: wp.array[float],
    material_kd: wp.array[float],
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
    linearised about ``particle_q`` (the geometric term, zero at rest length, is left out)."""
    tid = wp.tid()
    ij = spring_indices[tid]
    i = ij[0]
    j = ij[1]
    xij = particle_q[i] - particle_q[j]
    length = wp.length(xij)
    if length < MIN_SPRING_LENGTH:
        return
    d = xij / length
    mat = spring_material[tid]
    coef = a * material_ke[mat] + b * material_kd[mat]
    si = particle_sqrt_inv_mass[i]
    sj = particle_sqrt_inv_mass[j]
    t = coef * wp.dot(d, si * x[i] - sj * x[j]) * d
    wp.atomic_add(y, i, si * t)
    wp.atomic_sub(y, j, sj * t)

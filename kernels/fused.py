"""Fused substeps: spring forces, Verlet integration and collisions of a particle in one kernel.

Two designs, because the best one differs per device:

- ``step_gather`` (CUDA, any size): one thread per particle gathers the forces of its own springs from a
  per-particle adjacency list (so each spring is evaluated twice, by both ends, but there are no atomics
  and the result is deterministic), integrates and collides: one launch per substep. The adjacency is
  stored once for world 0; every batch copy reads it with its own particle offset, so a batch costs no
  extra topology memory or bandwidth.
- ``simulate_frame_serial`` (CPU): Warp's CPU device runs a kernel on one thread, where launches, not
  arithmetic, are what the reference pays for at small sizes. This kernel runs a whole frame (all substeps,
  every spring once, every particle) in one launch, with plain additions instead of atomics.

Both evaluate exactly the force of ``kernels/springs.py`` and the collisions of ``kernels/collide.py``.
"""

import warp as wp

from .collide import Colliders, resolve_collisions
from .springs import MIN_SPRING_LENGTH

wp.set_module_options({"enable_backward": False})


vec6 = wp.types.vector(length=6, dtype=float)


@wp.struct
class Adjacency:
    """Springs seen from each particle of world 0: compressed rows, or implicit for a regular grid.

    A world that is one grid cloth (``grid_nx > 0``) needs no lists at all: its springs are the grid's
    fixed neighbour offsets with one rest length per direction, so a substep reads only the particles'
    own state (~52 bytes a particle instead of ~200 with the lists of a 12-spring particle). The rows are
    then left empty. Both layouts visit a particle's springs in the same order, so they give the same bits.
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
    """Rest lengths [m]: stretch along i, stretch along j, shear (i+1, j+1), shear (i-1, j+1), bend along
    i, bend along j."""
    grid_material: wp.vec3i
    """Material index local to the world of the stretch, shear and bend springs."""


@wp.func
def spring_term(f: wp.vec3, q: wp.vec3, dq: wp.vec3, qj: wp.vec3, dqj: wp.vec3, rest: float, ke: float, kd: float,
                inv_dt: float):  # fmt: skip
    """``f`` plus the force of one spring (kernels/springs.py) on the particle at ``q``."""
    xij = q - qj
    length = wp.length(xij)
    if length >= MIN_SPRING_LENGTH:
        d = xij * (1.0 / length)  # one division, not three: a GPU substep is bound by this arithmetic
        vij = (dq - dqj) * inv_dt
        f = f - (ke * (length - rest) + kd * wp.dot(vij, d)) * d
    return f


@wp.func
def grid_materials(material_ke: wp.array[float], material_kd: wp.array[float], m: wp.vec3i, base: int):
    """Stiffness and damping of a grid world's stretch, shear and bend springs."""
    return (
        material_ke[base + m[0]],
        material_kd[base + m[0]],
        material_ke[base + m[1]],
        material_kd[base + m[1]],
        material_ke[base + m[2]],
        material_kd[base + m[2]],
    )


@wp.func
def grid_spring_force(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    i: int,
    j: int,
    nx: int,
    ny: int,
    p: int,
    material_base: int,
    q: wp.vec3,
    dq: wp.vec3,
    inv_dt: float,
):
    """The springs of grid particle (i, j) of an ``nx`` x ``ny`` grid stored row by row, its state at element
    ``p``, in the order of the rows ``ModelBuilder`` would build: first those where it is the spring's first
    particle, then the second, each by kind (see ``grid_springs``)."""
    r = adjacency.grid_rest
    m = adjacency.grid_material
    ke_s, kd_s, ke_h, kd_h, ke_b, kd_b = grid_materials(material_ke, material_kd, m, material_base)
    f = wp.vec3(0.0)
    # As first particle: (i+1, j), (i, j+1), (i+1, j+1), (i-1, j+1), (i+2, j), (i, j+2).
    if i + 1 < nx:
        f = spring_term(f, q, dq, q_in[p + 1], dq_in[p + 1], r[0], ke_s, kd_s, inv_dt)
    if j + 1 < ny:
        f = spring_term(f, q, dq, q_in[p + nx], dq_in[p + nx], r[1], ke_s, kd_s, inv_dt)
        if i + 1 < nx:
            f = spring_term(f, q, dq, q_in[p + nx + 1], dq_in[p + nx + 1], r[2], ke_h, kd_h, inv_dt)
        if i > 0:
            f = spring_term(f, q, dq, q_in[p + nx - 1], dq_in[p + nx - 1], r[3], ke_h, kd_h, inv_dt)
    if i + 2 < nx:
        f = spring_term(f, q, dq, q_in[p + 2], dq_in[p + 2], r[4], ke_b, kd_b, inv_dt)
    if j + 2 < ny:
        f = spring_term(f, q, dq, q_in[p + 2 * nx], dq_in[p + 2 * nx], r[5], ke_b, kd_b, inv_dt)
    # As second particle: (i-1, j), (i, j-1), (i-1, j-1), (i+1, j-1), (i-2, j), (i, j-2).
    if i > 0:
        f = spring_term(f, q, dq, q_in[p - 1], dq_in[p - 1], r[0], ke_s, kd_s, inv_dt)
    if j > 0:
        f = spring_term(f, q, dq, q_in[p - nx], dq_in[p - nx], r[1], ke_s, kd_s, inv_dt)
        if i > 0:
            f = spring_term(f, q, dq, q_in[p - nx - 1], dq_in[p - nx - 1], r[2], ke_h, kd_h, inv_dt)
        if i + 1 < nx:
            f = spring_term(f, q, dq, q_in[p - nx + 1], dq_in[p - nx + 1], r[3], ke_h, kd_h, inv_dt)
    if i >= 2:
        f = spring_term(f, q, dq, q_in[p - 2], dq_in[p - 2], r[4], ke_b, kd_b, inv_dt)
    if j >= 2:
        f = spring_term(f, q, dq, q_in[p - 2 * nx], dq_in[p - 2 * nx], r[5], ke_b, kd_b, inv_dt)
    return f


@wp.func
def gather_spring_force(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    local: int,
    base: int,
    material_base: int,
    q: wp.vec3,
    dq: wp.vec3,
    inv_dt: float,
):
    f = wp.vec3(0.0)
    nx = adjacency.grid_nx
    if nx > 0:
        f = grid_spring_force(
            adjacency, material_ke, material_kd, q_in, dq_in, local % nx, local // nx, nx, adjacency.grid_ny,
            base + local, material_base, q, dq, inv_dt,
        )  # fmt: skip
    else:
        for k in range(adjacency.offsets[local], adjacency.offsets[local + 1]):
            j = base + adjacency.neighbor[k]
            mat = material_base + adjacency.material[k]
            f = spring_term(f, q, dq, q_in[j], dq_in[j], adjacency.rest[k], material_ke[mat], material_kd[mat], inv_dt)
    return f


@wp.func
def advance_particle(q: wp.vec3, dq: wp.vec3, f: wp.vec3, w: float, gravity: wp.vec3, drag: float, dt: float):
    """Position Verlet of one free particle (the same update as ``integrate.py``)."""
    decay = 1.0
    if drag > 0.0:  # exp is a measurable share of a CPU substep; skip it without drag
        decay = wp.exp(-drag * dt)
    dq_new = dq * decay + (f * w + gravity) * (dt * dt)
    return q + dq_new, dq_new


@wp.func
def advance_and_collide(q: wp.vec3, dq: wp.vec3, f: wp.vec3, w: float, gravity: wp.vec3, drag: float,
                        colliders: Colliders, radius: float, world: int, alpha: float, frame_dt: float,
                        dt: float):  # fmt: skip
    """Integrates a free particle under its gathered force ``f``, then resolves its collisions."""
    q, dq = advance_particle(q, dq, f, w, gravity, drag, dt)
    # Tested here, not inside: passing the collider struct to a function per particle is a copy.
    if colliders.spheres_per_world + colliders.planes_per_world > 0:
        q, dq = resolve_collisions(colliders, q, dq, radius, world, alpha, frame_dt, dt)
    return q, dq


@wp.func
def gather_particle(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    gravity: wp.vec3,
    drag: float,
    colliders: Colliders,
    tid: int,
    local: int,
    world: int,
    state_base: int,
    materials_per_world: int,
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    alpha: float,
    frame_dt: float,
    dt: float,
):
    """Position and velocity after one substep of particle ``tid`` (index ``local`` in ``world``): gather,
    integrate, collide. Its state is element ``state_base + local`` of the state arrays (``state_base``: the
    world's first particle)."""
    s = state_base + local
    q = q_in[s]
    dq = wp.vec3(0.0)
    w = particle_inv_mass[tid]
    if w != 0.0:
        dq = dq_in[s]
        f = gather_spring_force(
            adjacency, material_ke, material_kd, q_in, dq_in, local, state_base, world * materials_per_world, q, dq,
            1.0 / dt,
        )  # fmt: skip
        q, dq = advance_and_collide(q, dq, f, w, gravity, drag, colliders, particle_radius[tid], world, alpha,
                                    frame_dt, dt)  # fmt: skip
    return q, dq


@wp.kernel(grid_stride=False)
def step_gather(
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
    # State in:
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    alpha: float,
    frame_dt: float,
    dt: float,
    # Out:
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    tid = wp.tid()
    world = tid // particles_per_world
    q, dq = gather_particle(
        adjacency, material_ke, material_kd, particle_inv_mass, particle_radius, world_gravity[world],
        world_drag[world], colliders, tid, tid - world * particles_per_world, world, world * particles_per_world,
        materials_per_world, q_in, dq_in, alpha, frame_dt, dt,
    )  # fmt: skip
    q_out[tid] = q
    dq_out[tid] = dq


@wp.func
def serial_term(f: wp.array[wp.vec3], q: wp.vec3, dq: wp.vec3, q_in: wp.array[wp.vec3], dq_in: wp.array[wp.vec3],
                j: int, rest: float, ke: float, kd_dt: float):  # fmt: skip
    """The force of one spring on its first particle (at ``q``); adds the opposite to particle ``j``.
    ``kd_dt`` is the damping over the substep, kd / dt: the relative velocity is (dq - dq_j) / dt."""
    xij = q - q_in[j]
    length = wp.length(xij)
    # Branch-free guard: a zero-length spring has xij = 0, so d = 0 and it adds no force (no NaN).
    d = xij * (1.0 / wp.max(length, MIN_SPRING_LENGTH))
    fs = (ke * (length - rest) + kd_dt * wp.dot(dq - dq_in[j], d)) * d
    wp.atomic_add(f, j, fs)
    return -fs


@wp.func
def serial_grid_substep(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    colliders: Colliders,
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    f: wp.array[wp.vec3],
    alpha: float,
    frame_dt: float,
    dt: float,
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    """A substep of grid worlds in one pass, particle by particle: the six springs where the particle comes
    first (see ``grid_spring_force``), with its own state loaded once for all six and no spring lists read;
    its other six springs belong to particles before it, so its force is then complete and it is
    integrated and collided at once, while its state is still in registers."""
    nx = adjacency.grid_nx
    ny = adjacency.grid_ny
    r = adjacency.grid_rest
    m = adjacency.grid_material
    inv_dt = 1.0 / dt
    for world in range(q_in.shape[0] // particles_per_world):
        mb = world * materials_per_world
        ke_s, kd_s, ke_h, kd_h, ke_b, kd_b = grid_materials(material_ke, material_kd, m, mb)
        kd_s_dt = kd_s * inv_dt
        kd_h_dt = kd_h * inv_dt
        kd_b_dt = kd_b * inv_dt
        gravity = world_gravity[world]
        drag = world_drag[world]
        p = world * particles_per_world
        for j in range(ny):
            for i in range(nx):
                q = q_in[p]
                dq = dq_in[p]
                fp = wp.vec3(0.0)
                if i + 1 < nx:
                    fp += serial_term(f, q, dq, q_in, dq_in, p + 1, r[0], ke_s, kd_s_dt)
                if j + 1 < ny:
                    fp += serial_term(f, q, dq, q_in, dq_in, p + nx, r[1], ke_s, kd_s_dt)
                    if i + 1 < nx:
                        fp += serial_term(f, q, dq, q_in, dq_in, p + nx + 1, r[2], ke_h, kd_h_dt)
                    if i > 0:
                        fp += serial_term(f, q, dq, q_in, dq_in, p + nx - 1, r[3], ke_h, kd_h_dt)
                if i + 2 < nx:
                    fp += serial_term(f, q, dq, q_in, dq_in, p + 2, r[4], ke_b, kd_b_dt)
                if j + 2 < ny:
                    fp += serial_term(f, q, dq, q_in, dq_in, p + 2 * nx, r[5], ke_b, kd_b_dt)
                w = particle_inv_mass[p]
                if w == 0.0:
                    q_out[p] = q
                    dq_out[p] = wp.vec3(0.0)
                else:
                    q, dq = advance_and_collide(q, dq, f[p] + fp, w, gravity, drag, colliders, particle_radius[p],
                                                world, alpha, frame_dt, dt)  # fmt: skip
                    q_out[p] = q
                    dq_out[p] = dq
                f[p] = wp.vec3(0.0)
                p += 1
    return 0


@wp.func
def serial_substep(
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    spring_indices: wp.array[wp.vec2i],
    spring_rest_length: wp.array[float],
    spring_ke: wp.array[float],
    spring_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    particle_world: wp.array[int],
    world_gravity: wp.array[wp.vec3],
    world_drag: wp.array[float],
    colliders: Colliders,
    q_in: wp.array[wp.vec3],
    dq_in: wp.array[wp.vec3],
    f: wp.array[wp.vec3],
    alpha: float,
    frame_dt: float,
    dt: float,
    q_out: wp.array[wp.vec3],
    dq_out: wp.array[wp.vec3],
):
    if adjacency.grid_nx > 0:
        return serial_grid_substep(
            adjacency, material_ke, material_kd, particles_per_world, materials_per_world, particle_inv_mass,
            particle_radius, world_gravity, world_drag, colliders, q_in, dq_in, f, alpha, frame_dt, dt, q_out,
            dq_out,
        )  # fmt: skip
    inv_dt = 1.0 / dt
    for s in range(spring_indices.shape[0]):
        ij = spring_indices[s]
        i = ij[0]
        # On the CPU device an "atomic" add is a plain in-place add: cheaper than load, add, store.
        wp.atomic_add(
            f, i,
            serial_term(f, q_in[i], dq_in[i], q_in, dq_in, ij[1], spring_rest_length[s], spring_ke[s],
                        spring_kd[s] * inv_dt),
        )  # fmt: skip
    for i in range(q_in.shape[0]):
        w = particle_inv_mass[i]
        if w == 0.0:
            q_out[i] = q_in[i]
            dq_out[i] = wp.vec3(0.0)
        else:
            world = particle_world[i]
            q, dq = advance_and_collide(q_in[i], dq_in[i], f[i], w, world_gravity[world], world_drag[world], colliders,
                                        particle_radius[i], world, alpha, frame_dt, dt)  # fmt: skip
            q_out[i] = q
            dq_out[i] = dq
        f[i] = wp.vec3(0.0)
    return 0


@wp.kernel(grid_stride=False)
def simulate_frame_serial(
    # Model:
    adjacency: Adjacency,
    material_ke: wp.array[float],
    material_kd: wp.array[float],
    particles_per_world: int,
    materials_per_world: int,
    spring_indices: wp.array[wp.vec2i],
    spring_rest_length: wp.array[float],
    spring_ke: wp.array[float],
    spring_kd: wp.array[float],
    particle_inv_mass: wp.array[float],
    particle_radius: wp.array[float],
    particle_world: wp.array[int],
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
    f: wp.array[wp.vec3],
):
    dt = frame_dt / float(substeps)
    for k in range(substeps):
        alpha = float(k + 1) / float(substeps)
        if k % 2 == 0:
            serial_substep(
                adjacency, material_ke, material_kd, particles_per_world, materials_per_world, spring_indices,
                spring_rest_length, spring_ke, spring_kd, particle_inv_mass, particle_radius, particle_world,
                world_gravity, world_drag, colliders, q_a, dq_a, f, alpha, frame_dt, dt, q_b, dq_b,
            )  # fmt: skip
        else:
            serial_substep(
                adjacency, material_ke, material_kd, particles_per_world, materials_per_world, spring_indices,
                spring_rest_length, spring_ke, spring_kd, particle_inv_mass, particle_radius, particle_world,
                world_gravity, world_drag, colliders, q_b, dq_b, f, alpha, frame_dt, dt, q_a, dq_a,
            )  # fmt: skip


def launch_step_gather(model, control, state_in, state_out, alpha: float, frame_dt: float, dt: float):
    """One fused substep from ``state_in`` into ``state_out``."""
    if model.particle_count == 0:
        return
    wp.launch(
        step_gather,
        dim=model.particle_count,
        inputs=[
            model.adjacency,
            model.material_ke,
            model.material_kd,
            model.particle_inv_mass,
            model.particle_radius,
            model.particles_per_world,
            model.materials_per_world,
            control.world_gravity,
            control.world_drag,
            control.colliders,
            state_in.particle_q,
            state_in.particle_dq,
            alpha,
            frame_dt,
            dt,
        ],
        outputs=[state_out.particle_q, state_out.particle_dq],
        device=model.device,
    )

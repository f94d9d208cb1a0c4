"""Explicit position Verlet: the substep kernels of the three Verlet solvers (``cloth_warp/solvers/verlet.py``).

``q_next = q + (q - q_prev) exp(-drag dt) + a dt^2`` (:func:`advance_particle`, the one update every form
uses; :func:`move_particle` adds the collisions and the held particles). The state keeps the displacement
``dq = q - q_prev`` rather than ``q_prev`` itself: in float32 far from the origin, ``q - q_prev`` of two large,
nearly equal numbers loses most of its digits, while ``dq`` keeps them (measured in
``tests/physics/test_precision.py``). Pinned particles (inverse mass 0) never move.

- ``gather`` (CUDA, any size): :func:`step_gather_kernel`, one thread per particle gathers the forces of its
  own springs (each spring is evaluated by both ends, but there are no atomics and the result is
  deterministic), integrates and collides: one launch per substep. The springs are read from the implicit grid
  or from compressed rows, a choice compiled into the kernel. The layout is stored once for world 0; every
  batch copy reads it with its own particle offset, so a batch costs no extra topology memory or bandwidth.
- ``atomic`` (the reference design) and ``serial`` (CPU) share one list of *stages* (:func:`substep_stages`): the
  springs one by one into a force accumulator, the wind's force triangle by triangle into it, then every particle
  (its own forces, integration, collisions; the accumulator consumed). ``atomic`` launches each stage, a thread an
  element (:func:`stage_kernel`; float sums in thread order on CUDA). ``serial`` runs a whole frame, every
  substep's stages, in one launch (:func:`frame_serial_kernel`): Warp's CPU device runs a kernel on one thread,
  where launches, not arithmetic, are what the reference pays for at small sizes. On the CPU device the two give
  the same bits. A grid world's serial frame reads no spring lists: its particle stage walks each particle's
  springs to the particles after it and hands them their share, so that a particle's force is complete when its
  turn comes (a stage that needs its particles in order: the serial frame's only).

Every stage takes the same arguments (:data:`STAGE_ARGS`) and reads its own share of them.
"""

from typing import NamedTuple

import warp as wp

from .collide import Colliders, collider_count, resolve_collisions
from .forces import Forces, aero_vertex_force, scatter_triangle_force
from .handles import Handles, hold_particle
from .params import Params
from .springs import (
    GRID_GATHER,
    GRID_SCATTER,
    Adjacency,
    Bending,
    Motion,
    SpringList,
    bending_force,
    grid_world,
    rows_spring_force,
    spring_tension,
)

wp.set_module_options({"enable_backward": False})


@wp.struct
class ForceTerms:
    """What a substep's forces read beside the control's parameters (the solver's, made once): the springs in the
    layout its kernels are compiled for (the others hold placeholders), the bending operator's rows and the wind's
    force term (the control's :class:`~cloth_warp.kernels.forces.Forces`)."""

    adjacency: Adjacency
    """The springs seen from each particle (the gather and the serial grid frame)."""
    springs: SpringList
    """The springs as flat lists (the spring stage)."""
    bending: Bending
    forces: Forces


@wp.struct
class FrameClock:
    """A frame as the one-launch frame takes it: its length and its substep count (the kernel divides the one by the
    other for the substep's length, as it always has)."""

    substeps: int
    frame_dt: float
    """The frame's length [s]."""


@wp.struct
class Step:
    """The substep being taken."""

    alpha: float
    """Its end as a fraction of the frame (colliders and handles move linearly over a frame)."""
    frame_dt: float
    """The frame's length [s]."""
    dt: float
    """The substep's length [s]."""


@wp.func
def substep_start(step: Step, frame_start: float):
    """The time [s] at the substep's start, of a frame that starts at ``frame_start``."""
    return frame_start + step.alpha * step.frame_dt - step.dt


@wp.func
def advance_particle(q: wp.vec3, dq: wp.vec3, f: wp.vec3, w: float, gravity: wp.vec3, drag: float, dt: float):
    """Position Verlet of one free particle under force ``f`` [N] with inverse mass ``w``."""
    decay = 1.0
    if drag > 0.0:  # exp is a measurable share of a CPU substep; skip it without drag
        decay = wp.exp(-drag * dt)
    dq_new = dq * decay + (f * w + gravity) * (dt * dt)
    return q + dq_new, dq_new


@wp.func(inline=True)
def move_particle(
    params: Params, colliders: Colliders, handles: Handles, step: Step, p: int, world: int, q: wp.vec3,
    dq: wp.vec3, f: wp.vec3,
):  # fmt: skip
    """Particle ``p`` of ``world`` at the substep's end, ``(position, displacement)``, from ``(q, dq)`` at its
    start under the force ``f`` [N]: integrated and out of the colliders, or, with inverse mass 0, held (at its
    handle's target) or pinned. Inlined: the structs are not copied at every particle."""
    w = params.inv_mass[p]
    if w == 0.0:
        return hold_particle(handles, p - world * params.particles_per_world, world, q, step.alpha)
    q, dq = advance_particle(q, dq, f, w, params.gravity[world], params.drag[world], step.dt)
    # Tested here, not inside: passing the collider struct to a function per particle is a copy.
    if collider_count(colliders, world) > 0:
        q, dq = resolve_collisions(colliders, p, q, dq, params.radius[p], world, step.alpha, step.frame_dt, step.dt)
    return q, dq


_KERNELS: dict = {}


def step_gather_kernel(layout: str, bend_springs: bool = True, bending: bool = False, aero: bool = False):
    """The fused gather substep for springs stored as ``layout`` (``"grid"`` or ``"rows"``; a grid with or without
    ``bend_springs``), with the bending operator or without, with the aerodynamic force term or without, compiled
    once per variant."""
    key = ("gather", layout, bend_springs, bending, aero)
    if key in _KERNELS:
        return _KERNELS[key]
    grid = layout == "grid"
    kinds = 6 if bend_springs else 4
    forward, backward = GRID_GATHER[(1, kinds)], GRID_GATHER[(-1, kinds)]

    @wp.kernel(grid_stride=False, module="unique", enable_backward=False)
    def step_gather(
        terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,  # in
        state_out: Motion,  # out
    ):  # fmt: skip
        """Particle ``tid``'s substep: the forces of its springs (both ends of each), the bending operator's and
        the wind's, then :func:`move_particle`."""
        p = wp.tid()
        world = p // params.particles_per_world
        q = state_in.q[p]
        dq = state_in.dq[p]
        inv_dt = 1.0 / step.dt
        f = wp.vec3(0.0)
        if wp.static(grid):
            local = p - world * params.particles_per_world
            g = grid_world(terms.adjacency, params, world, 1.0)
            i = local % g.nx
            j = local // g.nx
            f = wp.static(forward)(f, g, state_in, p, i, j, q, dq, inv_dt)
            f = wp.static(backward)(f, g, state_in, p, i, j, q, dq, inv_dt)
        else:
            f = rows_spring_force(terms.adjacency, params, state_in, p, world, q, dq, inv_dt)
        if wp.static(bending):
            f += bending_force(terms.bending, params, state_in, p, world, q, dq, inv_dt)
        if wp.static(aero):
            # The forces of the substep's start, at its start time.
            t = substep_start(step, terms.forces.time[0])
            base = world * params.particles_per_world
            fa, _jv = aero_vertex_force(terms.forces, world, p - base, base, state_in.q, state_in.dq, inv_dt, t)
            f += fa
        q, dq = move_particle(params, colliders, handles, step, p, world, q, dq, f)
        state_out.q[p] = q
        state_out.dq[p] = dq

    _KERNELS[key] = step_gather
    return step_gather


# ------------------------------------------------------------------------------------------------------------
# The stages of the atomic and serial substeps. Each runs elements [lo, hi) of its own index space (SPRINGS:
# every world's springs; TRIANGLES: every world's cloth triangles, world by world; PARTICLES: every particle).

SPRINGS, TRIANGLES, PARTICLES = 0, 1, 2

STAGE_ARGS = "terms, params, colliders, handles, state_in, step, f_acc, state_out, lo, hi"
"""Every stage's arguments: in ``terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles,
state_in: Motion, step: Step``; the force accumulator ``f_acc`` (added to, or consumed and cleared); out
``state_out: Motion``; the elements ``lo: int, hi: int``."""


class Stage(NamedTuple):
    """One stage of a substep: a function of :data:`STAGE_ARGS` and the index space it runs over."""

    func: object
    space: int


@wp.func
def stage_sizes(terms: ForceTerms, params: Params, state_in: Motion):
    """The element count of each index space (``SPRINGS``, ``TRIANGLES``, ``PARTICLES``)."""
    worlds = state_in.q.shape[0] // params.particles_per_world
    return wp.vec3i(terms.springs.indices.shape[0], terms.forces.triangles_per_world * worlds, state_in.q.shape[0])


def stage_sizes_host(terms, state_in, particles_per_world: int) -> tuple[int, int, int]:
    """:func:`stage_sizes` on the host, for the launches' dimensions."""
    particles = state_in.q.shape[0]
    worlds = particles // particles_per_world
    return terms.springs.indices.shape[0], terms.forces.triangles_per_world * worlds, particles


@wp.func(inline=True)
def spring_stage(
    terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,
    f_acc: wp.array[wp.vec3], state_out: Motion, lo: int, hi: int,
):  # fmt: skip
    """Springs ``[lo, hi)`` of ``terms.springs``: each one's force added to both its particles' entries of
    ``f_acc`` (on the CPU device an "atomic" add is a plain in-place add: cheaper than load, add, store)."""
    inv_dt = 1.0 / step.dt
    for s in range(lo, hi):
        ij = terms.springs.indices[s]
        i = ij[0]
        j = ij[1]
        relative = state_in.dq[i] - state_in.dq[j]
        kd = terms.springs.kd[s] * inv_dt
        t = spring_tension(state_in.q[i], state_in.q[j], relative, terms.springs.rest[s], terms.springs.ke[s], kd)
        wp.atomic_add(f_acc, j, t)
        wp.atomic_sub(f_acc, i, t)
    return 0


@wp.func(inline=True)
def aero_stage(
    terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,
    f_acc: wp.array[wp.vec3], state_out: Motion, lo: int, hi: int,
):  # fmt: skip
    """Triangles ``[lo, hi)`` (world-major) of a world with wind: a third of each one's aerodynamic force at the
    substep's start added to each of its vertices' entries of ``f_acc``."""
    inv_dt = 1.0 / step.dt
    t = substep_start(step, terms.forces.time[0])
    per_world = terms.forces.triangles_per_world
    for k in range(lo, hi):
        world = k // per_world
        if wp.length_sq(terms.forces.wind[world]) > 0.0:
            base = world * params.particles_per_world
            tri = k - world * per_world
            scatter_triangle_force(terms.forces, world, base, tri, state_in.q, state_in.dq, inv_dt, t, f_acc)
    return 0


def particle_stage(grid: bool, kinds: int = 6, bending: bool = False):
    """The stage that finishes a substep particle by particle: its own forces (with ``grid``, those of its grid
    springs to the particles after it, ``kinds`` of them, each handed to the other particle's entry of ``f_acc``
    too; with ``bending``, the bending operator's) and what ``f_acc`` holds for it, then :func:`move_particle`;
    ``f_acc`` is consumed (its entry cleared for the next substep). With ``grid`` the particles must come in
    order, in one thread."""
    key = ("particles", grid, kinds, bending)
    if key in _KERNELS:
        return _KERNELS[key]
    scatter = GRID_SCATTER[kinds]

    def particles(
        terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,
        f_acc: wp.array[wp.vec3], state_out: Motion, lo: int, hi: int,
    ):  # fmt: skip
        inv_dt = 1.0 / step.dt
        per_world = params.particles_per_world
        for world in range(lo // per_world, (hi - 1) // per_world + 1):
            base = world * per_world
            first = wp.max(lo, base)
            if wp.static(grid):
                # kd / dt per kind: the relative displacement then needs no division by the substep, spring by spring.
                g = grid_world(terms.adjacency, params, world, inv_dt)
                i = (first - base) % g.nx
                j = (first - base) // g.nx
            for p in range(first, wp.min(hi, base + per_world)):
                q = state_in.q[p]
                dq = state_in.dq[p]
                f = wp.vec3(0.0)
                if wp.static(grid):
                    f = wp.static(scatter)(f, g, state_in, p, i, j, q, dq, f_acc)
                    i += 1
                    if i == g.nx:
                        i = 0
                        j += 1
                if wp.static(bending):
                    f += bending_force(terms.bending, params, state_in, p, world, q, dq, inv_dt)
                q, dq = move_particle(params, colliders, handles, step, p, world, q, dq, f_acc[p] + f)
                state_out.q[p] = q
                state_out.dq[p] = dq
                f_acc[p] = wp.vec3(0.0)
        return 0

    name = f"particle_stage{f'_grid{kinds}' if grid else ''}{'_bending' if bending else ''}"
    _KERNELS[key] = func = wp.func(particles, name=name, inline=True)
    return func


@wp.func(inline=True)
def no_stage(
    terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,
    f_acc: wp.array[wp.vec3], state_out: Motion, lo: int, hi: int,
):  # fmt: skip
    """The stage of a force term a variant leaves out: nothing."""
    return 0


def substep_stages(layout: str, bend_springs: bool = True, bending: bool = False, aero: bool = False) -> tuple:
    """A substep's three stages, in order: the springs' forces, the wind's, the particles (:func:`particle_stage`),
    for springs read as ``layout`` (``"springs"``: the lists; ``"grid"``: the grid walk of the particle stage, with or
    without ``bend_springs``: no spring stage), with the bending operator or without, with the wind's force or without
    (``no_stage`` where a variant leaves one out)."""
    grid = layout == "grid"
    return (
        Stage(no_stage if grid else spring_stage, SPRINGS),
        Stage(aero_stage if aero else no_stage, TRIANGLES),
        Stage(particle_stage(grid, 6 if bend_springs else 4, bending), PARTICLES),
    )


def _serial_substep(stages: tuple):
    """A substep of the three ``stages`` (:func:`substep_stages`), each over all its elements in turn (one thread).
    Each is named by a ``wp.static`` of its own (none in a loop), so that the module's hash covers its code."""
    forces, wind, particles = stages

    def substep(
        terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,
        f_acc: wp.array[wp.vec3], state_out: Motion,
    ):  # fmt: skip
        n = stage_sizes(terms, params, state_in)
        wp.static(forces.func)(
            terms, params, colliders, handles, state_in, step, f_acc, state_out, 0, n[wp.static(forces.space)]
        )
        wp.static(wind.func)(
            terms, params, colliders, handles, state_in, step, f_acc, state_out, 0, n[wp.static(wind.space)]
        )
        wp.static(particles.func)(
            terms, params, colliders, handles, state_in, step, f_acc, state_out, 0, n[wp.static(particles.space)]
        )
        return 0

    return wp.func(substep, name="serial_substep_" + "_".join(s.func.key for s in stages), inline=True)


def frame_serial_kernel(layout: str, bend_springs: bool = True, bending: bool = False, aero: bool = False):
    """A whole frame in one CPU launch: every substep's stages (:func:`substep_stages` of the arguments). The two
    states come as their four arrays (top-level array arguments get the CPU backend's contiguous-stride code)."""
    key = ("serial", layout, bend_springs, bending, aero)
    if key in _KERNELS:
        return _KERNELS[key]
    substep = _serial_substep(substep_stages(layout, bend_springs, bending, aero))

    @wp.kernel(grid_stride=False, module="unique", enable_backward=False)
    def simulate_frame_serial(
        terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, clock: FrameClock,  # in
        # In/out: the frame starts in (q_a, dq_a); even substeps write (q_b, dq_b), odd ones (q_a, dq_a).
        q_a: wp.array[wp.vec3], dq_a: wp.array[wp.vec3], q_b: wp.array[wp.vec3], dq_b: wp.array[wp.vec3],
        f_acc: wp.array[wp.vec3],  # accumulator, zero between substeps
    ):  # fmt: skip
        substeps = clock.substeps
        step = Step()
        step.frame_dt = clock.frame_dt
        step.dt = clock.frame_dt / float(substeps)
        for k in range(substeps):
            step.alpha = float(k + 1) / float(substeps)
            # One call of the substep, its buffers swapped by parity: a second call would double the kernel, and the
            # collision code, inlined into a single call, would then be called, its structs copied, per particle.
            state_in = Motion()
            state_out = Motion()
            if k % 2 == 0:
                state_in.q = q_a
                state_in.dq = dq_a
                state_out.q = q_b
                state_out.dq = dq_b
            else:
                state_in.q = q_b
                state_in.dq = dq_b
                state_out.q = q_a
                state_out.dq = dq_a
            substep(terms, params, colliders, handles, state_in, step, f_acc, state_out)

    _KERNELS[key] = simulate_frame_serial
    return simulate_frame_serial


def stage_kernel(stage: Stage):
    """The launch of ``stage``: a thread a run of ``chunk`` elements (``count`` in all); one element a thread on CUDA,
    all in one on the CPU device (which runs a kernel's threads one after the other anyway, so the order and the
    sums are the same; a thread there copies the kernel's arguments, a few kilobytes, first)."""
    key = ("stage", stage)
    if key in _KERNELS:
        return _KERNELS[key]

    @wp.kernel(grid_stride=False, module="unique", enable_backward=False)
    def launched_stage(
        terms: ForceTerms, params: Params, colliders: Colliders, handles: Handles, state_in: Motion, step: Step,  # in
        count: int, chunk: int,  # the stage's elements, and a thread's
        f_acc: wp.array[wp.vec3],  # accumulator
        state_out: Motion,  # out
    ):  # fmt: skip
        lo = wp.tid() * chunk
        hi = wp.min(lo + chunk, count)
        wp.static(stage.func)(terms, params, colliders, handles, state_in, step, f_acc, state_out, lo, hi)

    _KERNELS[key] = launched_stage
    return launched_stage


def make_step(alpha: float, frame_dt: float, dt: float) -> Step:
    step = Step()
    step.alpha = alpha
    step.frame_dt = frame_dt
    step.dt = dt
    return step


def launch_step_gather(kernel, terms: ForceTerms, control, state_in: Motion, step: Step, state_out: Motion):
    """One fused substep of ``kernel`` (a :func:`step_gather_kernel`) from ``state_in`` into ``state_out``."""
    count = state_in.q.shape[0]
    if count == 0:
        return
    wp.launch(
        kernel,
        dim=count,
        inputs=[terms, control.params, control.colliders, control.handles, state_in, step],
        outputs=[state_out],
        device=state_in.q.device,
    )


def launch_stages(stages: tuple, terms: ForceTerms, control, state_in: Motion, step: Step, f_acc, state_out: Motion):
    """One substep of ``stages``, a launch a stage (:func:`stage_kernel`), from ``state_in`` into ``state_out``,
    through the force accumulator ``f_acc`` (zero before, consumed by the last stage)."""
    sizes = stage_sizes_host(terms, state_in, control.params.particles_per_world)
    one_thread = not f_acc.device.is_cuda
    for stage in stages:
        count = sizes[stage.space]
        if count == 0 or stage.func is no_stage:
            continue
        chunk = count if one_thread else 1
        wp.launch(
            stage_kernel(stage),
            dim=1 if one_thread else count,
            inputs=[terms, control.params, control.colliders, control.handles, state_in, step, count, chunk],
            outputs=[f_acc, state_out],
            device=f_acc.device,
        )


def launch_frame_serial(kernel, terms: ForceTerms, control, state_a, state_b, f_acc, substeps: int, frame_dt: float):
    """Records (does not run) the launch of ``kernel`` (a :func:`frame_serial_kernel`): a whole frame on the CPU
    from the state ``state_a``, using the state ``state_b`` as the other buffer. Its arguments never change
    (parameters live in arrays), so it is replayed every frame."""
    clock = FrameClock()
    clock.substeps = substeps
    clock.frame_dt = frame_dt
    return wp.launch(
        kernel,
        dim=1,
        inputs=[terms, control.params, control.colliders, control.handles, clock],
        outputs=[state_a.particle_q, state_a.particle_dq, state_b.particle_q, state_b.particle_dq, f_acc],
        device=f_acc.device,
        record_cmd=True,
    )

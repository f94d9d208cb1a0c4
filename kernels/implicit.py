"""Backward Euler by vertex block descent, iterated to a tolerance: the kernels of ``cloth_warp/solvers/implicit.py``.

A substep of length ``h`` from ``x_n`` (with displacement ``dq_n`` over the previous substep) solves backward Euler,

    M (x - y) / h^2 + grad E(x) + C(x) (x - x_n) / h + grad E_c(x) = 0,     y = x_n + decay dq_n + g h^2,

with ``E`` the springs' and the bending operator's energy, ``C`` their damping (springs along their current
direction, Rayleigh ``beta B Q`` for bending) and ``E_c`` the contacts and constraints of ``kernels/energy.py``:
each collider an IPC log barrier within a contact band outside the vertex's thickness, with IPC's lagged Coulomb
friction on the substep's slip relative to the collider; self-contact pairs a penalty with friction; for cloths
with ``max_strain``, augmented Lagrangian terms that hold each structural edge and each tether within its bound
(one-sided: stretch only). Vertex block descent (Chen et al. 2024): each vertex in turn takes one Newton step on
its own 3x3 block, the others held, backtracked (Armijo) on its energy and kept out of the colliders and within its
self-contact bounds; vertices of one colour (which share no spring, bending stencil or limited edge) in parallel,
the colours in sequence (Gauss-Seidel). Spring Hessians are clamped to be positive semi-definite, so every block
is positive definite (``m / h^2`` at least). Every ``SWEEPS_PER_ITERATION`` sweeps a coarse correction
(``kernels/multigrid/``) removes the smooth error, then the multipliers are updated and the copies checked.

Each batch copy iterates until its **residual** is below the tolerance: the largest remaining local Newton step of
the iteration, ``|H_ii^-1 grad_i|`` (as far as the contacts let the vertex go), over the largest motion of a vertex
in the step, ``|u_i|``, both per vertex rest spacing (the motion counted as at least ``MOTION_FLOOR``), with
every limited edge within its bound. Relative to the motion: an error that is a fixed fraction of the spacing keeps
a resting stiff cloth creeping (each truncated step keeps part of the last step's velocity), one that is a fraction
of the motion lets it come to rest. Copies stop independently (a copy's result never depends on another's) and
``max_sweeps`` caps every step; a step that reaches the cap is counted. The first guess is the inertial
extrapolation without gravity, ``x_n + decay dq_n``: a cloth at rest starts at its solution (the inertial target
``y`` would start every step a ``g h^2`` sag away from it, which the sweeps of a stiff cloth never fully undo).
The target and the iterate's motion are kept as displacements from ``x_n`` (``Substep.y``, ``Substep.u``), the
positions ``x`` beside them for the terms of positions: a short substep's ``g h^2`` is below float32's resolution of
a coordinate near 1 m, and a difference of positions lost it (at 600 substeps of a 60 fps frame the cloth stood
still).

Every stage is a ``@wp.func`` over one item (a vertex, a copy, an edge), and the tables ``BEGIN``, ``ITERATION``
and ``END`` at the end of this file are the one statement of their order: the solver launches them one item a
thread (CUDA), and ``kernels/implicit_serial.py`` generates the CPU device's one-thread substeps and frames from the
same tables, so the two give the same bits. Gathers only: deterministic, and every launch can be captured in a CUDA
graph (the loop is a conditional node, ``wp.capture_while``).
"""

from typing import Any, NamedTuple

import warp as wp

from .collide import Colliders, collider_count, project_out_particle, query_collider
from .energy import (
    ARMIJO,
    LIMIT_SLACK,
    LIMIT_STIFFNESS,
    LINE_SEARCH_STEPS,
    Air,
    Limits,
    SelfContacts,
    contact_band,
    edge_penalty,
)
from .forces import aero_vertex_drag
from .handles import handle_target, hold_particle
from .implicit_types import (
    COLOR,
    LIMIT_ITEMS,
    ONE,
    PARTICLES,
    SPAN,
    WORLDS,
    ControlIn,
    Solve,
    Substep,
    Sweeps,
    inertia_weight,
    moved_to,
)
from .params import Params
from .self_collide import ball_bounded, planar_bounded
from .vertex_energy import local_change, vertex_system

# Loops over constants stay loops (Warp unrolls those up to 16 by default): the line search and the multigrid
# line search unrolled, with the contact queries inside, made the modules too large for NVRTC to compile in minutes.
wp.set_module_options({"enable_backward": False, "max_unroll": 1})

SWEEPS_PER_ITERATION = wp.constant(2)
"""Sweeps between two coarse corrections (and checks): a correction costs about 1.6 sweeps at 32^2 on the CPU, and
two sweeps smooth what one leaves."""


MOTION_FLOOR = wp.constant(1.0e-2)
"""The least motion a step's residual is measured against, per vertex spacing: a cloth at rest converges to
``tolerance * MOTION_FLOOR`` of its spacing (3e-4 at the default tolerance: 10 um at 32^2 on 1 m), well above
float32's resolution of its coordinates (0.1 um at 1 m), instead of chasing a motion of zero."""

MOTION_CEILING = wp.constant(0.1)
"""The most motion a step's residual is measured against, per vertex spacing: however fast the step, what it leaves
is within ``tolerance * MOTION_CEILING`` of the spacing (3e-3 at the default tolerance), about a strain of that size
(cotton falling onto a sphere at 32^2: 2.8% at some frame measured against the whole motion, 1.2% explicit)."""


@wp.func
def inertial_target(params: Params, dq: wp.vec3, dq_p: wp.vec3, order: int, i: int, dt: float):
    """``(y, u0)`` of particle ``i``, displacements from ``x_n``: the inertial target and the first guess, the
    extrapolation ``decay dq_n`` (backward Euler) or ``decay (3 dq_n - dq_p) / 2`` (BDF2, from two steps of history),
    the target with gravity's ``g h^2`` (over the inertia weight, 2 for BDF2) added; a pinned particle's zero,
    twice."""
    y = wp.vec3(0.0)
    u0 = wp.vec3(0.0)
    if params.inv_mass[i] != 0.0:
        world = i // params.particles_per_world
        decay = 1.0
        drag = params.drag[world]
        if drag > 0.0:
            decay = wp.exp(-drag * dt)
        h2 = dt * dt
        if order == 2:
            u0 = (1.5 * dq - 0.5 * dq_p) * decay
            h2 = 0.5 * h2
        else:
            u0 = dq * decay
        y = u0 + params.gravity[world] * h2
    return y, u0


@wp.func(inline=True)
def begin_vertex(air: Air, c: ControlIn, s: Substep, i: int):
    """The inertial target and the first guess, which a collider's barrier must see outside the thickness: an
    extrapolation into a collider starts half way into its contact band (from inside, no step the sweeps try gets
    out, and the step's end would pull it out through its neighbours). A held particle (a handle's) is at its target
    at the substep's end from the start, which the sweeps never move; the wind's terms of the substep (lagged at its
    start: the previous substep's velocities, of the same length)."""
    params = c.params
    colliders = c.colliders
    q_in = s.x_n
    dq_in = s.dq_n
    dt = s.dt
    qi = q_in[i]
    yi, u0 = inertial_target(params, dq_in[i], s.dq_p[i], s.order, i, dt)
    x0 = qi + u0
    ppw = params.particles_per_world
    world = i // ppw
    if params.inv_mass[i] == 0.0:
        held, target = handle_target(c.handles, i - world * ppw, world, s.alpha)
        if held != 0:
            x0 = target
            u0 = target - qi
            yi = u0
    else:
        if collider_count(colliders, world) > 0:
            r = params.radius[i]
            xp = project_out_particle(colliders, i, x0, r + 0.5 * contact_band(r), world, s.alpha)
            u0 = moved_to(qi, u0, x0, xp)
            x0 = xp
        if air.enabled != 0:
            t = c.forces.time[0] + s.alpha * s.frame_dt - dt
            ca, b = aero_vertex_drag(c.forces, world, i - world * ppw, world * ppw, q_in, dq_in, 1.0 / dt, t)
            air.c[i] = ca
            air.b[i] = b
    s.y[i] = yi
    s.x[i] = x0
    s.u[i] = u0
    return 0


@wp.func
def begin_world(solve: Solve, world: int):
    solve.active[world] = 1
    solve.sweeps[world] = 0
    solve.residual[world] = 0.0
    solve.motion[world] = 0.0
    solve.violation[world] = 0.0
    return 0


@wp.func(inline=True)
def vbd_vertex(m: Sweeps, c: ControlIn, s: Substep, world: int, local: int):
    """One block-Newton step of vertex ``local`` of ``world`` with a backtracking line search on its energy, written
    into the iterate; the Newton step's size over the vertex's spacing goes into the world's residual. (Inlined, as
    every function on the path that takes the structs: Warp copies a struct passed to an out-of-line function.)"""
    x = s.x
    if m.solve.active[world] == 0:
        return 0
    i = world * c.params.particles_per_world + local
    w = c.params.inv_mass[i]
    if w == 0.0:
        return 0
    m_h2 = inertia_weight(s) / (w * s.dt * s.dt)
    g, hess, g_q, h_q, touching, load = vertex_system(m, c, s, world, local, m_h2)
    m.solve.load[i] = load
    newton = -(wp.inverse(hess) * g)
    xi = x[i]
    # Backtracking (Armijo) on the step as it is taken (into a contact band only half way, within the self-contact
    # bounds): a Newton step of the vertex's local model can raise its energy where the model jumps (a contact band
    # entered or left, a spring passing its rest length), and a bound can turn it; taken anyway, the sweeps cycle. A
    # step that lowers the energy makes the sweeps a descent that converges.
    t = float(1.0)  # noqa: UP018 - Warp variables the loop changes, not constants
    moved = int(0)  # noqa: UP018
    step = wp.vec3(0.0)
    # A while loop, not a range: Warp unrolls a constant range in the CPU's one-thread frames (implicit_serial.py keeps
    # the default unrolling), which inlined this body and local_change eight times into the frame and made its first
    # build take 39 s on the CPU instead of 22 s; measured, the frame runs no slower (nearly every step takes its first
    # try).
    tries = int(0)  # noqa: UP018
    while moved == 0 and tries < LINE_SEARCH_STEPS:
        tries += 1
        step = feasible_step(c.colliders, m.sc, c.params, world, i, s.alpha, touching, xi, newton * t)
        slope = wp.dot(g, step)
        if slope < 0.0:
            change = wp.dot(g_q, step) + 0.5 * h_q * wp.dot(step, step)
            change += local_change(m, c, s, world, local, m_h2, step, load)
            if change <= ARMIJO * slope:
                moved = 1
        if moved == 0:
            t *= 0.5
    if moved == 1:
        x[i] = xi + step
        s.u[i] = s.u[i] + step
        # The residual: the full Newton step as far as the contacts and the bounds let the vertex go (a vertex held at
        # a collider or at a self-contact pair's plane has converged when its step points past it; one held by the
        # ball of the detection's reach has not: the next round's detection moves the ball).
        _held, full = feasible_steps(c.colliders, m.sc, c.params, world, i, s.alpha, touching, xi, newton)
        wp.atomic_max(m.solve.residual, world, wp.length(full) / m.solve.spacing[local])
    elif m.sc.enabled != 0:
        # Not moved: held, or no descent along the step. What the ball alone held back is still to go.
        held, free = feasible_steps(c.colliders, m.sc, c.params, world, i, s.alpha, touching, xi, newton)
        wp.atomic_max(m.solve.residual, world, wp.length(free - held) / m.solve.spacing[local])
    wp.atomic_max(m.solve.motion, world, wp.length(s.u[i]) / m.solve.spacing[local])
    return 0


@wp.func(inline=True)
def feasible_steps(colliders: Colliders, sc: SelfContacts, params: Params, world: int, i: int, alpha: float,
                   touching: int, xi: wp.vec3, step: wp.vec3):  # fmt: skip
    """``(held, free)``: ``step`` of vertex ``i`` from ``xi`` as it may be taken, into a contact band from outside
    only half way in (the free vertex's model overshoots) and within its self-contact bounds; and the same but for the
    ball of the detection's reach (:func:`planar_bounded`, :func:`ball_bounded`), from one collider query and one pass
    over the pairs."""
    if collider_count(colliders, world) > 0 and touching == 0:
        r = params.radius[i]
        p = xi + step
        step = moved_to(xi, step, p, project_out_particle(colliders, i, p, r + 0.5 * contact_band(r), world, alpha))
    held = step
    free = step
    if sc.enabled != 0:
        p = xi + step
        planar = planar_bounded(sc.topo, sc.lists, sc.pairs, params, sc.gamma, i, p, 0)
        free = moved_to(xi, step, p, planar)
        held = moved_to(xi, step, p, ball_bounded(sc.lists, params, sc.gamma, i, planar))
    return held, free


@wp.func(inline=True)
def feasible_step(colliders: Colliders, sc: SelfContacts, params: Params, world: int, i: int, alpha: float,
                  touching: int, xi: wp.vec3, step: wp.vec3):  # fmt: skip
    """``step`` of vertex ``i`` from ``xi`` as it may be taken (:func:`feasible_steps`' first)."""
    held, _free = feasible_steps(colliders, sc, params, world, i, alpha, touching, xi, step)
    return held


@wp.func(inline=True)
def update_edge(limits: Limits, params: Params, solve: Solve, x: wp.array[wp.vec3], dt: float, inertia: float,
                g: int):  # fmt: skip
    """The multiplier update of limited edge ``g`` (over all worlds) after a sweep, ``lam <- max(0, lam + k C)``, and
    its stretch past the bound (relative to the bound) into the world's violation."""
    world = g // limits.edges_per_world
    if solve.active[world] == 0:
        return 0
    e = g - world * limits.edges_per_world
    base = world * params.particles_per_world
    a = base + limits.edge_a[e]
    b = base + limits.edge_b[e]
    wa = params.inv_mass[a]
    wb = params.inv_mass[b]
    if wa + wb == 0.0:
        return 0
    length = wp.length(x[a] - x[b])
    rest = limits.edge_rest[e]
    limit = limits.edge_limit[e]
    c = length - rest * (1.0 + limit)
    m_h2 = 2.0 * inertia / ((wa + wb) * dt * dt)
    k = edge_penalty(limits, params, e, world * params.materials_per_world, m_h2)
    limits.edge_lambda[g] = wp.max(0.0, limits.edge_lambda[g] + k * c)
    wp.atomic_max(solve.violation, world, c / (rest * limit))
    return 0


@wp.func(inline=True)
def update_tethers(limits: Limits, params: Params, solve: Solve, x: wp.array[wp.vec3], dt: float, inertia: float,
                   i: int):  # fmt: skip
    """The multiplier updates of particle ``i``'s tethers after a sweep (as :func:`update_edge`)."""
    if limits.tethers_per_world == 0:
        return 0
    ppw = params.particles_per_world
    world = i // ppw
    if solve.active[world] == 0:
        return 0
    w = params.inv_mass[i]
    if w == 0.0:
        return 0
    local = i - world * ppw
    base = world * ppw
    m_h2 = inertia / (w * dt * dt)
    tb = world * limits.tethers_per_world
    for k in range(limits.tether_offsets[local], limits.tether_offsets[local + 1]):
        rest = limits.tether_rest[k]
        limit = limits.tether_limit[k]
        c = wp.length(x[i] - x[base + limits.tether_pin[k]]) - rest * (1.0 + limit)
        limits.tether_lambda[tb + k] = wp.max(0.0, limits.tether_lambda[tb + k] + LIMIT_STIFFNESS * m_h2 * c)
        wp.atomic_max(solve.violation, world, c / (rest * limit))
    return 0


@wp.func
def reset_multipliers(limits: Limits, tid: int):
    if tid < limits.edge_lambda.shape[0]:
        limits.edge_lambda[tid] = 0.0
    if tid < limits.tether_lambda.shape[0]:
        limits.tether_lambda[tid] = 0.0
    return 0


@wp.func
def check_world(solve: Solve, world: int):
    """After an iteration (``SWEEPS_PER_ITERATION`` sweeps and a coarse correction): a world whose residual (the
    largest over the iteration) is within the tolerance and whose edges are within their bounds stops, as does one
    at the cap (counted); the residual is recorded and reset, and the world counted if it goes on."""
    if solve.active[world] == 0:
        return 0
    sweeps = solve.sweeps[world] + SWEEPS_PER_ITERATION
    solve.sweeps[world] = sweeps
    r = solve.residual[world] / wp.clamp(solve.motion[world], MOTION_FLOOR, MOTION_CEILING)
    converged = r <= solve.tolerance and solve.violation[world] <= LIMIT_SLACK
    if converged or sweeps >= solve.max_sweeps:
        solve.active[world] = 0
        solve.counters[world, 0] = solve.counters[world, 0] + 1
        solve.counters[world, 1] = solve.counters[world, 1] + sweeps
        solve.counters[world, 3] = sweeps
        if not converged:
            solve.counters[world, 2] = solve.counters[world, 2] + 1
        solve.reached[world, 0] = r
        solve.reached[world, 1] = wp.max(solve.reached[world, 1], r)
    else:
        wp.atomic_add(solve.remaining, 1, 1)
    solve.residual[world] = 0.0
    solve.motion[world] = 0.0
    solve.violation[world] = 0.0
    return 0


@wp.func
def finish_check(solve: Solve):
    """The loop's condition for the next sweep: the copies the check counted."""
    solve.remaining[0] = solve.remaining[1]
    solve.remaining[1] = 0
    return 0


@wp.func(inline=True)
def end_vertex(c: ControlIn, s: Substep, i: int):
    """The step's displacement ``u``; restitution for a collider the vertex came in against; the position
    projected out of the colliders (the barrier leaves it up to a micrometre inside), which the displacement does
    not see. A pinned particle stays; a held one is at its target, its move the displacement.

    The history BDF2 reads next (``dq_p_out``) is this step's ``dq_n``, but for a vertex that came in against a
    collider: its motion along the collider's normal is set to the step's own, as if it had moved so before. A
    multistep scheme extrapolates the velocity it had; an impact stops the vertex within a step, and the history of
    its fall would carry it back out (half the approach: a bounce the contact did not make)."""
    params = c.params
    colliders = c.colliders
    alpha = s.alpha
    x = s.x
    dq_out = s.dq_out
    xn = s.x_n[i]
    history = s.dq_n[i]
    world = i // params.particles_per_world
    if params.inv_mass[i] == 0.0:
        q, dq = hold_particle(c.handles, i - world * params.particles_per_world, world, xn, alpha)
        x[i] = q
        dq_out[i] = dq
        s.dq_p_out[i] = history
        return 0
    q = x[i]
    dq = s.u[i]
    count = collider_count(colliders, world)
    if count > 0:
        r = params.radius[i]
        for k in range(count):
            d, n, v, _mu, e = query_collider(colliders, world, k, i, q, r, alpha, s.frame_dt)
            if d < contact_band(r):
                if e > 0.0:
                    dq = bounce(dq, s.dq_n[i], v * s.dt, n, e)
                if wp.dot(s.dq_n[i] - v * s.dt, n) < 0.0:
                    history = history + n * (wp.dot(dq, n) - wp.dot(history, n))
        q = project_out_particle(colliders, i, q, r, world, alpha)
    x[i] = q
    dq_out[i] = dq
    s.dq_p_out[i] = history
    return 0


@wp.func
def bounce(dq: wp.vec3, dq_in: wp.vec3, collider_dq: wp.vec3, n: wp.vec3, restitution: float):
    """``dq`` with its normal part relative to the collider set to ``-restitution`` times the approach of
    ``dq_in`` (where it approached)."""
    approach = wp.dot(dq_in - collider_dq, n)
    if approach >= 0.0:
        return dq
    rel = dq - collider_dq
    return dq + n * (-restitution * approach - wp.dot(rel, n))


@wp.func(inline=True)
def begin_step_item(m: Sweeps, c: ControlIn, s: Substep, tid: int):
    """Item ``tid`` of a substep's start: a particle's inertial target and first guess, a world's loop, a
    multiplier, the loop's condition."""
    if tid < s.sizes[PARTICLES]:
        begin_vertex(m.air, c, s, tid)
    worlds = s.sizes[WORLDS]
    if tid < worlds:
        begin_world(m.solve, tid)
    if tid == 0:
        m.solve.remaining[0] = worlds
        m.solve.remaining[1] = 0
    reset_multipliers(m.limits, tid)
    return 0


@wp.kernel
def bound_start(sc: SelfContacts, params: Params, x: wp.array[wp.vec3], u: wp.array[wp.vec3]):
    """The first guess within the self-contact bounds of the substep's start (the extrapolation could cross)."""
    i = wp.tid()
    if params.inv_mass[i] != 0.0:
        xi = x[i]
        xb = planar_bounded(sc.topo, sc.lists, sc.pairs, params, sc.gamma, i, xi)
        u[i] = u[i] + moved_to(xi, wp.vec3(0.0), xi, xb)  # the bound's move, if it made one
        x[i] = xb


@wp.kernel
def round_motion(q_det: wp.array[wp.vec3], x: wp.array[wp.vec3], motion: wp.array[wp.vec3]):
    """Each vertex's move since the last detection (the next detection's range follows it)."""
    i = wp.tid()
    motion[i] = x[i] - q_det[i]


# ---------------------------------------------------------------------------------------------------------------
# The stages of a substep: each a function of one item, ``stage(m, c, s, color, item)``. The tables below are the
# one statement of their order: ``ImplicitSolver`` launches them (a kernel a stage, every item a thread; the
# iteration inside ``wp.capture_while``), and ``kernels/implicit_serial.py`` generates the CPU device's one-thread
# substeps and frames from the same tables (a loop over the items of each stage in turn). Items of one stage are
# independent (a colour's vertices share no term), so the two give the same bits.


@wp.func(inline=True)
def begin_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    return begin_step_item(m, c, s, item)


@wp.func(inline=True)
def sweep_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    """Item ``item`` of colour ``color``'s sweep: one vertex of the colour in one world."""
    start = m.colors.offsets[color]
    count = m.colors.offsets[color + 1] - start
    world = item // count
    return vbd_vertex(m, c, s, world, m.colors.vertex[start + item - world * count])


@wp.func(inline=True)
def limits_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    """Items ``< edges``: a limited edge's multiplier (every world's edges); after them, a particle's tethers."""
    edges = m.limits.edges_per_world * s.sizes[WORLDS]
    if item < edges:
        update_edge(m.limits, c.params, m.solve, s.x, s.dt, inertia_weight(s), item)
    else:
        update_tethers(m.limits, c.params, m.solve, s.x, s.dt, inertia_weight(s), item - edges)
    return 0


@wp.func(inline=True)
def check_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    return check_world(m.solve, item)


@wp.func(inline=True)
def finish_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    return finish_check(m.solve)


@wp.func(inline=True)
def end_stage(m: Sweeps, c: ControlIn, s: Substep, color: int, item: int):
    return end_vertex(c, s, item)


# The launched form of each stage (CUDA, and the CPU tests that compare the two forms).


@wp.kernel
def begin_step(m: Sweeps, c: ControlIn, s: Substep):
    begin_stage(m, c, s, 0, wp.tid())


@wp.kernel
def vbd_color(m: Sweeps, c: ControlIn, s: Substep, color: int):
    sweep_stage(m, c, s, color, wp.tid())


@wp.kernel
def update_limits(m: Sweeps, c: ControlIn, s: Substep):
    limits_stage(m, c, s, 0, wp.tid())


@wp.kernel
def check_worlds(m: Sweeps, c: ControlIn, s: Substep):
    check_stage(m, c, s, 0, wp.tid())


@wp.kernel
def finish_checks(m: Sweeps, c: ControlIn, s: Substep):
    finish_stage(m, c, s, 0, wp.tid())


@wp.kernel
def end_step(m: Sweeps, c: ControlIn, s: Substep):
    end_stage(m, c, s, 0, wp.tid())


class Stage(NamedTuple):
    """One stage of a substep: its function of one item, its launched kernel, and its item count (an index of
    ``Substep.sizes``, or ``COLOR``: once a colour)."""

    func: Any
    kernel: Any
    size: int


CORRECTION = Stage(None, None, ONE)
"""The coarse correction after the sweeps: ``Multigrid.correction``'s launches, ``correction_serial`` in one thread
(``kernels/multigrid/stages.py``)."""

BEGIN = (Stage(begin_stage, begin_step, SPAN),)
"""A substep's start: the inertial target and first guess, the copies' loops, the multipliers reset."""
ITERATION = (
    *(Stage(sweep_stage, vbd_color, COLOR),) * SWEEPS_PER_ITERATION,
    CORRECTION,
    Stage(limits_stage, update_limits, LIMIT_ITEMS),
    Stage(check_stage, check_worlds, WORLDS),
    Stage(finish_stage, finish_checks, ONE),
)
"""One iteration, repeated while a copy sweeps: ``SWEEPS_PER_ITERATION`` sweeps (the colours in turn), the coarse
correction, the multipliers' update, the copies' check and the loop's condition."""
END = (Stage(end_stage, end_step, PARTICLES),)
"""A substep's end: the displacement, restitution, the projection out of the colliders."""

"""The contact terms of the backward Euler energy (``kernels/energy.py``), seen from one vertex: each collider an IPC
log barrier within a contact band outside the vertex's thickness with IPC's lagged Coulomb friction on the slip
relative to the collider's surface (Li et al. 2020), and each self-contact pair closer than its thickness a penalty
with friction. For each term its gradient and positive semi-definite Hessian block, and the change of its value
when the vertex moves (a difference computed without cancellation, which a line search in float32 needs).
"""

import warp as wp

from .collide import Colliders, collider_count, query_collider
from .collider_types import ContactClock
from .params import Params
from .self_collide import ContactLists, Topology, VertexPairs, max4, pair_geometry, pair_geometry_of, pair_members
from .springs import MIN_SPRING_LENGTH

mat43 = wp.types.matrix(shape=(4, 3), dtype=wp.float32)
"""A move of each of a self-contact pair's four members, a row each."""

wp.set_module_options({"enable_backward": False})

CONTACT_BAND = wp.constant(0.02)
"""Depth ``d^`` of the contact band outside a vertex's thickness, per thickness (0.1 mm at the default 5 mm). In it a
collider pushes with IPC's barrier (Li et al. 2020), ``kappa b(d)``, ``b(d) = -(d - d^)^2 ln(d / d^)``, ``d`` the
distance to the thickness: soft near the band's top and without bound as ``d`` goes to 0, so no load takes a vertex
into its thickness, and the sink a load makes is many float32 ulps (a quadratic penalty stiff enough to hold a
draped cloth's tension sank a vertex's weight by a ulp or two of a position near 1 m, and the sweeps churned in that
noise; one soft enough for the ulps let the tension push the vertex through the band). A vertex that enters the
band from outside stops half way in (a Newton step of the free vertex overshoots; taken in full, the barrier throws
it back and the iteration cycles)."""
CONTACT_LOAD = wp.constant(8.22)
"""The barrier's ``kappa`` is this times the vertex's mass over ``d^`` [N/m]: it holds the vertex's weight (9.8 m/s^2)
half way into the band (``-b'(d^/2) = d^ (ln 2 + 1/2)``), a hundred times its weight at ``d^ / 119``."""
SELF_CONTACT_STIFFNESS = wp.constant(4.0)
"""Penalty stiffness of a self-contact pair closer than its thickness, per ``m / h^2`` of its lightest member: it
restores the separation over about a substep, as the explicit solvers' response does (the layers never cross
whatever it is: the bound sees to that). A stiffer one fought the membrane wherever a fold is tighter than the
thickness, and the sweeps stalled there (a 24^2 cotton sheet stretched 19% at 1e4)."""
FRICTION_VELOCITY = wp.constant(1.0e-3)
"""Slip speed [m/s] below which IPC's friction is smoothed (static friction creeps at most this fast)."""


@wp.func
def length_change(e0: wp.vec3, step: wp.vec3, l0: float):
    """``(|e0 + step| - |e0|, |e0 + step|)`` without the cancellation of subtracting two lengths: the change is
    ``step . (2 e0 + step) / (|e0 + step| + |e0|)``, accurate however small the step."""
    e1 = e0 + step
    l1 = wp.length(e1)
    return wp.dot(step, e0 + e1) / wp.max(l1 + l0, MIN_SPRING_LENGTH), l1


@wp.func
def friction_block(mu_lambda: float, slip: wp.vec3, n: wp.vec3, eps: float):
    """Gradient and Hessian of IPC's friction potential ``mu lambda f0(|u|)`` on the tangential slip ``u``
    (``slip`` already tangential), with the normal ``n`` held (Newton's VBD does the same: it keeps the block
    positive semi-definite). Below ``eps`` the force grows linearly (``f1(u) = 2 u / eps - u^2 / eps^2``)."""
    s = wp.length(slip)
    g = wp.vec3(0.0)
    h = wp.mat33(0.0)
    if s > 0.0 and mu_lambda > 0.0:
        f1_over_s = 1.0 / s
        if s < eps:
            f1_over_s = (2.0 - s / eps) / eps
        g = slip * (mu_lambda * f1_over_s)
        h = (wp.identity(n=3, dtype=float) - wp.outer(n, n)) * (mu_lambda * f1_over_s)
    return g, h


@wp.func
def normal_load(load: wp.vec3, n: wp.vec3):
    """The force pressing a vertex into a collider of normal ``n``: the inward part of the force of its other terms
    (``load``: their gradient). It is the normal force at the solution (where the penalty balances it), and unlike
    the penalty's own ``kc |phi|`` it does not come in float32 steps (a stiff penalty's sink under a vertex's weight
    is a ulp or two of a position near 1 m)."""
    return wp.max(0.0, wp.dot(load, n))


BARRIER_FLOOR = wp.constant(1.0e-3)
"""The barrier's derivatives are taken at no less than this fraction of ``d^`` (a vertex that starts inside its
thickness gets a finite push; the step's end moves it out)."""


@wp.func
def barrier(d: float, dh: float):
    """IPC's ``b(d) = -(d - d^)^2 ln(d / d^)`` for ``d < d^`` (0 beyond, infinite at 0)."""
    if d >= dh:
        return 0.0
    if d <= 0.0:
        return 1.0e30
    return -(d - dh) * (d - dh) * wp.log(d / dh)


@wp.func
def barrier_derivatives(d: float, dh: float):
    """``(b'(d), b''(d))`` (zero beyond ``d^``), at no less than ``BARRIER_FLOOR`` of ``d^``."""
    if d >= dh:
        return 0.0, 0.0
    x = wp.max(d, BARRIER_FLOOR * dh)
    ln = wp.log(x / dh)
    e = x - dh
    return -2.0 * e * ln - e * e / x, -2.0 * ln - 4.0 * e / x + e * e / (x * x)


@wp.func
def contact_block(d: float, n: wp.vec3, kappa: float, dh: float, mu: float, slip: wp.vec3, eps: float,
                  load: wp.vec3):  # fmt: skip
    """A collider's barrier ``kappa b(d)`` (``d``: the distance outside the thickness, along ``n``) and its friction on
    the substep's ``slip`` relative to the collider, with the normal force of ``load``: gradient and Hessian (friction
    reaches a band's depth above the band: float32 leaves a resting vertex a ulp above or below its top at random,
    and friction there came and went)."""
    b1, b2 = barrier_derivatives(d, dh)
    g = n * (kappa * b1)
    h = wp.outer(n, n) * (kappa * b2)
    tangential = slip - n * wp.dot(slip, n)
    gf, hf = friction_block(mu * normal_load(load, n), tangential, n, eps)
    return g + gf, h + hf


@wp.func
def contact_band(r: float):
    """The depth ``d^`` [m] of the band outside a vertex's thickness ``r`` where a collider's barrier acts."""
    return CONTACT_BAND * r


@wp.func
def contact_depth(colliders: Colliders, i: int, xi: wp.vec3, r: float, world: int, alpha: float):
    """How far particle ``i`` at ``xi`` is inside the deepest contact band of ``world``'s colliders (<= 0: in none)."""
    band = contact_band(r)
    depth = float(-1.0e30)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for k in range(collider_count(colliders, world)):
        d, _n, _v, _mu, _e = query_collider(colliders, world, k, i, xi, r, alpha, 1.0)
        depth = wp.max(depth, band - d)
    return depth


@wp.func
def slide_on_contacts(colliders: Colliders, i: int, xi: wp.vec3, r: float, world: int, alpha: float, move: wp.vec3):
    """``move`` without its part into each collider whose contact band particle ``i`` at ``xi`` is in: the move a
    correction that does not know the contacts may make there (it may slide along a collider or leave it)."""
    band = contact_band(r)
    for k in range(collider_count(colliders, world)):
        d, n, _v, _mu, _e = query_collider(colliders, world, k, i, xi, r, alpha, 1.0)
        if d < band:
            move = move - n * wp.min(wp.dot(move, n), 0.0)
    return move


@wp.func
def contact_scales(r: float, mass: float, dt: float):
    """The collider terms' scales for a particle of radius ``r`` and ``mass`` in a substep ``dt``: friction's slip
    velocity reach ``eps`` [m], the contact band ``dh`` [m] and the barrier's stiffness ``kappa`` [N/m]."""
    dh = contact_band(r)
    return FRICTION_VELOCITY * dt, dh, CONTACT_LOAD * mass / dh


@wp.func
def collider_blocks(colliders: Colliders, clock: ContactClock, i: int, xi: wp.vec3, dxi: wp.vec3, r: float, mass: float,
                    world: int, load: wp.vec3):  # fmt: skip
    """The contact terms of every collider of ``world`` (spheres, planes, meshes: ``query_collider``) whose contact
    band (or friction's reach, a band above it) particle ``i`` of ``mass`` at ``xi`` (moved ``dxi`` this substep, its
    other terms' gradient ``load``) is in, and whether it is in any. The slip is relative to the collider's surface
    (a moving sphere's, a keyframed or animated mesh's velocity at the closest point)."""
    g = wp.vec3(0.0)
    h = wp.mat33(0.0)
    touching = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    eps, dh, kappa = contact_scales(r, mass, clock.dt)
    for k in range(collider_count(colliders, world)):
        d, n, v, mu, _e = query_collider(colliders, world, k, i, xi, r, clock.alpha, clock.frame_dt)
        if d < 2.0 * dh:
            gc, hc = contact_block(d, n, kappa, dh, mu, dxi - v * clock.dt, eps, load)
            g += gc
            h += hc
            touching = 1
    return g, h, touching


@wp.func
def friction_potential(mu_lambda: float, s: float, eps: float):
    """IPC's ``mu lambda f0(s)``: ``s^2 / eps - s^3 / (3 eps^2)`` below ``eps``, ``s - eps / 3`` above
    (``f0' = f1``)."""
    if s < eps:
        return mu_lambda * (s * s / eps - s * s * s / (3.0 * eps * eps))
    return mu_lambda * (s - eps / 3.0)


@wp.func
def contact_change(d0: float, d1: float, n: wp.vec3, kappa: float, dh: float, mu: float, slip: wp.vec3,
                   step: wp.vec3, eps: float, load: wp.vec3):  # fmt: skip
    """The change of a collider's barrier and friction when the vertex moves by ``step`` (its distance outside the
    thickness going from ``d0`` to ``d1``), with the normal force (of ``load``) and normal of the position it moves
    from (IPC's lag); infinite if it would reach the thickness."""
    change = kappa * (barrier(d1, dh) - barrier(d0, dh))
    if d0 < 2.0 * dh:
        mu_lambda = mu * normal_load(load, n)
        t0 = slip - n * wp.dot(slip, n)
        t1 = t0 + step - n * wp.dot(step, n)
        change += friction_potential(mu_lambda, wp.length(t1), eps) - friction_potential(mu_lambda, wp.length(t0), eps)
    return change


@wp.func
def moved_distance(colliders: Colliders, world: int, k: int, i: int, xi: wp.vec3, step: wp.vec3, d0: float, r: float,
                   alpha: float):  # fmt: skip
    """Particle ``i``'s distance outside collider ``k``'s thickness after it moves from ``xi`` (where it is ``d0``) by
    ``step``: a sphere's and a plane's from the change alone (exact for a converging step's tiny moves), a mesh's
    queried at the new point."""
    ns = colliders.spheres_per_world
    npl = colliders.planes_per_world
    if k < ns:
        s = world * ns + k
        c0 = colliders.sphere_center_start[s]
        offset = xi - (c0 + (colliders.sphere_center_end[s] - c0) * alpha)
        dd, _d1 = length_change(offset, step, wp.length(offset))
        return d0 + dd
    if k < ns + npl:
        pl = colliders.plane[world * npl + k - ns]
        return d0 + wp.dot(step, wp.vec3(pl[0], pl[1], pl[2]))
    d1, _n, _v, _mu, _e = query_collider(colliders, world, k, i, xi + step, r, alpha, 1.0)
    return d1


@wp.func
def collider_change(colliders: Colliders, clock: ContactClock, i: int, xi: wp.vec3, dxi: wp.vec3, step: wp.vec3,
                    r: float, mass: float, world: int, load: wp.vec3):  # fmt: skip
    """The change of every contact term of ``world`` when particle ``i`` at ``xi`` (moved ``dxi`` this substep) moves
    by ``step`` (the terms of :func:`collider_blocks`)."""
    change = float(0.0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    eps, dh, kappa = contact_scales(r, mass, clock.dt)
    for k in range(collider_count(colliders, world)):
        d0, n, v, mu, _e = query_collider(colliders, world, k, i, xi, r, clock.alpha, clock.frame_dt)
        d1 = moved_distance(colliders, world, k, i, xi, step, d0, r, clock.alpha)
        change += contact_change(d0, d1, n, kappa, dh, mu, dxi - v * clock.dt, step, eps, load)
    return change


@wp.struct
class SelfContacts:
    """Self- and cloth-cloth contact as the implicit solver's energy sees it: the pairs detection listed, each
    vertex's, and their bounds (``kernels/self_collide.py``); ``enabled == 0`` without self-collision."""

    enabled: int
    topo: Topology
    lists: ContactLists
    pairs: VertexPairs
    friction: float
    """Coulomb friction between layers."""
    gamma: float
    """The conservative bound's fraction of a pair's distance a vertex may move in a substep."""


@wp.func
def pair_stiffness(params: Params, idx: wp.vec4i, dt: float, weight: float):
    """A pair's penalty stiffness: ``SELF_CONTACT_STIFFNESS`` per ``weight m / h^2`` of its lightest free member, the
    inertia term's coefficient (``weight`` 1 for backward Euler, 2 for BDF2: the same share of it either way; one
    value for the pair, however its members see it)."""
    w = wp.max(wp.max(params.inv_mass[idx[0]], params.inv_mass[idx[1]]),
               wp.max(params.inv_mass[idx[2]], params.inv_mass[idx[3]]))  # fmt: skip
    return SELF_CONTACT_STIFFNESS * weight / (wp.max(w, 1.0e-30) * dt * dt)


@wp.func
def member_of(idx: wp.vec4i, v: int):
    which = int(-1)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for m in range(4):
        if idx[m] == v:
            which = m
    return which


@wp.func
def pair_slip(idx: wp.vec4i, weights: wp.vec4, u: wp.array[wp.vec3]):
    """The pair's relative displacement over the substep, ``sum_k w_k u_k`` (``u``: each vertex's from the start)."""
    slip = wp.vec3(0.0)
    for m in range(4):
        slip += u[idx[m]] * weights[m]
    return slip


@wp.func
def self_contact_blocks(sc: SelfContacts, params: Params, x: wp.array[wp.vec3], u: wp.array[wp.vec3], dt: float,
                        weight: float, i: int):  # fmt: skip
    """The penalty ``k/2 (h - d)^2`` of every listed pair of vertex ``i`` closer than its thickness ``h`` and its
    friction (IPC's, lagged as the colliders', on the slip of the vertices' displacements ``u`` from the substep's
    start): gradient and Hessian wrt the vertex."""
    g = wp.vec3(0.0)
    hess = wp.mat33(0.0)
    eps = FRICTION_VELOCITY * dt
    r = params.radius
    for k in range(sc.pairs.count[i]):
        idx, is_vt = pair_members(sc.topo, sc.lists, sc.pairs, sc.pairs.pair[i, k])
        d, n, weights = pair_geometry(sc.topo, idx, is_vt, x)
        h = max4(r[idx[0]], r[idx[1]], r[idx[2]], r[idx[3]])
        which = member_of(idx, i)
        if d < h and wp.length_sq(n) > 0.0 and which >= 0:
            kc = pair_stiffness(params, idx, dt, weight)
            cv = weights[which]
            f = kc * (h - d)
            g -= n * (f * cv)
            hess += wp.outer(n, n) * (kc * cv * cv)
            slip = pair_slip(idx, weights, u)
            gf, hf = friction_block(sc.friction * f, slip - n * wp.dot(slip, n), n, eps)
            g += gf * cv
            hess += hf * (cv * cv)
    return g, hess


@wp.func
def pair_change(sc: SelfContacts, params: Params, x: wp.array[wp.vec3], u: wp.array[wp.vec3], dt: float,
                weight: float, idx: wp.vec4i, is_vt: int, move: mat43):  # fmt: skip
    """The change of a self-contact pair's penalty and friction (normal force and normal lagged) when its members
    move by the rows of ``move`` (member ``k`` by row ``k``)."""
    r = params.radius
    m0 = move[0]
    m1 = move[1]
    m2 = move[2]
    m3 = move[3]
    p0 = x[idx[0]]
    p1 = x[idx[1]]
    p2 = x[idx[2]]
    p3 = x[idx[3]]
    d0, n, weights = pair_geometry_of(p0, p1, p2, p3, is_vt)
    d1, _n1, _w1 = pair_geometry_of(p0 + m0, p1 + m1, p2 + m2, p3 + m3, is_vt)
    h = max4(r[idx[0]], r[idx[1]], r[idx[2]], r[idx[3]])
    kc = pair_stiffness(params, idx, dt, weight)
    e0 = wp.max(h - d0, 0.0)
    e1 = wp.max(h - d1, 0.0)
    change = 0.5 * kc * (e1 - e0) * (e1 + e0)
    if d0 < h and wp.length_sq(n) > 0.0:
        mu_lambda = sc.friction * kc * (h - d0)
        eps = FRICTION_VELOCITY * dt
        slip = pair_slip(idx, weights, u)
        du = m0 * weights[0] + m1 * weights[1] + m2 * weights[2] + m3 * weights[3]
        t0 = slip - n * wp.dot(slip, n)
        t1 = t0 + du - n * wp.dot(du, n)
        change += friction_potential(mu_lambda, wp.length(t1), eps) - friction_potential(mu_lambda, wp.length(t0), eps)
    return change


@wp.func
def self_contact_change(sc: SelfContacts, params: Params, x: wp.array[wp.vec3], u: wp.array[wp.vec3], dt: float,
                        weight: float, i: int, step: wp.vec3):  # fmt: skip
    """The change of the terms of :func:`self_contact_blocks` when vertex ``i`` moves by ``step``."""
    change = float(0.0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for k in range(sc.pairs.count[i]):
        idx, is_vt = pair_members(sc.topo, sc.lists, sc.pairs, sc.pairs.pair[i, k])
        which = member_of(idx, i)
        if which >= 0:
            move = mat43(0.0)  # only member ``which`` (vertex i) moves
            move[which] = step
            change += pair_change(sc, params, x, u, dt, weight, idx, is_vt, move)
    return change

"""Strain limiting kernels (Provot 1995): structural edges pulled back within a strain bound by position
correction, one edge colour at a time (a colour is a matching: no two of its edges share a particle, so its
corrections are independent and the sweep is a deterministic Gauss-Seidel pass).

A correction moves ``q`` (so the start of the substep ``q - dq`` moves with it) and removes the edge's relative
velocity past the bound from ``dq``: the stretch goes and its velocity with it, without the correction itself
becoming a velocity.
"""

from typing import NamedTuple

import warp as wp

from .collide import Colliders, collider_count, project_out_particle
from .params import Params

wp.set_module_options({"enable_backward": False})


@wp.struct
class StrainEdges:
    """World 0's limited edges sorted by colour; world ``w``'s particles are these plus ``w * particles``."""

    a: wp.array[int]
    """First particle of each edge (world 0's numbering), shape (edge_count,)."""
    b: wp.array[int]
    """Second particle."""
    rest: wp.array[float]
    """Rest length [m]."""
    limit: wp.array[float]
    """Largest stretch ``|x_a - x_b| / rest - 1`` allowed."""
    particles: int
    """Particles per world."""


# Each correction aims this far inside the bound, so that the sweeps end in a finite number instead of
# approaching the bound asymptotically; the check accepts the bound itself.
AIM = 0.95
ACTIVE = wp.constant(0.97)
"""An edge past ``ACTIVE`` times its bound is corrected (to ``AIM`` times it, its velocity past it removed), and the
end-of-frame loop runs until none is: edges near the bound stop stretching before they reach it, and an edge
within ``ACTIVE`` is never touched. The loop's rounds sweep only the batch copies past a bound at the last check
(``update_active``): a tether can be past its bound while every edge is within (shear), and it would move."""
# Successive over-relaxation of the corrections: a sweep of plain projections (1.0) moves a stretch along a chain
# of edges like diffusion; over-relaxed, the end-of-frame loop of a 16^2 hanging sheet took 5-6 rounds instead of
# 29-31 (1.5: 10-12).
OMEGA = wp.constant(1.8)


@wp.func
def limit_edge(
    edges: StrainEdges, e: int, base: int, inv_mass: wp.array[float], q: wp.array[wp.vec3], dq: wp.array[wp.vec3]
):
    """Pulls edge ``e`` of the world whose first particle is ``base`` back within its bound (if past it)."""
    pa = base + edges.a[e]
    pb = base + edges.b[e]
    d = q[pb] - q[pa]
    length = wp.length(d)
    rest = edges.rest[e]
    limit = edges.limit[e]
    if length <= 0.0 or length - rest <= rest * limit * ACTIVE:
        return 0
    wa = inv_mass[pa]
    wb = inv_mass[pb]
    w = wa + wb
    if w <= 0.0:
        return 0
    n = d / length
    target = rest * (1.0 + AIM * limit)
    # Over-relaxed, but never past the rest length: a large stretch over-corrected would become a compression.
    corr = n * (wp.min(OMEGA * (length - target), length - rest) / w)
    # The edge's relative displacement over the substep along n, where it moves further past the bound, is
    # removed (an inelastic impulse); the position correction itself is not turned into velocity, which would
    # throw the particles apart when a correction is large against one substep's motion.
    rel = wp.dot(dq[pb] - dq[pa], n)
    rel = wp.max(rel, 0.0)
    imp = n * (rel / w)
    q[pa] = q[pa] + corr * wa
    dq[pa] = dq[pa] + imp * wa
    q[pb] = q[pb] - corr * wb
    dq[pb] = dq[pb] - imp * wb
    return 0


@wp.struct
class Tethers:
    """World 0's long-range tethers as compressed rows over its particles (``cloth_warp.builder.tethers``)."""

    offsets: wp.array[int]
    """Row starts, shape (particles + 1,) (one element without tethers)."""
    pin: wp.array[int]
    """The pinned particle each tether holds to (world 0's numbering)."""
    rest: wp.array[float]
    """Rest-shape distance to the pin [m]."""
    limit: wp.array[float]
    """Largest stretch of the distance allowed, as ``StrainEdges.limit``."""
    particles: int
    """Particles per world; 0: no tethers (the sweeps skip them)."""


@wp.func
def limit_tether(
    tethers: Tethers, i: int, base: int, inv_mass: wp.array[float], q: wp.array[wp.vec3], dq: wp.array[wp.vec3]
):
    """Pulls particle ``i`` of the world whose first particle is ``base`` back within ``1 + AIM limit`` of its rest
    distance to each of its pins, and removes its velocity away from the pin."""
    p = base + i
    if inv_mass[p] <= 0.0:
        return 0
    x = q[p]
    v = dq[p]
    moved = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for k in range(tethers.offsets[i], tethers.offsets[i + 1]):
        anchor = q[base + tethers.pin[k]]
        d = x - anchor
        length = wp.length(d)
        rest = tethers.rest[k]
        limit = tethers.limit[k]
        if length > rest * (1.0 + ACTIVE * limit):
            n = d / length
            x = anchor + n * (rest * (1.0 + AIM * limit))
            v = v - n * wp.max(wp.dot(v, n), 0.0)
            moved = 1
    if moved != 0:
        q[p] = x
        dq[p] = v
    return 0


@wp.func
def edge_past(edges: StrainEdges, e: int, base: int, q: wp.array[wp.vec3], inv_mass: wp.array[float]):
    """Whether edge ``e`` can move and is past ``ACTIVE`` times its bound."""
    pa = base + edges.a[e]
    pb = base + edges.b[e]
    rest = edges.rest[e]
    return wp.length(q[pb] - q[pa]) - rest > rest * edges.limit[e] * ACTIVE and inv_mass[pa] + inv_mass[pb] > 0.0


@wp.func
def project_particle(colliders: Colliders, p: int, world: int, params: Params, alpha: float, q: wp.array[wp.vec3]):
    """Particle ``p`` moved out of the colliders (a position correction like the sweeps': the velocity into the
    collider is left to the next substep's contact response), so that no correction ends inside one."""
    if params.inv_mass[p] > 0.0:
        q[p] = project_out_particle(colliders, p, q[p], params.radius[p], world, alpha)
    return 0


@wp.struct
class StrainLimits:
    """What the sweeps read of the model (the pass's, made once): the limited edges and the tethers."""

    edges: StrainEdges
    tethers: Tethers


# The stages of a sweep of one world, in order, and the index space each runs over (TETHERS: the particles with
# tethers, none without; EDGES: the edges, colour by colour; PARTICLES: every particle). Every stage takes the
# same arguments: in ``limits, params, colliders, alpha``, the world and its elements ``[lo, hi)``, in/out ``q, dq``.
TETHERS, EDGES, PARTICLES = 0, 1, 2


@wp.func
def tether_stage(
    limits: StrainLimits, params: Params, colliders: Colliders, alpha: float, world: int, lo: int, hi: int,
    q: wp.array[wp.vec3], dq: wp.array[wp.vec3],
):  # fmt: skip
    """Particles ``[lo, hi)`` of ``world`` pulled back within their tethers (pins never move: independent)."""
    base = world * limits.edges.particles
    for i in range(lo, hi):
        limit_tether(limits.tethers, i, base, params.inv_mass, q, dq)
    return 0


@wp.func
def edge_stage(
    limits: StrainLimits, params: Params, colliders: Colliders, alpha: float, world: int, lo: int, hi: int,
    q: wp.array[wp.vec3], dq: wp.array[wp.vec3],
):  # fmt: skip
    """Edges ``[lo, hi)`` of ``world`` pulled back within their bounds, in order (sorted by colour: a colour's
    edges are independent, so a launch a colour gives the same bits)."""
    base = world * limits.edges.particles
    for e in range(lo, hi):
        limit_edge(limits.edges, e, base, params.inv_mass, q, dq)
    return 0


@wp.func
def collider_stage(
    limits: StrainLimits, params: Params, colliders: Colliders, alpha: float, world: int, lo: int, hi: int,
    q: wp.array[wp.vec3], dq: wp.array[wp.vec3],
):  # fmt: skip
    """Particles ``[lo, hi)`` of ``world`` moved out of its colliders (at fraction ``alpha`` of the frame)."""
    if collider_count(colliders, world) > 0:
        base = world * limits.edges.particles
        for i in range(lo, hi):
            project_particle(colliders, base + i, world, params, alpha, q)
    return 0


class Stage(NamedTuple):
    """A stage of a sweep and the index space it runs over."""

    func: object
    space: int


SWEEP = (Stage(tether_stage, TETHERS), Stage(edge_stage, EDGES), Stage(collider_stage, PARTICLES))
"""A sweep of a world: the tethers, the edges colour by colour, then out of the colliders."""


@wp.func
def stage_sizes(limits: StrainLimits):
    """A world's element count of each index space (``TETHERS``, ``EDGES``, ``PARTICLES``)."""
    return wp.vec3i(limits.tethers.particles, limits.edges.a.shape[0], limits.edges.particles)


def _stage_kernel(stage: Stage):
    """The launch of ``stage`` over the worlds flagged in ``active``: a thread an element of ``[first, first +
    count)`` (a colour's edges, or all of the stage's) of a world."""

    def sweep_stage(
        limits: StrainLimits,
        params: Params,
        colliders: Colliders,
        alpha: float,
        active: wp.array[int],
        first: int,
        count: int,
        # In/out:
        q: wp.array[wp.vec3],
        dq: wp.array[wp.vec3],
    ):
        tid = wp.tid()
        world = tid // count
        if active[world] != 0:
            k = first + tid - world * count
            wp.static(stage.func)(limits, params, colliders, alpha, world, k, k + 1, q, dq)

    return wp.kernel(sweep_stage, name=f"sweep_{stage.func.key}")


SWEEP_KERNELS = tuple(_stage_kernel(stage) for stage in SWEEP)
"""The launches of the stages of :data:`SWEEP` (what CUDA runs)."""

_TETHER, _EDGE, _COLLIDER = SWEEP


@wp.func
def sweep_world(
    limits: StrainLimits, params: Params, colliders: Colliders, alpha: float, world: int, q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):  # fmt: skip
    """One sweep of one world in one thread: :data:`SWEEP`'s stages over all their elements in turn, what the
    launches do, so with the same bits (each stage named by its own ``wp.static``, none in a loop, so that the
    module's hash covers its code)."""
    n = stage_sizes(limits)
    wp.static(_TETHER.func)(limits, params, colliders, alpha, world, 0, n[wp.static(_TETHER.space)], q, dq)
    wp.static(_EDGE.func)(limits, params, colliders, alpha, world, 0, n[wp.static(_EDGE.space)], q, dq)
    wp.static(_COLLIDER.func)(limits, params, colliders, alpha, world, 0, n[wp.static(_COLLIDER.space)], q, dq)
    return 0


@wp.kernel
def sweeps_serial(
    limits: StrainLimits,
    params: Params,
    colliders: Colliders,
    alpha: float,
    sweeps: int,
    # In/out:
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    """``sweeps`` sweeps of every world in one launch (Warp's CPU device runs one thread anyway)."""
    for world in range(q.shape[0] // limits.edges.particles):
        for _ in range(sweeps):
            sweep_world(limits, params, colliders, alpha, world, q, dq)


@wp.func
def edges_past(edges: StrainEdges, base: int, lo: int, hi: int, q: wp.array[wp.vec3], inv_mass: wp.array[float]):
    """Whether one of edges ``[lo, hi)`` of the world whose first particle is ``base`` can move and is past
    ``ACTIVE`` times its bound."""
    past = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for e in range(lo, hi):
        if edge_past(edges, e, base, q, inv_mass):
            past = 1
            break
    return past


@wp.kernel
def converge_serial(
    limits: StrainLimits,
    params: Params,
    colliders: Colliders,
    alpha: float,
    round_sweeps: int,
    max_rounds: int,
    # Counters (rounds of this frame, frames at the cap):
    rounds: wp.array[int],
    # In/out:
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    """The end-of-frame loop in one launch, world by world: what the parallel loop does to each world (it sweeps a
    world only while that world is past a bound), so with the same bits and counts."""
    edges = limits.edges
    most = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    capped = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for world in range(q.shape[0] // edges.particles):
        base = world * edges.particles
        past = edges_past(edges, base, 0, edges.a.shape[0], q, params.inv_mass)
        r = int(1)  # noqa: UP018 - a Warp variable the loop changes, not a constant
        while past != 0 and r < max_rounds:
            for _ in range(round_sweeps):
                sweep_world(limits, params, colliders, alpha, world, q, dq)
            past = edges_past(edges, base, 0, edges.a.shape[0], q, params.inv_mass)
            r += 1
        most = wp.max(most, r)
        if past != 0:
            capped = 1
    rounds[0] = most
    rounds[1] = rounds[1] + capped


@wp.kernel
def find_violation(
    edges: StrainEdges,
    count: int,
    q: wp.array[wp.vec3],
    inv_mass: wp.array[float],
    violated: wp.array[int],
):
    """Sets ``violated[world]`` to 1 when an edge of the world that can move is past its bound (integer atomics:
    deterministic)."""
    tid = wp.tid()
    world = tid // count
    e = tid - world * count
    if edges_past(edges, world * edges.particles, e, e + 1, q, inv_mass) != 0:
        wp.atomic_max(violated, world, 1)


@wp.kernel
def update_active(violated: wp.array[int], active: wp.array[int], any_violated: wp.array[int]):
    """The worlds the next round sweeps: those with an edge past its bound at this check. A world within its
    bounds is left as it is for the rest of the loop, so its result never depends on how many rounds another
    world needs (a tether past its bound with every edge within, a sheared sheet, would otherwise move)."""
    w = wp.tid()
    active[w] = violated[w]
    if violated[w] != 0:
        wp.atomic_max(any_violated, 0, 1)
    violated[w] = 0


@wp.kernel
def begin_rounds(rounds: wp.array[int]):
    rounds[0] = 0


@wp.kernel
def continue_sweeps(violated: wp.array[int], sweeps: wp.array[int], max_sweeps: int, go: wp.array[int]):
    """The loop's condition: another round while an edge is past its bound and the round cap is not reached;
    ``sweeps[1]`` counts the frames that ended at the cap with an edge still past it."""
    sweeps[0] = sweeps[0] + 1
    more = violated[0] != 0
    violated[0] = 0
    if more and sweeps[0] < max_sweeps:
        go[0] = 1
    else:
        go[0] = 0
        if more:
            sweeps[1] = sweeps[1] + 1

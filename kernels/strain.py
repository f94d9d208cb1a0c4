"""Strain limiting kernels (Provot 1995): structural edges pulled back within a strain bound by position
correction, one edge colour at a time (a colour is a matching: no two of its edges share a particle, so its
corrections are independent and the sweep is a deterministic Gauss-Seidel pass).

A correction moves ``q`` (so the start of the substep ``q - dq`` moves with it) and removes the edge's relative
velocity past the bound from ``dq``: the stretch goes and its velocity with it, without the correction itself
becoming a velocity.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class StrainEdges:
    """World 0's limited edges sorted by colour; world ``w``'s particles are these plus ``w * particles``."""

    a: wp.array[int]
    b: wp.array[int]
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


@wp.kernel
def limit_strain_color(
    edges: StrainEdges,
    start: int,
    count: int,
    inv_mass: wp.array[float],
    active: wp.array[int],
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    tid = wp.tid()
    world = tid // count
    if active[world] == 0:
        return
    e = start + tid - world * count
    base = world * edges.particles
    pa = base + edges.a[e]
    pb = base + edges.b[e]
    d = q[pb] - q[pa]
    length = wp.length(d)
    rest = edges.rest[e]
    limit = edges.limit[e]
    if length <= 0.0 or length - rest <= rest * limit * ACTIVE:
        return
    wa = inv_mass[pa]
    wb = inv_mass[pb]
    w = wa + wb
    if w <= 0.0:
        return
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


@wp.struct
class Tethers:
    """World 0's long-range tethers as compressed rows over its particles (``cloth_warp.builder.tethers``)."""

    offsets: wp.array[int]
    pin: wp.array[int]
    rest: wp.array[float]
    """Rest-shape distance to the pin [m]."""
    limit: wp.array[float]
    particles: int


@wp.kernel
def limit_tethers(
    tethers: Tethers,
    inv_mass: wp.array[float],
    active: wp.array[int],
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    """Pulls each free particle back within ``1 + AIM limit`` of its rest distance to each of its pins, and removes
    its velocity away from the pin: a pin's whole hanging chain in one pass (pins never move, so the particles
    are independent)."""
    tid = wp.tid()
    world = tid // tethers.particles
    i = tid - world * tethers.particles
    p = tid
    if inv_mass[p] <= 0.0 or active[world] == 0:
        return
    x = q[p]
    v = dq[p]
    moved = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for k in range(tethers.offsets[i], tethers.offsets[i + 1]):
        anchor = q[world * tethers.particles + tethers.pin[k]]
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
    base = world * edges.particles
    pa = base + edges.a[e]
    pb = base + edges.b[e]
    rest = edges.rest[e]
    if wp.length(q[pb] - q[pa]) - rest > rest * edges.limit[e] * ACTIVE:
        if inv_mass[pa] + inv_mass[pb] > 0.0:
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

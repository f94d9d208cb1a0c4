"""Self-collision response (``cloth_warp/self_collision.py`` launches it): listed pairs closer than their
thickness pushed apart along the normal of the substep's start (split by the pair's barycentric weights and inverse
masses), their approaching relative velocity removed and, up to ``friction`` times the push, their tangential slip;
corrections summed in 32.32 fixed point with integer atomics (exact, so independent of thread order), and each
member's motion bound noted for :mod:`self_collide`'s conservative bound.
"""

import warp as wp

from .params import Params
from .self_collide import (
    FIXED_POINT,
    ContactLists,
    Corrections,
    Topology,
    ee_members,
    lower_bounds,
    max4,
    pair_geometry_of,
    vt_members,
)

wp.set_module_options({"enable_backward": False})


@wp.func
def add_fixed(acc: wp.array2d[wp.int64], i: int, x: wp.vec3):
    wp.atomic_add(acc, i, 0, wp.int64(x[0] * FIXED_POINT))
    wp.atomic_add(acc, i, 1, wp.int64(x[1] * FIXED_POINT))
    wp.atomic_add(acc, i, 2, wp.int64(x[2] * FIXED_POINT))


@wp.func
def respond(
    acc: Corrections,
    inv_mass: wp.array[float],
    idx: wp.vec4i,
    c: wp.vec4,
    n: wp.vec3,
    h: float,
    friction: float,
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    """One contact's correction: members ``idx`` with signed weights ``c`` (the relative position is
    ``sum c_k q_k``), normal ``n`` from the substep's start, kept ``h`` apart, at the proposed positions ``q`` and
    displacements ``dq``. Adds each member's share to ``acc``."""
    rel = wp.vec3(0.0)
    rel_dq = wp.vec3(0.0)
    wsum = wp.float32(0.0)
    for k in range(4):
        rel += q[idx[k]] * c[k]
        rel_dq += dq[idx[k]] * c[k]
        wsum += c[k] * c[k] * inv_mass[idx[k]]
    depth = h - wp.dot(rel, n)
    if depth <= 0.0 or wsum <= 0.0:
        return
    rn = wp.dot(rel_dq, n)
    x_q = n * depth  # the push moves positions only: penetration never becomes bounce energy
    x_dq = wp.vec3(0.0)
    if rn < 0.0:
        x_dq = -n * rn  # inelastic: the approaching relative motion stops
    rt = rel_dq - n * rn
    lt = wp.length(rt)
    if lt > 0.0:
        # Friction on the substep's relative slip, at most friction times the normal correction (as collide.py).
        slip = rt * wp.min(1.0, friction * (depth + wp.max(-rn, 0.0)) / lt)
        x_q -= slip
        x_dq -= slip
    for k in range(4):
        wk = inv_mass[idx[k]]
        if wk > 0.0 and c[k] != 0.0:
            share = c[k] * wk / wsum
            add_fixed(acc.q, idx[k], x_q * share)
            add_fixed(acc.dq, idx[k], x_dq * share)
            wp.atomic_add(acc.n, idx[k], 1)


FLOOR = 0.25
"""A listed pair never comes closer than this fraction of its thickness unless it starts closer (then it
approaches at most by a factor 1 - GAMMA / 2 a substep): far above float32 rounding, where a pair could cross."""


@wp.func
def note_near(near: wp.array[float], idx: wp.vec4i, d: float, h: float):
    """Bounds the members' motion by the pair's distance ``d`` less the floor: ``gamma (d - FLOOR h)`` keeps
    ``d - FLOOR h`` positive, and it never exceeds ``gamma d``, which keeps the pair from crossing."""
    lower_bounds(near, idx, wp.max(d - FLOOR * h, 0.25 * d))


@wp.kernel(grid_stride=False)
def respond_contacts(
    # Model:
    topo: Topology,
    # Control:
    params: Params,
    # In (``q``, ``dq``: the proposal, read only):
    lists: ContactLists,
    q_in: wp.array[wp.vec3],
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
    # Scalars:
    friction: float,
    # Out (accumulated):
    acc: Corrections,
):
    """Thread ``tid`` below the vertex count: the listed VT pairs of vertex ``tid``; after them, an edge's EE pairs.
    Their distances at the substep's start ``q_in`` bound the members' motion (``acc.near``); those closer than their
    thickness are corrected (at the proposal ``q``, ``dq``; into ``acc``)."""
    tid = wp.tid()
    ppw = topo.particles_per_world
    particles = lists.vt.count.shape[0]
    ge = tid - particles
    count = int(0)  # noqa: UP018 - a Warp variable the branches change, not a constant
    if tid < particles:
        count = lists.vt.count[tid]
    else:
        count = lists.ee.count[ge]
    r = params.radius
    for k in range(count):
        idx = wp.vec4i(0)
        is_vt = int(0)  # noqa: UP018
        if tid < particles:
            idx = vt_members(topo.tri, ppw, tid, lists.vt.other[tid, k])
            is_vt = 1
        else:
            idx = ee_members(topo.edge, topo.edges_per_world, ppw, ge, lists.ee.other[ge, k])
        d, n, c = pair_geometry_of(q_in[idx[0]], q_in[idx[1]], q_in[idx[2]], q_in[idx[3]], is_vt)
        h = max4(r[idx[0]], r[idx[1]], r[idx[2]], r[idx[3]])
        note_near(acc.near, idx, d, h)
        # An EE pair touching at the start (parallel or crossing edges) has no normal: the VT pairs around hold it.
        if is_vt != 0 or d > 1.0e-9:
            respond(acc, params.inv_mass, idx, c, n, h, friction, q, dq)

"""Self-collision and cloth-cloth collision within each batch copy (``cloth_warp/self_collision.py``): the pairs'
structs, their geometry and the conservative bound here; detection in :mod:`self_detect`, the response in
:mod:`self_respond`.

Primitives are a world's triangles and edges; contacts are vertex-triangle (VT) and edge-edge (EE) pairs that
share no vertex. Detection, every few substeps, finds each pair closer than the detection range ``rd`` with
one grouped ``wp.HashGrid`` over the vertices (group = batch copy, so copies at the same coordinates never see
each other): a triangle is listed under one owner vertex, an edge under one owner vertex, and a query of radius
``rd`` plus the longest edge around a vertex (``rd`` plus 1.5 of it around an edge's midpoint) meets the owner
of every primitive within ``rd``. Each vertex keeps its nearest ``capacity`` VT pairs and each edge its nearest
``capacity`` EE pairs (ties broken by index, so the lists do not depend on query order).

The guarantee (the conservative bound of VBD, Chen et al. 2024). A pair moves linearly within a substep; if
every member of a pair at distance ``d`` moves by less than ``d / 2``, their distance stays positive, so the
pair cannot cross; and the same holds for displacements relative to any motion ``m`` that all members share.
Each substep, every vertex's displacement relative to its copy's common displacement ``m`` is limited to
``gamma`` (< 1/2) times

- ``near``: the least substep-start distance of the listed pairs it belongs to, and
- ``far`` (accumulated since the detection): the least detection-time distance of the pairs it belongs to
  that are *not* listed (``rd`` for all pairs never found, less where a list overflowed): its position stays
  within ``gamma * far`` of where it was at detection.

A displacement over the bound is scaled back, and the part removed is removed from ``dq`` too. ``m`` is, in each
axis, the solver's proposed displacement of the copy nearest zero where every particle's has the same sign, else
zero: so the clamped position lies in the box spanned by the substep's start and the proposal, per axis. Relative
to the copy's mean the clamp dragged vertices that the solver kept still: pins, and vertices the floor held,
through it. Proximity
response pushes listed pairs closer than their thickness apart along the normal of the substep's start (split
by the pair's barycentric weights and inverse masses), removes their approaching relative velocity and, up to
``friction`` times the push, their tangential slip. Corrections are summed in 32.32 fixed point with integer
atomics, which are exact and so independent of thread order: results are bitwise deterministic on CUDA too.
Bounds use float ``atomic_min``, also order independent.
"""

import warp as wp

from .params import Params
from .triangle import closest_on_triangle

wp.set_module_options({"enable_backward": False})

FIXED_POINT = 4294967296.0
"""Fixed-point units per metre of the correction sums (2^32: resolution 2.3e-10 m, range 2e9 m)."""
FAR = 1.0e30
REST_EXCLUSION = wp.constant(1.5707964)
"""Pairs of one cloth closer than this many thicknesses in the rest shape are never listed: two points of a fabric
``g`` apart along it meet within a thickness ``t`` only where it folds with a radius of ``t / 2`` or less
(``g = pi r``), a fold tighter than the layers it keeps apart; in-plane neighbours are not contacts."""


@wp.struct
class Topology:
    """World 0's triangles and edges (local particle indices); every copy reads them with its own offset."""

    tri: wp.array[wp.vec3i]
    """Triangle vertices, shape (triangles_per_world,)."""
    tri_offsets: wp.array[int]
    """Triangles owned by each vertex: rows of ``tri_owned``, shape (particles_per_world + 1,)."""
    tri_owned: wp.array[int]
    edge: wp.array[wp.vec2i]
    """Edge vertices, shape (edges_per_world,)."""
    rest: wp.array[wp.vec3]
    """Rest positions [m], shape (particles_per_world,): pairs closer than their thickness at rest are excluded."""
    cloth: wp.array[int]
    """Cloth of each vertex, shape (particles_per_world,)."""
    particles_per_world: int
    edges_per_world: int


@wp.struct
class PairList:
    """One kind of listed pairs, a row per primitive (VT: a vertex's triangles; EE: an edge's edges of larger index):
    the nearest ``capacity`` that detection found (``self_detect``), which everything after it reads."""

    count: wp.array[int]
    """Listed pairs of each row, shape (rows,)."""
    other: wp.array2d[int]
    """Their other primitives (local to the copy), shape (rows, capacity)."""
    dist: wp.array2d[float]
    """Their distances at detection [m] (the list's order key)."""


@wp.struct
class ContactLists:
    """What detection found, as the response, the clamp and the implicit solver read it
    (``cloth_warp.contacts.SelfContactDetection``), and the copies' common motion the bounds are relative to."""

    vt: PairList
    """VT pairs, a row per vertex, shape (particle_count,)."""
    ee: PairList
    """EE pairs, a row per edge, shape (edge_count,)."""
    far: wp.array[float]
    """Least detection-time distance [m] of the unlisted pairs of each vertex, shape (particle_count,)."""
    q_det: wp.array[wp.vec3]
    """Positions at the last detection [m]."""
    ref_lo: wp.array2d[float]
    """Least proposed substep displacement [m] of each copy, per axis, shape (world_count, 3)."""
    ref_hi: wp.array2d[float]
    """Largest proposed substep displacement [m] of each copy, per axis, shape (world_count, 3)."""
    ref: wp.array[wp.vec3]
    """Each copy's common proposed displacement this substep [m] (``common_displacement``): the motion the bounds
    are relative to."""
    ref_det: wp.array[wp.vec3]
    """Each copy's common motion since the last detection [m]."""


@wp.struct
class Corrections:
    """What the response (``self_respond``) accumulates over a substep's pass and :func:`finish_contacts` applies,
    then resets: the self-collision pass's (``cloth_warp/self_collision.py``)."""

    q: wp.array2d[wp.int64]
    """Position corrections, fixed point, shape (particle_count, 3)."""
    dq: wp.array2d[wp.int64]
    """Displacement corrections, fixed point, shape (particle_count, 3)."""
    n: wp.array[int]
    """Contacts that corrected each vertex (Jacobi averaging)."""
    near: wp.array[float]
    """Least substep-start distance [m] of the listed pairs of each vertex (FAR between substeps)."""


@wp.func
def vt_distance(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    bary, _feature = closest_on_triangle(a, b, c, p)
    return wp.length(p - (a * bary[0] + b * bary[1] + c * bary[2]))


@wp.func
def max4(a: float, b: float, c: float, d: float):
    return wp.max(wp.max(a, b), wp.max(c, d))


@wp.func
def vt_members(tri: wp.array[wp.vec3i], ppw: int, i: int, t: int):
    """The members of the VT pair of vertex ``i`` and its copy's triangle ``t`` (local): the vertex, the triangle's."""
    base = (i // ppw) * ppw
    tv = tri[t]
    return wp.vec4i(i, base + tv[0], base + tv[1], base + tv[2])


@wp.func
def ee_members(edge: wp.array[wp.vec2i], epw: int, ppw: int, ge: int, f: int):
    """The members of the EE pair of edge ``ge`` and its copy's edge ``f`` (local): the first edge's, the second's."""
    w = ge // epw
    base = w * ppw
    ev = edge[ge - w * epw]
    fv = edge[f]
    return wp.vec4i(base + ev[0], base + ev[1], base + fv[0], base + fv[1])


@wp.func
def lower_bounds(bound: wp.array[float], idx: wp.vec4i, value: float):
    """Lowers the bound of each member of ``idx`` to ``value`` (float ``atomic_min``: order independent)."""
    for k in range(4):
        wp.atomic_min(bound, idx[k], value)


@wp.func
def fixed_vec(acc: wp.array2d[wp.int64], i: int):
    return wp.vec3(wp.float32(acc[i, 0]), wp.float32(acc[i, 1]), wp.float32(acc[i, 2])) * (1.0 / FIXED_POINT)


@wp.func
def note_displacement(contacts: ContactLists, w: int, u: wp.vec3):
    """Copy ``w``'s least and largest proposed substep displacement per axis, with ``u`` (float min and max: exact, so
    order independent)."""
    for k in range(3):
        wp.atomic_min(contacts.ref_lo, w, k, u[k])
        wp.atomic_max(contacts.ref_hi, w, k, u[k])
    return 0


@wp.kernel(grid_stride=False)
def bound_displacement(params: Params, q_in: wp.array[wp.vec3], q: wp.array[wp.vec3], contacts: ContactLists):
    """Each copy's least and largest proposed substep displacement per axis (from ``q_in`` to ``q``), into
    ``contacts.ref_lo`` and ``contacts.ref_hi``; the rest of ``contacts`` is not read."""
    i = wp.tid()
    note_displacement(contacts, i // params.particles_per_world, q[i] - q_in[i])


@wp.kernel(grid_stride=False)
def bound_proposed(params: Params, u: wp.array[wp.vec3], contacts: ContactLists):
    """:func:`bound_displacement` of proposed displacements ``u`` (the implicit solver's inertial targets')."""
    i = wp.tid()
    note_displacement(contacts, i // params.particles_per_world, u[i])


@wp.func
def common_part(lo: float, hi: float):
    """The value nearest zero of ``[lo, hi]`` where it has one sign, else zero."""
    if lo > 0.0:
        return lo
    if hi < 0.0:
        return hi
    return 0.0


@wp.kernel(grid_stride=False)
def common_displacement(contacts: ContactLists):
    """Each copy's common proposed displacement, the reference of its bounds this substep: per axis, between zero
    and every particle's own (zero for a copy with a pin), from ``contacts.ref_lo`` and ``ref_hi`` into
    ``contacts.ref``; ``ref_lo`` and ``ref_hi`` are reset."""
    w = wp.tid()
    lo = contacts.ref_lo
    hi = contacts.ref_hi
    contacts.ref[w] = wp.vec3(common_part(lo[w, 0], hi[w, 0]), common_part(lo[w, 1], hi[w, 1]),
                              common_part(lo[w, 2], hi[w, 2]))  # fmt: skip
    for k in range(3):
        lo[w, k] = FAR
        hi[w, k] = -FAR


@wp.kernel(grid_stride=False)
def advance_reference(contacts: ContactLists):
    """Adds each copy's common displacement of the substep (``contacts.ref``) to its motion since the detection
    (``contacts.ref_det``)."""
    w = wp.tid()
    contacts.ref_det[w] = contacts.ref_det[w] + contacts.ref[w]


@wp.kernel(grid_stride=False)
def finish_contacts(
    # Control:
    params: Params,
    # In:
    lists: ContactLists,
    q_in: wp.array[wp.vec3],
    # Scalars:
    relax: float,
    gamma: float,
    clamp: int,
    # In and out (the corrections applied, then reset; the proposal corrected):
    acc: Corrections,
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
):
    """Applies a vertex's averaged corrections (Jacobi), then (``clamp``) limits its substep displacement to
    ``gamma`` times its nearest listed pair and keeps it within ``gamma * far`` of where detection saw it."""
    i = wp.tid()
    n = acc.n[i]
    x = q[i]
    v = dq[i]
    if n > 0:
        scale = relax / float(n)
        x += fixed_vec(acc.q, i) * scale
        v += fixed_vec(acc.dq, i) * scale
        for k in range(3):
            acc.q[i, k] = wp.int64(0)
            acc.dq[i, k] = wp.int64(0)
        acc.n[i] = 0
    if clamp != 0:
        # The bounds hold the motion relative to the copy's common motion ``m`` (any motion shared by every
        # member of a pair leaves their distance as it is): a sheet falling or sliding as a whole is not held.
        world = i // params.particles_per_world
        m = lists.ref[world]
        x0 = q_in[i]
        step = x - x0 - m
        s = wp.float32(1.0)
        length = wp.length(step)
        limit = gamma * acc.near[i]
        acc.near[i] = FAR
        if length > limit:
            s = limit / length
        # Stay inside the ball of radius gamma * far around the detection position, moved with the common
        # motion since: the larger root s of |c + s step|^2 = ball^2 (c: the start's offset, inside the ball).
        ball = gamma * lists.far[i]
        c = x0 - lists.q_det[i] - lists.ref_det[world]
        if wp.length(c + step * s) > ball:
            qa = wp.dot(step, step)
            qb = wp.dot(c, step)
            qc = wp.dot(c, c) - ball * ball
            disc = qb * qb - qa * qc
            root = wp.float32(0.0)
            if disc > 0.0 and qa > 0.0:
                root = (-qb + wp.sqrt(disc)) / qa
            s = wp.clamp(root, 0.0, s)
        if s < 1.0:
            kept = x0 + m + step * s
            v -= x - kept  # the motion removed is removed from the displacement too
            x = kept
    q[i] = x
    dq[i] = v


# ---------------------------------------------------------------------------------------------------------------
# For a solver that takes self-contact inside its iterations (the implicit one): each vertex's pairs, and the
# bounds of a substep before it is solved.


@wp.struct
class VertexPairs:
    """Every listed pair seen from each of its members: ``pair[v, k]``, ``k < count[v]``, sorted, each an id
    (``pair_id``); members past ``pair.shape[1]`` pairs keep only the bound of the others."""

    pair: wp.array2d[int]
    count: wp.array[int]
    capacity: int
    """The detection lists' capacity (pairs per vertex and per edge): it decodes an id."""
    vt_slots: int
    """``particle_count * capacity``: ids below it are VT slots ``i * capacity + k``, the rest EE slots
    ``vt_slots + edge * capacity + k``."""
    plane: wp.array[wp.vec4]
    """Each listed pair's division plane this substep ``(n, n . p)``: through the midpoint of its closest points at
    detection, ``n`` towards its first primitive (a VT pair's vertex, an EE pair's first edge); zero for an EE pair
    touching there (``note_planes``)."""


@wp.func
def pair_slot(pairs: VertexPairs, pid: int):
    """``(row, k, is_vt)`` of pair ``pid``: slot ``k`` of a vertex's VT row or of an edge's EE row ``row``."""
    if pid < pairs.vt_slots:
        i = pid // pairs.capacity
        return i, pid - i * pairs.capacity, 1
    slot = pid - pairs.vt_slots
    ge = slot // pairs.capacity
    return ge, slot - ge * pairs.capacity, 0


@wp.func
def pair_listed(lists: ContactLists, pairs: VertexPairs, pid: int):
    """Whether slot ``pid`` holds a listed pair."""
    row, k, is_vt = pair_slot(pairs, pid)
    if is_vt != 0:
        return k < lists.vt.count[row]
    return k < lists.ee.count[row]


@wp.func
def pair_members(topo: Topology, lists: ContactLists, pairs: VertexPairs, pid: int):
    """``(members, is_vt)`` of pair ``pid``: a VT pair's vertex then its triangle's, an EE pair's two edges."""
    row, k, is_vt = pair_slot(pairs, pid)
    ppw = topo.particles_per_world
    if is_vt != 0:
        return vt_members(topo.tri, ppw, row, lists.vt.other[row, k]), 1
    return ee_members(topo.edge, topo.edges_per_world, ppw, row, lists.ee.other[row, k]), 0


@wp.func
def add_vertex_pair(pairs: VertexPairs, v: int, pid: int):
    k = wp.atomic_add(pairs.count, v, 1)
    if k < pairs.pair.shape[1]:
        pairs.pair[v, k] = pid
    return 0


@wp.kernel(grid_stride=False)
def list_vertex_pairs(topo: Topology, lists: ContactLists, particles: int, pairs: VertexPairs):
    """Thread ``tid``: VT slot ``tid`` (``< particles * capacity``), then EE slots: a listed pair is added to each of
    its members' lists (the order is fixed after, by ``sort_vertex_pairs``)."""
    tid = wp.tid()
    if pair_listed(lists, pairs, tid):
        idx, _is_vt = pair_members(topo, lists, pairs, tid)
        for m in range(4):
            add_vertex_pair(pairs, idx[m], tid)


@wp.kernel(grid_stride=False)
def sort_vertex_pairs(pairs: VertexPairs):
    """Each vertex's pairs in increasing id (insertion sort of at most ``pair.shape[1]``): the same lists whatever
    order the atomics filled them in."""
    v = wp.tid()
    n = wp.min(pairs.count[v], pairs.pair.shape[1])
    pairs.count[v] = n
    for a in range(1, n):
        key = pairs.pair[v, a]
        b = a - 1
        while b >= 0 and pairs.pair[v, b] > key:
            pairs.pair[v, b + 1] = pairs.pair[v, b]
            b -= 1
        pairs.pair[v, b + 1] = key


@wp.func
def pair_geometry_of(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, p3: wp.vec3, is_vt: int):
    """``(distance, normal, weights)`` of a pair with members at ``p0..p3``: the relative position ``sum_k w_k p_k``
    is the gap from the second primitive's closest point to the first's, ``distance`` its length and ``normal`` its
    direction (a VT pair touching: its triangle's normal on the vertex's side; an EE pair touching: zero)."""
    if is_vt != 0:
        bary, _feature = closest_on_triangle(p1, p2, p3, p0)
        gap = p0 - (p1 * bary[0] + p2 * bary[1] + p3 * bary[2])
        d = wp.length(gap)
        n = wp.vec3(0.0)
        if d > 1.0e-9:
            n = gap / d
        else:
            n = wp.normalize(wp.cross(p2 - p1, p3 - p1))
            if wp.dot(p0 - p1, n) < 0.0:
                n = -n
        return d, n, wp.vec4(1.0, -bary[0], -bary[1], -bary[2])
    st = wp.closest_point_edge_edge(p0, p1, p2, p3, 1.0e-12)
    s = st[0]
    t = st[1]
    gap = (p0 + (p1 - p0) * s) - (p2 + (p3 - p2) * t)
    d = wp.length(gap)
    n = wp.vec3(0.0)
    if d > 1.0e-9:
        n = gap / d
    return d, n, wp.vec4(1.0 - s, s, t - 1.0, -t)


@wp.func
def pair_geometry(topo: Topology, idx: wp.vec4i, is_vt: int, q: wp.array[wp.vec3]):
    """:func:`pair_geometry_of` at positions ``q``."""
    return pair_geometry_of(q[idx[0]], q[idx[1]], q[idx[2]], q[idx[3]], is_vt)


@wp.kernel(grid_stride=False)
def note_planes(topo: Topology, q_in: wp.array[wp.vec3], pairs: VertexPairs, contacts: ContactLists):
    """Every listed pair's division plane at the positions ``q_in`` of its detection (``VertexPairs.plane``): two
    convex primitives lie on either side of the plane normal to their shortest gap through its midpoint, each at
    least half the gap from it. Reads ``contacts``' lists and ``pairs``' layout; writes ``pairs.plane`` only."""
    tid = wp.tid()
    plane = wp.vec4(0.0)
    if pair_listed(contacts, pairs, tid):
        idx, is_vt = pair_members(topo, contacts, pairs, tid)
        d, n, w = pair_geometry(topo, idx, is_vt, q_in)
        # Touching at detection: a VT pair's plane is its triangle's, through the vertex (``pair_geometry``'s normal);
        # an EE pair's has no direction, and the VT pairs around it hold it (as the response's).
        if d > 1.0e-9 or (is_vt != 0 and wp.length_sq(n) > 0.0):
            # The first primitive's closest point (the positive weights), then the midpoint half the gap below it.
            first = wp.vec3(0.0)
            for m in range(4):
                if w[m] > 0.0:
                    first += q_in[idx[m]] * w[m]
            mid = first - n * (0.5 * d)
            plane = wp.vec4(n[0], n[1], n[2], wp.dot(n, mid))
    pairs.plane[tid] = plane


PLANE_FRACTION = wp.constant(0.8)
"""Fraction of its distance to a pair's division plane a member may cover in a substep."""


@wp.func
def planar_bounded(topo: Topology, contacts: ContactLists, pairs: VertexPairs, params: Params, gamma: float, i: int,
                   x: wp.vec3, ball: int = 1):  # fmt: skip
    """``x`` (vertex ``i``'s proposed position) scaled back towards where the last detection saw it, relative to its
    copy's common motion since, so that it covers at most ``PLANE_FRACTION`` of its distance to the division plane
    of each of its listed pairs (OGC's planar truncation, Chen et al. 2025: no member crosses, so no listed pair can;
    motion along the planes and away from them is free), and stays within ``gamma * far`` of it (the pairs it did not
    list: ``ball_bounded``; not with ``ball = 0``)."""
    world = i // params.particles_per_world
    m = contacts.ref[world] + contacts.ref_det[world]
    x0 = contacts.q_det[i]
    step = x - x0 - m
    t = wp.float32(1.0)
    for k in range(pairs.count[i]):
        pid = pairs.pair[i, k]
        plane = pairs.plane[pid]
        n = wp.vec3(plane[0], plane[1], plane[2])
        if wp.length_sq(n) > 0.0:
            idx, is_vt = pair_members(topo, contacts, pairs, pid)
            side = -1.0
            if idx[0] == i or (is_vt == 0 and idx[1] == i):
                side = 1.0
            dist = side * (wp.dot(n, x0) - plane[3])
            approach = -side * wp.dot(n, step)
            if approach > 0.0 and dist > 0.0:
                t = wp.min(t, PLANE_FRACTION * dist / approach)
    if ball == 0:
        return x0 + m + step * t
    return ball_bounded(contacts, params, gamma, i, x0 + m + step * t)


@wp.func
def ball_bounded(contacts: ContactLists, params: Params, gamma: float, i: int, x: wp.vec3):
    """``x`` (vertex ``i``'s proposed position) scaled back towards where the last detection saw it (moved with its
    copy's common motion since) into the ball of ``gamma * far`` around it: no pair detection did not list can come
    within reach (as ``finish_contacts``' clamp)."""
    world = i // params.particles_per_world
    centre = contacts.q_det[i] + contacts.ref[world] + contacts.ref_det[world]
    step = x - centre
    ball = gamma * contacts.far[i]
    length = wp.length(step)
    if length > ball:
        return centre + step * (ball / length)
    return x

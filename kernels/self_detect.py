"""Self-collision detection (``cloth_warp/contacts.py`` launches it): every few substeps each world's
vertex-triangle and edge-edge pairs closer than the detection range, found with one grouped ``wp.HashGrid`` over the
vertices (group = batch copy), each vertex keeping its nearest ``capacity`` VT pairs and each edge its nearest
``capacity`` EE pairs (ties broken by index, so the lists do not depend on query order). The pairs' structs, the
shared geometry and the bounds are :mod:`self_collide`'s.
"""

import warp as wp

from .params import Params
from .self_collide import (
    REST_EXCLUSION,
    ContactLists,
    Topology,
    ee_members,
    lower_bounds,
    max4,
    vt_distance,
    vt_members,
)

wp.set_module_options({"enable_backward": False})


@wp.struct
class Query:
    """What a detection's queries read besides the positions: the hash grids and how far each copy looks."""

    grid: wp.uint64
    """The vertices' hash grid (grouped by copy)."""
    edge_grid: wp.uint64
    """The edges' midpoints' hash grid (grouped by copy)."""
    rd: wp.array[float]
    """Detection range [m] of each copy, shape (world_count,) (``measure_range``)."""
    lmax: wp.array[float]
    """Longest edge at the detection [m], shape (1,) (``measure_edges``; all copies: it only widens queries)."""


@wp.func
def insert_pair(ids: wp.array2d[int], dists: wp.array2d[float], row: int, count: int, cand: int, dist: float):
    """Adds ``(dist, cand)`` to row ``row`` holding ``count`` entries, keeping the row's capacity least by (distance,
    index). Returns the new count and the pair left out (-1 when none) with its distance."""
    capacity = ids.shape[1]
    if count < capacity:
        ids[row, count] = cand
        dists[row, count] = dist
        return count + 1, -1, 0.0
    worst = wp.int32(0)
    for k in range(1, capacity):
        if dists[row, k] > dists[row, worst] or (dists[row, k] == dists[row, worst] and ids[row, k] > ids[row, worst]):
            worst = k
    wd = dists[row, worst]
    wi = ids[row, worst]
    if dist < wd or (dist == wd and cand < wi):
        ids[row, worst] = cand
        dists[row, worst] = dist
        return count, wi, wd
    return count, cand, dist


@wp.kernel(grid_stride=False)
def measure_edges(
    # Model:
    topo: Topology,
    # State in:
    q: wp.array[wp.vec3],
    # Out:
    lmax: wp.array[float],
    mid: wp.array[wp.vec3],
):
    """The longest edge (into ``lmax[0]``) and every edge's midpoint (the points of the edges' hash grid)."""
    tid = wp.tid()
    w = tid // topo.edges_per_world
    e = topo.edge[tid - w * topo.edges_per_world]
    base = w * topo.particles_per_world
    a = q[base + e[0]]
    b = q[base + e[1]]
    wp.atomic_max(lmax, 0, wp.length(b - a))
    mid[tid] = (a + b) * 0.5


@wp.kernel(grid_stride=False)
def measure_range(
    # Control:
    params: Params,
    # State in:
    dq: wp.array[wp.vec3],
    # Scalars:
    range_factor: float,
    motion_factor: float,
    motion_cap: float,
    # Raised (holding the least range before):
    rd: wp.array[float],
):
    """Each copy's range: ``range_factor`` times its thickest particle's thickness, widened to ``motion_factor``
    times its fastest particle's last displacement (the substeps to the next detection, over the bound's
    ``gamma``, with a margin), so that the bound since detection never holds back a particle moving as fast as it
    moves now, the widening at most ``motion_cap`` thicknesses; at least what ``rd`` held. Float ``atomic_max``:
    order independent."""
    tid = wp.tid()
    r = params.radius[tid]
    reach = wp.max(range_factor * r, wp.min(motion_factor * wp.length(dq[tid]), motion_cap * r))
    wp.atomic_max(rd, tid // params.particles_per_world, reach)


@wp.func
def pair_distance(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, p3: wp.vec3, is_vt: int):
    """The distance of a VT pair (``is_vt``: vertex ``p0``, triangle ``p1 p2 p3``) or an EE pair (edges ``p0 p1``,
    ``p2 p3``)."""
    if is_vt != 0:
        return vt_distance(p0, p1, p2, p3)
    return wp.closest_point_edge_edge(p0, p1, p2, p3, 1.0e-12)[2]


@wp.func
def near_at_rest(
    cloth: wp.array[int], rest: wp.array[wp.vec3], radius: wp.array[float], idx: wp.vec4i, base: int, is_vt: int
):
    """Whether pair ``idx`` (members of the copy at ``base``) is one cloth's and closer than ``REST_EXCLUSION`` times
    its thickness in the rest shape: only a fold tighter than the thickness brings it within reach."""
    local = idx - wp.vec4i(base)
    if cloth[local[0]] != cloth[local[2 - is_vt]]:  # each primitive's first vertex: one cloth's?
        return False
    h = max4(radius[idx[0]], radius[idx[1]], radius[idx[2]], radius[idx[3]])
    return pair_distance(rest[local[0]], rest[local[1]], rest[local[2]], rest[local[3]], is_vt) < REST_EXCLUSION * h


@wp.kernel(grid_stride=False)
def begin_detection(params: Params, q: wp.array[wp.vec3], query: Query, lists: ContactLists):
    """Reads ``q`` and ``query.rd``; writes ``lists.far`` (each vertex's range, lowered by the pairs left out next)
    and ``lists.q_det``."""
    tid = wp.tid()
    lists.far[tid] = query.rd[tid // params.particles_per_world]
    lists.q_det[tid] = q[tid]


@wp.kernel(grid_stride=False)
def detect_vertex_triangle(topo: Topology, params: Params, q: wp.array[wp.vec3], query: Query, lists: ContactLists):
    """A vertex's VT pairs (``query.grid`` holds the vertices): reads ``q`` and ``query``; writes ``lists.vt`` and
    lowers ``lists.far`` by the pairs left out."""
    i = wp.tid()
    ppw = topo.particles_per_world
    w = i // ppw
    rd = query.rd[w]
    base = w * ppw
    l = i - base
    p = q[i]
    count = wp.int32(0)
    hits = wp.hash_grid_query(query.grid, p, rd + query.lmax[0], w)
    o = wp.int32(0)
    while wp.hash_grid_query_next(hits, o):
        lo = o - base
        for k in range(topo.tri_offsets[lo], topo.tri_offsets[lo + 1]):
            t = topo.tri_owned[k]
            tv = topo.tri[t]
            if tv[0] == l or tv[1] == l or tv[2] == l:
                continue
            idx = wp.vec4i(i, base + tv[0], base + tv[1], base + tv[2])
            xa = q[idx[1]]
            xb = q[idx[2]]
            xc = q[idx[3]]
            centre = (xa + xb + xc) * (1.0 / 3.0)
            reach = rd + wp.sqrt(
                wp.max(wp.length_sq(xa - centre), wp.max(wp.length_sq(xb - centre), wp.length_sq(xc - centre)))
            )
            if wp.length_sq(p - centre) > reach * reach:
                continue
            d = pair_distance(p, xa, xb, xc, 1)
            # Listed unless out of range or near at rest (nearest first: one may leave another out).
            if not (d >= rd or near_at_rest(topo.cloth, topo.rest, params.radius, idx, base, 1)):
                count, out, out_d = insert_pair(lists.vt.other, lists.vt.dist, i, count, t, d)
                if out >= 0:
                    lower_bounds(lists.far, vt_members(topo.tri, ppw, i, out), out_d)
    lists.vt.count[i] = count


@wp.func
def edges_share_vertex(e: wp.vec2i, f: wp.vec2i):
    return e[0] == f[0] or e[0] == f[1] or e[1] == f[0] or e[1] == f[1]


@wp.kernel(grid_stride=False)
def detect_edge_edge(topo: Topology, params: Params, q: wp.array[wp.vec3], query: Query, lists: ContactLists):
    """An edge's EE pairs with larger edges (``query.edge_grid`` holds the edges' midpoints: two edges within ``rd``
    have midpoints within ``rd`` plus the longest edge): reads ``q`` and ``query``; writes ``lists.ee`` and lowers
    ``lists.far`` by the pairs left out."""
    ge = wp.tid()
    epw = topo.edges_per_world
    ppw = topo.particles_per_world
    w = ge // epw
    e = ge - w * epw
    rd = query.rd[w]
    base = w * ppw
    ev = topo.edge[e]
    a = q[base + ev[0]]
    b = q[base + ev[1]]
    half = 0.5 * wp.length(b - a)
    count = wp.int32(0)
    m = (a + b) * 0.5
    hits = wp.hash_grid_query(query.edge_grid, m, rd + query.lmax[0], w)
    gf = wp.int32(0)
    while wp.hash_grid_query_next(hits, gf):
        f = gf - w * epw
        fv = topo.edge[f]
        if f <= e or edges_share_vertex(ev, fv):
            continue
        idx = wp.vec4i(base + ev[0], base + ev[1], base + fv[0], base + fv[1])
        c = q[idx[2]]
        dd = q[idx[3]]
        # Bounding spheres first: the exact distance costs more than the query.
        reach = rd + half + 0.5 * wp.length(dd - c)
        if wp.length_sq(m - (c + dd) * 0.5) > reach * reach:
            continue
        d = pair_distance(a, b, c, dd, 0)
        # Listed unless out of range or near at rest (as a vertex's VT pairs).
        if not (d >= rd or near_at_rest(topo.cloth, topo.rest, params.radius, idx, base, 0)):
            count, out, out_d = insert_pair(lists.ee.other, lists.ee.dist, ge, count, f, d)
            if out >= 0:
                lower_bounds(lists.far, ee_members(topo.edge, epw, ppw, ge, out), out_d)
    lists.ee.count[ge] = count

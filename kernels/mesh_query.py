"""Mesh colliders: the queries of a point and the work between frames and substeps.

**Meshes.** A mesh collider is a ``wp.Mesh`` in its own frame, shared by every batch copy, each copy placing it
with its own pose (translation and rotation at the frame's start and end, interpolated within the frame: a rigid
motion and the per-copy ``translate``); a mesh with animated points has them interpolated within the frame into
the mesh and refitted before each substep (:func:`interpolate_mesh_points`, ``mesh.refit()``, inside the frame's
launches, so capturable). A BVH query costs about a microsecond on the CPU device, several times a particle's
whole substep, so a particle does not query the BVH every substep: :func:`detect_mesh_faces`, once a frame, finds
each particle's nearest face within the reach of the frame's motion (its own and the mesh's), and each query then
walks from that face across edges to the closest one (:func:`walk_to_closest`), a few triangle tests, and keeps
it (so within a frame it follows the part of the surface it was nearest at the frame's start; a particle out of
reach keeps a clearance instead, and queries the BVH only once it goes further). The inside/outside sign is the
angle-weighted pseudo-normal test of the closest feature (Baerentzen & Aanaes 2005: exact for the closest point
of a closed, consistently wound mesh); an open mesh is two-sided, with the thickness on both sides (an unsigned
distance).
"""

import warp as wp

from .collider_types import (
    DETECT_MARGIN,
    FAR,
    MESH_QUERY_MARGIN,
    WALK_STEPS,
    Colliders,
    MeshInfo,
    MeshPose,
)
from .params import Params
from .triangle import FEATURE_EDGE, FEATURE_FACE, FEATURE_VERTEX, closest_on_triangle

wp.set_module_options({"enable_backward": False})


# ----------------------------------------------------------------------------------------------------
# Meshes.


@wp.func
def face_closest(mesh: wp.uint64, f: int, x: wp.vec3):
    """The closest point of face ``f`` to ``x``: (point, barycentric weights, feature, squared distance)."""
    a = wp.mesh_get_point(mesh, f * 3)
    b = wp.mesh_get_point(mesh, f * 3 + 1)
    c = wp.mesh_get_point(mesh, f * 3 + 2)
    bary, feature = closest_on_triangle(a, b, c, x)
    p = a * bary[0] + b * bary[1] + c * bary[2]
    return p, bary, feature, wp.length_sq(x - p)


@wp.func
def walk_to_closest(colliders: Colliders, info: MeshInfo, f: int, x: wp.vec3):
    """From face ``f``, steps across the edges of the closest feature to a neighbouring face that is closer, until
    none is (a local minimum of the distance over the surface, the global one where the walk starts near it)."""
    p, bary, feature, d2 = face_closest(info.id, f, x)
    for _step in range(WALK_STEPS):
        if feature == FEATURE_FACE:
            break
        adj = colliders.mesh_adjacency[info.face_start + f]
        # The edges at the feature: an edge itself, or a vertex's two (edge k leaves vertex k, edge k + 2 enters it).
        e0 = feature - FEATURE_EDGE
        e1 = -1
        if feature < FEATURE_EDGE:
            e0 = feature - FEATURE_VERTEX
            e1 = (e0 + 2) % 3
        best = int(-1)  # noqa: UP018 - a Warp variable the loop changes, not a constant
        best_p = p
        best_bary = bary
        best_feature = feature
        best_d2 = d2
        for side in range(2):
            e = e0
            if side == 1:
                e = e1
            if e >= 0:
                g = adj[e]
                if g >= 0:
                    pg, bg, fg, dg = face_closest(info.id, g, x)
                    if dg < best_d2:
                        best = g
                        best_p = pg
                        best_bary = bg
                        best_feature = fg
                        best_d2 = dg
        if best < 0:
            break
        f = best
        p = best_p
        bary = best_bary
        feature = best_feature
        d2 = best_d2
    return f, p, bary, feature, d2


@wp.func
def face_normal(mesh: wp.uint64, f: int):
    a = wp.mesh_get_point(mesh, f * 3)
    n = wp.cross(wp.mesh_get_point(mesh, f * 3 + 1) - a, wp.mesh_get_point(mesh, f * 3 + 2) - a)
    return wp.normalize(n)


@wp.func
def pseudo_normal(colliders: Colliders, info: MeshInfo, f: int, feature: int):
    """The angle-weighted pseudo-normal of face ``f``'s ``feature``: the face's normal, an edge's (the sum of its two
    faces'), or a vertex's (``mesh_vertex_normal``)."""
    n = face_normal(info.id, f)
    if feature >= FEATURE_EDGE:
        g = colliders.mesh_adjacency[info.face_start + f][feature - FEATURE_EDGE]
        if g >= 0:
            n = wp.normalize(n + face_normal(info.id, g))
    elif feature >= FEATURE_VERTEX:
        v = wp.mesh_get_index(info.id, f * 3 + feature - FEATURE_VERTEX)
        n = colliders.mesh_vertex_normal[info.vertex_start + v]
    return n


@wp.func
def mesh_rotation(pose: MeshPose, alpha: float):
    """The mesh frame's rotation at fraction ``alpha`` of the frame."""
    if pose.angle == 0.0:
        return pose.q0
    return pose.q0 * wp.quat_from_axis_angle(pose.axis, pose.angle * alpha)


@wp.func
def query_mesh(
    colliders: Colliders, m: int, world: int, i: int, x: wp.vec3, offset: float, alpha: float, frame_dt: float
):
    """Mesh collider ``m`` of ``world`` seen from ``x``: from particle ``i``'s tracked face (updated), or where it has
    none (or ``i < 0``) from a BVH query (within ``MESH_QUERY_MARGIN`` of the grown surface; the face found is tracked
    from then on)."""
    info = colliders.mesh[m]
    slot = world * colliders.meshes_per_world + m
    pose = colliders.mesh_pose[slot]
    rot = mesh_rotation(pose, alpha)
    origin = pose.p0 + pose.dp * alpha
    xl = x - origin
    if pose.rotated != 0:
        xl = wp.quat_rotate_inv(rot, xl)
    grown = pose.thickness + offset
    f = int(-1)  # noqa: UP018 - a Warp variable the branches change, not a constant
    cell = i * colliders.meshes_per_world + m
    far = int(0)  # noqa: UP018 - a Warp variable the branches change, not a constant
    if i >= 0:
        f = colliders.mesh_face[cell]
        if f < 0:
            clear = colliders.mesh_clear[cell]
            if wp.length(x - wp.vec3(clear[0], clear[1], clear[2])) < clear[3]:
                far = 1
    if f < 0 and far == 0:
        # No face tracked and no clearance left (or no particle): the BVH, within a margin of the grown surface and
        # the mesh's motion over the frame; what it finds is tracked from now on, and finding nothing is a clearance.
        hit = wp.mesh_query_point_no_sign(info.id, xl, grown + MESH_QUERY_MARGIN + pose.motion)
        if hit.result:
            f = hit.face
            if i >= 0:
                colliders.mesh_face[cell] = f
        elif i >= 0:
            colliders.mesh_clear[cell] = wp.vec4(x[0], x[1], x[2], MESH_QUERY_MARGIN)
    if f < 0:
        return FAR, wp.vec3(0.0, 1.0, 0.0), wp.vec3(0.0), pose.friction, pose.restitution
    f, p, bary, feature, d2 = walk_to_closest(colliders, info, f, xl)
    if i >= 0:
        colliders.mesh_face[cell] = f
    d = xl - p
    dist = wp.sqrt(d2)
    pn = pseudo_normal(colliders, info, f, feature)
    normal = pn
    signed = dist
    if info.two_sided != 0:
        if dist > 0.0:
            normal = d / dist
    else:
        side = float(1.0)  # noqa: UP018 - a Warp variable the branch changes, not a constant
        if wp.dot(d, pn) < 0.0:
            side = -1.0
        signed = side * dist
        if dist > 0.0:
            normal = d * (side / dist)
    surface = wp.vec3(0.0)
    if info.animated != 0:
        surface = wp.mesh_eval_velocity(info.id, f, bary[0], bary[1])
    velocity = pose.velocity + surface
    if pose.rotated != 0:
        velocity = pose.velocity + wp.quat_rotate(rot, surface) + wp.cross(pose.omega, wp.quat_rotate(rot, p))
        normal = wp.quat_rotate(rot, normal)
    return signed - grown, normal, velocity, pose.friction, pose.restitution


# ----------------------------------------------------------------------------------------------------
# Mesh colliders between frames and substeps.


@wp.kernel(grid_stride=False)
def detect_mesh_faces(
    # Control:
    params: Params,
    colliders: Colliders,
    # State in:
    particle_q: wp.array[wp.vec3],
    particle_dq: wp.array[wp.vec3],
    substeps: int,
):
    """Each free particle's nearest face of each mesh collider at the frame's start, within reach of what the frame
    can bring to it: its grown surface, the particle's motion (twice its last substep's, ``substeps`` times) and the
    mesh's; -1 beyond, with the clearance that leaves (its queries report it far until it moves further than that
    from here). Writes ``colliders.mesh_face`` and ``colliders.mesh_clear``."""
    i = wp.tid()
    nm = colliders.meshes_per_world
    world = i // params.particles_per_world
    free = params.inv_mass[i] != 0.0
    x = particle_q[i]
    travel = 2.0 * wp.length(particle_dq[i]) * float(substeps)
    for m in range(nm):
        f = int(-1)  # noqa: UP018 - a Warp variable the branch changes, not a constant
        if free:
            info = colliders.mesh[m]
            pose = colliders.mesh_pose[world * nm + m]
            xl = wp.quat_rotate_inv(pose.q0, x - pose.p0)
            reach = DETECT_MARGIN + travel + pose.motion
            hit = wp.mesh_query_point_no_sign(info.id, xl, pose.thickness + params.radius[i] + reach)
            if hit.result:
                f = hit.face
            else:
                colliders.mesh_clear[i * nm + m] = wp.vec4(x[0], x[1], x[2], DETECT_MARGIN + travel)
        colliders.mesh_face[i * nm + m] = f


@wp.kernel(grid_stride=False)
def interpolate_mesh_points(
    # Model: the points at the frame's start and end [m].
    start: wp.array[wp.vec3],
    end: wp.array[wp.vec3],
    # Scalars:
    alpha: float,
    frame_dt: float,
    # Out: the mesh's points and velocities [m/s].
    points: wp.array[wp.vec3],
    velocities: wp.array[wp.vec3],
):
    v = wp.tid()
    a = start[v]
    b = end[v]
    points[v] = a + (b - a) * alpha
    velocities[v] = (b - a) / frame_dt


@wp.kernel(grid_stride=False)
def update_vertex_normals(
    # Model: the vertex's faces (compressed rows over the mesh's vertices) and which corner of each it is.
    mesh: wp.uint64,
    offsets: wp.array[int],
    corner: wp.array[int],
    vertex_start: int,
    # Out:
    normal: wp.array[wp.vec3],
):
    """Angle-weighted vertex normals of a mesh whose points moved, gathered in a fixed order (deterministic)."""
    v = wp.tid()
    n = wp.vec3(0.0)
    for k in range(offsets[v], offsets[v + 1]):
        c = corner[k]
        f = c // 3
        j = c - f * 3
        a = wp.mesh_get_point(wp.uint64(mesh), c)
        b = wp.mesh_get_point(wp.uint64(mesh), f * 3 + (j + 1) % 3)
        d = wp.mesh_get_point(wp.uint64(mesh), f * 3 + (j + 2) % 3)
        e0 = b - a
        e1 = d - a
        cr = wp.cross(e0, e1)
        length = wp.length(cr)
        if length > 0.0:
            angle = wp.atan2(length, wp.dot(e0, e1))
            n += cr * (angle / length)
    length = wp.length(n)
    if length > 0.0:
        n = n / length
    normal[vertex_start + v] = n

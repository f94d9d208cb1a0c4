"""Colliders: one query a collider type, one contact response for all of them, resolved on every substep after
integration.

**The interface.** Every collider of a world is visited by one loop, ``for k in range(collider_count(colliders,
world))``, and seen only through :func:`query_collider`: at a point ``x`` (particle ``i``), the signed distance from
the collider's surface grown by ``offset`` (the caller's thickness; ``offset = 0`` gives the plain signed distance,
negative inside), the outward unit normal there, the velocity of the collider's surface at the closest point,
and its friction and restitution. :func:`project_collider` moves a point out to that grown surface. A collider
type is a pair of such functions here, its arrays in :class:`Colliders`, and one branch in each of the two
dispatchers; spheres (fixed or keyframed), planes (the box is six) and triangle meshes (``wp.Mesh``: static,
keyframed rigid, or with animated points) are the three today. The thickness goes into the query rather than
being subtracted after it: a sphere's contact is ``dist - (radius + r)``, which float arithmetic does not give as
``(dist - radius) - r``, and the explicit solvers keep their bits.

**The response** (:func:`contact_response`). A particle closer to a collider than its thickness is pushed out to
the surface plus the thickness. The push moves the position only, so penetration never turns into bounce energy;
the velocity ``v = dq/dt`` (relative to the collider's own velocity) then loses its inward normal part, which
comes back scaled by ``restitution``, and its tangential part is cut by Coulomb friction: at most ``friction``
times the normal velocity change. Friction also acts on the position: the tangential slip of the substep is undone
up to ``friction`` times the push, which is what lets cloth rest on a slope or a sphere without creeping. A few
passes of response, and a last one of pure projection, let a particle caught between two colliders (a corner of
the box) end the substep outside both.

Mesh colliders: ``kernels/mesh_query.py``; the structs every collider type shares: ``kernels/collider_types.py``.
"""

import warp as wp

from .collider_types import FAR, Colliders, MeshInfo, MeshPose, collider_count
from .mesh_query import query_mesh
from .params import Params

wp.set_module_options({"enable_backward": False})

# Passes of contact response over all colliders per substep. One suffices for a single collider; corners
# of the box and a sphere touching a plane need a second. A final pass only projects.
COLLISION_PASSES = 2

__all__ = ["FAR", "Colliders", "MeshInfo", "MeshPose", "collider_count"]


# ----------------------------------------------------------------------------------------------------
# Spheres and planes.


@wp.func
def query_sphere(colliders: Colliders, s: int, x: wp.vec3, offset: float, alpha: float, frame_dt: float):
    c0 = colliders.sphere_center_start[s]
    c1 = colliders.sphere_center_end[s]
    offs = x - (c0 + (c1 - c0) * alpha)
    dist = wp.length(offs)
    n = wp.vec3(0.0, 1.0, 0.0)
    if dist > 0.0:
        n = offs / dist
    gap = dist - (colliders.sphere_radius[s] + offset)
    return gap, n, (c1 - c0) / frame_dt, colliders.sphere_friction[s], colliders.sphere_restitution[s]


@wp.func
def project_sphere(colliders: Colliders, s: int, x: wp.vec3, offset: float, alpha: float):
    c0 = colliders.sphere_center_start[s]
    c = c0 + (colliders.sphere_center_end[s] - c0) * alpha
    offs = x - c
    dist = wp.length(offs)
    reach = colliders.sphere_radius[s] + offset
    if dist < reach and dist > 0.0:
        return c + offs * (reach / dist)
    return x


@wp.func
def query_plane(colliders: Colliders, p: int, x: wp.vec3, offset: float):
    pl = colliders.plane[p]
    n = wp.vec3(pl[0], pl[1], pl[2])
    height = wp.dot(x, n) - pl[3]
    return height - offset, n, wp.vec3(0.0), colliders.plane_friction[p], colliders.plane_restitution[p]


@wp.func
def project_plane(colliders: Colliders, p: int, x: wp.vec3, offset: float):
    pl = colliders.plane[p]
    n = wp.vec3(pl[0], pl[1], pl[2])
    height = wp.dot(x, n) - pl[3]
    if height < offset:
        return x + n * (offset - height)
    return x


# ----------------------------------------------------------------------------------------------------
# The interface.


@wp.func
def query_collider(
    colliders: Colliders, world: int, k: int, i: int, x: wp.vec3, offset: float, alpha: float, frame_dt: float
):
    """Collider ``k`` of ``world`` (``k < collider_count``: spheres, then planes, then meshes) seen from particle
    ``i`` at ``x`` at fraction ``alpha`` of the frame (of length ``frame_dt`` [s]): ``(distance, normal, velocity,
    friction, restitution)``, the signed distance [m] from its surface grown by ``offset`` (negative: inside), the
    outward unit normal, the velocity [m/s] of its surface at the closest point. ``i < 0``: a point that is no
    particle (a mesh then queries its BVH instead of walking from the particle's tracked face)."""
    ns = colliders.spheres_per_world
    npl = colliders.planes_per_world
    if k < ns:
        return query_sphere(colliders, world * ns + k, x, offset, alpha, frame_dt)
    if k < ns + npl:
        return query_plane(colliders, world * npl + k - ns, x, offset)
    return query_mesh(colliders, k - ns - npl, world, i, x, offset, alpha, frame_dt)


@wp.func
def project_collider(colliders: Colliders, world: int, k: int, i: int, x: wp.vec3, offset: float, alpha: float):
    """``x`` moved out of collider ``k`` of ``world`` to its surface grown by ``offset`` (unchanged if outside):
    a pure projection."""
    ns = colliders.spheres_per_world
    npl = colliders.planes_per_world
    if k < ns:
        return project_sphere(colliders, world * ns + k, x, offset, alpha)
    if k < ns + npl:
        return project_plane(colliders, world * npl + k - ns, x, offset)
    gap, n, _v, _mu, _e = query_mesh(colliders, k - ns - npl, world, i, x, offset, alpha, 1.0)
    if gap < 0.0:
        return x - n * gap
    return x


@wp.func
def contact_response(
    q: wp.vec3,
    dq: wp.vec3,
    normal: wp.vec3,
    depth: float,
    collider_velocity: wp.vec3,
    friction: float,
    restitution: float,
    dt: float,
):
    v = dq / dt - collider_velocity
    vn = wp.dot(v, normal)
    vt = v - normal * vn
    vt_len = wp.length(vt)
    # Static friction at the position level: the tangential slip of this substep is undone up to
    # friction times the normal push, or a resting particle would creep by a_t dt^2 every substep.
    slip = vt_len * dt
    q_new = q + normal * depth
    if slip > 0.0:
        q_new = q_new - vt * (dt * wp.min(1.0, friction * depth / slip))
    if vn < 0.0:
        # Kinetic friction at the velocity level: at most friction times the normal velocity change.
        dvn = -(1.0 + restitution) * vn
        if vt_len > 0.0:
            vt = vt * wp.max(0.0, 1.0 - friction * dvn / vt_len)
        v = vt - normal * (restitution * vn)
    return q_new, (v + collider_velocity) * dt


@wp.func
def project_out_particle(colliders: Colliders, i: int, q: wp.vec3, r: float, world: int, alpha: float):
    """Particle ``i`` at ``q`` moved out of every collider of ``world`` (at fraction ``alpha`` of the frame) to the
    distance ``r``: a pure projection, no velocity change."""
    for k in range(collider_count(colliders, world)):
        q = project_collider(colliders, world, k, i, q, r, alpha)
    return q


@wp.func
def resolve_collisions(
    colliders: Colliders,
    i: int,
    q: wp.vec3,
    dq: wp.vec3,
    r: float,
    world: int,
    alpha: float,
    frame_dt: float,
    dt: float,
):
    """Contact response of particle ``i`` against all colliders of ``world``; ``alpha`` is the end of the substep as
    a fraction of the frame, over which the colliders move."""
    count = collider_count(colliders, world)
    touched = int(1)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for _p in range(COLLISION_PASSES):
        # A pass that moved nothing left the particle outside every collider: the next would find the same and
        # the projection would not move it either, so both are skipped (the same result, without the queries).
        if touched != 0:
            touched = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
            for k in range(count):
                gap, n, v, mu, e = query_collider(colliders, world, k, i, q, r, alpha, frame_dt)
                if gap < 0.0:
                    q, dq = contact_response(q, dq, n, -gap, v, mu, e, dt)
                    touched = 1

    # Friction against one wall moves a particle along it, possibly into a neighbouring wall: a last pass
    # of pure projection guarantees that the substep ends outside every collider.
    if touched != 0:
        q = project_out_particle(colliders, i, q, r, world, alpha)
    return q, dq


@wp.kernel(grid_stride=False)
def collide_particles(
    # Control:
    params: Params,
    colliders: Colliders,
    # Scalars:
    alpha: float,
    frame_dt: float,
    dt: float,
    # State in/out:
    particle_q: wp.array[wp.vec3],
    particle_dq: wp.array[wp.vec3],
):
    tid = wp.tid()
    if params.inv_mass[tid] == 0.0:
        return
    world = tid // params.particles_per_world
    q, dq = resolve_collisions(
        colliders, tid, particle_q[tid], particle_dq[tid], params.radius[tid], world, alpha, frame_dt, dt
    )
    particle_q[tid] = q
    particle_dq[tid] = dq


def launch_collide(control, state, alpha: float, frame_dt: float, dt: float):
    """Resolves collisions of ``state`` in place at fraction ``alpha`` of the frame."""
    count = state.particle_q.shape[0]
    c = control.colliders
    if count == 0 or c.spheres_per_world + c.planes_per_world + c.meshes_per_world == 0:
        return
    wp.launch(
        collide_particles,
        dim=count,
        inputs=[control.params, control.colliders, alpha, frame_dt, dt],
        outputs=[state.particle_q, state.particle_dq],
        device=state.particle_q.device,
    )

"""The colliders as the kernels see them: every collider of every world in one struct (:class:`Colliders`), a mesh
collider's shared part (:class:`MeshInfo`) and each copy's pose of it (:class:`MeshPose`); the queries are in
``kernels/collide.py`` (spheres, planes, the dispatch) and ``kernels/mesh_query.py`` (meshes)."""

import warp as wp

wp.set_module_options({"enable_backward": False})

FAR = wp.constant(1.0e30)
"""The distance a query reports where a collider is out of reach."""
MESH_QUERY_MARGIN = wp.constant(0.01)
"""Reach [m] beyond the grown surface of a mesh query without a tracked face (no particle, or one that was out of reach
at the frame's start: the BVH then): a point deeper inside a closed mesh than this is not found."""
DETECT_MARGIN = wp.constant(0.01)
"""Reach [m] of the once-a-frame face detection beyond the grown surface, the particle's motion over the frame
(twice its last substep's, times the substeps) and the mesh's (``MeshPose.motion``)."""
WALK_STEPS = 8
"""Most steps across an edge a query walks from its tracked face (a particle moves far less than a face a substep)."""


@wp.struct
class ContactClock:
    """When a substep's contact terms are evaluated, as the colliders need it: the substep's end ``alpha`` as a fraction
    of the frame (moving colliders are interpolated to it), the frame's length ``frame_dt`` [s] and the substep's
    ``dt`` [s] (the slip over the substep, the barrier's scales)."""

    alpha: float
    frame_dt: float
    dt: float


@wp.struct
class MeshInfo:
    """One mesh collider as every batch copy shares it."""

    id: wp.uint64
    """The ``wp.Mesh`` (in the collider's own frame)."""
    face_start: int
    """Its first face in ``Colliders.mesh_adjacency``."""
    vertex_start: int
    """Its first vertex in ``Colliders.mesh_vertex_normal``."""
    two_sided: int
    """1: an open mesh, its thickness on both sides (unsigned distance); 0: closed, inside negative."""
    animated: int
    """1: its points move (``wp.Mesh.velocities`` hold their velocity [m/s]); 0: rigid."""


@wp.struct
class MeshPose:
    """Where one batch copy has one mesh collider over the current frame, and its contact parameters."""

    p0: wp.vec3
    """Translation [m] at the frame's start (the mesh frame's origin in the world)."""
    q0: wp.quat
    """Rotation at the frame's start."""
    dp: wp.vec3
    """Translation over the frame [m] (linear within it)."""
    axis: wp.vec3
    """Axis of the rotation over the frame, in the mesh's frame at its start (unit; any where ``angle = 0``)."""
    angle: float
    """Angle of the rotation over the frame [rad] (uniform within it)."""
    velocity: wp.vec3
    """Linear velocity [m/s] of the frame's origin over the frame."""
    omega: wp.vec3
    """Angular velocity [rad/s] in world axes over the frame."""
    thickness: float
    """The collider's own thickness [m]: its surface is grown by it (both sides of an open mesh)."""
    friction: float
    restitution: float
    motion: float
    """Largest distance [m] any point of the mesh moves over the frame (the detection's reach includes it)."""
    rotated: int
    """0 where ``q0`` is the identity and ``angle`` 0 (the queries then skip the rotations)."""


@wp.struct
class Colliders:
    """Every collider of every world, as one kernel argument (see :class:`cloth_warp.model.Control`)."""

    spheres_per_world: int
    planes_per_world: int
    meshes_per_world: int
    sphere_center_start: wp.array[wp.vec3]
    sphere_center_end: wp.array[wp.vec3]
    sphere_radius: wp.array[float]
    sphere_friction: wp.array[float]
    sphere_restitution: wp.array[float]
    plane: wp.array[wp.vec4]
    plane_friction: wp.array[float]
    plane_restitution: wp.array[float]
    mesh: wp.array[MeshInfo]
    """Per mesh collider, shape (meshes_per_world,)."""
    mesh_pose: wp.array[MeshPose]
    """Per (world, mesh collider), shape (world_count * meshes_per_world,)."""
    mesh_adjacency: wp.array[wp.vec3i]
    """Per face of every mesh collider: the face across each of its edges (local to its mesh), -1 at a boundary."""
    mesh_vertex_normal: wp.array[wp.vec3]
    """Per vertex of every mesh collider: its angle-weighted normal (unit, in the mesh's frame)."""
    mesh_face: wp.array[int]
    """Per (particle, mesh collider): the face the particle's queries walk from (local), -1 out of reach; shape
    (particle_count * meshes_per_world,). Found by :func:`detect_mesh_faces` at each frame's start."""
    mesh_clear: wp.array[wp.vec4]
    """Per (particle, mesh collider) without a tracked face: a point [m] (xyz) and how far [m] (w) the particle may be
    from it with nothing of the mesh within reach this frame (its queries need no BVH until it goes further)."""


@wp.func
def collider_count(colliders: Colliders, world: int):
    """How many colliders each world has (every world has the same)."""
    return colliders.spheres_per_world + colliders.planes_per_world + colliders.meshes_per_world

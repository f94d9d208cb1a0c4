"""Triangle-mesh colliders on the device: one ``wp.Mesh`` each, shared by every batch copy, and each copy's pose and
contact parameters (the kernels are ``kernels/mesh_query.py``'s ``query_mesh`` and its companions).

Per frame (:meth:`MeshColliders.begin_frame`, on the host) each copy's pose at the frame's start and end comes from
its keyframes and ``translate``, and a mesh with animated points gets its points at both ends (its samples
interpolated at the frame's times). Inside the frame (:meth:`MeshColliders.prepare`, device launches only, so a
captured frame replays them): at the first substep each particle's nearest face within reach of the frame's motion
is found (``detect_mesh_faces``: the queries walk from it), and before every substep an animated mesh takes its
points at the substep's end, is refitted and has its vertex normals recomputed.
"""

from __future__ import annotations

import copy

import numpy as np
import warp as wp

from cloth_warp.errors import SceneError
from cloth_warp.kernels import mesh_query
from cloth_warp.kernels.collider_types import MeshInfo, MeshPose
from cloth_warp.motion import axis_angle, quat_conj, quat_mul, quat_rotate

FIELDS = ("translate", "friction", "restitution", "thickness")
"""What a batch copy may have of its own (``mesh_collider.K.FIELD``) and ``Simulator.set`` changes live."""


def face_adjacency(faces: np.ndarray) -> np.ndarray:
    """Per face, the face across each of its edges (edge e joins corners e and e + 1), -1 at a boundary or where
    more than two faces share the edge; shape (m, 3), int32."""
    m = len(faces)
    edges = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1).reshape(-1, 2)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    sorted_key = key[order]
    same_next = np.all(sorted_key[1:] == sorted_key[:-1], axis=1)
    adjacency = np.full(3 * m, -1, np.int64)
    # An edge of exactly two faces appears twice in a row, with different neighbours before and after.
    pair = same_next.copy()
    pair[1:] &= ~same_next[:-1]
    pair[:-1] &= ~same_next[1:]
    first = order[:-1][pair]
    second = order[1:][pair]
    adjacency[first] = second // 3
    adjacency[second] = first // 3
    return adjacency.reshape(m, 3).astype(np.int32)


def vertex_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Angle-weighted vertex normals (unit; Baerentzen & Aanaes' pseudo-normal), shape (n, 3), float64."""
    normals = np.zeros((len(points), 3))
    p = np.asarray(points, np.float64)
    for j in range(3):
        a = p[faces[:, j]]
        e0 = p[faces[:, (j + 1) % 3]] - a
        e1 = p[faces[:, (j + 2) % 3]] - a
        cross = np.cross(e0, e1)
        length = np.linalg.norm(cross, axis=1)
        angle = np.arctan2(length, np.einsum("ij,ij->i", e0, e1))
        np.add.at(normals, faces[:, j], cross * (angle / np.maximum(length, 1e-300))[:, None])
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)


def vertex_corners(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Compressed rows over the vertices of the face corners at each (``3 * face + corner``), for the device's
    vertex normals of an animated mesh."""
    owner = faces.ravel().astype(np.int64)
    order = np.argsort(owner, kind="stable").astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))]).astype(np.int32)
    return offsets, order


class MeshColliders:
    """The mesh colliders of a model on its device, with each batch copy's live values (a host mirror).

    Args:
        model: the model (its ``mesh_colliders``).
        colliders: the control's :class:`~cloth_warp.kernels.collide.Colliders`, whose mesh fields this fills.
        frame_dt: the frame length [s].

    Attributes:
        translate: per (world, mesh) the offset [m] added to its place, shape (worlds, meshes, 3).
        friction, restitution, thickness: per (world, mesh), shape (worlds, meshes).
        meshes: the ``wp.Mesh`` of each collider (in its own frame).
    """

    def __init__(self, model, colliders, frame_dt: float):
        self.model = model
        self.infos = list(model.mesh_colliders)
        self.frame_dt = float(frame_dt)
        self.device = d = model.device
        w, m = model.world_count, len(self.infos)
        self.count = m
        specs = [info.spec for info in self.infos]
        self.translate = np.tile(np.array([s.translate for s in specs], np.float64).reshape(1, m, 3), (w, 1, 1))
        self.friction = np.tile(np.array([s.friction for s in specs], np.float64), (w, 1)).reshape(w, m)
        self.restitution = np.tile(np.array([s.restitution for s in specs], np.float64), (w, 1)).reshape(w, m)
        self.thickness = np.tile(np.array([s.thickness for s in specs], np.float64), (w, 1)).reshape(w, m)
        self.colliders = c = colliders
        c.meshes_per_world = m
        self.frame = 0
        if m == 0:
            self.meshes = []
            return
        self.meshes, self._animated = [], []
        infos = np.zeros(m, dtype=MeshInfo.numpy_dtype())
        adjacency, normals = [], []
        face_start = vertex_start = 0
        for k, info in enumerate(self.infos):
            points = wp.array(info.vertices.astype(np.float32), dtype=wp.vec3, device=d)
            indices = wp.array(info.faces.ravel().astype(np.int32), dtype=wp.int32, device=d)
            velocities = wp.zeros(len(info.vertices), dtype=wp.vec3, device=d) if info.animated else None
            mesh = wp.Mesh(points=points, indices=indices, velocities=velocities)
            self.meshes.append(mesh)
            infos[k] = (mesh.id, face_start, vertex_start, int(info.two_sided), int(info.animated))
            adjacency.append(face_adjacency(info.faces))
            normals.append(vertex_normals(info.vertices, info.faces))
            if info.animated:
                offsets, corners = vertex_corners(info.faces, len(info.vertices))
                self._animated.append(
                    (
                        k,
                        mesh,
                        wp.zeros_like(points),
                        wp.zeros_like(points),
                        wp.array(offsets, dtype=int, device=d),
                        wp.array(corners, dtype=int, device=d),
                        vertex_start,
                    )
                )
            face_start += len(info.faces)
            vertex_start += len(info.vertices)
        c.mesh = wp.array(infos, dtype=MeshInfo, device=d)
        c.mesh_adjacency = wp.array(np.concatenate(adjacency), dtype=wp.vec3i, device=d)
        c.mesh_vertex_normal = wp.array(np.concatenate(normals).astype(np.float32), dtype=wp.vec3, device=d)
        c.mesh_face = wp.full(model.particle_count * m, -1, dtype=int, device=d)
        c.mesh_clear = wp.zeros(model.particle_count * m, dtype=wp.vec4, device=d)
        c.mesh_pose = wp.zeros(w * m, dtype=MeshPose, device=d)
        self._poses = np.zeros(w * m, dtype=MeshPose.numpy_dtype())
        # The largest distance of a point of each mesh from its frame's origin: how far a rotation can carry one.
        self._radius = np.array([float(np.linalg.norm(info.vertices, axis=1).max()) for info in self.infos])

    @property
    def animated(self) -> bool:
        """Whether a mesh's points move within frames (it is refitted before every substep)."""
        return bool(self.count and self._animated)

    # ------------------------------------------------------------------------------------------------
    # Frames (host) and substeps (device).

    def begin_frame(self, frame: int):
        """Each copy's pose of each mesh over frame ``frame``, and the animated meshes' points at its two ends."""
        self.frame = frame
        if not self.count:
            return
        t0, t1 = frame * self.frame_dt, (frame + 1) * self.frame_dt
        poses = self._poses
        w_count, m = self.model.world_count, self.count
        motion = np.zeros(m)
        for _k, _mesh, start, end, _offsets, _corners, _vs in self._animated:
            info = self.infos[_k]
            a, b = info.points_at(t0), info.points_at(t1)
            start.assign(a.astype(np.float32))
            end.assign(b.astype(np.float32))
            motion[_k] = float(np.linalg.norm(b - a, axis=1).max())
        for w in range(w_count):
            for k, info in enumerate(self.infos):
                p0, q0 = info.pose_at(t0, self.translate[w, k])
                p1, q1 = info.pose_at(t1, self.translate[w, k])
                axis, angle = axis_angle(quat_mul(quat_conj(q0), q1))
                pose = poses[w * m + k]
                pose["p0"], pose["q0"], pose["dp"] = p0, q0, p1 - p0
                pose["axis"], pose["angle"] = axis, angle
                pose["velocity"] = (p1 - p0) / self.frame_dt
                pose["omega"] = quat_rotate(q0, axis) * (angle / self.frame_dt)
                pose["thickness"] = self.thickness[w, k]
                pose["friction"] = self.friction[w, k]
                pose["restitution"] = self.restitution[w, k]
                pose["motion"] = float(np.linalg.norm(p1 - p0)) + angle * self._radius[k] + motion[k]
                pose["rotated"] = int(angle != 0.0 or np.any(q0[:3] != 0.0))
        self.colliders.mesh_pose.assign(poses)

    def prepare(self, params, state, substep: int, substeps: int):
        """The device work before substep ``substep`` of ``substeps`` (capturable): at the first, each particle's
        nearest face (from ``state``, the frame's start); for animated meshes, their points at the substep's end."""
        if not self.count:
            return
        d = self.device
        alpha = (substep + 1) / substeps
        for _k, mesh, start, end, offsets, corners, vertex_start in self._animated:
            if substep == 0:
                # Detection reads the meshes at the frame's start.
                self._interpolate(mesh, start, end, 0.0)
                mesh.refit()
                self._normals(mesh, offsets, corners, vertex_start)
        if substep == 0:
            wp.launch(
                mesh_query.detect_mesh_faces,
                dim=state.particle_q.shape[0],
                inputs=[params, self.colliders, state.particle_q, state.particle_dq, substeps],
                device=d,
            )
        for _k, mesh, start, end, offsets, corners, vertex_start in self._animated:
            self._interpolate(mesh, start, end, alpha)
            mesh.refit()
            self._normals(mesh, offsets, corners, vertex_start)

    def _interpolate(self, mesh, start, end, alpha: float):
        wp.launch(
            mesh_query.interpolate_mesh_points,
            dim=mesh.points.shape[0],
            inputs=[start, end, alpha, self.frame_dt],
            outputs=[mesh.points, mesh.velocities],
            device=self.device,
        )

    def _normals(self, mesh, offsets, corners, vertex_start: int):
        wp.launch(
            mesh_query.update_vertex_normals,
            dim=mesh.points.shape[0],
            inputs=[mesh.id, offsets, corners, vertex_start],
            outputs=[self.colliders.mesh_vertex_normal],
            device=self.device,
        )

    # ------------------------------------------------------------------------------------------------
    # Live values.

    def set(self, key: int, name: str, value, world: int):
        """Changes ``mesh_collider.KEY.NAME`` of ``world`` in the host mirror (live at the next frame)."""
        if name not in FIELDS:
            raise SceneError(name, f"is no live value of a mesh collider; those are {', '.join(FIELDS)}")
        getattr(self, name)[world, key] = value

    def snapshot(self) -> dict:
        return {name: getattr(self, name).copy() for name in FIELDS}

    def restore(self, snapshot: dict):
        for name in FIELDS:
            if name in snapshot:
                getattr(self, name)[:] = snapshot[name]

    # ------------------------------------------------------------------------------------------------
    # What the output draws.

    def pose(self, world: int, k: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Mesh ``k``'s (translation [m], rotation quaternion) in ``world`` at time ``t`` [s]."""
        return self.infos[k].pose_at(t, self.translate[world, k])

    def world_points(self, world: int, k: int, t: float) -> np.ndarray:
        """Mesh ``k``'s points [m] in world space in ``world`` at time ``t`` [s], shape (n, 3)."""
        p, q = self.pose(world, k, t)
        return quat_rotate(q, self.infos[k].points_at(t)) + p

    def describe(self) -> list:
        """The copies' values, for a summary or a checkpoint check."""
        return [copy.deepcopy(info.spec) for info in self.infos]

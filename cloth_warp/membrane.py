"""A mesh material cloth's membrane triangles (the kernels in ``kernels/membrane.py``): each triangle's rest shape in
its material frame, and each vertex's triangles.

The material frame: the warp direction is the direction of the mesh's texture coordinate ``u`` on the triangle when
the mesh has UVs (a pattern's grain), else the world x axis projected onto the triangle's rest plane (z where the
triangle is within ``STEEP`` of facing x); the weft direction is the normal's cross product with it. A flat mesh in the
x-z plane has the grid cloth's directions exactly (a grid's i along x, j along z), so the two kinds of cloth of one
material are the same continuum. The membrane is orthotropic in these directions: its tensile stiffness is ``S``
along the warp and the weft, its shear stiffness ``G``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .colliders.mesh import vertex_corners
from .kernels.membrane import Membrane

STEEP = 0.9
"""A triangle whose unit normal has an x component larger than this takes its warp from the z axis instead."""


def triangle_uvs(uvs, faces: np.ndarray) -> np.ndarray | None:
    """The texture coordinates of each triangle's corners, shape (t, 3, 2), from a mesh's ``(values,
    interpolation)`` (:attr:`cloth_warp.model.ClothInfo.uvs`), or None where they give no direction on a triangle
    (no UVs, or ``uniform`` / ``constant`` ones)."""
    if uvs is None:
        return None
    values, interpolation = np.asarray(uvs[0], np.float64), str(uvs[1])
    f = np.asarray(faces, np.int64)
    if interpolation in ("vertex", "varying") and len(values) > f.max(initial=-1):
        return values[f]
    if interpolation == "faceVarying" and len(values) == 3 * len(f):
        return values.reshape(-1, 3, 2)
    return None


def rest_frames(vertices: np.ndarray, faces: np.ndarray, uvs=None) -> tuple[np.ndarray, np.ndarray]:
    """``(dinv, area)``: each triangle's inverse rest edge matrix ``[[u1 - u0, u2 - u0]]^-1`` in its material frame
    (shape (t, 2, 2), ``u`` the corners' warp and weft coordinates) and its rest area [m^2], shape (t,).

    The warp is the direction in which the texture coordinate ``u`` grows on the triangle when ``uvs`` (its corners'
    coordinates, :func:`triangle_uvs`) are given and not degenerate there (a pattern's grain, as a DCC lays it out),
    else the world x axis projected on it (z for a triangle facing x); the weft is the normal's cross product with the
    warp. The lengths are the rest shape's, whatever the UVs' scale."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    normal = np.cross(e1, e2)
    twice_area = np.linalg.norm(normal, axis=1)
    normal = normal / np.maximum(twice_area, 1e-300)[:, None]
    axis = np.where((np.abs(normal[:, 0]) > STEEP)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    if uvs is not None:
        d1, d2 = uvs[:, 1] - uvs[:, 0], uvs[:, 2] - uvs[:, 0]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        scale = np.maximum(np.abs(d1).max(axis=1), np.abs(d2).max(axis=1)) ** 2
        fine = np.abs(det) > 1e-9 * np.maximum(scale, 1e-300)
        # [e1 e2] = [t_u t_v] [[du1, du2], [dv1, dv2]], so t_u = (e1 dv2 - e2 dv1) / det.
        t_u = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / np.where(fine, det, 1.0)[:, None]
        axis = np.where((fine & (np.linalg.norm(t_u, axis=1) > 0))[:, None], t_u, axis)
    warp = axis - np.sum(axis * normal, axis=1)[:, None] * normal
    warp /= np.linalg.norm(warp, axis=1)[:, None]
    weft = np.cross(normal, warp)
    dm = np.empty((len(f), 2, 2))
    dm[:, 0, 0], dm[:, 1, 0] = np.sum(e1 * warp, axis=1), np.sum(e1 * weft, axis=1)
    dm[:, 0, 1], dm[:, 1, 1] = np.sum(e2 * warp, axis=1), np.sum(e2 * weft, axis=1)
    return np.linalg.inv(dm), 0.5 * twice_area


def vertex_rows(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vertex's triangles as compressed rows over ``n`` vertices: ``(offsets, triangle, corner)``, a vertex's
    triangles in their order (the face corners at each vertex, :func:`~cloth_warp.colliders.mesh.vertex_corners`)."""
    offsets, corners = vertex_corners(np.asarray(faces, np.int64), n)
    return offsets, corners // 3, corners % 3


def membrane_rows(model) -> Membrane:
    """World 0's membrane triangles on the model's device (one-element placeholders without any)."""
    mem = Membrane()
    d = model.device
    t = model.membrane
    if t is None:
        one_i = np.zeros(1, np.int32)
        t = {"offsets": one_i, "tri": one_i, "corner": one_i, "vertices": np.zeros((1, 3), np.int32),
             "dinv": np.zeros((1, 2, 2), np.float32), "area": np.zeros(1, np.float32), "material": one_i}  # fmt: skip
    mem.offsets = wp.array(t["offsets"], dtype=int, device=d)
    mem.tri = wp.array(t["tri"], dtype=int, device=d)
    mem.corner = wp.array(t["corner"], dtype=int, device=d)
    mem.vertices = wp.array(t["vertices"], dtype=wp.vec3i, device=d)
    mem.dinv = wp.array(t["dinv"], dtype=wp.mat22, device=d)
    mem.area = wp.array(t["area"], dtype=float, device=d)
    mem.material = wp.array(t["material"], dtype=int, device=d)
    return mem

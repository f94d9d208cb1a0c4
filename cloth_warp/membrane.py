"""A mesh material cloth's membrane triangles (the kernels in ``kernels/membrane.py``): each triangle's rest shape in
its material frame, and each vertex's triangles.

The material frame: the warp direction is the world x axis projected onto the triangle's rest plane (z where the
triangle is within ``STEEP`` of facing x), the weft direction the normal's cross product with it. A flat mesh in the
x-z plane has the grid cloth's directions exactly (a grid's i along x, j along z), so the two kinds of cloth of one
material are the same continuum. The membrane is orthotropic in these directions: its tensile stiffness is ``S``
along the warp and the weft, its shear stiffness ``G``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels.membrane import Membrane

STEEP = 0.9
"""A triangle whose unit normal has an x component larger than this takes its warp from the z axis instead."""


def rest_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(dinv, area)``: each triangle's inverse rest edge matrix ``[[u1 - u0, u2 - u0]]^-1`` in its material frame
    (shape (t, 2, 2), ``u`` the corners' warp and weft coordinates) and its rest area [m^2], shape (t,)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    normal = np.cross(e1, e2)
    twice_area = np.linalg.norm(normal, axis=1)
    normal = normal / np.maximum(twice_area, 1e-300)[:, None]
    axis = np.where((np.abs(normal[:, 0]) > STEEP)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    warp = axis - np.sum(axis * normal, axis=1)[:, None] * normal
    warp /= np.linalg.norm(warp, axis=1)[:, None]
    weft = np.cross(normal, warp)
    dm = np.empty((len(f), 2, 2))
    dm[:, 0, 0], dm[:, 1, 0] = np.sum(e1 * warp, axis=1), np.sum(e1 * weft, axis=1)
    dm[:, 0, 1], dm[:, 1, 1] = np.sum(e2 * warp, axis=1), np.sum(e2 * weft, axis=1)
    return np.linalg.inv(dm), 0.5 * twice_area


def vertex_rows(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vertex's triangles as compressed rows over ``n`` vertices: ``(offsets, triangle, corner)``, a vertex's
    triangles in their order."""
    f = np.asarray(faces, np.int64)
    owner = f.T.ravel()  # corner-major: corner c of triangle t at c * len(f) + t
    tri = np.tile(np.arange(len(f)), 3)
    corner = np.repeat(np.arange(3), len(f))
    order = np.lexsort((tri, owner))
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))])
    return offsets.astype(np.int32), tri[order].astype(np.int32), corner[order].astype(np.int32)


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

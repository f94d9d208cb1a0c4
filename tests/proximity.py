"""Distances between the primitives of triangle meshes, in numpy only (a test oracle for the layer separation of
self-collision; it shares no code with ``cloth_warp``).

:func:`min_separation` is the least distance over vertex-triangle pairs (the vertex not in the triangle) and
edge-edge pairs (sharing no vertex) of a set of triangles, brute force in float64, leaving out pairs closer than
``exclude_below`` in a rest shape (neighbours in the fabric, which self-collision does not separate either).
"""

from __future__ import annotations

import numpy as np


def point_segment_distance(p, a, b):
    """Distances from points ``p`` to segments ``ab``, arrays (..., 3) broadcast together."""
    ab = b - a
    t = np.einsum("...k,...k->...", p - a, ab) / np.maximum(np.einsum("...k,...k->...", ab, ab), 1e-300)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + ab * t[..., None]), axis=-1)


def point_triangle_distance(p, a, b, c):
    """Distances from points ``p`` to closed triangles ``abc`` (non-degenerate), arrays (..., 3)."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.einsum("...k,...k->...", p - a, n)
    f = p - n * h[..., None]  # the foot on the triangle's plane: inside iff on the inner side of all three edges

    def side(u, v):
        return np.einsum("...k,...k->...", np.cross(v - u, f - u), n)

    inside = (side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)
    edge = np.minimum(
        np.minimum(point_segment_distance(p, a, b), point_segment_distance(p, b, c)), point_segment_distance(p, c, a)
    )
    return np.where(inside, np.abs(h), edge)


def segment_segment_distance(p1, q1, p2, q2):
    """Distances between segments ``p1q1`` and ``p2q2`` (Ericson 5.1.9, with the endpoint cases), arrays (..., 3)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    f = np.einsum("...k,...k->...", d2, r)
    c = np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    denom = a * e - b * b
    s = np.where(denom > 1e-30 * a * e, np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e
    s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    closest = np.linalg.norm((p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None]), axis=-1)
    # The clamped solution is exact except for near-parallel segments; the endpoint distances bound it there.
    ends = np.minimum(
        np.minimum(point_segment_distance(p1, p2, q2), point_segment_distance(q1, p2, q2)),
        np.minimum(point_segment_distance(p2, p1, q1), point_segment_distance(q2, p1, q1)),
    )
    return np.minimum(closest, ends)


def mesh_edges(triangles):
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _pairs(triangles, rest, exclude_below):
    """(vertex, triangle) and (edge, edge) index pairs sharing no vertex and not closer than ``exclude_below`` at
    ``rest`` (None: none left out)."""
    tris = np.asarray(triangles, np.int64)
    edges = mesh_edges(tris)
    verts = np.unique(tris)
    v, t = np.meshgrid(verts, np.arange(len(tris)), indexing="ij")
    v, t = v.ravel(), t.ravel()
    keep = (tris[t] != v[:, None]).all(axis=1)
    v, t = v[keep], t[keep]
    i, j = np.triu_indices(len(edges), k=1)
    ei, ej = edges[i], edges[j]
    keep = (ei[:, :, None] != ej[:, None, :]).all(axis=(1, 2))
    i, j = i[keep], j[keep]
    if rest is not None:
        x = np.asarray(rest, np.float64)
        keep = vertex_triangle_distances(x, tris, v, t) >= exclude_below
        v, t = v[keep], t[keep]
        keep = edge_edge_distances(x, edges, i, j) >= exclude_below
        i, j = i[keep], j[keep]
    return tris, edges, (v, t), (i, j)


def vertex_triangle_distances(x, tris, v, t):
    tv = tris[t]
    return point_triangle_distance(x[v], x[tv[:, 0]], x[tv[:, 1]], x[tv[:, 2]])


def edge_edge_distances(x, edges, i, j):
    return segment_segment_distance(x[edges[i, 0]], x[edges[i, 1]], x[edges[j, 0]], x[edges[j, 1]])


class Separation:
    """The least primitive distance of a mesh's frames: pairs chosen once (from the rest shape), then each frame
    measured with :meth:`__call__`. With ``cutoff``, pairs whose bounding spheres are ``cutoff`` or more apart are
    not measured exactly, and a frame whose pairs are all that far gives ``cutoff``."""

    def __init__(self, triangles, rest=None, exclude_below: float = 0.0, cutoff: float = np.inf):
        self.tris, self.edges, self.vt, self.ee = _pairs(triangles, rest, exclude_below)
        self.cutoff = cutoff

    def __call__(self, x) -> float:
        x = np.asarray(x, np.float64)
        (v, t), (i, j) = self.vt, self.ee
        tv = x[self.tris]  # (t, 3, 3)
        centre = tv.mean(axis=1)
        radius = np.linalg.norm(tv - centre[:, None], axis=2).max(axis=1)
        near = np.linalg.norm(x[v] - centre[t], axis=1) - radius[t] < self.cutoff
        d_vt = vertex_triangle_distances(x, self.tris, v[near], t[near])
        a, b = x[self.edges[:, 0]], x[self.edges[:, 1]]
        mid, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
        near = np.linalg.norm(mid[i] - mid[j], axis=1) - half[i] - half[j] < self.cutoff
        d_ee = edge_edge_distances(x, self.edges, i[near], j[near])
        return float(min(d_vt.min(initial=self.cutoff), d_ee.min(initial=self.cutoff)))


def min_separation(x, triangles, rest=None, exclude_below: float = 0.0) -> float:
    """The least distance [m] over vertex-triangle and edge-edge pairs of ``triangles`` (indices into ``x``)
    sharing no vertex, leaving out pairs closer than ``exclude_below`` in ``rest``."""
    return Separation(triangles, rest, exclude_below)(x)

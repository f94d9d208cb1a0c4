"""The closest point of a triangle to a point, as barycentric weights and the feature it lies on: one function for the
mesh colliders' queries (``kernels/mesh_query.py``) and the self-contact pairs' distances (``kernels/self_collide.py``).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

# Closest features of a triangle (v0, v1, v2): its inside, a vertex, or an edge (edge e joins v_e and v_(e+1)).
FEATURE_FACE = 0
FEATURE_VERTEX = 1  # + vertex index: 1, 2, 3
FEATURE_EDGE = 4  # + edge index: 4, 5, 6


@wp.func
def closest_on_triangle(a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3):
    """The closest point of triangle ``abc`` to ``p`` as barycentric weights of ``a, b, c``, and its feature
    (``FEATURE_FACE``, ``FEATURE_VERTEX + k``, ``FEATURE_EDGE + e``); Ericson, Real-Time Collision Detection 5.1.5.
    A degenerate (zero-area) triangle whose regions all miss ``p`` gives its first vertex."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return wp.vec3(1.0, 0.0, 0.0), FEATURE_VERTEX
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return wp.vec3(0.0, 1.0, 0.0), FEATURE_VERTEX + 1
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return wp.vec3(1.0 - v, v, 0.0), FEATURE_EDGE
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return wp.vec3(0.0, 0.0, 1.0), FEATURE_VERTEX + 2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return wp.vec3(1.0 - w, 0.0, w), FEATURE_EDGE + 2
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return wp.vec3(0.0, 1.0 - w, w), FEATURE_EDGE + 1
    total = va + vb + vc
    if total <= 0.0:
        return wp.vec3(1.0, 0.0, 0.0), FEATURE_VERTEX
    denom = 1.0 / total
    v = vb * denom
    w = vc * denom
    return wp.vec3(1.0 - v - w, v, w), FEATURE_FACE

"""The separation oracle of the self-collision tests (``tests/proximity.py``) against dense sampling."""

import numpy as np
import proximity


def _samples_triangle(a, b, c, n=200):
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    return a + (b - a) * u[:, None] + (c - a) * v[:, None]


def test_point_triangle_distance_matches_sampling():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b, c, p = rng.normal(size=(4, 3))
        exact = proximity.point_triangle_distance(p, a, b, c)
        sampled = np.linalg.norm(_samples_triangle(a, b, c) - p, axis=1).min()
        assert exact <= sampled + 1e-12 and sampled - exact < 2e-2


def test_segment_distance_matches_sampling_parallel_too():
    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 2001)[:, None]
    cases = [rng.normal(size=(4, 3)) for _ in range(20)]
    p = rng.normal(size=3)
    cases.append(np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.1, 0], [2, 0.1, 0]], float) + p)  # parallel
    for p1, q1, p2, q2 in cases:
        exact = proximity.segment_segment_distance(p1, q1, p2, q2)
        s1, s2 = p1 + (q1 - p1) * t, p2 + (q2 - p2) * t
        sampled = np.linalg.norm(s1[:, None] - s2[None], axis=2).min()
        assert exact <= sampled + 1e-12 and sampled - exact < 2e-3


def test_min_separation_of_two_layers_and_exclusion():
    # Two unit squares (two triangles each), 0.01 apart along z; the second sheet's in-plane pairs are adjacent.
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    x = np.concatenate([sq, sq + [0.2, 0.3, 0.01]])
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    assert np.isclose(proximity.min_separation(x, tris), 0.01)
    # Pairs closer than 0.02 in a rest shape are left out. Rest: the second sheet right above the first; what is
    # left are pairs within a sheet: a corner and the triangle across the diagonal, 0.5 sqrt 2 apart.
    rest = np.concatenate([sq, sq + [0.0, 0.0, 0.01]])
    assert np.isclose(proximity.min_separation(rest, tris), 0.01)
    assert np.isclose(proximity.min_separation(rest, tris, rest=rest, exclude_below=0.02), np.sqrt(0.5))

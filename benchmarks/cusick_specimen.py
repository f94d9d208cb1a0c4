"""The Cusick specimen and its measures (``benchmarks/cusick.py``): the ring mesh of a 30 cm disc, and what is measured
from settled positions alone with numpy (the shadow's area and the drape coefficient, the nodes, the strains)."""

from __future__ import annotations

import math

import numpy as np

SPECIMEN_DIAMETER = 0.30  # m, BS 5058
DISC_DIAMETER = 0.18  # m, the clamping discs
NODE_HYSTERESIS = 0.15  # fraction of the boundary radius's peak-to-peak range a rise must exceed to count
NODE_MODES = 16  # Fourier modes kept in the boundary radius before counting


# ------------------------------------------------------------------------------------------------------------
# The specimen.


def specimen_mesh(cells: int, radius: float = SPECIMEN_DIAMETER / 2, seed: int = 0):
    """A disc of concentric rings, horizontal (in x-z) at y = 0: ``(vertices (n, 3) [m], faces (m, 3), rings)``,
    ``rings[k]`` the vertex indices of ring ``k`` (ring 0 the centre). ``cells`` across the diameter; one ring lies
    on the clamp's edge (evenly spaced inside it and outside it: the same spacing when ``cells`` is a multiple
    of 10, as the default 40)."""
    rings = max(2, cells // 2)
    inner = min(rings - 1, max(1, round(rings * DISC_DIAMETER / SPECIMEN_DIAMETER)))
    radii = np.concatenate(
        [
            np.linspace(0.0, DISC_DIAMETER / 2, inner + 1),
            np.linspace(DISC_DIAMETER / 2, radius, rings - inner + 1)[1:],
        ]
    )
    rng = np.random.default_rng(seed)
    points = [np.zeros((1, 2))]
    ring_index = [np.array([0])]
    start = 1
    for k in range(1, rings + 1):
        n = 6 * k
        a = rng.uniform(0.0, 2.0 * math.pi / n) + 2.0 * math.pi * np.arange(n) / n
        points.append(np.stack([radii[k] * np.cos(a), radii[k] * np.sin(a)], axis=1))
        ring_index.append(np.arange(start, start + n))
        start += n
    xy = np.concatenate(points)
    faces = []
    for k in range(1, rings + 1):
        inner, outer = ring_index[k - 1], ring_index[k]
        if k == 1:
            faces += [[0, outer[i], outer[(i + 1) % len(outer)]] for i in range(len(outer))]
            continue
        # Zip the two rings together by angle: each step advances along the ring whose next vertex comes first.
        ai = np.arctan2(xy[inner, 1], xy[inner, 0]) % (2 * math.pi)
        ao = np.arctan2(xy[outer, 1], xy[outer, 0]) % (2 * math.pi)
        inner, ai = inner[np.argsort(ai)], np.sort(ai)
        outer, ao = outer[np.argsort(ao)], np.sort(ao)
        ai2, ao2 = np.concatenate([ai, ai + 2 * math.pi]), np.concatenate([ao, ao + 2 * math.pi, ao + 4 * math.pi])
        j0 = int(np.searchsorted(ao2, ai[0]))
        i, j = 0, j0
        ni, no = len(inner), len(outer)
        while i < ni or j < j0 + no:
            if j >= j0 + no or (i < ni and ai2[i + 1] < ao2[j + 1]):
                faces.append([inner[i % ni], outer[j % no], inner[(i + 1) % ni]])
                i += 1
            else:
                faces.append([inner[i % ni], outer[j % no], outer[(j + 1) % no]])
                j += 1
    faces = np.array(faces, dtype=np.int64)
    vertices = np.stack([xy[:, 0], np.zeros(len(xy)), xy[:, 1]], axis=1)
    normal_y = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])[
        :, 1
    ]
    faces[normal_y < 0] = faces[normal_y < 0][:, [0, 2, 1]]  # every triangle faces up
    return vertices, faces, ring_index


IMPERFECTION_MODES = (3, 15)  # the angular modes, lowest and highest, of a specimen's flatness imperfection


def flatness_imperfection(vertices: np.ndarray, amplitude: float, seed: int) -> np.ndarray:
    """The out-of-plane offsets [m], shape (n,), of a specimen laid on the clamp not quite flat: zero on the clamp,
    growing as ``s^2`` over the skirt (``s`` = 0 at the clamp's edge, 1 at the specimen's) to ``amplitude`` RMS
    around the edge, a sum of angular modes ``IMPERFECTION_MODES`` with normal random weights and uniform random
    phases (``seed``). Added to the start positions only: the rest shape stays flat."""
    p = np.asarray(vertices, np.float64)
    r = np.hypot(p[:, 0], p[:, 2])
    theta = np.arctan2(p[:, 2], p[:, 0])
    rd, rs = DISC_DIAMETER / 2, SPECIMEN_DIAMETER / 2
    s = np.where(r <= rd + 1e-9, 0.0, (r - rd) / (rs - rd))  # the clamp's ring as the test pins it
    rng = np.random.default_rng(seed)
    lo, hi = IMPERFECTION_MODES
    weights = rng.normal(size=hi - lo + 1)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=hi - lo + 1)
    field = sum(w * np.cos(k * theta + f) for k, w, f in zip(range(lo, hi + 1), weights, phases, strict=True))
    field *= math.sqrt(2.0 / float(np.sum(weights**2)))  # unit RMS over the angle
    return amplitude * s**2 * field


def edges_of(faces: np.ndarray) -> np.ndarray:
    """The mesh's unique edges (the structural springs), (e, 2)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


# ------------------------------------------------------------------------------------------------------------
# Measurements (numpy, from positions only).


def shadow_area(q: np.ndarray, faces: np.ndarray, pixel: float) -> float:
    """Area [m^2] of the union of the triangles projected on the horizontal (x-z) plane, rasterised: the pixels of
    side ``pixel`` whose centre lies inside (or on the edge of) at least one triangle."""
    p = np.asarray(q, np.float64)[:, [0, 2]]
    lo = p.min(axis=0) - pixel
    n = np.ceil((p.max(axis=0) + pixel - lo) / pixel).astype(int) + 1
    covered = np.zeros((n[0], n[1]), bool)
    tri = p[faces]  # (m, 3, 2)
    for a, b, c in tri:
        i0, j0 = np.floor((np.minimum(np.minimum(a, b), c) - lo) / pixel).astype(int)
        i1, j1 = np.ceil((np.maximum(np.maximum(a, b), c) - lo) / pixel).astype(int)
        x = lo[0] + (np.arange(i0, i1 + 1) + 0.5) * pixel
        z = lo[1] + (np.arange(j0, j1 + 1) + 0.5) * pixel
        X, Z = np.meshgrid(x, z, indexing="ij")
        d0 = (b[0] - a[0]) * (Z - a[1]) - (b[1] - a[1]) * (X - a[0])
        d1 = (c[0] - b[0]) * (Z - b[1]) - (c[1] - b[1]) * (X - b[0])
        d2 = (a[0] - c[0]) * (Z - c[1]) - (a[1] - c[1]) * (X - c[0])
        inside = ((d0 >= 0) & (d1 >= 0) & (d2 >= 0)) | ((d0 <= 0) & (d1 <= 0) & (d2 <= 0))
        covered[i0 : i1 + 1, j0 : j1 + 1] |= inside
    return float(covered.sum()) * pixel * pixel


def drape_coefficient(area: float) -> float:
    """DC [%] of a shadow ``area`` [m^2], from the nominal specimen and disc areas."""
    a0 = math.pi * (SPECIMEN_DIAMETER / 2) ** 2
    ad = math.pi * (DISC_DIAMETER / 2) ** 2
    return 100.0 * (area - ad) / (a0 - ad)


def count_nodes(q: np.ndarray, boundary: np.ndarray) -> int:
    """Folds: rises of the outer edge's projected radius, as a function of its angle, by more than
    ``NODE_HYSTERESIS`` of its range (low-passed to ``NODE_MODES`` Fourier modes first)."""
    p = np.asarray(q, np.float64)[boundary]
    theta = np.arctan2(p[:, 2], p[:, 0])
    radius = np.hypot(p[:, 0], p[:, 2])
    order = np.argsort(theta)
    theta, radius = theta[order], radius[order]
    grid = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    r = np.interp(grid, theta, radius, period=2 * math.pi)
    spectrum = np.fft.rfft(r)
    spectrum[NODE_MODES + 1 :] = 0.0
    r = np.fft.irfft(spectrum, len(grid))
    delta = max(1e-3, NODE_HYSTERESIS * (r.max() - r.min()))
    r = np.roll(r, -int(np.argmin(r)))  # start at the lowest point, in a trough
    nodes, rising, low, high = 0, True, r[0], r[0]
    for v in np.concatenate([r, r[:1]]):
        if rising:
            low = min(low, v)
            if v > low + delta:
                nodes, rising, high = nodes + 1, False, v
        else:
            high = max(high, v)
            if v < high - delta:
                rising, low = True, v
    return nodes


def strains(q: np.ndarray, rest: np.ndarray, edges: np.ndarray) -> tuple[float, float]:
    """(largest stretch, largest compression) of the edges, ``|e| / |e_0| - 1`` and ``1 - |e| / |e_0|``."""
    q = np.asarray(q, np.float64)
    length = np.linalg.norm(q[edges[:, 0]] - q[edges[:, 1]], axis=1)
    ratio = length / np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    return float(ratio.max() - 1.0), float(1.0 - ratio.min())

"""What the implicit solver's sweeps read, built from the model on the host: the vertex colours, the strain bounds
as rows, the self-contact pair lists, each vertex's rest spacing (``cloth_warp/solvers/implicit.py``)."""

from __future__ import annotations

import numpy as np
import warp as wp

from cloth_warp.contacts import GAMMA, contact_lists
from cloth_warp.kernels.energy import Limits, SelfContacts
from cloth_warp.kernels.self_collide import Topology, VertexPairs


def grid_colors(n0: int, n1: int) -> list[np.ndarray]:
    """A grid's vertices in 9 colours, ``(i mod 3, j mod 3)``: two vertices of a colour are 3 or more apart along
    a grid direction, beyond every spring (at most 2) and bending stencil (at most 2)."""
    i, j = np.meshgrid(np.arange(n0), np.arange(n1))
    colour = ((j % 3) * 3 + (i % 3)).ravel()
    return [np.flatnonzero(colour == c) for c in range(9) if np.any(colour == c)]


def greedy_colors(n: int, pairs: np.ndarray) -> list[np.ndarray]:
    """Vertices coloured so that no two coupled ones (``pairs``, (k, 2)) share a colour, greedily in order."""
    neighbours = [[] for _ in range(n)]
    for a, b in pairs:
        neighbours[a].append(b)
        neighbours[b].append(a)
    colour = np.full(n, -1)
    for v in range(n):
        used = {colour[u] for u in neighbours[v]}
        c = 0
        while c in used:
            c += 1
        colour[v] = c
    return [np.flatnonzero(colour == c) for c in range(colour.max() + 1)]


def _rows(owner: np.ndarray, n: int, *columns: np.ndarray):
    """Compressed rows of the entries ``columns`` grouped by ``owner`` (stable): (offsets, *columns in row order)."""
    order = np.argsort(owner, kind="stable")
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))]).astype(np.int32)
    return (offsets, *(c[order] for c in columns))


def strain_bounds(model, device) -> Limits:
    """The model's strain bounds as the sweeps read them (one-element placeholders where there are none)."""
    lim = Limits()
    n, worlds = model.particles_per_world, model.world_count
    one_i, one_f = np.zeros(1, np.int32), np.zeros(1, np.float32)
    if model.strain_edges is None:
        a = b = rest = limit = material = np.zeros(0)
        offsets, edge, other = np.zeros(n + 1, np.int32), one_i, one_i
    else:
        pairs, _, rest, limit = model.strain_edges
        a, b = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
        # The spring along each edge (a grid's stretch springs, a mesh's edges): its slot's ke scales the penalty (a
        # mesh material cloth's edges have none: the slot of its membrane's S, ``Model.penalty_materials_local``).
        springs = np.sort(model.springs_local.astype(np.int64), axis=1)
        key = springs[:, 0] * n + springs[:, 1]
        order = np.argsort(key)
        ek = np.minimum(a, b) * n + np.maximum(a, b)
        at = np.clip(np.searchsorted(key[order], ek), 0, max(len(key) - 1, 0))
        found = (len(key) > 0) & (key[order][at] == ek) if len(key) else np.zeros(len(ek), bool)
        material = np.where(found, model.penalty_materials_local[order][at] if len(key) else -1, -1)
        e = np.arange(len(a))
        offsets, edge, other = _rows(np.concatenate([a, b]), n, np.concatenate([e, e]), np.concatenate([b, a]))
    lim.offsets = wp.array(offsets, dtype=int, device=device)
    lim.edge = wp.array(np.asarray(edge, np.int32) if len(edge) else one_i, dtype=int, device=device)
    lim.other = wp.array(np.asarray(other, np.int32) if len(other) else one_i, dtype=int, device=device)
    lim.edge_a = wp.array(np.asarray(a, np.int32) if len(a) else one_i, dtype=int, device=device)
    lim.edge_b = wp.array(np.asarray(b, np.int32) if len(b) else one_i, dtype=int, device=device)
    lim.edge_rest = wp.array(np.asarray(rest, np.float32) if len(a) else one_f, dtype=float, device=device)
    lim.edge_limit = wp.array(np.asarray(limit, np.float32) if len(a) else one_f, dtype=float, device=device)
    lim.edge_material = wp.array(np.asarray(material, np.int32) if len(a) else one_i, dtype=int, device=device)
    lim.edges_per_world = len(a)
    lim.edge_lambda = wp.zeros(max(len(a) * worlds, 1), dtype=float, device=device)
    if model.tethers is None:
        lim.tether_offsets = wp.array(one_i, dtype=int, device=device)
        lim.tether_pin = wp.array(one_i, dtype=int, device=device)
        lim.tether_rest = lim.tether_limit = wp.array(one_f, dtype=float, device=device)
        lim.tethers_per_world = 0
    else:
        t_offsets, pin, length, t_limit = model.tethers
        lim.tether_offsets = wp.array(t_offsets, dtype=int, device=device)
        lim.tether_pin = wp.array(pin, dtype=int, device=device)
        lim.tether_rest = wp.array(length, dtype=float, device=device)
        lim.tether_limit = wp.array(t_limit, dtype=float, device=device)
        lim.tethers_per_world = len(pin)
    lim.tether_lambda = wp.zeros(max(lim.tethers_per_world * worlds, 1), dtype=float, device=device)
    return lim


PAIRS_PER_VERTEX = 128
"""Self-contact pairs a vertex's energy sees at most (each listed pair is seen by its four members; a vertex past
this keeps the others' bounds only)."""
FRICTION_BETWEEN_LAYERS = 0.3
"""Coulomb friction between layers of cloth (as the explicit solvers' self-collision pass)."""


def self_contact_lists(device, detection=None) -> SelfContacts:
    """The self-contact terms of the sweeps: ``detection``'s pairs (a
    :class:`~cloth_warp.contacts.SelfContactDetection`), or disabled placeholders."""
    sc = SelfContacts()
    pairs = VertexPairs()
    if detection is None:
        sc.enabled = 0
        topo = Topology()
        topo.tri = wp.zeros(1, dtype=wp.vec3i, device=device)
        topo.tri_offsets = topo.tri_owned = wp.zeros(1, dtype=int, device=device)
        topo.edge = wp.zeros(1, dtype=wp.vec2i, device=device)
        topo.rest = wp.zeros(1, dtype=wp.vec3, device=device)
        topo.cloth = wp.zeros(1, dtype=int, device=device)
        topo.particles_per_world = 1
        topo.edges_per_world = 1
        sc.topo = topo
        sc.lists = contact_lists(device, 1, 1, 1, 1)
        pairs.pair = wp.zeros((1, 1), dtype=int, device=device)
        pairs.count = wp.zeros(1, dtype=int, device=device)
        pairs.capacity = 1
        pairs.vt_slots = 1
        pairs.plane = wp.zeros(1, dtype=wp.vec4, device=device)
    else:
        sc.enabled = 1
        sc.topo = detection.topology
        sc.lists = detection.lists
        n = detection.particle_count
        pairs.pair = wp.zeros((n, PAIRS_PER_VERTEX), dtype=int, device=device)
        pairs.count = wp.zeros(n, dtype=int, device=device)
        pairs.capacity = detection.capacity
        pairs.vt_slots = n * detection.capacity
        pairs.plane = wp.zeros(max(pairs.vt_slots + detection.edge_count * detection.capacity, 1), dtype=wp.vec4,
                               device=device)  # fmt: skip
    sc.pairs = pairs
    sc.friction = FRICTION_BETWEEN_LAYERS
    sc.gamma = GAMMA
    return sc


def rest_spacing(model) -> np.ndarray:
    """Each vertex's rest spacing [m]: its shortest spring (1 m for a vertex without springs)."""
    n = model.particles_per_world
    spacing = np.full(n, np.inf)
    pairs, rest = model.springs_local.astype(np.int64), model.rest_length_local.astype(np.float64)
    for k in range(2):
        np.minimum.at(spacing, pairs[:, k], rest)
    spacing[~np.isfinite(spacing) | (spacing <= 0.0)] = 1.0
    return spacing.astype(np.float32)

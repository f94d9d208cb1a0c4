"""Detection: what the solvers and passes of a substep read about contacts, found before it (:class:`Contacts`).

Colliders (spheres, planes, the box) are analytic: each solver queries them where it needs them, so they need no
detection. Self-contact (``self_collision``) does: :class:`SelfContactDetection` lists the vertex-triangle and
edge-edge pairs of each batch copy within a detection range, with one grouped ``wp.HashGrid`` over the vertices and
one over the edges' midpoints (kernels in ``kernels/self_detect.py``), at the first substep of every frame and then
every few substeps; the lists and the bounds they imply are what the explicit solvers' self-collision pass
(``self_collision.py``) and the implicit solver's iterations use.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .kernels import self_collide, self_detect
from .kernels.self_collide import ContactLists, PairList, Topology
from .kernels.self_detect import Query

GAMMA = 0.4
"""Fraction of its distance to the nearest primitive a vertex may move in one substep (VBD uses 0.4; < 0.5)."""
RANGE_THICKNESSES = 1.5
"""Detection range in thicknesses (each copy's thickest particle's): pairs closer are listed and bound each
substep. Below the rest-shape exclusion (``pi / 2``), so a flat sheet's own neighbours are never listed: at 3, a
32^2-64^2 sheet's lists filled with them, all checked every substep (benchmarks/README.md has the costs)."""
DETECT_PERIOD = 1.0e-3
"""Time [s] between two detections (at least one substep, at most ``MAX_INTERVAL``; every frame starts with one)."""
SPEED = 3.0
"""Speed [m/s] at which a vertex with nothing near may move without the detection margin holding it back: the
range is at least ``SPEED`` times the time between detections over ``GAMMA``; a copy whose particles move faster
gets a range of ``MOTION_MARGIN`` times its fastest one's reach (a cloth swinging from its pins at 4 m/s was held
to 3)."""
MOTION_MARGIN = 2.0
"""Headroom of the range over the fastest particle's motion until the next detection."""
MAX_INTERVAL = 32
"""Most substeps between two detections."""
CAPACITY = 16
"""Pairs kept per vertex (VT) and per edge (EE); the nearest are kept, the others bound the motion instead."""


def world_edges(triangles: np.ndarray) -> np.ndarray:
    """The unique edges (sorted vertex pairs, sorted) of triangles (t, 3)."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _owned(owner: np.ndarray, n: int):
    """Compressed rows: the items of each of ``n`` owners (``owner[k]`` owns item ``k``), in item order."""
    order = np.argsort(owner, kind="stable").astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))]).astype(np.int32)
    return offsets, order


def _grid_dim(points: int) -> int:
    """Hash grid cells per axis: about two buckets a point (clearing a 128^3 table cost more than the whole
    detection of a 16^2 cloth on the CPU device)."""
    return max(8, min(128, math.ceil((2 * points) ** (1 / 3))))


def pair_list(device, rows: int, cap: int) -> PairList:
    """Empty lists of ``cap`` pairs for ``rows`` primitives (one row where there are none)."""
    rows = max(rows, 1)
    p = PairList()
    p.count = wp.zeros(rows, dtype=int, device=device)
    p.other = wp.zeros((rows, cap), dtype=int, device=device)
    p.dist = wp.zeros((rows, cap), dtype=float, device=device)
    return p


def contact_lists(device, n: int, e: int, cap: int, worlds: int) -> ContactLists:
    """The lists and bounds of ``n`` vertices and ``e`` edges in ``worlds`` copies, ``cap`` pairs a list (one-element
    arrays where a count is zero)."""
    d = device
    c = ContactLists()
    c.vt = pair_list(d, n, cap)
    c.ee = pair_list(d, e, cap)
    n = max(n, 1)
    c.far = wp.zeros(n, dtype=float, device=d)
    c.q_det = wp.zeros(n, dtype=wp.vec3, device=d)
    w = max(worlds, 1)
    c.ref_lo = wp.full((w, 3), self_collide.FAR, dtype=float, device=d)
    c.ref_hi = wp.full((w, 3), -self_collide.FAR, dtype=float, device=d)
    c.ref = wp.zeros(w, dtype=wp.vec3, device=d)
    c.ref_det = wp.zeros(w, dtype=wp.vec3, device=d)
    return c


class SelfContactDetection:
    """The vertex-triangle and edge-edge pairs of every batch copy within its detection range, and the bounds
    they give each vertex's motion (``kernels/self_collide.py`` has the guarantee).

    Args:
        model: the model (its cloths' triangles; world 0's topology is read by every copy).
        control: the control whose thickness (``radius``) sets the separation and the range.
        capacity: pairs kept per vertex and per edge.
    """

    def __init__(self, model, control, *, capacity: int = CAPACITY):
        self.model = model
        self.device = d = model.device
        self.capacity = int(capacity)
        ppw, worlds = model.particles_per_world, model.world_count
        tris = [c.particle_start + np.asarray(c.triangles, np.int64) for c in model.cloths]
        tris = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
        edges = world_edges(tris) if len(tris) else np.zeros((0, 2), np.int64)
        self.edges_per_world = len(edges)
        self.particle_count = model.particle_count
        self.edge_count = len(edges) * worlds
        cloth = np.zeros(ppw, np.int32)
        for k, c in enumerate(model.cloths):
            cloth[c.particle_start : c.particle_start + c.particle_count] = k

        topo = self.topology = Topology()
        topo.tri = wp.array(tris.astype(np.int32), dtype=wp.vec3i, device=d)
        offsets, owned = _owned(tris.min(axis=1) if len(tris) else np.zeros(0, np.int64), ppw)
        topo.tri_offsets = wp.array(offsets, dtype=int, device=d)
        topo.tri_owned = wp.array(owned, dtype=int, device=d)
        topo.edge = wp.array(edges.astype(np.int32), dtype=wp.vec2i, device=d)
        rest = model.initial_q[:ppw].astype(np.float64)
        topo.rest = wp.array(rest, dtype=wp.vec3, device=d)
        topo.cloth = wp.array(cloth, dtype=int, device=d)
        topo.particles_per_world = ppw
        topo.edges_per_world = self.edges_per_world
        self.rest_edge = float(np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1).max()) if len(edges) else 0

        self.lists = self._lists()
        self.groups = wp.array(np.repeat(np.arange(worlds, dtype=np.int32), ppw), dtype=wp.int32, device=d)
        self.edge_groups = wp.array(
            np.repeat(np.arange(worlds, dtype=np.int32), self.edges_per_world), dtype=wp.int32, device=d
        )
        self.edge_mid = wp.zeros(self.edge_count, dtype=wp.vec3, device=d)
        """Edge midpoints [m] at the last detection (the edges' hash grid's points)."""
        self.grid = wp.HashGrid(*[_grid_dim(self.particle_count)] * 3, device=d)
        self.edge_grid = wp.HashGrid(*[_grid_dim(self.edge_count)] * 3, device=d)
        query = self.query = Query()
        """What the detection kernels read besides the positions (the grids, each copy's range, the longest edge)."""
        query.grid, query.edge_grid = self.grid.id, self.edge_grid.id
        query.rd = wp.zeros(max(worlds, 1), dtype=float, device=d)
        query.lmax = wp.zeros(1, dtype=float, device=d)
        # Reserved here so that the builds in a captured frame allocate nothing.
        self.grid.reserve(max(self.particle_count, 1), with_groups=True)
        self.edge_grid.reserve(max(self.edge_count, 1), with_groups=True)
        # The hash grid's cells: the query radius at rest (only speed depends on it, never results).
        self.cell = RANGE_THICKNESSES * (float(control.radius_host.max()) if len(control.radius_host) else 0.0)

    def _lists(self) -> ContactLists:
        return contact_lists(self.device, self.particle_count, self.edge_count, self.capacity, self.model.world_count)

    def schedule(self, dt: float) -> tuple[float, int]:
        """The least detection range [m] and the substeps between detections for substeps of ``dt`` [s]. Both
        depend on ``dt`` only (each copy's range is the larger of this and its own thickness's), so a copy's
        result never depends on another copy's parameters. A vertex with nothing within range may move
        ``GAMMA * range`` between detections: ``SPEED`` for the whole interval."""
        interval = max(1, min(MAX_INTERVAL, math.floor(DETECT_PERIOD / dt)))
        return max(SPEED * interval * dt / GAMMA, 1e-4), interval

    def detect_on_schedule(self, state, control, dt: float, substep: int):
        """Detection from ``state`` if substep ``substep`` of a frame is one of the schedule's."""
        if self.particle_count == 0:
            return
        rd_floor, interval = self.schedule(dt)
        if substep % interval == 0:
            self.detect(state, control, rd_floor, MOTION_MARGIN * interval / GAMMA)

    def detect(self, state, control, rd_floor: float, motion_factor: float = 0.0, motion_cap: float = 1.0e30):
        """Lists the pairs of ``state`` within each copy's range, at least ``rd_floor`` [m] and ``motion_factor``
        times the copy's largest displacement over the last substep (``state.particle_dq``; that widening at most
        ``motion_cap`` thicknesses) (capturable: launches and a grid build only)."""
        d, c, x, q = self.device, self.lists, self.query, state.particle_q
        x.lmax.zero_()
        x.rd.fill_(rd_floor)
        c.ref_det.zero_()
        if self.edge_count:
            wp.launch(
                self_detect.measure_edges,
                dim=self.edge_count,
                inputs=[self.topology, q],
                outputs=[x.lmax, self.edge_mid],
                device=d,
            )
        n = self.particle_count
        wp.launch(
            self_detect.measure_range,
            dim=n,
            inputs=[control.params, state.particle_dq, RANGE_THICKNESSES, motion_factor, motion_cap],
            outputs=[x.rd],
            device=d,
        )
        wp.launch(self_detect.begin_detection, dim=n, inputs=[control.params, q, x], outputs=[c], device=d)
        # Cells of about the query radius at rest: stretched edges make queries visit more cells, never miss one.
        reach = max(self.cell, rd_floor) + self.rest_edge
        self.grid.build(q, reach, groups=self.groups)
        inputs = [self.topology, control.params, q, x]
        wp.launch(self_detect.detect_vertex_triangle, dim=n, inputs=inputs, outputs=[c], device=d)
        if self.edge_count:
            self.edge_grid.build(self.edge_mid, reach, groups=self.edge_groups)
            wp.launch(self_detect.detect_edge_edge, dim=self.edge_count, inputs=inputs, outputs=[c], device=d)


class Contacts:
    """What detection found for the coming substep, as every solver and pass reads it (Newton's ``Contacts``): the
    self-contact pairs of each batch copy when self-collision is on (:attr:`self_contact`), else nothing.

    Args:
        model: the model.
        control: its control.
        self_collision: detect each copy's self- and cloth-cloth contact pairs.
    """

    def __init__(self, model, control, *, self_collision: bool = False):
        self.self_contact = SelfContactDetection(model, control) if self_collision else None
        """The self-contact pairs and bounds (:class:`SelfContactDetection`), or None."""
        self.solver_detects = False
        """Set by a solver that runs detection itself, inside its iterations (the implicit one): :meth:`detect` then
        does nothing."""

    @property
    def detects(self) -> bool:
        """Whether detection runs between substeps (a solver's one-launch frame cannot stop for it)."""
        return self.self_contact is not None

    def detect(self, state, control, dt: float, *, substep: int, substeps: int):
        """Detection for substep ``substep`` (0-based) of ``substeps``, of length ``dt`` [s], from ``state`` (its
        start), where the schedule asks for it (capturable)."""
        if self.self_contact is not None and not self.solver_detects:
            self.self_contact.detect_on_schedule(state, control, dt, substep)

    def kernels(self) -> list:
        """The Warp modules detection launches."""
        return [self_collide, self_detect] if self.self_contact is not None else []

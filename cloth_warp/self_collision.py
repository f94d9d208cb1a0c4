"""Self-collision and cloth-cloth collision: a :class:`~cloth_warp.solvers.base.StepPass` that runs after every
substep of every solver (kernels and the guarantee in ``kernels/self_collide.py``).

Within each batch copy every cloth collides with itself and with the copy's other cloths; copies never see
each other (the hash grid is grouped by copy), whatever their coordinates. Layers are kept at least the pair's
thickness apart: the larger ``Cloth.thickness`` of the primitives' vertices (the same distance a particle keeps
from a collider). Detection runs at the first substep of every frame and then every ``interval`` substeps, with
a range ``rd`` of 1.5 thicknesses (more for long substeps) that the bound on each vertex's motion makes safe:
no pair that detection did not list can come within reach before the next detection.

What is guaranteed: no vertex-triangle or edge-edge pair of one copy that shares no vertex, and was not within
``pi / 2`` thicknesses in the rest shape (closer, only a fold tighter than the thickness brings them together),
crosses during a substep (up to float32 rounding of the distances), because no member of a pair moves, relative
to the copy's common motion, by more than ``GAMMA`` (< 1/2) of the pair's distance. The cost of the guarantee:
near another layer a vertex moves at most ``GAMMA`` times the gap per substep (relative to the copy's common
motion, so a cloth falling or sliding as a whole is not held back), so with long substeps (the implicit
integrator at a few substeps a frame) fast folding is slowed down; with the explicit solver's substeps the bound
is far above the motion. What is not guaranteed: the separation, which the response restores over a few
substeps after an impact (a pair can be closer than its thickness, never crossed).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .kernels import self_collide
from .kernels.self_collide import Contacts, Topology
from .solvers.base import StepPass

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
ITERATION_PERIOD = 1.0e-3
"""Response iterations: one per this much substep [s] (at least one, at most ``MAX_ITERATIONS``)."""
MAX_ITERATIONS = 8
CAPACITY = 16
"""Pairs kept per vertex (VT) and per edge (EE); the nearest are kept, the others bound the motion instead."""
FRICTION = 0.3
"""Coulomb friction between layers."""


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


class SelfCollision(StepPass):
    """Keeps every cloth of each batch copy from passing through itself and the copy's other cloths.

    Args:
        model: the model (its cloths' triangles; world 0's topology is read by every copy).
        control: the control whose thickness (``radius``) sets the separation.
        capacity: pairs kept per vertex and per edge.
        friction: Coulomb friction between layers.
        iterations: response passes per substep (Jacobi); default: one per millisecond of substep (the explicit
            solver's many small substeps need one; the implicit integrator's long ones more: one left the
            layers of a sheet draped over a sphere 1e-9 m apart at 4 substeps a frame, four kept 2 mm).
    """

    name = "self_collision"

    def __init__(
        self, model, control, *, capacity: int = CAPACITY, friction: float = FRICTION, iterations: int | None = None
    ):
        self.model = model
        self.device = d = model.device
        self.capacity = int(capacity)
        self.friction = float(friction)
        self.iterations = None if iterations is None else int(iterations)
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

        self.contacts = self._contacts()
        self.groups = wp.array(np.repeat(np.arange(worlds, dtype=np.int32), ppw), dtype=wp.int32, device=d)
        self.edge_groups = wp.array(
            np.repeat(np.arange(worlds, dtype=np.int32), self.edges_per_world), dtype=wp.int32, device=d
        )
        self.edge_mid = wp.zeros(self.edge_count, dtype=wp.vec3, device=d)
        """Edge midpoints [m] at the last detection (the edges' hash grid's points)."""
        self.grid = wp.HashGrid(*[_grid_dim(self.particle_count)] * 3, device=d)
        self.edge_grid = wp.HashGrid(*[_grid_dim(self.edge_count)] * 3, device=d)
        # Reserved here so that the builds in a captured frame allocate nothing.
        self.grid.reserve(max(self.particle_count, 1), with_groups=True)
        self.edge_grid.reserve(max(self.edge_count, 1), with_groups=True)
        # The hash grid's cells: the query radius at rest (only speed depends on it, never results).
        self.cell = RANGE_THICKNESSES * (float(control.radius_host.max()) if len(control.radius_host) else 0.0)
        self._launches: dict = {}

    def _contacts(self) -> Contacts:
        d, n, e, cap = self.device, self.particle_count, self.edge_count, self.capacity
        c = Contacts()
        c.vt_count = wp.zeros(n, dtype=int, device=d)
        c.vt_tri = wp.zeros((n, cap), dtype=int, device=d)
        c.vt_dist = wp.zeros((n, cap), dtype=float, device=d)
        c.ee_count = wp.zeros(max(e, 1), dtype=int, device=d)
        c.ee_edge = wp.zeros((max(e, 1), cap), dtype=int, device=d)
        c.ee_dist = wp.zeros((max(e, 1), cap), dtype=float, device=d)
        c.far = wp.zeros(n, dtype=float, device=d)
        c.near = wp.full(n, self_collide.FAR, dtype=float, device=d)
        c.q_det = wp.zeros(n, dtype=wp.vec3, device=d)
        c.acc_q = wp.zeros((n, 3), dtype=wp.int64, device=d)
        c.acc_dq = wp.zeros((n, 3), dtype=wp.int64, device=d)
        c.acc_n = wp.zeros(n, dtype=int, device=d)
        c.lmax = wp.zeros(1, dtype=float, device=d)
        w = self.model.world_count
        c.rd = wp.zeros(w, dtype=float, device=d)
        c.ref_lo = wp.full((w, 3), self_collide.FAR, dtype=float, device=d)
        c.ref_hi = wp.full((w, 3), -self_collide.FAR, dtype=float, device=d)
        c.ref = wp.zeros(w, dtype=wp.vec3, device=d)
        c.ref_det = wp.zeros(w, dtype=wp.vec3, device=d)
        return c

    def schedule(self, dt: float) -> tuple[float, int]:
        """The least detection range [m] and the substeps between detections for substeps of ``dt`` [s]. Both
        depend on ``dt`` only (each copy's range is the larger of this and its own thickness's), so a copy's
        result never depends on another copy's parameters. A vertex with nothing within range may move
        ``GAMMA * range`` between detections: ``SPEED`` for the whole interval."""
        interval = max(1, min(MAX_INTERVAL, math.floor(DETECT_PERIOD / dt)))
        return max(SPEED * interval * dt / GAMMA, 1e-4), interval

    def apply(self, state_in, state_out, control, dt, alpha):
        if self.particle_count == 0:
            return
        substeps = max(1, round(control.frame_dt / dt))
        k = max(0, round(alpha * substeps) - 1)
        rd_floor, interval = self.schedule(dt)
        if k % interval == 0:
            self.detect(state_in, control, rd_floor, MOTION_MARGIN * interval / GAMMA)
        for launch in self._substep_launches(state_in, state_out, control, dt):
            launch.launch()

    def _reference_launches(self, state_in, state_out, control):
        """The copies' common motion this substep (per axis the part of the solver's proposal that every particle
        shares), that the bounds are relative to."""
        d, c, w = self.device, self.contacts, self.model.world_count
        return [
            wp.launch(self_collide.bound_displacement, dim=self.particle_count,
                      inputs=[control.params, state_in.particle_q, state_out.particle_q, c], device=d, record_cmd=True),
            wp.launch(self_collide.common_displacement, dim=w, inputs=[c], device=d, record_cmd=True),
        ]  # fmt: skip

    def _substep_launches(self, state_in, state_out, control, dt):
        """The response and clamp launches of a substep from ``state_in`` into ``state_out``, recorded once per
        pair of states: packing the two structs' arguments cost more than the kernels on the CPU device."""
        iterations = self.iterations or max(1, min(MAX_ITERATIONS, math.ceil(dt / ITERATION_PERIOD - 1e-9)))
        key = (id(state_in), id(state_out), id(control), iterations)
        launches = self._launches.get(key)
        if launches is None:
            d, n, e = self.device, self.particle_count, self.edge_count
            launches = self._reference_launches(state_in, state_out, control)
            for it in range(iterations):
                launches.append(
                    wp.launch(
                        self_collide.respond_contacts,
                        dim=n + e,
                        inputs=[self.topology, control.params, state_in.particle_q, n, self.friction],
                        outputs=[self.contacts, state_out.particle_q, state_out.particle_dq],
                        device=d,
                        record_cmd=True,
                    )
                )
                clamp = int(it == iterations - 1)
                launches.append(
                    wp.launch(
                        self_collide.finish_contacts,
                        dim=n,
                        inputs=[control.params, state_in.particle_q, 1.0, GAMMA, clamp],
                        outputs=[self.contacts, state_out.particle_q, state_out.particle_dq],
                        device=d,
                        record_cmd=True,
                    )
                )
            launches.append(
                wp.launch(
                    self_collide.advance_reference,
                    dim=self.model.world_count,
                    inputs=[self.contacts],
                    device=d,
                    record_cmd=True,
                )  # fmt: skip
            )
            self._launches[key] = launches
        return launches

    def detect(self, state, control, rd_floor: float, motion_factor: float = 0.0):
        """Lists the pairs of ``state`` within each copy's range, at least ``rd_floor`` [m] and ``motion_factor``
        times the copy's largest displacement over the last substep (capturable: launches and a grid build only)."""
        d, c, q = self.device, self.contacts, state.particle_q
        c.lmax.zero_()
        c.rd.zero_()
        c.ref_det.zero_()
        if self.edge_count:
            wp.launch(
                self_collide.measure_edges,
                dim=self.edge_count,
                inputs=[self.topology, q],
                outputs=[c.lmax, self.edge_mid],
                device=d,
            )
        n = self.particle_count
        wp.launch(
            self_collide.measure_range,
            dim=n,
            inputs=[control.params, state.particle_dq, RANGE_THICKNESSES, motion_factor],
            outputs=[c.rd],
            device=d,
        )
        wp.launch(self_collide.begin_detection, dim=n, inputs=[control.params, q, rd_floor], outputs=[c], device=d)
        # Cells of about the query radius at rest: stretched edges make queries visit more cells, never miss one.
        reach = max(self.cell, rd_floor) + self.rest_edge
        self.grid.build(q, reach, groups=self.groups)
        inputs = [self.topology, self.grid.id, control.params, q, rd_floor, self.capacity]
        wp.launch(self_collide.detect_vertex_triangle, dim=n, inputs=inputs, outputs=[c], device=d)
        if self.edge_count:
            self.edge_grid.build(self.edge_mid, reach, groups=self.edge_groups)
            inputs[1] = self.edge_grid.id
            wp.launch(self_collide.detect_edge_edge, dim=self.edge_count, inputs=inputs, outputs=[c], device=d)

    def kernels(self):
        return [self_collide]

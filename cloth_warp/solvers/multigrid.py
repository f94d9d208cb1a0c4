"""The multigrid hierarchy of a grid cloth (kernels and the method in ``kernels/multigrid/``): grids of half the
resolution down to ``COARSEST`` nodes a side, the bilinear interpolation between them, their colours, the
correction's list of stages, and its launches, a kernel a stage (the CPU device runs the same list in one thread,
``kernels/multigrid/stages.correction_serial``)."""

from __future__ import annotations

import numpy as np
import warp as wp

from cloth_warp.kernels import multigrid
from cloth_warp.kernels.implicit_types import Substep
from cloth_warp.kernels.multigrid import FINE, KERNELS, SLOTS, Hierarchy, schedule

COARSEST = 5
"""A grid with no more nodes than this along either direction is the coarsest."""


def coarse_points(n: int) -> np.ndarray:
    """The nodes of a line of ``n`` that the next coarser grid keeps: every second one and the last."""
    points = list(range(0, n, 2))
    if points[-1] != n - 1:
        points.append(n - 1)
    return np.array(points, np.int64)


def interpolation(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation from the coarse points of a line of ``n`` nodes: for each node the two coarse nodes
    (indices among the coarse points) it interpolates and their weights, and each coarse node's fine index."""
    points = coarse_points(n)
    down = np.zeros((n, 2), np.int32)
    weight = np.zeros((n, 2), np.float32)
    for i in range(n):
        k = int(np.searchsorted(points, i))
        if points[k] == i:
            down[i] = (k, k)
            weight[i] = (1.0, 0.0)
        else:
            a, b = points[k - 1], points[k]
            down[i] = (k - 1, k)
            weight[i] = ((b - i) / (b - a), (i - a) / (b - a))
    return down, weight, points.astype(np.int32)


def grid_shape(model) -> tuple[int, int] | None:
    """The grid of a world that is exactly one grid cloth (particle ``(i, j)`` is ``j * n0 + i``), else None."""
    if len(model.cloths) != 1 or model.cloths[0].resolution is None:
        return None
    n0, n1 = model.cloths[0].resolution
    return (n0, n1) if n0 * n1 == model.particles_per_world else None


def _slots(offsets: np.ndarray, neighbor: np.ndarray, n0: int) -> np.ndarray:
    """The stencil slot of each entry of compressed rows over a grid's vertices (``-1`` outside the stencil)."""
    rows = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    di = neighbor % n0 - rows % n0
    dj = neighbor // n0 - rows // n0
    inside = (np.abs(di) <= 2) & (np.abs(dj) <= 2)
    return np.where(inside, (dj + 2) * 5 + di + 2, -1).astype(np.int32)


class Multigrid:
    """A grid cloth's hierarchy on the model's device, or an empty one (``levels == 0``) for any other world.

    Args:
        model: the model.
        adjacency_rows: the solver's spring rows ``(offsets, neighbor)`` (world 0, local).
        limit_rows: the strain bounds' rows ``(offsets, other)`` (world 0, local), or None.
        enabled: False makes an empty hierarchy whatever the world.
    """

    def __init__(self, model, adjacency_rows, limit_rows, *, enabled: bool = True):
        d = model.device
        self.device = d
        self.worlds = worlds = model.world_count
        shape = grid_shape(model)
        sizes = []
        if enabled and shape is not None and min(shape) > COARSEST:
            sizes.append(shape)
            while min(sizes[-1]) > COARSEST:
                n0, n1 = sizes[-1]
                sizes.append((len(coarse_points(n0)), len(coarse_points(n1))))
        self.sizes = sizes
        h = self.hierarchy = Hierarchy()
        h.levels = len(sizes)
        one_i = np.zeros(1, np.int32)
        h.translation = 0
        h.cloths = max(len(model.cloths), 1)
        if not sizes:
            # No grid hierarchy: the correction is each cloth's translation (if enabled), on level 0 only.
            _translation_only(h, model, enabled)
            rows = schedule([], [], True, model.particles_per_world, h.cloths) if h.translation else []
            self._set_schedule(rows)
            return
        h.vertex_cloth = wp.array(one_i, dtype=int, device=d)
        h.t_sum = wp.zeros((1, 12), dtype=wp.int64, device=d)
        h.t_move = wp.zeros(1, dtype=wp.vec3, device=d)
        nodes = [a * b for a, b in sizes]
        start = np.concatenate([[0], np.cumsum(nodes)[:-1]]) * worlds
        total = int(sum(nodes) * worlds)
        h.n0 = wp.array([a for a, _ in sizes], dtype=int, device=d)
        h.n1 = wp.array([b for _, b in sizes], dtype=int, device=d)
        h.start = wp.array(start.astype(np.int32), dtype=int, device=d)
        _interpolations(h, sizes, d)
        self.colors = _colours(h, sizes, d)
        """Per level, each colour's (start, count) in ``color_node``."""
        h.a = wp.zeros((total, SLOTS), dtype=wp.mat33, device=d)
        h.dinv = wp.zeros(total, dtype=wp.mat33, device=d)
        h.r = wp.zeros(total, dtype=wp.vec3, device=d)
        h.e = wp.zeros(total, dtype=wp.vec3, device=d)
        h.change = wp.zeros((worlds, multigrid.STEPS + 1), dtype=wp.int64, device=d)
        h.accepted = wp.zeros(worlds, dtype=float, device=d)
        n0 = sizes[0][0]
        h.spring_slot = wp.array(_slots(*adjacency_rows, n0), dtype=int, device=d)
        bending = model.bending
        h.bend_slot = wp.array(
            _slots(bending[0], bending[1], n0) if bending is not None else one_i, dtype=int, device=d
        )
        h.limit_slot = wp.array(_slots(*limit_rows, n0) if limit_rows is not None else one_i, dtype=int, device=d)
        # A cloth held by nothing is soft in translation, the one mode the coarsest grid's sweeps leave (a pinned
        # cloth's translation stretches its pins' springs, which the sweeps see): its best shift is solved there.
        held = bool((model.default_inv_mass[: model.particles_per_world] == 0.0).any() or model.handles)
        self.shift = not held
        """Whether the coarsest level's correction takes its best uniform shift (a world with no pinned particle)."""
        self._set_schedule(schedule(sizes, self.colors, False, model.particles_per_world, h.cloths, shift=self.shift))

    def _set_schedule(self, rows: list):
        """The correction's stages, as the launches run them (``self.schedule``) and in ``h.schedule`` for the CPU
        device's loops."""
        self.schedule = rows
        table = np.array(rows, np.int32).reshape(-1, 4)
        self.hierarchy.schedule = wp.array(table, dtype=int, ndim=2, device=self.device)

    @property
    def levels(self) -> int:
        return self.hierarchy.levels

    @property
    def corrects(self) -> bool:
        """Whether there is a correction between sweeps: a grid hierarchy, or the cloths' translations."""
        return self.hierarchy.levels > 1 or self.hierarchy.translation != 0

    def correction(self, solver, control, state_in, alpha: float, dt: float, x):
        """One coarse-grid correction of ``x`` (the solver's iterate) in the worlds still sweeping, as launches
        (capturable): a kernel a row of the schedule, one thread an item of a world."""
        h, d, worlds = self.hierarchy, self.device, self.worlds
        m, c = solver._sweeps(), solver._control_in(control)
        s = Substep()
        s.x_n, s.dq_n, s.y, s.x, s.u = state_in.particle_q, state_in.particle_dq, solver.y, x, solver.u
        s.dt, s.alpha, s.frame_dt = float(dt), float(alpha), float(control.frame_dt)
        s.sizes = solver.sizes
        for stage, level, start, count in self.schedule:
            if stage < FINE:
                inputs = [h, c.params, m.solve, level, start, count]
            else:
                inputs = [h, m, c, s, count]
            wp.launch(KERNELS[stage], dim=count * worlds, inputs=inputs, device=d)


def _translation_only(h, model, enabled: bool):
    """The hierarchy of a world without a grid: placeholders, and each cloth's translation as the correction."""
    d, worlds = model.device, model.world_count
    one_i, one_v2i, one_v2 = np.zeros(1, np.int32), np.zeros((1, 2), np.int32), np.zeros((1, 2), np.float32)
    h.translation = int(enabled and model.particle_count > 0)
    ppw = max(model.particles_per_world, 1)
    for name in (
        "map_start0",
        "map_start1",
        "centre_start0",
        "centre_start1",
        "centre0",
        "centre1",
        "color_start",
        "color_node",
        "spring_slot",
        "bend_slot",
        "limit_slot",
    ):
        setattr(h, name, wp.array(one_i, dtype=int, device=d))  # fmt: skip
    h.n0 = wp.array([ppw], dtype=int, device=d)
    h.n1 = wp.array([1], dtype=int, device=d)
    h.start = wp.array(one_i, dtype=int, device=d)
    for name in ("down0", "down1"):
        setattr(h, name, wp.array(one_v2i, dtype=wp.vec2i, device=d))
    for name in ("weight0", "weight1"):
        setattr(h, name, wp.array(one_v2, dtype=wp.vec2, device=d))
    h.a = wp.zeros((1, SLOTS), dtype=wp.mat33, device=d)
    h.dinv = wp.zeros(1, dtype=wp.mat33, device=d)
    fine = model.particle_count if h.translation else 1
    h.r = wp.zeros(fine, dtype=wp.vec3, device=d)
    h.e = wp.zeros(fine, dtype=wp.vec3, device=d)
    h.change = wp.zeros((worlds, multigrid.STEPS + 1), dtype=wp.int64, device=d)
    h.accepted = wp.zeros(worlds, dtype=float, device=d)
    cloth = np.zeros(ppw, np.int32)
    for k, c in enumerate(model.cloths):
        cloth[c.particle_start : c.particle_start + c.particle_count] = k
    h.vertex_cloth = wp.array(cloth, dtype=int, device=d)
    h.t_sum = wp.zeros((worlds * h.cloths, 12), dtype=wp.int64, device=d)
    h.t_move = wp.zeros(worlds * h.cloths, dtype=wp.vec3, device=d)


def _interpolations(h, sizes, d):
    """Each level's interpolation from the one above it, per grid axis (level 0 has placeholders)."""
    one_i, one_v2i, one_v2 = np.zeros(1, np.int32), np.zeros((1, 2), np.int32), np.zeros((1, 2), np.float32)
    for axis in (0, 1):
        downs, weights, centres, map_start, centre_start = [one_v2i], [one_v2], [one_i], [0], [0]
        at_map, at_centre = 1, 1  # level 0 has no maps: its entries are placeholders
        for l in range(1, len(sizes)):
            down, weight, centre = interpolation(sizes[l - 1][axis])
            map_start.append(at_map)
            centre_start.append(at_centre)
            downs.append(down)
            weights.append(weight)
            centres.append(centre)
            at_map += len(down)
            at_centre += len(centre)
        setattr(h, f"map_start{axis}", wp.array(np.array(map_start, np.int32), dtype=int, device=d))
        setattr(h, f"centre_start{axis}", wp.array(np.array(centre_start, np.int32), dtype=int, device=d))
        setattr(h, f"down{axis}", wp.array(np.concatenate(downs), dtype=wp.vec2i, device=d))
        setattr(h, f"weight{axis}", wp.array(np.concatenate(weights), dtype=wp.vec2, device=d))
        setattr(h, f"centre{axis}", wp.array(np.concatenate(centres), dtype=int, device=d))


def _colours(h, sizes, d) -> list:
    """The colours ``(i mod 3, j mod 3)`` of every level (nodes of a colour are 3 apart, beyond every stencil):
    ``h.color_start``, ``h.color_node``, and per level each colour's (start, count) in ``color_node``."""
    color_start, color_node, colors = [0], [], []
    for n0, n1 in sizes:
        i, j = np.meshgrid(np.arange(n0), np.arange(n1))
        colour = ((j % 3) * 3 + (i % 3)).ravel()
        level = []
        for c in range(9):
            members = np.flatnonzero(colour == c).astype(np.int32)
            level.append((color_start[-1], len(members)))
            color_node.append(members)
            color_start.append(color_start[-1] + len(members))
        colors.append(level)
    h.color_start = wp.array(np.array(color_start, np.int32), dtype=int, device=d)
    h.color_node = wp.array(np.concatenate(color_node), dtype=int, device=d)
    return colors

"""The multigrid hierarchy of a grid cloth, or of a mesh cloth with a flat rest shape (kernels and the method in
``kernels/multigrid/``): grids of half the resolution down to ``COARSEST`` nodes a side (a mesh's first grid laid
over its rest shape at twice its median edge, ``mesh_layout``), the bilinear interpolation between them, their
colours, the correction's list of stages, and its launches, a kernel a stage (the CPU device runs the same list in
one thread, ``kernels/multigrid/stages.correction_serial``). Any other world (several cloths, a curved rest shape)
takes each cloth's translation."""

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


PLANAR = 0.1
"""A mesh cloth's rest shape counts as flat when no vertex lies further from its plane than this share of its median
edge (a garment panel's pattern is flat; a curved rest shape keeps the translation)."""


SPARSE_GRID = 4.0
"""A mesh cloth's coarse grid wider than this many median edges is reported (:attr:`Multigrid.note`): one long
coupling set it, and the correction then reaches little of the smooth error."""


def mesh_layout(model, rows: list, notes: list | None = None) -> dict | None:
    """The grid laid over a world's one mesh cloth's flat rest shape, as level 1 of its hierarchy, or None (not one
    mesh cloth, its rest shape not flat, or a vertex with more neighbours than the stencil has slots). A flat mesh
    cloth left without its grid, or given a grid wider than ``SPARSE_GRID`` median edges, gets a line in ``notes``.

    ``rows``: the compressed rows ``(offsets, neighbor)`` of every coupling (springs, bending, membrane, limited
    edges). The grid's spacing is twice the median edge and at least the longest coupling's rest length, so the nodes
    of any two coupled vertices are within two of each other (the stencil's reach): checked, the spacing grown until
    it holds.
    Returns the grid's ``size`` (n0, n1) and where it lies (node ``(i, j)`` at ``centre + (origin + spacing (i, j))
    axes``), each vertex's four ``nodes`` and ``weights``, each node's vertices (``fine_start``, ``fine``,
    ``fine_weight``), each vertex's neighbours in its stencil's slots (``slot_vertex``) and the slot of every entry
    of ``rows`` (``slots``)."""
    if len(model.cloths) != 1 or model.cloths[0].resolution is not None or model.particles_per_world < 4:
        return None
    n = model.particles_per_world
    rest = np.asarray(model.initial_q[:n], np.float64)
    if len(model.springs_local) == 0:
        return None
    edge = float(np.median(model.rest_length_local))
    centre = rest.mean(axis=0)
    _u, _s, axes = np.linalg.svd(rest - centre, full_matrices=False)
    if np.abs((rest - centre) @ axes[2]).max() > PLANAR * edge:
        return None
    stencil = _stencil_slots(n, rows)
    name = model.cloths[0].name
    if "crowded" in stencil:
        if notes is not None:
            notes.append(
                f"mesh cloth {name!r}: vertex {stencil['crowded']} is coupled to {stencil['neighbours']} vertices "
                f"(edges, bending, strain bounds), more than the coarse grid's stencil has slots ({SLOTS - 1}): the "
                "implicit solve's correction is the cloth's translation alone (it converges, in more sweeps)"
            )
        return None
    plane = _tightest_axes(rest - centre, axes[:2])
    uv = (rest - centre) @ plane.T
    grid = _grid_over(uv, stencil.pop("coupled"), edge)
    if notes is not None and grid["spacing"] > SPARSE_GRID * edge:
        notes.append(
            f"mesh cloth {name!r}: its coarse grid's spacing is {grid['spacing']:.3g} m, "
            f"{grid['spacing'] / edge:.1f} times its median edge ({edge:.3g} m), for its longest couplings to stay "
            "within the stencil: the implicit solve's correction reaches little of the smooth error (it converges, "
            "in more sweeps)"
        )
    return {"centre": centre, "axes": plane, **grid, **stencil}


def _tightest_axes(x: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """The in-plane axes, turned by the whole degree that gives the bounding rectangle of ``x`` the least area, if
    that is 2% less than the given axes' (the principal axes of a square or a disc are any two: a square's grid
    could lie at 45 degrees, with twice the nodes). Measured on at most 8192 of the points, evenly strided."""
    x = x[:: max(1, len(x) // 8192)]
    area = np.prod(np.ptp(x @ axes.T, axis=0))
    best, best_area = axes, 0.98 * area
    for degrees in range(1, 90):
        t = np.radians(degrees)
        turned = np.stack([np.cos(t) * axes[0] + np.sin(t) * axes[1], -np.sin(t) * axes[0] + np.cos(t) * axes[1]])
        a = np.prod(np.ptp(x @ turned.T, axis=0))
        if a < best_area:
            best, best_area = turned, a
    return best


def _stencil_slots(n: int, rows: list) -> dict:
    """Each vertex's distinct neighbours over every coupling in its stencil row's slots (itself in the centre), in
    the neighbours' order: ``slot_vertex``, the slot of every entry of ``rows`` (``slots``) and the coupled pairs
    (``coupled``); when a vertex has more neighbours than the stencil has slots, the first such vertex and its count
    instead (``crowded``, ``neighbours``)."""
    owners = [np.repeat(np.arange(n, dtype=np.int64), np.diff(offsets)) for offsets, _ in rows]
    codes = [owner * n + np.asarray(neighbor, np.int64) for owner, (_, neighbor) in zip(owners, rows, strict=True)]
    every = np.concatenate(codes) if codes else np.zeros(0, np.int64)
    pairs = np.unique(every[every // n != every % n])
    owner, other = pairs // n, pairs % n
    first = np.searchsorted(owner, np.arange(n))
    rank = np.arange(len(pairs)) - first[owner]
    if len(pairs) and rank.max() >= SLOTS - 1:
        counts = np.bincount(owner, minlength=n)
        crowded = int(np.argmax(counts >= SLOTS))
        return {"crowded": crowded, "neighbours": int(counts[crowded])}
    free_slots = np.array([k for k in range(SLOTS) if k != SLOTS // 2], np.int32)
    slot_vertex = np.full((n, SLOTS), -1, np.int32)
    slot_vertex[:, SLOTS // 2] = np.arange(n)
    slot_vertex[owner, free_slots[rank]] = other
    slots = []
    for code in codes:
        at = np.minimum(np.searchsorted(pairs, code), max(len(pairs) - 1, 0))
        own = code // n == code % n
        slots.append(np.where(own, SLOTS // 2, free_slots[rank[at]] if len(pairs) else SLOTS // 2).astype(np.int32))
    return {"slot_vertex": slot_vertex, "slots": slots, "coupled": np.stack([owner, other], axis=1)}


def _grid_over(uv: np.ndarray, coupled: np.ndarray, edge: float) -> dict:
    """The grid over the rest shape's plane coordinates ``uv``: its ``size``, ``origin`` and ``spacing``, each
    vertex's four ``nodes`` and bilinear ``weights``, and each node's vertices (``fine_start``, ``fine``,
    ``fine_weight``, in the vertices' order: the gathers' order, deterministic)."""
    n = len(uv)
    spacing = max(2.0 * edge, float(np.linalg.norm(uv[coupled[:, 0]] - uv[coupled[:, 1]], axis=1).max()))
    low = uv.min(axis=0)
    while True:
        size = np.floor((uv.max(axis=0) - low) / spacing).astype(np.int64) + 2
        t = (uv - low) / spacing
        cell = np.minimum(np.floor(t).astype(np.int64), size - 2)
        f = t - cell
        # Coupled vertices in neighbouring cells at most: each one's nodes then within two of the other's.
        if np.abs(cell[coupled[:, 0]] - cell[coupled[:, 1]]).max() <= 1:
            break
        spacing *= 1.1
    n0 = int(size[0])
    corner = cell[:, 1] * n0 + cell[:, 0]
    nodes = np.stack([corner, corner + 1, corner + n0, corner + n0 + 1], axis=1).astype(np.int32)
    weights = np.stack(
        [(1 - f[:, 0]) * (1 - f[:, 1]), f[:, 0] * (1 - f[:, 1]), (1 - f[:, 0]) * f[:, 1], f[:, 0] * f[:, 1]], axis=1
    ).astype(np.float32)
    flat_node, flat_vertex, flat_weight = nodes.ravel(), np.repeat(np.arange(n), 4), weights.ravel()
    keep = flat_weight > 0.0
    order = np.lexsort((flat_vertex[keep], flat_node[keep]))
    count = int(size[0] * size[1])
    fine_start = np.concatenate([[0], np.cumsum(np.bincount(flat_node[keep][order], minlength=count))])
    return {
        "size": (int(size[0]), int(size[1])),
        "origin": low,
        "spacing": spacing,
        "nodes": nodes,
        "weights": weights,
        "fine_start": fine_start.astype(np.int32),
        "fine": flat_vertex[keep][order].astype(np.int32),
        "fine_weight": flat_weight[keep][order].astype(np.float32),
    }


def membrane_corner_rows(membrane: dict) -> tuple[np.ndarray, np.ndarray]:
    """The membrane's couplings as compressed rows ``(offsets, neighbor)``: each vertex's triangle entry ``k`` gives
    entries ``2 k`` and ``2 k + 1``, the triangle's next two corners (``Hierarchy.membrane_slot``)."""
    tv = membrane["vertices"][membrane["tri"]]
    a = membrane["corner"]
    k = np.arange(len(a))
    neighbor = np.stack([tv[k, (a + 1) % 3], tv[k, (a + 2) % 3]], axis=1).ravel()
    return 2 * membrane["offsets"], neighbor.astype(np.int32)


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
        rows = [adjacency_rows]
        if model.bending is not None:
            rows.append(model.bending[:2])
        if model.membrane is not None:
            rows.append(membrane_corner_rows(model.membrane))
        if limit_rows is not None:
            rows.append(limit_rows)
        notes = []
        layout = mesh_layout(model, rows, notes) if enabled and shape is None else None
        self.note = notes[0] if notes else None
        """A line for the run's summary where a flat mesh cloth's grid is missing or sparse, else None."""
        if enabled and shape is not None and min(shape) > COARSEST:
            sizes.append(shape)
        elif layout is not None and min(layout["size"]) >= 2:
            sizes += [(model.particles_per_world, 1), layout["size"]]
        else:
            layout = None
        while sizes and min(sizes[-1]) > COARSEST:
            n0, n1 = sizes[-1]
            sizes.append((len(coarse_points(n0)), len(coarse_points(n1))))
        self.sizes = sizes
        self.mesh = layout is not None
        """Whether level 0 is a mesh cloth's vertices under a grid laid over its flat rest shape."""
        h = self.hierarchy = Hierarchy()
        h.levels = len(sizes)
        one_i = np.zeros(1, np.int32)
        h.translation = 0
        h.cloths = max(len(model.cloths), 1)
        _mesh_arrays(h, layout, d)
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
        _interpolations(h, sizes, d, first=2 if layout is not None else 1)
        self.colors = _colours(h, sizes, d)
        """Per level, each colour's (start, count) in ``color_node``."""
        h.a = wp.zeros((total, SLOTS), dtype=wp.mat33, device=d)
        h.dinv = wp.zeros(total, dtype=wp.mat33, device=d)
        h.r = wp.zeros(total, dtype=wp.vec3, device=d)
        h.e = wp.zeros(total, dtype=wp.vec3, device=d)
        h.change = wp.zeros((worlds, multigrid.STEPS + 1), dtype=wp.int64, device=d)
        h.accepted = wp.zeros(worlds, dtype=float, device=d)
        n0 = sizes[0][0]
        slots = layout["slots"] if layout is not None else [_slots(*r, n0) for r in rows]
        h.spring_slot = wp.array(slots[0], dtype=int, device=d)
        bending, membrane = model.bending is not None, model.membrane is not None
        h.bend_slot = wp.array(slots[1] if bending else one_i, dtype=int, device=d)
        h.membrane_slot = wp.array(slots[1 + bending] if membrane else one_i, dtype=int, device=d)
        h.limit_slot = wp.array(slots[-1] if limit_rows is not None else one_i, dtype=int, device=d)
        # A cloth held by nothing is soft in translation, the one mode the coarsest grid's sweeps leave (a pinned
        # cloth's translation stretches its pins' springs, which the sweeps see): its best shift is solved there.
        held = bool(model.pinned[: model.particles_per_world].any() or model.handles)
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
        s.dq_p, s.order = state_in.particle_dq_prev, solver.order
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
        "membrane_slot",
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


def _mesh_arrays(h, layout, d):
    """A mesh cloth's maps between its vertices and the grid over them (``mesh_layout``), or placeholders."""
    h.mesh = int(layout is not None)
    if layout is None:
        layout = {"slot_vertex": np.full((1, SLOTS), -1, np.int32), "nodes": np.zeros((1, 4), np.int32),
                  "weights": np.zeros((1, 4), np.float32), "fine_start": np.zeros(2, np.int32),
                  "fine": np.zeros(1, np.int32), "fine_weight": np.zeros(1, np.float32)}  # fmt: skip
    h.slot_vertex = wp.array(layout["slot_vertex"], dtype=int, ndim=2, device=d)
    h.vertex_node = wp.array(layout["nodes"], dtype=wp.vec4i, device=d)
    h.vertex_weight = wp.array(layout["weights"], dtype=wp.vec4, device=d)
    h.node_fine_start = wp.array(layout["fine_start"], dtype=int, device=d)
    h.node_fine = wp.array(layout["fine"], dtype=int, device=d)
    h.node_fine_weight = wp.array(layout["fine_weight"], dtype=float, device=d)


def _interpolations(h, sizes, d, first: int = 1):
    """Each level's interpolation from the one above it, per grid axis, from level ``first`` on (the levels below
    have placeholders: level 0, and a mesh cloth's level 1, interpolated through ``mesh_layout``'s maps)."""
    one_i, one_v2i, one_v2 = np.zeros(1, np.int32), np.zeros((1, 2), np.int32), np.zeros((1, 2), np.float32)
    for axis in (0, 1):
        downs, weights, centres, map_start, centre_start = [one_v2i], [one_v2], [one_i], [0], [0]
        at_map, at_centre = 1, 1  # level 0 has no maps: its entries are placeholders
        for _level in range(1, first):
            map_start.append(0)
            centre_start.append(0)
        for l in range(first, len(sizes)):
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

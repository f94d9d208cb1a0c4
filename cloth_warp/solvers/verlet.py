"""Explicit position Verlet, three ways (kernels in ``kernels/verlet.py``): all compute the same forces.

- :class:`GatherSolver` (``gather``, the CUDA default): one fused launch a substep, a thread a particle.
- :class:`SerialSolver` (``serial``, the CPU default): a whole frame in one launch on Warp's one-thread CPU device.
- :class:`AtomicSolver` (``atomic``, the reference design): the serial frame's list of stages (the springs' forces
  with atomics, the wind's, then integration and collisions particle by particle), a launch a stage; float sums in
  thread order, so not deterministic on CUDA (on the CPU device, the serial frame's bits).

Each reads the springs in the cheapest layout the model allows: a world that is one uniform grid cloth needs no
spring lists at all (``layout="grid"``); anything else uses compressed rows (gather) or spring lists (serial,
atomic). ``layout="rows"`` forces the lists. Their stability limit is the explicit one (:mod:`cloth_warp.stability`).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from cloth_warp import stability
from cloth_warp.errors import SceneError
from cloth_warp.kernels import collide
from cloth_warp.kernels.springs import Adjacency, Bending, Motion, SpringList, launch_eval_bending, vec6
from cloth_warp.kernels.verlet import (
    PARTICLES,
    ForceTerms,
    frame_serial_kernel,
    launch_frame_serial,
    launch_stages,
    launch_step_gather,
    make_step,
    stage_kernel,
    step_gather_kernel,
    substep_stages,
)
from cloth_warp.membrane import membrane_rows
from cloth_warp.solvers.base import Solver, substep_end

LAYOUTS = ("auto", "rows")


def _check_layout(layout: str):
    if layout not in LAYOUTS:
        raise SceneError("layout", f"must be one of {', '.join(LAYOUTS)}, got {layout!r}")


def _placeholder_rows(adj, device):
    """One-element row arrays: a struct field must hold an array even where the kernel never reads it."""
    adj.offsets = wp.zeros(1, dtype=int, device=device)
    adj.neighbor = wp.zeros(1, dtype=int, device=device)
    adj.rest = wp.zeros(1, dtype=float, device=device)
    adj.material = wp.zeros(1, dtype=int, device=device)


def grid_adjacency(device, grid):
    """The implicit layout of ``grid`` (a :class:`~cloth_warp.model.GridLayout`; no per-spring memory), or an
    empty one (``grid_nx == 0``) for None."""
    adj = Adjacency()
    _placeholder_rows(adj, device)
    g = grid
    adj.grid_nx, adj.grid_ny = (int(n) for n in g.resolution) if g is not None else (0, 0)
    if g is not None:
        adj.grid_rest = vec6(*g.rest)
        adj.grid_material = wp.vec3i(*g.material)
    return adj


def rows_adjacency(model):
    """World 0's springs that carry a force (``Model.force_springs_local``) as compressed rows: each spring appears
    in the rows of both its particles."""
    adj = Adjacency()
    d, n = model.device, model.particles_per_world
    force = model.force_springs_local
    pairs = model.springs_local[force].astype(np.int64)
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
    other = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=n)
    adj.offsets = wp.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), dtype=int, device=d)
    adj.neighbor = wp.array(other[order].astype(np.int32), dtype=int, device=d)
    adj.rest = wp.array(np.tile(model.rest_length_local[force], 2)[order], dtype=float, device=d)
    adj.material = wp.array(np.tile(model.materials_local[force], 2)[order].astype(np.int32), dtype=int, device=d)
    adj.grid_nx = 0
    adj.grid_ny = 0
    return adj


def bending_rows(model):
    """World 0's bending operator on the model's device (one-element placeholders without one)."""
    b = Bending()
    d = model.device
    rows = model.bending
    if rows is None:
        rows = (np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros(1, np.float32), np.zeros(1, np.int32))
    b.offsets = wp.array(rows[0], dtype=int, device=d)
    b.neighbor = wp.array(rows[1], dtype=int, device=d)
    b.weight = wp.array(rows[2], dtype=float, device=d)
    b.cloth = wp.array(rows[3], dtype=int, device=d)
    b.membrane = membrane_rows(model)
    return b


class _SpringLists:
    """Every world's springs that carry a force as flat lists (24 bytes a spring, every world), with per-spring
    stiffness and damping kept equal to their materials'."""

    def __init__(self, model, control, empty: bool = False):
        d, worlds = model.device, model.world_count
        force = np.tile(model.force_springs_local, worlds)
        self.material = None if empty else model.spring_material_host[force]
        self.lists = SpringList()
        s = self.lists
        if empty:  # a grid's kernel reads none of them
            s.indices = wp.empty(0, dtype=wp.vec2i, device=d)
            s.rest = s.ke = s.kd = wp.empty(0, dtype=float, device=d)
            return
        s.indices = wp.array(model.spring_indices_host[force], dtype=wp.vec2i, device=d)
        s.rest = wp.array(np.tile(model.rest_length_local, worlds)[force], dtype=float, device=d)
        s.ke = wp.zeros(int(force.sum()), dtype=float, device=d)
        s.kd = wp.zeros(int(force.sum()), dtype=float, device=d)
        self.update(control)

    def update(self, control):
        if self.material is not None:
            self.lists.ke.assign(control.material_ke_host[self.material])
            self.lists.kd.assign(control.material_kd_host[self.material])


class _ExplicitSolver(Solver):
    """What the Verlet solvers share: the bending operator's rows, the force terms compiled in (the wind's once a
    copy has wind), the kernels' views of the states and substeps, and the explicit stability limit."""

    def __init__(self, model, control):
        super().__init__(model, control)
        self.has_bending = model.bending is not None
        self.bending = bending_rows(model)
        # Whether the grid layout, where it applies, has bend springs (a material cloth's has none).
        self.bend_springs = model.grid is None or model.grid.bend_springs
        self.aero = control.has_wind
        """Whether the aerodynamic force term is compiled in (once it is, it stays: a copy without wind skips it)."""
        self._motions: dict = {}
        self._steps: dict = {}

    def _terms(self, adjacency: Adjacency, springs: SpringList, control) -> ForceTerms:
        """The kernels' :class:`ForceTerms` of this solver's layout (``adjacency`` or ``springs``; the other a
        placeholder) and ``control``'s wind."""
        terms = ForceTerms()
        terms.adjacency = adjacency
        terms.springs = springs
        terms.bending = self.bending
        terms.forces = control.forces
        return terms

    def motion(self, state) -> Motion:
        """``state``'s arrays as the kernels take them (made once a state: its arrays never move)."""
        held = self._motions.get(id(state))
        if held is None or held[0] is not state:
            m = Motion()
            m.q = state.particle_q
            m.dq = state.particle_dq
            held = self._motions[id(state)] = (state, m)
        return held[1]

    def substep(self, substep: int, substeps: int, frame_dt: float, dt: float):
        """The kernels' :class:`~cloth_warp.kernels.verlet.Step` of substep ``substep`` of ``substeps``."""
        key = (substep, substeps, frame_dt, dt)
        step = self._steps.get(key)
        if step is None:
            step = self._steps[key] = make_step(substep_end(substep, substeps), frame_dt, dt)
        return step

    def variant(self) -> tuple:
        return (self.aero,)

    def parameters_changed(self, control):
        if control.has_wind and not self.aero:
            self.aero = True
            self._compile()

    def _compile(self):
        """Makes the kernels of the current variant (:meth:`variant`)."""

    def analyze(self, control, frame_dt: float, q):
        return stability.analyze(self.model, frame_dt, control=control, q=q)


class GatherSolver(_ExplicitSolver):
    """One fused launch a substep: forces gathered per particle, integration and collisions in one thread."""

    name = "gather"

    def __init__(self, model, control, *, layout: str = "auto"):
        super().__init__(model, control)
        _check_layout(layout)
        self.layout = "grid" if layout == "auto" and model.grid is not None else "rows"
        adjacency = grid_adjacency(model.device, model.grid) if self.layout == "grid" else rows_adjacency(model)
        self.terms = self._terms(adjacency, _SpringLists(model, control, empty=True).lists, control)
        self._compile()

    def _compile(self):
        self.kernel = step_gather_kernel(self.layout, self.bend_springs, self.has_bending, self.aero)

    def step(self, state_in, state_out, control, contacts, dt, *, substep=0, substeps=1):
        step = self.substep(substep, substeps, control.frame_dt, dt)
        launch_step_gather(self.kernel, self.terms, control, self.motion(state_in), step, self.motion(state_out))
        self.after_step(state_in, state_out, control, contacts, dt, substep=substep, substeps=substeps)

    def kernels(self):
        return [self.kernel.module]


class AtomicSolver(_ExplicitSolver):
    """The reference design: each stage of the substep (the springs, the wind's triangles, the particles) one
    launch, a thread an element, forces accumulated with atomics (:func:`~cloth_warp.kernels.verlet.substep_stages`,
    the serial frame's list)."""

    name = "atomic"
    deterministic = False

    def __init__(self, model, control, *, layout: str = "auto"):
        super().__init__(model, control)
        _check_layout(layout)
        self.layout = "springs"
        self.control = control
        self.springs = _SpringLists(model, control)
        self.terms = self._terms(grid_adjacency(model.device, None), self.springs.lists, control)
        self.particle_f = wp.zeros(model.particle_count, dtype=wp.vec3, device=model.device)
        """Force accumulator [N]: zero between substeps (the particle stage consumes it)."""
        self._compile()

    def _compile(self):
        self.stages = substep_stages(self.layout, bending=self.has_bending, aero=self.aero)

    def step(self, state_in, state_out, control, contacts, dt, *, substep=0, substeps=1):
        step = self.substep(substep, substeps, control.frame_dt, dt)
        motion_in, motion_out = self.motion(state_in), self.motion(state_out)
        launch_stages(self.stages, self.terms, control, motion_in, step, self.particle_f, motion_out)
        self.after_step(state_in, state_out, control, contacts, dt, substep=substep, substeps=substeps)

    def forces(self, state, dt: float):
        """The spring and bending forces [N] of ``state`` with substep ``dt`` (damping sees ``dq / dt``), and the
        wind's at the current frame's start, as numpy of shape (particle_count, 3): the substep's force stages
        (a frame of one substep), nothing integrated."""
        self.particle_f.zero_()
        motion = self.motion(state)
        forces_only = tuple(s for s in self.stages if s.space != PARTICLES)
        launch_stages(forces_only, self.terms, self.control, motion, make_step(1.0, dt, dt), self.particle_f, motion)
        if self.has_bending:
            launch_eval_bending(self.bending, self.control.params, motion, dt, self.particle_f)
        return self.particle_f.numpy()

    def parameters_changed(self, control):
        super().parameters_changed(control)
        self.springs.update(control)

    def kernels(self):
        return [stage_kernel(s).module for s in self.stages]


class SerialSolver(_ExplicitSolver):
    """A whole frame in one launch on Warp's CPU device (one thread): every spring once, plain additions."""

    name = "serial"
    devices = ("cpu",)

    def __init__(self, model, control, *, layout: str = "auto"):
        super().__init__(model, control)
        _check_layout(layout)
        self.layout = "grid" if layout == "auto" and model.grid is not None else "springs"
        grid = self.layout == "grid"
        # A grid's kernel uses the fixed neighbours: the spring lists (24 bytes a spring) are never made,
        # 84 bytes a particle of a 32^2 cloth instead of 221.
        self.springs = _SpringLists(model, control, empty=grid)
        adjacency = grid_adjacency(model.device, model.grid if grid else None)
        self.terms = self._terms(adjacency, self.springs.lists, control)
        self.particle_f = wp.zeros(model.particle_count, dtype=wp.vec3, device=model.device)
        """Force accumulator [N]: zero between substeps (the particle stage consumes it)."""
        self._stepper: GatherSolver | None = None
        self.control_prepares = control.prepares_substeps
        """Whether the colliders need work between substeps (animated meshes): the one-launch frame cannot stop."""
        self._compile()

    def _compile(self):
        self.kernel = frame_serial_kernel(self.layout, self.bend_springs, self.has_bending, self.aero)
        # The recorded frame launch, by (starting state, other state, substeps): packing its arguments (four
        # structs and three arrays) took 0.14 ms of a 1.4 ms frame at 32^2.
        self._launches: dict = {}

    def step(self, state_in, state_out, control, contacts, dt, *, substep=0, substeps=1):
        """One substep, used only while the solver has passes or detection runs between substeps (its frame
        kernel cannot stop there): the gather kernel on the CPU device, the same forces summed per particle."""
        if self._stepper is None:
            self._stepper = GatherSolver(self.model, control, layout="auto" if self.layout == "grid" else "rows")
        self._stepper.step(state_in, state_out, control, contacts, dt, substep=substep, substeps=substeps)
        self.after_step(state_in, state_out, control, contacts, dt, substep=substep, substeps=substeps)

    def fuses_frames(self, contacts) -> bool:
        # Rigid mesh colliders need their detection before the frame only, which this frame does itself.
        return not self.passes and not contacts.detects and not self.control_prepares

    def frame(self, state_a, state_b, control, contacts, substeps, frame_dt):
        self.control_prepares = control.prepares_substeps
        if not self.fuses_frames(contacts):
            return super().frame(state_a, state_b, control, contacts, substeps, frame_dt)
        control.prepare_substep(state_a, 0, substeps)
        key = (id(state_a), id(state_b), substeps, frame_dt)
        launch = self._launches.get(key)
        if launch is None:
            launch = self._launches[key] = launch_frame_serial(
                self.kernel, self.terms, control, state_a, state_b, self.particle_f, substeps, frame_dt
            )
        launch.launch()
        return state_b if substeps % 2 else state_a

    def parameters_changed(self, control):
        super().parameters_changed(control)
        if self._stepper is not None:
            self._stepper.parameters_changed(control)
        self.springs.update(control)

    def kernels(self):
        stepper = self.passes or self.model.mesh_colliders
        modules = [self.kernel.module, collide, *([step_gather_kernel(*self._gather_key()).module] if stepper else [])]
        return modules

    def _gather_key(self):
        return ("grid" if self.layout == "grid" else "rows", self.bend_springs, self.has_bending, self.aero)

"""An unconditionally stable integrator: backward Euler solved to a tolerance by vertex block descent with a
geometric multigrid correction (kernels in ``kernels/implicit.py``,
``kernels/vertex_energy.py``, ``kernels/energy.py``, ``kernels/multigrid/``).

Neither stiffness nor damping bounds its step: the springs, the bending operator and their damping are all
implicit, and so are the contacts (each collider an IPC log barrier within a contact band, with IPC's lagged
Coulomb friction; self-contact pairs a penalty with friction, every step bounded at the pairs' division planes as in
OGC) and, for cloths with ``max_strain``, the strain bounds (augmented Lagrangian terms): they are terms of the
energy every sweep lowers, not corrections after it. Each substep sweeps Gauss-Seidel over vertex colours (a grid's
vertices in 9 colours by ``(i mod 3, j mod 3)``, which share no spring and no bending stencil; other topologies
coloured greedily), each vertex one 3x3 Newton step with a line search on its energy; every two sweeps a coarse
correction (a Galerkin multigrid V-cycle on a grid cloth, or on a grid laid over a mesh cloth's flat rest shape; one
translation per cloth otherwise) takes out the smooth error the sweeps leave. It iterates until the residual (the
largest remaining local Newton step over the step's largest motion, both per vertex rest spacing) is below ``tolerance``
in every copy, at most ``iterations`` sweeps; ``convergence()`` reports the sweeps used and the residuals reached, and
steps that stopped at the cap are counted and warned about. Backward Euler damps: a mode of frequency ``w`` loses energy
by a factor ``1 / (1 + (w h)^2)`` a step, so fine, fast modes are damped away and a swinging cloth slows down more than
with the explicit solver at small steps.

``scheme = "bdf2"`` solves BDF2 instead, the same energy with the acceleration ``(2 x_{n+1} - 5 x_n + 4 x_{n-1} -
x_{n-2}) / h^2`` (second order; ``2 M / h^2`` for the inertia, the target ``x_n + (3 dq_n - dq_{n-1}) / 2 + g h^2 /
2``) and every damping's velocity ``(3 x_{n+1} - 4 x_n + x_{n-1}) / (2 h)``: its amplitude loss per step is about
``(w h)^4 / 2`` where backward Euler's is ``(w h)^2 / 2`` (0.005% against 0.5% at ``w h = 0.1``), and it is still
L-stable (every root of its recurrence within the unit circle at any ``w h``; a stiff mode is damped in a step). It
reads the state's ``particle_dq_prev``; a vertex that came in against a collider has the normal part of its history
set to its step's (without, BDF2 extrapolates the fall it had and a sheet dropped on a floor of restitution 0 bounced
0.22 m). Friction acts on the substep's slip as in backward Euler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from cloth_warp.errors import SceneError
from cloth_warp.kernels import implicit, implicit_serial, self_collide
from cloth_warp.kernels import multigrid as multigrid_kernels
from cloth_warp.kernels.energy import Air
from cloth_warp.kernels.implicit_types import Colors, ControlIn, Sizes, Solve, Substep, Sweeps
from cloth_warp.solvers.base import Solver, substep_end
from cloth_warp.solvers.implicit_setup import (
    greedy_colors,
    grid_colors,
    rest_spacing,
    self_contact_lists,
    strain_bounds,
)
from cloth_warp.solvers.multigrid import Multigrid
from cloth_warp.solvers.verlet import bending_rows, rows_adjacency

SCHEMES = {"bdf2": 2, "euler": 1}
"""The implicit integrator's time discretisations, by name: their order."""
DEFAULT_SCHEME = "euler"

DEFAULT_ITERATIONS = 200
"""Sweeps a substep at most (the cap)."""
DEFAULT_TOLERANCE = 3.0e-2
"""The residual a substep sweeps to: no vertex's remaining Newton correction larger than this fraction of the step's
largest motion (both per rest spacing; the motion counted as at least ``MOTION_FLOOR`` of it)."""


ROUND_ITERATIONS = 2
"""With self-contact, iterations between two detections within a substep: detection is repeated at the iterate, so the
bounds hold each round's motion, not the substep's (a cloth falling 16 mm a substep onto itself needs a range of
16 / 0.4 mm for one detection, which lists every 43 mm neighbour of a 24^2 sheet)."""
RANGE_MOTION = 2.5
"""A round's detection range: the pairs within this many times the last round's largest move (at least the
thickness' ``RANGE_THICKNESSES``, at most ``RANGE_CAP`` thicknesses)."""
RANGE_CAP = 3.0


# substeps = "auto": backward Euler damps a mode of angular frequency w by a factor exp(-w^2 h / 2) a second (its
# amplitude ratio per step is 1 / sqrt(1 + (w h)^2)); auto keeps that loss under SWING_LOSS for the slowest motion
# that matters, a swing of the cloth, w^2 = g / L with L its length: its largest extent, or, when it hangs from pins
# and that is shorter, how far it reaches from them (the farthest free particle's distance to its nearest pin: a
# clamped Cusick specimen's 6 cm skirt, not its 30 cm diameter). Faster modes are damped more: that is what makes
# the step stable, and what the summary line says.
SWING_LOSS = 0.05


@dataclass
class ImplicitReport:
    """What the implicit integrator's substep count rests on: accuracy, not stability, which never bounds it."""

    frame_dt: float
    iterations: int
    tolerance: float = DEFAULT_TOLERANCE
    swing_omega2: float = 0.0
    """``g / L`` [1/s^2] of the cloth's swing (0: no gravity)."""
    swing_length: float = 0.0
    """``L`` [m]: the cloth's largest extent, or its reach from its pins where that is shorter."""
    scheme: str = DEFAULT_SCHEME
    """``"euler"`` or ``"bdf2"``: the substeps are chosen by backward Euler's damping for both (BDF2 damps the swing far
    less at that step; what a fall's folds need is more than the swing shows, ``benchmarks/README.md``)."""

    @property
    def h_accurate(self) -> float:
        """Longest substep [s] at which backward Euler takes at most SWING_LOSS a second off the swing."""
        if self.swing_omega2 <= 0.0:
            return math.inf
        return 2.0 * -math.log(1.0 - SWING_LOSS) / self.swing_omega2

    @property
    def auto_substeps(self) -> int:
        return max(1, math.ceil(self.frame_dt / self.h_accurate * (1.0 - 1e-9)))

    @property
    def min_substeps(self) -> int:
        return 1

    h_max = math.inf

    def check(self, substeps: int, allow_unstable: bool = False):
        """Every substep count is stable."""

    def describe(self, substeps: int) -> str:
        h = self.frame_dt / substeps
        if self.scheme == "bdf2":
            method, loss = "BDF2", 1.0 - math.exp(-(self.swing_omega2**2) * h**3 / 2.0)
        else:
            method, loss = "backward Euler", 1.0 - math.exp(-self.swing_omega2 * h / 2.0)
        return (
            f"{substeps} substeps per frame (dt {h * 1e3:.4g} ms), implicit ({method} by vertex block descent, "
            f"swept until every remaining correction is within {self.tolerance:g} of the step's motion, at most "
            f"{self.iterations} sweeps a substep): no stability "
            f"limit; its damping takes {loss * 100:.2g}% a second off a swing of the cloth ({self.swing_length:.3g} m "
            f"long; auto keeps backward Euler's under {SWING_LOSS * 100:g}%)"
        )


@dataclass
class Convergence:
    """How the implicit solve converged so far (every batch copy together): :meth:`ImplicitSolver.convergence`."""

    steps: int
    """Substeps solved (summed over the copies)."""
    sweeps: int
    """Sweeps they took."""
    capped: int
    """Substeps that stopped at the cap (``iterations``) with the residual above the tolerance."""
    last_sweeps: int
    """Most sweeps a copy took in the last substep."""
    last_residual: float
    """Largest residual a copy's last substep ended with."""
    worst_residual: float
    """Largest residual any substep ended with."""
    tolerance: float
    max_sweeps: int

    @property
    def mean_sweeps(self) -> float:
        """Sweeps a substep on average."""
        return self.sweeps / self.steps if self.steps else 0.0

    def describe(self) -> str:
        """One line for a run's summary."""
        capped = f", {self.capped} at the cap of {self.max_sweeps}" if self.capped else ""
        return (
            f"implicit solve: {self.mean_sweeps:.1f} sweeps a substep on average{capped}, residual (remaining "
            f"correction over the step's motion) at most {self.worst_residual:.2g} (tolerance {self.tolerance:g})"
        )


@dataclass
class _Positions:
    """Positions and moves as detection reads a state's: ``particle_q`` and ``particle_dq``."""

    particle_q: wp.array
    particle_dq: wp.array


def _settings(iterations, tolerance, scheme) -> tuple[int, float, str]:
    """The solver's settings, checked: a bad one is a SceneError naming it."""
    if isinstance(iterations, bool) or int(iterations) < 1:
        raise SceneError("iterations", f"must be >= 1, got {iterations!r}")
    if isinstance(tolerance, bool) or not (float(tolerance) > 0.0 and math.isfinite(float(tolerance))):
        raise SceneError("tolerance", f"must be a number > 0, got {tolerance!r}")
    if scheme not in SCHEMES:
        raise SceneError("scheme", f"must be one of {', '.join(repr(s) for s in SCHEMES)}, got {scheme!r}")
    return int(iterations), float(tolerance), scheme


class ImplicitSolver(Solver):
    """Backward Euler by vertex block descent, each substep swept to a tolerance: stable at any stiffness, damping
    and step, with colliders, friction and strain bounds inside the solve.

    Args:
        iterations: sweeps a substep at most (the cap).
        tolerance: the residual a substep sweeps to (see :mod:`cloth_warp.kernels.implicit`).
        multigrid: on a grid cloth, correct the smooth error between sweeps on coarser grids
            (:mod:`cloth_warp.kernels.multigrid`); off, the sweeps alone (the benchmarks compare the two).
        scheme: ``"euler"`` (backward Euler) or ``"bdf2"`` (the second-order backward difference, from the state's
            two steps of history: ``SCHEMES``).
    """

    name = "implicit"
    inside = frozenset({"strain_limit", "self_collision"})

    def __init__(
        self,
        model,
        control,
        *,
        layout: str = "auto",
        iterations: int = DEFAULT_ITERATIONS,
        tolerance: float = DEFAULT_TOLERANCE,
        multigrid: bool = True,
        scheme: str = DEFAULT_SCHEME,
    ):
        super().__init__(model, control)
        self.iterations, self.tolerance, self.scheme = _settings(iterations, tolerance, scheme)
        self.order = SCHEMES[scheme]
        """1: backward Euler; 2: BDF2 (``kernels/implicit_types.py``, ``Substep.order``)."""
        self.swing_length = swing_length(model)  # the model's alone: once, not at every set() that re-runs analyze
        self.layout = "rows"
        d = self.device
        self.adjacency = rows_adjacency(model)
        self.bending = bending_rows(model)
        self.limits = strain_bounds(model, d)
        self.color_sets = self._colors(model)
        self.colors = Colors()
        offsets = np.concatenate([[0], np.cumsum([len(c) for c in self.color_sets])]).astype(np.int32)
        self.colors.offsets = wp.array(offsets, dtype=int, device=d)
        self.colors.vertex = wp.array(np.concatenate(self.color_sets).astype(np.int32), dtype=int, device=d)
        worlds = model.world_count
        self.color_items = [len(c) * worlds for c in self.color_sets]
        """Items of each colour's sweep stage (threads of its launch)."""
        self.colors.items = wp.array(np.array(self.color_items, dtype=np.int32), dtype=int, device=d)
        s = self.solve = Solve()
        s.spacing = wp.array(rest_spacing(model), dtype=float, device=d)
        s.residual = wp.zeros(worlds, dtype=float, device=d)
        s.motion = wp.zeros(worlds, dtype=float, device=d)
        s.violation = wp.zeros(worlds, dtype=float, device=d)
        s.active = wp.zeros(worlds, dtype=int, device=d)
        s.sweeps = wp.zeros(worlds, dtype=int, device=d)
        s.remaining = wp.zeros(2, dtype=int, device=d)
        s.counters = wp.zeros((worlds, 4), dtype=int, device=d)
        s.reached = wp.zeros((worlds, 2), dtype=float, device=d)
        s.load = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)
        s.tolerance = self.tolerance
        s.max_sweeps = self.iterations
        self.y = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)
        """The inertial target of the substep, a displacement from its start [m] (scratch)."""
        self.u = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)
        """The iterate's displacement from the substep's start [m] (scratch, beside the iterate's positions)."""
        self.air = Air()
        """The wind's terms of the substep (written at its start; allocated once a copy has wind)."""
        self._air_arrays(control.has_wind)
        self.control_prepares = control.prepares_substeps
        """Whether the colliders need work between substeps (animated meshes): the one-launch frame cannot stop."""
        self.has_limits = self.limits.edges_per_world + self.limits.tethers_per_world > 0
        adjacency_rows = (self.adjacency.offsets.numpy(), self.adjacency.neighbor.numpy())
        limit_rows = (self.limits.offsets.numpy(), self.limits.other.numpy()) if self.limits.edges_per_world else None
        self.multigrid = Multigrid(model, adjacency_rows, limit_rows, enabled=multigrid)
        self.multigrid.hierarchy.load = s.load
        """The grid cloth's coarse grids (none for any other world: its sweeps go without a coarse correction)."""
        span = max(model.particle_count, worlds, self.limits.edge_lambda.shape[0], self.limits.tether_lambda.shape[0])
        limit_items = self.limits.edges_per_world * worlds + model.particle_count if self.has_limits else 0
        self.sizes = Sizes(0, 0, 0, 0, 0)
        """Item counts of the substep's stages (``kernels/implicit.py``: by ``SPAN``, ``PARTICLES``, ...)."""
        for index, size in (
            (implicit.SPAN, span),
            (implicit.PARTICLES, model.particle_count),
            (implicit.WORLDS, worlds),
            (implicit.LIMIT_ITEMS, limit_items),
            (implicit.ONE, 1),
        ):
            self.sizes[index] = size
        self.self_contacts = self_contact_lists(d)
        """The self-contact pairs the sweeps see (disabled until :meth:`bind` gives a detection)."""
        self.detection = None
        self.serial = not d.is_cuda
        """On the CPU device (one thread) a frame, or while detection runs between substeps a substep, is one
        launch (``implicit_frame_serial``, ``implicit_substep_serial``: the same bits as the launches a stage each),
        recorded once per buffer pair and substep count."""
        self._launches: dict = {}

    def _air_arrays(self, enabled: bool):
        n = self.model.particle_count if enabled else 1
        self.air.enabled = int(enabled)
        self.air.c = wp.zeros(n, dtype=wp.mat33, device=self.device)
        self.air.b = wp.zeros(n, dtype=wp.vec3, device=self.device)

    def variant(self) -> tuple:
        return (self.air.enabled,)

    def parameters_changed(self, control):
        if control.has_wind and not self.air.enabled:
            # The wind's terms come in: the recorded launches hold the struct without them.
            self._air_arrays(True)
            self._launches.clear()

    def fuses_frames(self, contacts) -> bool:
        # Rigid mesh colliders need their detection before the frame only, which the fused frame does first.
        return not self.passes and not contacts.detects and not self.control_prepares

    @staticmethod
    def _colors(model):
        if model.grid is not None:
            return grid_colors(*model.grid.resolution)
        pairs = [model.springs_local.astype(np.int64)]
        if model.bending is not None:
            offsets, neighbor = model.bending[0], model.bending[1]
            rows = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
            pairs.append(np.stack([rows, neighbor], 1))
        return greedy_colors(model.particles_per_world, np.concatenate(pairs))

    def bind(self, contacts):
        """Takes the self-contact pairs of ``contacts`` into the sweeps (their energy and bound), when it detects
        them: allocates the per-vertex pair lists (before any capture)."""
        if contacts.self_contact is not None:
            self.detection = contacts.self_contact
            self.self_contacts = self_contact_lists(self.device, self.detection)
            contacts.solver_detects = True
            self._motion = wp.zeros(self.model.particle_count, dtype=wp.vec3, device=self.device)
            """Each vertex's move since the last detection (scratch: the next detection's range)."""

    def _detect(self, control, q, motion, first: bool):
        """Detection at positions ``q`` (the substep's start, or the iterate between rounds), its range widened by
        ``motion`` (the last substep's or round's moves), then each vertex's pairs, the copies' common motion (the
        first detection: of the first guesses ``u``, already out of the colliders; later ones: none, the rounds'
        moves are the vertices' own) and the pairs' division planes. Not of the inertial targets ``y``: a cloth falling
        onto a sphere proposes to fall on through it, the common motion was the fall, and the vertices the sphere
        stopped sat that far from their bounds' centres (in a ball of the detection's reach): cotton at 16^2 dropped
        at one substep a frame stretched 9.6% at the impact, 0.19% without self-collision."""
        det, sc, d = self.detection, self.self_contacts, self.device
        lists = sc.lists
        det.detect(_Positions(q, motion), control, 0.0, RANGE_MOTION, RANGE_CAP)
        sc.pairs.count.zero_()
        slots = sc.pairs.vt_slots + det.edge_count * det.capacity
        wp.launch(self_collide.list_vertex_pairs, dim=slots, inputs=[det.topology, lists, det.particle_count],
                  outputs=[sc.pairs], device=d)  # fmt: skip
        wp.launch(self_collide.sort_vertex_pairs, dim=det.particle_count, inputs=[sc.pairs], device=d)
        if first:
            wp.launch(self_collide.bound_proposed, dim=det.particle_count, inputs=[control.params, self.u, lists],
                      device=d)  # fmt: skip
            wp.launch(self_collide.common_displacement, dim=self.model.world_count, inputs=[lists], device=d)
        else:
            lists.ref.zero_()
        wp.launch(self_collide.note_planes, dim=slots, inputs=[det.topology, q, sc.pairs, lists], device=d)

    def _redetect(self, control, x):
        """Between two rounds of sweeps: detection at the iterate ``x``."""
        wp.launch(implicit.round_motion, dim=self.model.particle_count,
                  inputs=[self.self_contacts.lists.q_det, x, self._motion], device=self.device)  # fmt: skip
        self._detect(control, x, self._motion, first=False)

    # ------------------------------------------------------------------------------------------------
    # One substep: the stage tables of kernels/implicit.py, launched (CUDA; on the CPU for the tests that compare the
    # two forms) or in one thread (kernels/implicit_serial.py, generated from the same tables).

    def _sweeps(self) -> Sweeps:
        """The model side of the stages' arguments, as the solver holds it now (self-contact comes with :meth:`bind`,
        the wind's arrays with the first wind)."""
        m = Sweeps()
        m.adjacency, m.bending, m.limits, m.colors = self.adjacency, self.bending, self.limits, self.colors
        m.sc, m.air, m.solve = self.self_contacts, self.air, self.solve
        return m

    @staticmethod
    def _control_in(control) -> ControlIn:
        c = ControlIn()
        c.params, c.colliders, c.handles, c.forces = control.params, control.colliders, control.handles, control.forces
        return c

    def _substep(self, state_in, state_out, alpha: float, dt: float, frame_dt: float) -> Substep:
        s = Substep()
        s.x_n, s.dq_n, s.dq_p, s.y, s.u = (
            state_in.particle_q, state_in.particle_dq, state_in.particle_dq_prev, self.y, self.u
        )  # fmt: skip
        s.x, s.dq_out, s.dq_p_out = state_out.particle_q, state_out.particle_dq, state_out.particle_dq_prev
        s.order = self.order
        s.dt, s.alpha, s.frame_dt = float(dt), float(alpha), float(frame_dt)
        s.sizes = self.sizes
        return s

    def _launch(self, stages, m, c, s, control, state_in, x):
        """The stages in turn, a launch each (a sweep stage: one a colour)."""
        for stage in stages:
            if stage is implicit.CORRECTION:
                if self.multigrid.corrects:
                    self.multigrid.correction(self, control, state_in, s.alpha, s.dt, x)
            elif stage.size == implicit.COLOR:
                for color, items in enumerate(self.color_items):
                    wp.launch(stage.kernel, dim=items, inputs=[m, c, s, color], device=self.device)
            elif self.sizes[stage.size] > 0:
                wp.launch(stage.kernel, dim=self.sizes[stage.size], inputs=[m, c, s], device=self.device)

    def step(self, state_in, state_out, control, contacts, dt, *, substep=0, substeps=1):
        n = self.model.particle_count
        if n == 0:
            return
        alpha = substep_end(substep, substeps)
        if self.detection is None and self.serial:
            self._serial_substep(state_in, state_out, control, alpha, dt, begin=True, rounds=0, end=True)
        else:
            q_out = state_out.particle_q
            m, c = self._sweeps(), self._control_in(control)
            s = self._substep(state_in, state_out, alpha, dt, control.frame_dt)
            self._launch(implicit.BEGIN, m, c, s, control, state_in, q_out)
            if self.detection is not None:
                self._detect(control, state_in.particle_q, state_in.particle_dq, first=True)
                wp.launch(implicit.bound_start, dim=n, inputs=[self.self_contacts, control.params],
                          outputs=[q_out, self.u], device=self.device)  # fmt: skip
            if self.serial:
                # Rounds of sweeps in one launch each, detection between them, until every copy has converged.
                while True:
                    self._serial_substep(state_in, state_out, control, alpha, dt, begin=False, rounds=ROUND_ITERATIONS,
                                         end=False)  # fmt: skip
                    if int(self.solve.remaining.numpy()[0]) == 0:
                        break
                    self._redetect(control, q_out)
                self._serial_substep(state_in, state_out, control, alpha, dt, begin=False, rounds=-1, end=True)
            else:

                def iteration():
                    self._launch(implicit.ITERATION, m, c, s, control, state_in, q_out)

                def round_():
                    # With self-contact: ROUND_ITERATIONS iterations (those after a copy converged do nothing), then
                    # detection at the iterate for the next round.
                    for _ in range(ROUND_ITERATIONS):
                        iteration()
                    self._redetect(control, q_out)

                wp.capture_while(self.solve.remaining, round_ if self.detection is not None else iteration)
                self._launch(implicit.END, m, c, s, control, state_in, q_out)
        self.after_step(state_in, state_out, control, contacts, dt, substep=substep, substeps=substeps)

    def _serial_substep(self, state_in, state_out, control, alpha, dt, *, begin: bool, rounds: int, end: bool):
        key = ("substep", id(state_in), id(state_out), id(control), begin, rounds, end)
        launch = self._launches.get(key)
        s = self._substep(state_in, state_out, alpha, dt, control.frame_dt)
        if launch is None:
            launch = self._launches[key] = wp.launch(
                implicit_serial.implicit_substep_serial,
                dim=1,
                inputs=[self._sweeps(), self._control_in(control), s, self.multigrid.hierarchy, int(begin),
                        int(rounds), int(end)],
                device=self.device,
                record_cmd=True,
            )  # fmt: skip
        launch.set_param_by_name("s", s)
        launch.launch()

    def frame(self, state_a, state_b, control, contacts, substeps, frame_dt):
        self.control_prepares = control.prepares_substeps
        if not self.serial or not self.fuses_frames(contacts):
            return super().frame(state_a, state_b, control, contacts, substeps, frame_dt)
        control.prepare_substep(state_a, 0, substeps)
        key = (id(state_a), id(state_b), id(control), substeps, frame_dt)
        if key not in self._launches:
            # The substep from the frame's buffers into the others, and back; the kernel sets each one's dt and alpha.
            steps = [self._substep(a, b, 0.0, 0.0, frame_dt) for a, b in ((state_a, state_b), (state_b, state_a))]
            steps = wp.array(steps, dtype=Substep, device=self.device)
            launch = wp.launch(
                implicit_serial.implicit_frame_serial,
                dim=1,
                inputs=[self._sweeps(), self._control_in(control), self.multigrid.hierarchy, steps, substeps],
                device=self.device,
                record_cmd=True,
            )
            self._launches[key] = (launch, steps)  # the steps' array lives as long as the launch that reads it
        self._launches[key][0].launch()
        return state_b if substeps % 2 else state_a

    def kernels(self):
        return [implicit, multigrid_kernels] + ([implicit_serial] if self.serial else [])

    # ------------------------------------------------------------------------------------------------
    # Reports.

    def convergence(self) -> Convergence:
        """The sweeps the substeps so far took and the residuals they reached (reads the device)."""
        counters = self.solve.counters.numpy()
        reached = self.solve.reached.numpy()
        return Convergence(
            steps=int(counters[:, 0].sum()),
            sweeps=int(counters[:, 1].sum()),
            capped=int(counters[:, 2].sum()),
            last_sweeps=int(counters[:, 3].max()) if len(counters) else 0,
            last_residual=float(reached[:, 0].max()) if len(reached) else 0.0,
            worst_residual=float(reached[:, 1].max()) if len(reached) else 0.0,
            tolerance=self.tolerance,
            max_sweeps=self.iterations,
        )

    def counters(self) -> dict:
        return {"counters": self.solve.counters.numpy().tolist(), "reached": self.solve.reached.numpy().tolist()}

    def restore_counters(self, counters: dict):
        worlds = self.model.world_count
        self.solve.counters.assign(np.array(counters.get("counters", np.zeros((worlds, 4))), np.int32))
        self.solve.reached.assign(np.array(counters.get("reached", np.zeros((worlds, 2))), np.float32))

    @property
    def notes(self) -> list[str]:
        """What is known before the run (``Simulator.notes``): a flat mesh cloth without a useful coarse grid
        (:attr:`Multigrid.note`)."""
        return [self.multigrid.note] if self.multigrid.note else []

    def warning(self) -> str | None:
        """A line for the run's summary when substeps stopped at the cap, else None."""
        c = self.convergence()
        if not c.capped:
            return None
        return (
            f"the implicit solve stopped at its cap ({c.max_sweeps} sweeps) in {c.capped} of {c.steps} substeps with "
            f"the residual above {c.tolerance:g} (at most {c.worst_residual:.2g}): raise iterations, or the "
            "substeps, for those"
        )

    def analyze(self, control, frame_dt, q):
        return implicit_report(
            self.model, control, frame_dt, self.iterations, self.tolerance, self.swing_length, scheme=self.scheme
        )


def swing_length(model) -> float:
    """``L`` [m] of the cloth's swing: its largest extent, or its reach from its pins where that is shorter
    (:func:`reach_from_pins`), in its initial shape (world 0's)."""
    x = model.initial_q.reshape(model.world_count, -1, 3)[0] if len(model.initial_q) else np.zeros((0, 3))
    extent = float(np.ptp(x, axis=0).max()) if len(x) else 0.0
    pinned = model.pinned[: len(x)]
    return min(extent, reach_from_pins(x, pinned)) if pinned.any() and not pinned.all() else extent


def implicit_report(
    model,
    control,
    frame_dt: float,
    iterations: int,
    tolerance: float,
    length: float | None = None,
    scheme: str = DEFAULT_SCHEME,
) -> ImplicitReport:
    """What the implicit integrator's substep count rests on for ``model`` (its initial shape) and ``control`` (its
    gravity): the swing of the cloth, ``g / L``, with ``L`` its :func:`swing_length` (given as ``length`` where it is
    known already). It needs no solver: a sharded batch's plan asks it without building one
    (``cloth_warp/scaleout/plan.py``)."""
    if length is None:
        length = swing_length(model)
    g = float(np.linalg.norm(control.gravity_host, axis=1).max()) if len(control.gravity_host) else 0.0
    omega2 = g / length if length > 0.0 else 0.0
    return ImplicitReport(
        frame_dt=frame_dt,
        iterations=iterations,
        tolerance=tolerance,
        swing_omega2=omega2,
        swing_length=length,
        scheme=scheme,
    )


REACH_SAMPLES = 65536
"""At most this many free particles are measured for :func:`reach_from_pins` (evenly strided; fewer only shorten
the reach, which means more substeps, never fewer)."""


def reach_from_pins(x: np.ndarray, pinned: np.ndarray) -> float:
    """How far a cloth reaches from its pins [m]: the largest distance from a free particle to its nearest pinned one
    (straight, in its initial shape), in float64, in blocks of particles."""
    pins = np.asarray(x[pinned], np.float64)
    free = np.asarray(x[~pinned], np.float64)
    free = free[:: max(1, math.ceil(len(free) / REACH_SAMPLES))]
    block = max(1, 4_000_000 // max(len(pins), 1))
    reach = 0.0
    for start in range(0, len(free), block):
        d2 = ((free[start : start + block, None, :] - pins[None, :, :]) ** 2).sum(axis=2)
        reach = max(reach, float(np.sqrt(d2.min(axis=1).max())))
    return reach

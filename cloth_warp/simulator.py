"""The driver: frames, buffer rotation, CUDA graph capture, the bad-state check, time, and live parameters.

Each frame the solver advances ``states[cur]`` using ``states[1 - cur]`` as its other buffer, and the driver
records which one holds the result instead of copying. On CUDA a frame (the solver's launches and the bad-state
check) is captured once into a graph per starting buffer and replayed; a change of the substep count recaptures.
The live parameters are the :class:`~cloth_warp.control.Control`'s: ``set`` changes one in the host mirror, uploads
it into the same device arrays, and re-runs the stability analysis where the change can move the limit.
Nothing here depends on which solver runs (:func:`cloth_warp.solvers.make_solver` picks it, once).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ._warp import init_warp_quietly
from .builder import ModelBuilder
from .contacts import Contacts
from .control import ControlSnapshot
from .errors import SceneError, SimulationError
from .forces import AERO_DEFAULTS
from .kernels import guard, linalg, mesh_query
from .kernels.guard import launch_find_bad_particle
from .model import SPRING_KINDS, Model, set_per_world
from .results import SimulatorResults
from .scene import Scene
from .self_collision import SelfCollision
from .solvers import METHODS, make_solver
from .stability import MAX_SUBSTEPS, choose_substeps
from .strain import StrainLimit

_NO_BAD = np.iinfo(np.int32).max
# A frame that runs away is redone from its start with twice the substeps, at most this many times.
MAX_REDO = 3


def resolve_device(name: str | None = "auto", *, verbose: bool = False):
    """The Warp device for ``name``: ``"auto"`` is CUDA when present, else CPU.

    Initialises Warp on first use, quietly unless ``verbose``: no greeting, no line per module loaded, and
    not the line Warp's native library prints on a machine without a CUDA driver ("Warp CUDA warning: Could
    not find or load the NVIDIA CUDA driver"), which no Warp setting turns off: it is written straight to
    file descriptor 2 from C, so it is caught there while ``wp.init()`` runs and every other line is passed on.

    Raises:
        SceneError: the device is unknown or not present on this machine.
    """
    if verbose:
        wp.init()
    else:
        init_warp_quietly()
    if name is None or name == "auto":
        return wp.get_device("cuda:0" if wp.get_cuda_device_count() > 0 else "cpu")
    if name == "cpu":
        return wp.get_device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        count = wp.get_cuda_device_count()
        if count == 0:
            raise SceneError("device", f'{name!r} was asked for, but this machine has no CUDA device (use "cpu")')
        index = 0 if name == "cuda" else name[5:]
        if not str(index).isdigit() or int(index) >= count:
            raise SceneError("device", f"{name!r} does not exist; this machine has cuda:0 to cuda:{count - 1}")
        return wp.get_device(f"cuda:{int(index)}")
    raise SceneError("device", f'unknown device {name!r}; use "auto", "cpu", "cuda" or "cuda:N"')


@dataclass
class Snapshot:
    """Everything a run needs to continue exactly where it was (see :meth:`Simulator.snapshot`)."""

    particle_q: np.ndarray
    """Positions [m], shape (particle_count, 3)."""
    particle_dq: np.ndarray
    """Displacements over the last substep [m], shape (particle_count, 3)."""
    frame: int
    time: float
    substeps: int
    control: ControlSnapshot
    counters: dict = field(default_factory=dict)
    """What the run has counted so far (:meth:`Simulator.counters`): frames redone, the passes' counters."""
    particle_dq_prev: np.ndarray | None = None
    """Displacements over the substep before the last [m] (None: as ``particle_dq``, a steady motion)."""


def _state_arrays(state) -> tuple:
    """What a state holds, in order: positions, displacement, the displacement before it."""
    return state.particle_q, state.particle_dq, state.particle_dq_prev


def _add_passes(solver, model, contacts: Contacts):
    """The corrections after every substep that the model and the options ask for and the solver does not take
    inside its iterations (``Solver.inside``), in order: strain limiting (cloths with ``max_strain``), then self-
    and cloth-cloth collision (``self_collision``), last because it is what keeps layers from crossing, so nothing
    may move them after it."""
    if model.strain_edges is not None and "strain_limit" not in solver.inside:
        solver.add_pass(StrainLimit(model))
    if contacts.self_contact is not None and "self_collision" not in solver.inside:
        solver.add_pass(SelfCollision(contacts.self_contact))


class Simulator(SimulatorResults):
    """Simulates a :class:`~cloth_warp.model.Model` frame by frame.

    Args:
        model: the cloths and colliders, on their device.
        fps: output frames per second [1/s].
        substeps: substeps per frame, or ``"auto"`` (enough for the stability limit, with margin).
        gravity: gravitational acceleration [m/s^2], for every world.
        drag: air drag rate [1/s].
        allow_unstable: accept an explicit ``substeps`` beyond the stability limit.
        use_graph: capture a frame in a CUDA graph (CUDA devices only).
        deterministic: refuse a solver that is not bitwise reproducible run to run (``atomic``).
        per_world: parameter path -> one value per world (a batch's ``vary``), applied before the
            stability analysis, so the substeps follow the stiffest copy.
        method: the solver (:data:`cloth_warp.solvers.SOLVERS`): ``"gather"`` (one fused launch a substep),
            ``"serial"`` (CPU: a whole frame in one launch), ``"atomic"`` (the reference design), or ``"auto"``:
            ``gather`` on CUDA, ``serial`` on the CPU. All compute the same forces.
        layout: how the solver reads the springs: ``"auto"`` (an implicit grid where the world is one uniform
            grid cloth) or ``"rows"`` (always lists).
        integrator: ``"verlet"`` (explicit position Verlet, bounded by its stability limit) or ``"implicit"``
            (backward Euler, stable at any step; ``method`` is then ``"implicit"``).
        iterations: most vertex block descent sweeps a substep of the implicit integrator (default 200).
        tolerance: the residual the implicit integrator sweeps each substep to (default 0.03, relative to the
            step's motion; see :mod:`cloth_warp.solvers.implicit`).
        scheme: the implicit integrator's time discretisation, ``"euler"`` (backward Euler, the default) or
            ``"bdf2"`` (second order, less damping; :mod:`cloth_warp.solvers.implicit`).
        self_collision: every cloth collides with itself and the other cloths of its batch copy
            (:class:`~cloth_warp.self_collision.SelfCollision`).
        redo: redo a frame that turns non-finite or runs away from its start with twice the substeps (up to
            ``MAX_REDO`` times), keeping the higher count (:meth:`step`); default: with ``substeps="auto"`` only.
        wind: wind velocity [m/s] of every world (:class:`cloth_warp.forces.Aerodynamics`; zero: no wind force).
        aerodynamics: the wind's settings (:data:`cloth_warp.forces.AERO_DEFAULTS`' keys).
    """

    METHODS = METHODS

    def __init__(
        self,
        model: Model,
        *,
        fps: float = 60.0,
        substeps: int | str = "auto",
        gravity=(0.0, -9.8, 0.0),
        drag: float = 0.0,
        allow_unstable: bool = False,
        use_graph: bool = True,
        method: str = "auto",
        per_world: dict | None = None,
        deterministic: bool = False,
        layout: str = "auto",
        integrator: str = "verlet",
        iterations: int | None = None,
        tolerance: float | None = None,
        scheme: str | None = None,
        self_collision: bool = False,
        redo: bool | None = None,
        wind=(0.0, 0.0, 0.0),
        aerodynamics: dict | None = None,
    ):
        self.model = model
        self.device = model.device
        self.fps = float(fps)
        self.frame_dt = 1.0 / self.fps
        self.allow_unstable = allow_unstable
        self.use_graph = use_graph and self.device.is_cuda
        self.control = model.control(
            gravity=gravity, drag=drag, frame_dt=self.frame_dt, wind=wind, aerodynamics=aerodynamics
        )
        options = {"layout": layout, "iterations": iterations, "tolerance": tolerance, "scheme": scheme}
        options = {k: v for k, v in options.items() if v is not None}
        self.solver = make_solver(
            method, model, self.control, integrator=integrator, deterministic=deterministic, **options
        )
        self.contacts = Contacts(model, self.control, self_collision=self_collision)
        """What detection finds before each substep (:class:`~cloth_warp.contacts.Contacts`)."""
        self.solver.bind(self.contacts)
        _add_passes(self.solver, model, self.contacts)
        self.states = [model.state(), model.state()]
        self.cur = 0
        self.frame = 0
        self.time = 0.0
        self._graphs: dict[int, tuple] = {}
        self._checks: dict[int, object] = {}
        self._first_bad = wp.full(1, _NO_BAD, dtype=int, device=self.device)

        set_per_world(self.control, per_world)
        self._upload()

        self._requested_substeps = substeps
        self.redo = substeps == "auto" if redo is None else bool(redo)
        self.redone: list[tuple[int, int, int]] = []
        """Frames redone with more substeps (:meth:`step`): (frame, substeps before, after), in order."""
        self._substeps_factor = 1
        self.substeps = 0
        self.report = self._analyze()
        self._set_substeps(self._pick_substeps(self.report))
        self.states[0].set_velocity(model.initial_velocity, self.dt)

    @property
    def method(self) -> str:
        """The name of the solver in use."""
        return self.solver.name

    @classmethod
    def from_scene(cls, scene: Scene, *, device=None, worlds: int = 1, **kwargs) -> Simulator:
        """Builds the model of ``scene`` on ``device`` (default: the scene's) and a simulator for it."""
        sim = scene.simulation
        dev = resolve_device(device if device is not None else sim.device)
        if worlds == 1 and scene.batch is not None:
            worlds = scene.batch.count
        model = ModelBuilder.from_scene(scene).finalize(dev, worlds=worlds)
        options = dict(
            fps=sim.fps,
            substeps=sim.substeps,
            gravity=sim.gravity,
            drag=sim.drag,
            allow_unstable=sim.allow_unstable,
            deterministic=sim.deterministic,
            integrator=sim.integrator,
            iterations=sim.iterations,
            tolerance=sim.tolerance,
            scheme=sim.scheme,
            self_collision=sim.self_collision,
            wind=sim.wind,
            aerodynamics={k: getattr(sim, k) for k in AERO_DEFAULTS},
        )
        if scene.batch is not None and scene.batch.vary:
            if worlds != scene.batch.count:
                raise SceneError(
                    "batch.count", f"the scene varies values over {scene.batch.count} copies, not {worlds}"
                )
            options["per_world"] = scene.batch.vary
        options.update(kwargs)
        return cls(model, **options)

    # ------------------------------------------------------------------------------------------------
    # Substeps and stability.

    @property
    def dt(self) -> float:
        """Substep length [s]."""
        return self.frame_dt / self.substeps

    @property
    def state(self):
        """The current state (after the last completed frame)."""
        return self.states[self.cur]

    def _analyze(self):
        return self.solver.analyze(self.control, self.frame_dt, self.state.particle_q)

    def _pick_substeps(self, report) -> int:
        # A frame redone with more substeps raised the count for the rest of the run: the factor stays.
        return choose_substeps(report, self._requested_substeps, self.allow_unstable, self._substeps_factor)

    def _set_substeps(self, n: int):
        if n == self.substeps:
            return
        if self.substeps:
            # Keep velocities: the state stores displacements per substep (and the one before, the same way).
            for s in self.states:
                for dq in (s.particle_dq, s.particle_dq_prev):
                    wp.launch(
                        linalg.scale_vec3,
                        dim=self.model.particle_count,
                        inputs=[dq, self.substeps / n],
                        outputs=[dq],
                        device=self.device,
                    )
        self.substeps = n
        self._graphs.clear()
        self._checks.clear()

    def warnings(self, *, notes: bool = True) -> list[str]:
        """What the run should be told: what :meth:`notes` knows before it starts (``notes=False``: not those), then
        what went wrong so far and was handled (reads the device): frames that ran away and were redone with more
        substeps (:meth:`step`), and what the solver and the corrections after every substep report, e.g. implicit
        substeps that stopped at the sweep cap above the tolerance, frames where strain limiting stopped at its cap
        with an edge still past ``max_strain``."""
        sources = [self.solver, *self.solver.passes]
        reported = [w for p in sources for w in ([p.warning()] if hasattr(p, "warning") else []) if w]
        return (self.notes() if notes else []) + ([self._redo_warning()] if self.redone else []) + reported

    def notes(self) -> list[str]:
        """What the model as built cannot give of what the scene asked, known before the run: the solver's own (a
        flat mesh cloth without a useful coarse grid)."""
        return list(getattr(self.solver, "notes", ()))

    def convergence(self):
        """How the implicit solve converged so far (:class:`cloth_warp.solvers.implicit.Convergence`: substeps,
        sweeps, the residuals reached, substeps at the cap; reads the device), or None for an explicit solver."""
        return self.solver.convergence()

    def _redo_warning(self) -> str:
        first, before, _ = self.redone[0]
        frames = sorted({f for f, _, _ in self.redone})
        which = f"frame {frames[0]}" if len(frames) == 1 else f"{len(frames)} frames (first {frames[0]})"
        return (
            f"{which} ran away at {before} substeps a frame and "
            + ("was" if len(frames) == 1 else "were")
            + f" redone from the start with twice the substeps; the run went on at {self.substeps} substeps a "
            f"frame from frame {first} (the substep count estimated at the start was too few for the state the run "
            "reached)"
        )

    def substeps_summary(self) -> str:
        """The substeps a frame now, and from what they were raised where frames were redone."""
        if not self.redone:
            return f"{self.substeps} substeps/frame"
        frame, before, _ = self.redone[0]
        return f"{self.substeps} substeps/frame (raised from {before} at frame {frame})"

    def counters(self) -> dict:
        """What the run has counted so far, as plain numbers (saved in snapshots and checkpoints, so a resumed run
        reports them): ``redone`` (:attr:`redone`), ``substeps_factor``, per pass with a ``counters()`` method
        (e.g. strain limiting's capped frames) its counters under ``passes`` by the pass's name, and the solver's
        (the implicit solve's substeps, sweeps and residuals) under ``solver``."""
        passes = {p.name: p.counters() for p in self.solver.passes if hasattr(p, "counters")}
        return {
            "redone": [list(r) for r in self.redone],
            "substeps_factor": self._substeps_factor,
            "passes": passes,
            "solver": self.solver.counters(),
        }

    def restore_counters(self, counters: dict):
        """Sets what :meth:`counters` returned (missing entries count zero)."""
        self.redone = [(int(f), int(a), int(b)) for f, a, b in counters.get("redone", [])]
        self._substeps_factor = int(counters.get("substeps_factor", 1))
        saved = counters.get("passes", {})
        for p in self.solver.passes:
            if hasattr(p, "restore_counters"):
                p.restore_counters(saved.get(p.name, {}))
        self.solver.restore_counters(counters.get("solver", {}))

    def stability_summary(self) -> str:
        """One line: the substeps in use and the stability limit."""
        return self.report.describe(self.substeps)

    # ------------------------------------------------------------------------------------------------
    # Stepping.

    def load_kernels(self):
        """Compiles (or loads from Warp's cache) every kernel module a frame launches.

        The first frame would do it anyway; a run that writes a file calls this before opening it, because
        while a module compiles (seconds, once per machine) Python cannot act on Ctrl-C: interrupted then, the
        run stops when the compile ends, with nothing written yet.
        """
        # guard: the bad-state check of every frame; mesh_query: the mesh colliders' detection and refits.
        meshes = [mesh_query] if self.model.mesh_colliders else []
        for module in [*self.solver.all_kernels(), *self.contacts.kernels(), *meshes, guard]:
            wp.load_module(module, device=self.device)

    def _advance(self):
        """One frame's launches: the solver's, then the bad-state check of the state it ends in."""
        a, b = self.states[self.cur], self.states[1 - self.cur]
        end = self.solver.frame(a, b, self.control, self.contacts, self.substeps, self.frame_dt)
        self.cur = 0 if end is self.states[0] else 1
        # Recorded once per end state and substep count (packing a launch's arguments is a measurable share of
        # a small CPU frame); None without particles.
        if self.cur not in self._checks:
            self._checks[self.cur] = launch_find_bad_particle(end, self.dt, self._first_bad, record_cmd=True)
        if self._checks[self.cur] is not None:
            self._checks[self.cur].launch()

    def step(self, frames: int = 1):
        """Advances ``frames`` frames. Raises :class:`SimulationError` when the state turns non-finite or runs away.

        With ``redo`` (by default with ``substeps="auto"``) such a frame is first redone: the frame's start state
        (kept on the device, one copy a frame) and the passes' counters are restored and the frame runs again with
        twice the substeps, up to ``MAX_REDO`` times; the higher count is kept for the rest of the run (a CUDA
        graph is captured anew for it) and :meth:`warnings` says so. Deterministic like the run itself; in a batch
        the whole batch redoes the frame (the substeps follow the stiffest copy)."""
        for _ in range(frames):
            start = self._keep_frame_start() if self.redo else None
            for attempt in range(MAX_REDO + 1):
                self._run_frame()
                try:
                    self._check_finite()
                    break
                except SimulationError as err:
                    if start is None or self.substeps * 2 > MAX_SUBSTEPS:
                        raise
                    if attempt == MAX_REDO:
                        tried = ", ".join(str(b) for f, _, b in self.redone[-attempt:])
                        raise SimulationError(f"{err}; redone from the frame's start at {tried} substeps") from None
                    self._redo_frame(start)

    def _keep_frame_start(self):
        """Copies the current state on the device (arrays made once) for :meth:`_redo_frame`; returns what else
        the frame's start needs: the current buffer and the passes' counters."""
        state = self.state
        kept = self.__dict__.get("_frame_start")
        if kept is None:
            kept = self._frame_start = tuple(wp.empty_like(a) for a in _state_arrays(state))
        for kept_array, array in zip(kept, _state_arrays(state), strict=True):
            wp.copy(kept_array, array)
        passes = {p.name: p.counters() for p in self.solver.passes if hasattr(p, "counters")}
        return self.cur, passes

    def _redo_frame(self, start):
        """Puts the frame's start back (kept by :meth:`_keep_frame_start`) and doubles the substeps."""
        cur, passes = start
        self.frame -= 1
        self.time = self.frame * self.frame_dt
        self.cur = cur
        for array, kept_array in zip(_state_arrays(self.states[cur]), self._frame_start, strict=True):
            wp.copy(array, kept_array)
        self._first_bad.fill_(_NO_BAD)
        for p in self.solver.passes:
            if hasattr(p, "restore_counters"):
                p.restore_counters(passes.get(p.name, {}))
        before = self.substeps
        self._substeps_factor *= 2
        self._set_substeps(before * 2)  # rescales the restored displacements and drops the captured graphs
        self.redone.append((self.frame + 1, before, self.substeps))

    def _run_frame(self):
        """One frame: its launches (a captured graph on CUDA), then time moves on."""
        self.control.begin_frame(self.frame)
        if self.use_graph:
            start = self.cur
            graph = self._graphs.get(start)
            if graph is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._advance()
                graph = self._graphs[start] = (capture.graph, self.cur)
                self.cur = start
            wp.capture_launch(graph[0])
            self.cur = graph[1]
        else:
            self._advance()
        self.frame += 1
        self.time = self.frame * self.frame_dt

    def _check_finite(self):
        bad = int(self._first_bad.numpy()[0])
        if bad == _NO_BAD:
            return
        m = self.model
        world, local = divmod(bad, m.particles_per_world)
        cloth = next(c for c in m.cloths if c.particle_start <= local < c.particle_start + c.particle_count)
        copy = f" (batch copy {world})" if m.world_count > 1 else ""
        raise SimulationError(
            f"frame {self.frame}: cloth {cloth.name!r}{copy} became non-finite or ran away (particle "
            f"{local - cloth.particle_start}); {self.stability_summary()}. Likely cause: a stiffness, damping or "
            "substep setting beyond the stability limit (allow_unstable), or a collider moving too fast"
        )

    def sphere_centers(self, world: int = 0) -> list[tuple[float, float, float]]:
        """Sphere centres [m] at the current time."""
        return self.control.sphere_centers(world, self.time)

    def snapshot(self) -> Snapshot:
        """The current state, time, substep count, every live parameter (host copies) and the run's counters."""
        # On the CPU device numpy() is a view of the state's memory, which later frames overwrite: copy.
        return Snapshot(
            particle_q=self.state.particle_q.numpy().copy(),
            particle_dq=self.state.particle_dq.numpy().copy(),
            particle_dq_prev=self.state.particle_dq_prev.numpy().copy(),
            frame=self.frame,
            time=self.time,
            substeps=self.substeps,
            control=self.control.snapshot(),
            counters=self.counters(),
        )

    def restore(self, snapshot: Snapshot):
        """Continues from ``snapshot`` (of a simulator of the same model): bitwise as if never stopped."""
        m = self.model
        if snapshot.particle_q.shape != (m.particle_count, 3):
            raise SceneError("checkpoint", "it belongs to another scene: the model's size differs")
        self.control.restore(snapshot.control)
        self.solver.parameters_changed(self.control)
        self.restore_counters(snapshot.counters)
        self._set_substeps(int(snapshot.substeps))
        self.cur = 0
        self.states[0].particle_q.assign(snapshot.particle_q)
        self.states[0].particle_dq.assign(snapshot.particle_dq)
        prev = snapshot.particle_dq_prev
        self.states[0].particle_dq_prev.assign(snapshot.particle_dq if prev is None else prev)
        self.frame = int(snapshot.frame)
        self.time = float(snapshot.time)
        self.control.begin_frame(self.frame)

    # ------------------------------------------------------------------------------------------------
    # Live parameters.

    def set(self, path: str, value, world: int | None = None):
        """Changes any numeric parameter by its path (those a batch can vary, e.g. ``cloth.sheet.stretch.ke``,
        ``sphere.0.radius``, ``simulation.drag``), in one world or all. It takes effect on the next frame
        without rebuilding or recompiling anything. A change of stiffness, damping, mass or drag re-runs the
        stability analysis: with ``substeps="auto"`` the substep count follows; with an explicit count a
        change beyond the limit is refused (:class:`StabilityError`) and nothing changes."""
        self.set_many({path: value}, world)

    def set_many(self, values: dict, world: int | None = None):
        """Several :meth:`set` changes at once (``None`` values are skipped), with one stability check."""
        values = {p: v for p, v in values.items() if v is not None}
        snapshot = self.control.snapshot()
        try:
            for path, value in values.items():
                for w in range(self.model.world_count) if world is None else [world]:
                    self.control.set(path, value, w)
            self._upload()
            if any(_moves_limit(p) for p in values):
                report = self._analyze()
                n = self._pick_substeps(report)
                self.report = report
                self._set_substeps(n)
        except Exception:
            self.control.restore(snapshot)
            self.solver.parameters_changed(self.control)
            raise

    def _upload(self):
        variant = self.solver.variant()
        self.control.upload()
        self.solver.parameters_changed(self.control)
        if self.solver.variant() != variant:  # recompiled (the wind's term came in): the captured frames are stale
            self._graphs.clear()
            self._checks.clear()

    def set_springs(self, cloth: str, kind: str, *, ke: float | None = None, kd: float | None = None, world=None):
        """Changes one spring kind's stiffness [N/m] and/or damping [N s/m] of a cloth (all worlds by default)."""
        if kind not in SPRING_KINDS:
            raise SceneError("kind", f"must be one of {', '.join(SPRING_KINDS)}, got {kind!r}")
        self.set_many({f"cloth.{cloth}.{kind}.ke": ke, f"cloth.{cloth}.{kind}.kd": kd}, world)

    def set_drag(self, drag: float, world=None):
        """Changes the air drag rate [1/s]."""
        self.set("simulation.drag", drag, world)

    def set_gravity(self, gravity, world=None):
        """Changes gravity [m/s^2]."""
        self.set("simulation.gravity", gravity, world)

    def set_sphere(self, index: int, *, center=None, radius=None, friction=None, restitution=None, world=None):
        """Changes a sphere; a new ``center`` [m] replaces its keyframes (it then stays there)."""
        fields = dict(center=center, radius=radius, friction=friction, restitution=restitution)
        self.set_many({f"sphere.{index}.{k}": v for k, v in fields.items()}, world)

    def set_wind(self, wind, world=None):
        """Changes the wind [m/s] (its force term is compiled in the first time a copy has wind)."""
        self.set("simulation.wind", wind, world)

    def set_mesh_collider(self, index: int, *, translate=None, friction=None, restitution=None, thickness=None,
                          world=None):  # fmt: skip
        """Changes mesh collider ``index``: its offset ``translate`` [m], friction, restitution, thickness [m]."""
        fields = dict(translate=translate, friction=friction, restitution=restitution, thickness=thickness)
        self.set_many({f"mesh_collider.{index}.{k}": v for k, v in fields.items()}, world)

    def set_handle(self, cloth: str, name: str, translation, *, rotation=None, world=None):
        """Sends handle ``name`` of ``cloth`` to ``translation`` [m] from its rest place (turned first by
        ``rotation``, degrees about the fixed x, y, z axes through its pivot) by the end of the next frame, moving
        linearly over it; from then on its keyframes no longer steer it (in ``world``, or every copy). For control
        loops: call it between frames."""
        self._move_handle(cloth, name, world, translation=_vec3("translation", translation), rotation=rotation)

    def set_handle_targets(self, cloth: str, name: str, targets, *, world=None):
        """Sends each vertex of handle ``name`` of ``cloth`` to its own target [m], ``targets`` of shape (h, 3) in
        the handle's vertex order, by the end of the next frame (in ``world``, or every copy)."""
        self._move_handle(cloth, name, world, targets=targets)

    def handle_targets(self, cloth: str, name: str, world: int = 0) -> np.ndarray:
        """Where handle ``name`` of ``cloth`` holds its vertices at the end of the last frame [m], shape (h, 3)."""
        hc = self.control.handle_control
        k = hc.index(cloth, name)
        return hc.frame_end[world, hc.offsets[k] : hc.offsets[k + 1]].copy()

    def _move_handle(self, cloth, name, world, **target):
        hc = self.control.handle_control
        k = hc.index(cloth, name)
        for w in range(self.model.world_count) if world is None else [world]:
            hc.move(k, w, **target)

    def set_plane(self, index: int, *, friction=None, restitution=None, world=None):
        """Changes a plane's friction and restitution (the box's walls: ``set("box.friction", ...)``)."""
        self.set_many({f"plane.{index}.friction": friction, f"plane.{index}.restitution": restitution}, world)


def _vec3(name: str, value) -> np.ndarray:
    v = np.asarray(value, np.float64)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise SceneError(name, f"must be 3 finite numbers, got {value!r}")
    return v


def _moves_limit(path: str) -> bool:
    """Whether changing the parameter at ``path`` can move the stability limit (stiffness, damping, mass)."""
    return path.endswith((".ke", ".kd", ".mass", ".release")) or ".material." in path or path == "simulation.drag"

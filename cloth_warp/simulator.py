"""The driver: substep loop, buffer rotation, CUDA graph capture, live parameter updates.

Each substep reads ``states[cur]`` and writes ``states[1 - cur]``; the driver flips ``cur`` instead of
copying. On CUDA a frame's substeps are captured once into a graph per starting buffer and replayed; only
a change of the substep count (a structural change) recaptures. Parameters live in device arrays
(:mod:`cloth_warp.model`), so ``set_springs``, ``set_gravity``, ``set_sphere`` and friends take effect on
the next frame without rebuilding or recompiling anything; changes of stiffness, damping or drag re-run
the stability analysis first.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import stability
from .builder import SPRING_KINDS, ModelBuilder
from .errors import SceneError, SimulationError
from .kernels import linalg
from .kernels.collide import launch_collide
from .kernels.fused import launch_step_gather, simulate_frame_serial
from .kernels.integrate import launch_find_bad_particle, launch_integrate
from .kernels.springs import launch_eval_springs
from .model import Model
from .scene import Scene, Sphere

_NO_BAD = np.iinfo(np.int32).max


def resolve_device(name: str | None = "auto"):
    """The Warp device for ``name``: ``"auto"`` is CUDA when present, else CPU.

    Raises:
        SceneError: the device is unknown or not present on this machine.
    """
    wp.init()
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


class Simulator:
    """Simulates a :class:`~cloth_warp.model.Model` frame by frame.

    Args:
        model: the cloths and colliders, on their device.
        fps: output frames per second [1/s].
        substeps: substeps per frame, or ``"auto"`` (enough for the stability limit, with margin).
        gravity: gravitational acceleration [m/s^2], for every world.
        drag: air drag rate [1/s].
        allow_unstable: accept an explicit ``substeps`` beyond the stability limit.
        use_graph: capture a frame's substeps in a CUDA graph (CUDA devices only).
        deterministic: refuse the non-deterministic ``atomic`` method (every other method is bitwise
            reproducible run to run).
        per_world: parameter path -> one value per world (a batch's ``vary``), applied before the
            stability analysis, so the substeps follow the stiffest copy.
        method: how a substep is computed: ``"atomic"`` (per-spring forces with atomics, then integration
            and collisions: three launches a substep, the reference design), ``"gather"`` (one fused launch
            a substep, deterministic), ``"serial"`` (CPU: a whole frame in one launch), or ``"auto"``:
            ``gather`` on CUDA, ``serial`` on the CPU. All compute the same forces.
    """

    METHODS = ("auto", "atomic", "gather", "serial")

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
    ):
        self.model = model
        self.device = model.device
        self.fps = float(fps)
        self.frame_dt = 1.0 / self.fps
        self.allow_unstable = allow_unstable
        self.use_graph = use_graph and self.device.is_cuda
        self.method = self._pick_method(method)
        if deterministic and self.method == "atomic":
            raise SceneError("method", "'atomic' sums forces in thread order and is not deterministic; use another")
        if self.method == "gather":
            _ = model.adjacency  # built now: it must not be first touched inside a graph capture
        elif self.method == "serial":
            _ = model.grid_adjacency
        self.control = model.control()
        self.states = [model.state(), model.state()]
        if self.method in ("atomic", "serial"):
            # Made now, not first inside a CUDA graph capture: the forces and per-spring arrays they read.
            for state in self.states:
                _ = state.particle_f
        if self.method == "atomic":
            _ = model.spring_indices  # makes all the per-spring arrays
        self._spring_lists = self._serial_spring_lists() if self.method == "serial" else None
        self.cur = 0
        self.frame = 0
        self.time = 0.0
        self._graphs: dict[int, object] = {}
        # The serial method's recorded launches, by the state the frame starts in: packing the arguments
        # (structs and 24 arrays) took 0.14 ms of a 1.4 ms frame at 32^2 on the CPU.
        self._frame_launches: dict[int, tuple] = {}
        self._first_bad = wp.full(1, _NO_BAD, dtype=int, device=self.device)

        w = model.world_count
        self._gravity = np.tile(np.asarray(gravity, np.float32), (w, 1))
        self._drag = np.full(w, float(drag), np.float32)
        self.control.world_gravity.assign(self._gravity)
        self.control.world_drag.assign(self._drag)

        self._spheres = [[Sphere(**vars(s)) for s in model.spheres] for _ in range(w)]
        self._planes = [list(model.planes) for _ in range(w)]
        for path, values in (per_world or {}).items():
            if len(values) != w:
                raise SceneError(f"vary.{path!r}", f"has {len(values)} values for {w} worlds")
            for world, value in enumerate(values):
                self._apply(path, value, world)
        self._upload_all()

        self._requested_substeps = substeps
        self.substeps = 0
        self.report = self._analyze()
        self._set_substeps(self._pick_substeps(self.report))
        self.states[0].set_velocity(model.initial_velocity, self.dt)

    def _pick_method(self, method: str) -> str:
        if method not in self.METHODS:
            raise SceneError("method", f"must be one of {', '.join(self.METHODS)}, got {method!r}")
        if method == "auto":
            return "gather" if self.device.is_cuda else "serial"
        if method == "serial" and self.device.is_cuda:
            raise SceneError("method", "'serial' runs on the CPU device only")
        return method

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

    def _analyze(self) -> stability.StabilityReport:
        return stability.analyze(self.model, self.frame_dt, drag=float(self._drag.max()), q=self.state.particle_q)

    def _pick_substeps(self, report: stability.StabilityReport) -> int:
        if self._requested_substeps == "auto":
            return report.auto_substeps
        n = int(self._requested_substeps)
        report.check(n, self.allow_unstable)
        return n

    def _set_substeps(self, n: int):
        if n == self.substeps:
            return
        if self.substeps:
            # Keep velocities: the state stores displacements per substep.
            for s in self.states:
                wp.launch(
                    linalg.scale_vec3,
                    dim=self.model.particle_count,
                    inputs=[s.particle_dq, self.substeps / n],
                    outputs=[s.particle_dq],
                    device=self.device,
                )
        self.substeps = n
        self._graphs.clear()
        self._frame_launches.clear()

    def stability_summary(self) -> str:
        """One line: the substeps in use and the stability limit."""
        return self.report.describe(self.substeps)

    # ------------------------------------------------------------------------------------------------
    # Stepping.

    def _substep_loop(self):
        m, c, dt, n = self.model, self.control, self.dt, self.substeps
        if self.method == "serial":
            self._launch_frame()  # with the bad-state check
            return
        for k in range(n):
            s_in, s_out = self.states[self.cur], self.states[1 - self.cur]
            if self.method == "atomic":
                launch_eval_springs(m, s_in, dt)
                launch_integrate(m, c, s_in, s_out, dt)
                launch_collide(m, c, s_out, (k + 1) / n, self.frame_dt, dt)
            else:
                launch_step_gather(m, c, s_in, s_out, (k + 1) / n, self.frame_dt, dt)
            self.cur = 1 - self.cur
        launch_find_bad_particle(m, self.states[self.cur], dt, self._first_bad)

    def load_kernels(self):
        """Compiles (or loads from Warp's cache) every kernel module a frame launches with this method.

        The first frame would do it anyway; a run that writes a file calls this before opening it, because
        while a module compiles (seconds, once per machine) Python cannot act on Ctrl-C: interrupted then, the
        run stops when the compile ends, with nothing written yet.
        """
        from .kernels import collide, fused, integrate, springs

        modules = {"atomic": [springs, collide], "gather": [fused], "serial": [fused]}
        for module in modules[self.method] + [integrate]:  # integrate: the bad-state check of every frame
            wp.load_module(module, device=self.device)

    def _serial_spring_lists(self):
        """The per-spring arrays the serial frame reads: the model's on worlds that are not one grid; empty
        ones for a grid cloth, whose kernel uses the grid's fixed neighbours (24 bytes a spring never made:
        84 bytes a particle of a 32^2 cloth instead of 221)."""
        m = self.model
        if m.grid_adjacency.grid_nx == 0:
            return (m.spring_indices, m.spring_rest_length, m.spring_ke, m.spring_kd)
        d = self.device
        empty = wp.empty(0, dtype=float, device=d)
        return (wp.empty(0, dtype=wp.vec2i, device=d), empty, empty, empty)

    def _launch_frame(self):
        """All substeps of a frame in one launch on the CPU, then the bad-state check; the states alternate
        as one launch a substep would leave them. Both launches are recorded once per starting state and
        replayed (their arguments are fixed: tunable parameters live in arrays)."""
        m, c, n = self.model, self.control, self.substeps
        launches = self._frame_launches.get(self.cur)
        if launches is None:
            a, b = self.states[self.cur], self.states[1 - self.cur]
            end = b if n % 2 else a
            frame = wp.launch(
                simulate_frame_serial,
                dim=1,
                inputs=[
                    m.grid_adjacency, m.material_ke, m.material_kd, m.particles_per_world, m.materials_per_world,
                    *self._spring_lists, m.particle_inv_mass,
                    m.particle_radius, m.particle_world, c.world_gravity, c.world_drag,
                    c.colliders, n, self.frame_dt, a.particle_q, a.particle_dq, b.particle_q, b.particle_dq,
                    a.particle_f,
                ],
                device=self.device,
                record_cmd=True,
            )  # fmt: skip
            check = launch_find_bad_particle(m, end, self.dt, self._first_bad, record_cmd=True)
            launches = self._frame_launches[self.cur] = (frame, check)
        for launch in launches:
            if launch is not None:
                launch.launch()
        if n % 2:
            self.cur = 1 - self.cur

    def step(self, frames: int = 1):
        """Advances ``frames`` frames. Raises :class:`SimulationError` when the state turns non-finite."""
        for _ in range(frames):
            self._update_sphere_path()
            if self.use_graph:
                start = self.cur
                graph = self._graphs.get(start)
                if graph is None:
                    with wp.ScopedCapture(device=self.device) as capture:
                        self._substep_loop()
                    graph = self._graphs[start] = (capture.graph, self.cur)
                    self.cur = start
                wp.capture_launch(graph[0])
                self.cur = graph[1]
            else:
                self._substep_loop()
            self.frame += 1
            self.time = self.frame * self.frame_dt
            self._check_finite()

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

    # ------------------------------------------------------------------------------------------------
    # Results.

    def positions(self, cloth: str | None = None, world: int | None = None) -> np.ndarray:
        """Current particle positions [m] as numpy.

        Shape (particle_count, 3) for everything; with ``cloth``, that cloth's particles; with ``world``,
        only that batch copy; with ``cloth`` and no ``world`` on a batch, shape (worlds, n, 3).
        """
        q = self.state.particle_q.numpy()
        m = self.model
        per_world = q.reshape(m.world_count, m.particles_per_world, 3)
        if cloth is not None:
            c = m.cloths[m.cloth_index(cloth)]
            per_world = per_world[:, c.particle_start : c.particle_start + c.particle_count]
        if world is not None:
            return per_world[world]
        if cloth is None and m.world_count == 1:
            return q
        return per_world if m.world_count > 1 else per_world[0]

    def velocities(self) -> np.ndarray:
        """Current particle velocities [m/s], shape (particle_count, 3)."""
        return self.state.particle_dq.numpy() / self.dt

    def sphere_centers(self, world: int = 0) -> list[tuple[float, float, float]]:
        """Sphere centres [m] at the current time."""
        return [s.center_at(self.time) for s in self._spheres[world]]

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
        snapshot = self._snapshot()
        try:
            for path, value in values.items():
                for w in self._worlds(world):
                    self._apply(path, value, w)
            self._upload_all()
            if any(p.endswith((".ke", ".kd", ".mass")) or p == "simulation.drag" for p in values):
                report = self._analyze()
                n = self._pick_substeps(report)
                self.report = report
                self._set_substeps(n)
        except Exception:
            self._restore(snapshot)
            raise

    def _apply(self, path: str, value, world: int):
        from .scene import Plane, parse_parameter_path

        m = self.model
        (table, key, name), check = parse_parameter_path(
            path,
            [c.name for c in m.cloths],
            m.spheres_per_world,
            len(m.planes) - (6 if m.box else 0),
            m.box is not None,
        )
        value = check(path, value)
        if table == "simulation":
            if name == "drag":
                self._drag[world] = value
            else:
                self._gravity[world] = value
        elif table == "cloth":
            cloth = m.cloths[m.cloth_index(key)]
            lo = world * m.particles_per_world + cloth.particle_start
            hi = lo + cloth.particle_count
            if name == "mass":
                base = m.world_mass(world, key)
                m.inv_mass_host[lo:hi] *= np.float32(base / value)
                m.set_world_mass(world, key, value)
            elif name == "thickness":
                m.radius_host[lo:hi] = value
            else:
                kind, coefficient = name.split(".")
                host = m.material_ke_host if coefficient == "ke" else m.material_kd_host
                host[m.material_index(key, kind, world)] = value
        elif table == "sphere":
            fields = dict(vars(self._spheres[world][key]))
            fields[name] = value
            if name == "center":
                fields["keyframes"] = None
            self._spheres[world][key] = Sphere(**fields)
        else:
            indices = [key] if table == "plane" else range(len(m.planes) - 6, len(m.planes))
            for k in indices:
                fields = dict(vars(self._planes[world][k]))
                fields[name] = value
                self._planes[world][k] = Plane(**fields)

    def _upload_all(self):
        m = self.model
        m.set_materials(m.material_ke_host, m.material_kd_host)
        m.upload_particles()
        self.control.world_gravity.assign(self._gravity)
        self.control.world_drag.assign(self._drag)
        self._upload_colliders()

    def _snapshot(self):
        m = self.model
        return (
            m.material_ke_host.copy(), m.material_kd_host.copy(), m.inv_mass_host.copy(), m.radius_host.copy(),
            dict(m._world_mass), self._gravity.copy(), self._drag.copy(),
            [list(w) for w in self._spheres], [list(w) for w in self._planes],
        )  # fmt: skip

    def _restore(self, snapshot):
        m = self.model
        ke, kd, inv_mass, radius, masses, gravity, drag, spheres, planes = snapshot
        m.material_ke_host[:], m.material_kd_host[:] = ke, kd
        m.inv_mass_host[:], m.radius_host[:] = inv_mass, radius
        m._world_mass = masses
        self._gravity[:], self._drag[:] = gravity, drag
        self._spheres, self._planes = spheres, planes
        self._upload_all()

    def _worlds(self, world):
        return range(self.model.world_count) if world is None else [world]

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

    def set_plane(self, index: int, *, friction=None, restitution=None, world=None):
        """Changes a plane's friction and restitution (the box's walls: ``set("box.friction", ...)``)."""
        self.set_many({f"plane.{index}.friction": friction, f"plane.{index}.restitution": restitution}, world)

    def _upload_colliders(self):
        c = self.control
        spheres = [s for world in self._spheres for s in world]
        if spheres:
            c.sphere_radius.assign(np.array([s.radius for s in spheres], np.float32))
            c.sphere_friction.assign(np.array([s.friction for s in spheres], np.float32))
            c.sphere_restitution.assign(np.array([s.restitution for s in spheres], np.float32))
            self._update_sphere_path()
        planes = [p for world in self._planes for p in world]
        if planes:
            c.plane.assign(np.array([(*p.normal, float(np.dot(p.normal, p.point))) for p in planes], np.float32))
            c.plane_friction.assign(np.array([p.friction for p in planes], np.float32))
            c.plane_restitution.assign(np.array([p.restitution for p in planes], np.float32))

    def _update_sphere_path(self):
        spheres = [s for world in self._spheres for s in world]
        if not spheres:
            return
        t0, t1 = self.frame * self.frame_dt, (self.frame + 1) * self.frame_dt
        self.control.sphere_center_start.assign(np.array([s.center_at(t0) for s in spheres], np.float32))
        self.control.sphere_center_end.assign(np.array([s.center_at(t1) for s in spheres], np.float32))

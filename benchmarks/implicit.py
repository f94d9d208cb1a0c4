"""The implicit integrator's targets (issue 11): against the explicit solver, and against Newton's XPBD and VBD.

    python -m benchmarks.implicit --device cpu|cuda [--sizes 256,512,1024] [--seconds 1.0] [--json OUT.jsonl]
                                  [--settle-frames 300] [--rounds 3] [--newton]

The cloth is the demo's material on a 1 m x 1 m sheet at each size: 0.2 kg, springs stretch ke 400 kd 0.01,
shear ke 200 kd 0.01, bend ke 10 kd 0.001, pinned at its top corners, thickness 0.01, over a sphere (centre
(0, 0.45, 0.1), r 0.3, friction 0.4) and the floor (friction 0.6), 60 fps. Records, one JSON object each:

- ``demo-N`` (``MATERIAL-N`` with ``--material``, e.g. ``cotton``: issue 20's GPU cases, with ``--drag 1``): the
  explicit solver and the implicit one (``integrator="implicit"``), both ``substeps="auto"``,
  timed per simulated second (``--seconds`` of simulation a timing, ``--rounds`` rounds, interleaved) after one
  warm-up frame (compile and CUDA graph capture, timed apart as ``*_warmup_s``); ``speedup`` is the explicit
  wall time over the implicit one (target at 512^2 and 1024^2: >= 10x). Then both run on to
  ``--settle-frames`` frames and the RMS and largest distance between their particles is recorded in mm
  (target: RMS <= 2 mm), with each one's largest structural strain.
- ``throughput-N`` (largest size): implicit particle-iterations per second (particles x sweeps used x substeps over
  wall seconds) against the explicit particle-substeps per second (target: the explicit rate at most 2x).
- ``newton-xpbd-N-SxI`` / ``newton-vbd-N-SxI`` (largest size, with ``--newton`` and ``newton`` importable):
  the same particles, masses, pins and springs in Newton's ``SolverXPBD`` and ``SolverVBD`` at each of the
  ``--xpbd`` and ``--vbd`` settings (substeps x iterations; Newton's cloth examples use 10 x 10), timed alike,
  run to the same frame and measured for the largest structural strain (target: ours, the implicit solver, at
  least 5x faster per simulated second at an equal or lower largest strain).

The demo has no drag: after 300 frames (5 s) the cloth may still swing, and the explicit solver keeps more of
that swing than backward Euler; ``--drag 1`` (as ``benchmarks.convergence``) settles it for the shape
comparison. The largest particle speed at the end (``*_max_speed``) says how settled each one is.

Timings are reported here, never asserted (in tests or anywhere).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

FPS = 60.0
MASS = 0.2
SPHERE = dict(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)
FLOOR_FRICTION = 0.6
THICKNESS = 0.01
CENTER = (0.0, 1.1, 0.0)  # the demo's
STRETCH, SHEAR, BEND = (400.0, 0.01), (200.0, 0.01), (10.0, 0.001)
SPEEDUP_TARGET = 10.0  # implicit vs explicit, per simulated second, at 512^2 and 1024^2
SPEEDUP_SIZES = (512, 1024)
SHAPE_RMS_MM_TARGET = 2.0
THROUGHPUT_TARGET = 2.0  # explicit particle-substeps/s over implicit particle-iterations/s, at most
NEWTON_TARGET = 5.0


def scene(n: int, integrator: str, drag: float = 0.0, material: str | None = None):
    """The demo's cloth at ``n^2``, or with ``material`` (a preset: ``"cotton"``) that fabric in physical units."""
    import cloth_warp as cw

    if material is None:
        fabric = dict(
            mass=MASS,
            stretch=cw.Springs(ke=STRETCH[0], kd=STRETCH[1]),
            shear=cw.Springs(ke=SHEAR[0], kd=SHEAR[1]),
            bend=cw.Springs(ke=BEND[0], kd=BEND[1]),
        )
    else:
        fabric = dict(material=material)
    cloth = cw.Cloth(
        name="sheet",
        resolution=(n, n),
        size=(1.0, 1.0),
        center=CENTER,
        orientation="xz",
        pin="top-corners",
        thickness=THICKNESS,
        **fabric,
    )
    return cw.Scene(
        simulation=cw.Simulation(fps=FPS, substeps="auto", integrator=integrator, drag=drag),
        cloths=[cloth],
        spheres=[cw.Sphere(**SPHERE)],
        planes=[cw.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction=FLOOR_FRICTION)],
    )


def max_strain(q: np.ndarray, n: int) -> float:
    """Largest |length / rest - 1| over the structural springs (grid neighbours) of an n x n, 1 m sheet."""
    g = q.reshape(n, n, 3).astype(np.float64)
    rest = 1.0 / (n - 1)
    a = np.linalg.norm(g[:, 1:] - g[:, :-1], axis=-1)
    b = np.linalg.norm(g[1:, :] - g[:-1, :], axis=-1)
    return float(max(np.abs(a / rest - 1.0).max(), np.abs(b / rest - 1.0).max()))


class Ours:
    """One of our simulators on the demo cloth: built, warmed up (one frame), then stepped by simulated time."""

    def __init__(self, device, n, integrator, drag=0.0, material=None):
        import warp as wp

        import cloth_warp as cw

        self.n = n
        t0 = time.perf_counter()
        self.sim = cw.Simulator.from_scene(scene(n, integrator, drag, material), device=device)
        self.build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.sim.step()  # compiles (and on CUDA captures the frame's graph)
        wp.synchronize_device(self.sim.device)
        self.warmup_s = time.perf_counter() - t0
        self.frames = 1

    @property
    def iterations(self):
        """Sweeps a substep the implicit solve has taken on average (it iterates to its tolerance; ``iterations`` is
        only its cap), None for the explicit solver."""
        c = self.sim.convergence()
        return c.mean_sweeps if c is not None else None

    def run(self, frames: int) -> float:
        """Wall seconds of ``frames`` frames."""
        import warp as wp

        t0 = time.perf_counter()
        self.sim.step(frames)
        wp.synchronize_device(self.sim.device)
        self.frames += frames
        return time.perf_counter() - t0

    def positions(self) -> np.ndarray:
        return self.sim.positions().astype(np.float64)


def newton_model(device, ours: Ours, solver: str):
    """The same cloth as a Newton model: our particles (positions, masses, pins), our springs (rest lengths,
    stiffness and damping as our model has them, a material cloth's too), the sphere and the floor; (model, seconds
    to build). A material cloth's bending operator has no counterpart among Newton's springs and is left out (its
    stiffness is four orders under the stretch's: it does not set the strain)."""
    import newton
    import warp as wp

    t0 = time.perf_counter()
    m, control = ours.sim.model, ours.sim.control
    x = np.asarray(m.initial_q, np.float32)
    inv_mass = np.asarray(m.default_inv_mass, np.float64)
    pinned = np.asarray(m.pinned, bool)
    mass = np.where(pinned | (inv_mass == 0.0), 0.0, 1.0 / np.maximum(inv_mass, 1e-30))
    flags = np.full(len(x), int(newton.ParticleFlags.ACTIVE))
    flags[pinned] = 0  # kinematic, as add_cloth_grid's fixed particles
    b = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -9.8, 0.0))
    b.add_particles(
        pos=[wp.vec3(*p) for p in x],
        vel=[wp.vec3(0.0)] * len(x),
        mass=mass.tolist(),
        radius=[THICKNESS] * len(x),
        flags=flags.tolist(),
    )
    # Our springs, appended in bulk to the lists add_spring appends to (its per-spring Python call would take minutes
    # at 1024^2), control 0.
    pairs = np.asarray(m.springs_local)
    ke = control.material_ke_host[m.materials_local]
    kd = control.material_kd_host[m.materials_local]
    b.spring_indices.extend(pairs.ravel().tolist())
    b.spring_stiffness.extend(np.asarray(ke, np.float64).tolist())
    b.spring_damping.extend(np.asarray(kd, np.float64).tolist())
    b.spring_control.extend([0.0] * len(pairs))
    b.spring_rest_length.extend(np.asarray(m.rest_length_local, np.float64).tolist())
    floor = b.default_shape_cfg.copy()
    floor.mu = FLOOR_FRICTION
    b.add_ground_plane(cfg=floor)
    ball = b.default_shape_cfg.copy()
    ball.mu = SPHERE["friction"]
    b.add_shape_sphere(
        -1, xform=wp.transform(wp.vec3(*SPHERE["center"]), wp.quat_identity()), radius=SPHERE["radius"], cfg=ball
    )
    if solver == "vbd":
        # Newton colours by triangles and bending edges only; our springs reach two apart and across both
        # diagonals, so colour as our implicit solver does: (i mod 3, j mod 3).
        from cloth_warp.solvers.implicit_setup import grid_colors

        b.set_coloring(grid_colors(ours.n, ours.n))
    model = b.finalize(device=wp.get_device(device))
    model.soft_contact_mu = max(SPHERE["friction"], FLOOR_FRICTION)
    if solver == "xpbd":
        # No particle-particle contact (ours has no self-contact; at 1024^2 the 0.01 m radii overlap their
        # 1 mm neighbours): XPBD skips it with no particle grid and a zero largest radius.
        model.particle_grid = None
        model.particle_max_radius = 0.0
    return model, time.perf_counter() - t0


class NewtonCloth:
    """The cloth in Newton's XPBD or VBD solver at given substeps and iterations, stepped as ours is."""

    def __init__(self, model, solver: str, substeps: int, iterations: int):
        import newton
        import warp as wp

        t0 = time.perf_counter()
        self.model, self.solver_name, self.iterations = model, solver, iterations
        self.device = model.device
        if self.device.is_cuda and substeps % 2:
            substeps += 1  # the captured frame must end in the state it started from
        self.substeps = substeps
        if solver == "xpbd":
            self.solver = newton.solvers.SolverXPBD(model, iterations=iterations)
        else:
            self.solver = newton.solvers.SolverVBD(
                model, iterations=iterations, particle_enable_tile_solve=self.device.is_cuda
            )
        self.state_0, self.state_1 = model.state(), model.state()
        self.control = model.control()
        self.pipeline = newton.CollisionPipeline(model)
        self.contacts = self.pipeline.contacts()
        self.setup_s = time.perf_counter() - t0
        self.graph = None
        t0 = time.perf_counter()
        self.capture_error = None
        if self.device.is_cuda:
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._simulate()
                self.graph = capture.graph
            except Exception as err:  # noqa: BLE001 - a solver with host work in its step: run it uncaptured
                self.capture_error = f"{type(err).__name__}: {str(err)[:200]}"
                self.state_0, self.state_1 = model.state(), model.state()
        self._frame()
        wp.synchronize_device(self.device)
        self.warmup_s = time.perf_counter() - t0
        self.frames = 1

    def _simulate(self):
        dt = 1.0 / FPS / self.substeps
        for _ in range(self.substeps):
            self.state_0.clear_forces()
            self.pipeline.collide(self.state_0, self.contacts)
            self.solver.step(self.state_0, self.state_1, self.control, self.contacts, dt)
            self.state_0, self.state_1 = self.state_1, self.state_0

    def _frame(self):
        if self.graph is not None:
            import warp as wp

            wp.capture_launch(self.graph)  # an even substep count ends in the state it started from
        else:
            self._simulate()

    def run(self, frames: int) -> float:
        import warp as wp

        t0 = time.perf_counter()
        for _ in range(frames):
            self._frame()
        wp.synchronize_device(self.device)
        self.frames += frames
        return time.perf_counter() - t0

    def positions(self) -> np.ndarray:
        return self.state_0.particle_q.numpy().astype(np.float64)


def _per_sim_s(runner, frames: int, seconds: float) -> float:
    """Wall ms per simulated second of one timing."""
    return runner.run(frames) / seconds * 1e3


def _settle(runners, frames: int):
    """Steps every runner on to the same frame, at least ``frames``."""
    target = max([frames] + [r.frames for r in runners])
    for r in runners:
        if target > r.frames:
            r.run(target - r.frames)
    return target


def run_size(device, n, args, frames):
    seconds = frames / FPS
    explicit = Ours(device, n, "verlet", args.drag, args.material)
    implicit = Ours(device, n, "implicit", args.drag, args.material)
    times = {"explicit": [], "implicit": []}
    for _ in range(args.rounds):  # interleaved
        times["explicit"].append(_per_sim_s(explicit, frames, seconds))
        times["implicit"].append(_per_sim_s(implicit, frames, seconds))
    # The mean, not the median: each round is the next stretch of the same motion (the fall, then the rest), which
    # the implicit solve's adaptive sweeps price differently; the mean is the whole run's cost a simulated second.
    e_ms, i_ms = statistics.fmean(times["explicit"]), statistics.fmean(times["implicit"])
    particles = explicit.sim.model.particle_count
    settled = _settle([explicit, implicit], args.settle_frames)
    qe, qi = explicit.positions(), implicit.positions()
    d = np.linalg.norm(qe - qi, axis=-1)
    record = {
        "case": f"{args.material or 'demo'}-{n}",
        "material": args.material,
        "grid": n,
        "particles": particles,
        "springs": explicit.sim.model.spring_count,
        "seconds_timed": seconds,
        "frames_timed": frames,
        "rounds": args.rounds,
        "cost_statistic": "mean of the rounds: the whole run's (until 894146e the median round)",
        "explicit_method": explicit.sim.method,
        "explicit_substeps": explicit.sim.substeps,
        "implicit_substeps": implicit.sim.substeps,
        "implicit_iterations": implicit.iterations,
        "explicit_ms_per_sim_s": e_ms,
        "implicit_ms_per_sim_s": i_ms,
        "explicit_ms_per_sim_s_all": times["explicit"],
        "implicit_ms_per_sim_s_all": times["implicit"],
        "speedup": e_ms / i_ms,
        "explicit_build_s": explicit.build_s,
        "implicit_build_s": implicit.build_s,
        "explicit_warmup_s": explicit.warmup_s,
        "implicit_warmup_s": implicit.warmup_s,
        "explicit_particle_substeps_per_s": particles * explicit.sim.substeps * FPS * 1e3 / e_ms,
        "implicit_particle_iterations_per_s": (
            particles * implicit.iterations * implicit.sim.substeps * FPS * 1e3 / i_ms
        ),
        "settle_frames": settled,
        "shape_rms_mm": 1e3 * float(np.sqrt(np.mean(d * d))),
        "shape_max_mm": 1e3 * float(d.max()),
        "drag": args.drag,
        "explicit_max_speed": float(np.linalg.norm(explicit.sim.velocities(), axis=-1).max()),
        "implicit_max_speed": float(np.linalg.norm(implicit.sim.velocities(), axis=-1).max()),
        "explicit_max_strain": max_strain(qe, n),
        "implicit_max_strain": max_strain(qi, n),
        "explicit_summary": explicit.sim.stability_summary(),
        "implicit_summary": implicit.sim.stability_summary(),
    }
    record["shape_target"] = f"rms <= {SHAPE_RMS_MM_TARGET:g} mm"
    record["shape_target_met"] = record["shape_rms_mm"] <= SHAPE_RMS_MM_TARGET
    if n in SPEEDUP_SIZES:
        record["target"] = f"speedup >= {SPEEDUP_TARGET:g}x"
        record["target_met"] = record["speedup"] >= SPEEDUP_TARGET
    return record, implicit


def throughput_record(r: dict) -> dict:
    ratio = r["explicit_particle_substeps_per_s"] / r["implicit_particle_iterations_per_s"]
    return {
        "case": f"throughput-{r['grid']}",
        "grid": r["grid"],
        "particles": r["particles"],
        "explicit_particle_substeps_per_s": r["explicit_particle_substeps_per_s"],
        "implicit_particle_iterations_per_s": r["implicit_particle_iterations_per_s"],
        "explicit_over_implicit": ratio,
        "target": f"explicit_over_implicit <= {THROUGHPUT_TARGET:g}",
        "target_met": ratio <= THROUGHPUT_TARGET,
    }


def _settings(text: str) -> list[tuple[int, int]]:
    """``"20x2,40x2"`` -> [(20, 2), (40, 2)]: (substeps, iterations) pairs."""
    return [tuple(int(v) for v in item.split("x")) for item in text.split(",") if item]


def newton_records(device, n, args, frames, ours: Ours, ours_ms: float) -> list[dict]:
    try:
        import newton
    except ImportError as err:
        print(f"newton: not importable ({err}); skipping the Newton comparison", flush=True)
        return [{"case": f"newton-{n}", "grid": n, "skipped": f"newton not importable: {err}"}]
    seconds = frames / FPS
    records = []
    for solver, settings in (("xpbd", _settings(args.xpbd)), ("vbd", _settings(args.vbd))):
        try:
            model, build_s = newton_model(device, ours, solver)
        except Exception as err:  # noqa: BLE001 - a Newton failure must not lose our records
            print(f"newton-{solver}-{n}: FAILED to build: {type(err).__name__}: {err}", flush=True)
            records.append({"case": f"newton-{solver}-{n}", "grid": n, "error": f"{type(err).__name__}: {err}"})
            continue
        for substeps, iterations in settings:
            case = f"newton-{solver}-{n}-{substeps}x{iterations}"
            try:
                them = NewtonCloth(model, solver, substeps, iterations)
                ms = [_per_sim_s(them, frames, seconds) for _ in range(args.rounds)]
                settled = _settle([them, ours], args.settle_frames)
                q = them.positions()
                theirs_strain, ours_strain = max_strain(q, n), max_strain(ours.positions(), n)
            except Exception as err:  # noqa: BLE001 - a Newton failure must not lose our records
                print(f"{case}: FAILED: {type(err).__name__}: {err}", flush=True)
                records.append({"case": case, "grid": n, "error": f"{type(err).__name__}: {str(err)[:300]}"})
                continue
            m = statistics.fmean(ms)  # the whole run's, as ours (run_size)
            speedup = m / ours_ms
            diverged = not np.isfinite(q).all() or not theirs_strain < 1.0  # a spring at twice its length
            records.append(
                {
                    "case": case,
                    "grid": n,
                    "newton": newton.__version__,
                    "solver": {"xpbd": "newton.solvers.SolverXPBD", "vbd": "newton.solvers.SolverVBD"}[solver],
                    "newton_substeps": them.substeps,
                    "newton_iterations": them.iterations,
                    "newton_build_s": build_s,
                    "newton_warmup_s": them.warmup_s,
                    "newton_cuda_graph": them.graph is not None,
                    "newton_capture_error": them.capture_error,
                    "newton_ms_per_sim_s": m,
                    "newton_ms_per_sim_s_all": ms,
                    "ours_ms_per_sim_s": ours_ms,
                    "ours_substeps": ours.sim.substeps,
                    "ours_iterations": ours.iterations,
                    "speedup": speedup,
                    "settle_frames": settled,
                    "newton_max_strain": theirs_strain,
                    "ours_max_strain": ours_strain,
                    "newton_diverged": diverged,
                    "target": f"speedup >= {NEWTON_TARGET:g}x and ours_max_strain <= newton_max_strain",
                    "target_met": speedup >= NEWTON_TARGET and ours_strain <= theirs_strain,
                }
            )
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.implicit", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help='"cpu" or "cuda" (cuda:0)')
    parser.add_argument("--sizes", default="256,512,1024")
    parser.add_argument("--seconds", type=float, default=1.0, help="simulated seconds a timing")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
    parser.add_argument("--settle-frames", type=int, default=300)
    parser.add_argument("--drag", type=float, default=0.0, help="air drag rate [1/s] (the demo's: 0)")
    parser.add_argument("--material", default=None, help='a preset ("cotton": issue 20) instead of the demo\'s springs')
    parser.add_argument("--json")
    parser.add_argument("--newton", action="store_true", help="also Newton's XPBD and VBD at the largest size")
    parser.add_argument(
        "--xpbd", default="20x2,40x2,80x2", help="Newton XPBD settings, SUBSTEPSxITERATIONS, comma-separated"
    )
    parser.add_argument("--vbd", default="5x10,10x10", help="Newton VBD settings, SUBSTEPSxITERATIONS, comma-separated")
    args = parser.parse_args(argv)

    device = "cuda:0" if args.device == "cuda" else args.device
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    if device.startswith("cuda") and wp.get_cuda_device_count() == 0:
        print("benchmarks.implicit: no CUDA device on this machine", file=sys.stderr)
        return 2
    from benchmarks.run import _write

    dev = wp.get_device(device)
    stamp = {"device": str(dev), "gpu": dev.name if dev.is_cuda else None}
    sizes = sorted({int(s) for s in args.sizes.split(",")})
    frames = max(1, math.ceil(args.seconds * FPS - 1e-9))
    records = []

    def add(record):
        records.append({**record, **{k: v for k, v in stamp.items() if k not in record}})
        _write(args.json, records)  # provenance() stamped there; after every case

    print(
        f"{'case':<12}{'particles':>10}{'substeps e/i':>13}{'explicit ms/s':>15}{'implicit ms/s':>15}{'speedup':>9}"
        f"{'rms mm':>8}{'max mm':>8}"
    )
    last = None
    for n in sizes:
        try:
            r, implicit = run_size(device, n, args, frames)
        except Exception as err:  # noqa: BLE001 - one failing size must not lose the others
            name = f"{args.material or 'demo'}-{n}"
            print(f"{name:<12} FAILED: {type(err).__name__}: {err}", flush=True)
            add({"case": name, "grid": n, "error": f"{type(err).__name__}: {err}"})
            continue
        print(
            f"{r['case']:<12}{r['particles']:>10}{r['explicit_substeps']:>7}/{r['implicit_substeps']:<5}"
            f"{r['explicit_ms_per_sim_s']:>15.1f}{r['implicit_ms_per_sim_s']:>15.1f}{r['speedup']:>8.2f}x"
            f"{r['shape_rms_mm']:>8.2f}{r['shape_max_mm']:>8.2f}",
            flush=True,
        )
        add(r)
        last = (r, implicit)
    if last is None:
        return 1
    r, implicit = last
    t = throughput_record(r)
    print(
        f"{t['case']}: explicit {t['explicit_particle_substeps_per_s']:.3g} particle-substeps/s, implicit "
        f"{t['implicit_particle_iterations_per_s']:.3g} particle-iterations/s: {t['explicit_over_implicit']:.2f}x",
        flush=True,
    )
    add(t)
    if args.newton:
        for rec in newton_records(device, r["grid"], args, frames, implicit, r["implicit_ms_per_sim_s"]):
            if "newton_ms_per_sim_s" in rec:
                print(
                    f"{rec['case']}: {rec['newton_substeps']} substeps x {rec['newton_iterations']} iterations, "
                    f"{rec['newton_ms_per_sim_s']:.1f} ms/s vs ours {rec['ours_ms_per_sim_s']:.1f}: "
                    f"{rec['speedup']:.2f}x; max strain newton {rec['newton_max_strain']:.4f} ours "
                    f"{rec['ours_max_strain']:.4f}",
                    flush=True,
                )
            add(rec)
    targets = [x for x in records if "target" in x]
    if targets:
        print("targets (reported, not asserted):")
        for x in records:
            if "target" in x:
                print(f"  {x['case']}: {x['target']}: {'met' if x['target_met'] else 'MISSED'}")
            if "shape_target" in x:
                print(f"  {x['case']}: {x['shape_target']}: {'met' if x['shape_target_met'] else 'MISSED'}")
    return 1 if any("error" in x for x in records if not x["case"].startswith("newton")) else 0


if __name__ == "__main__":
    sys.exit(main())

"""The implicit integrator on real fabric (issue 20), side by side with the explicit one in one run.

    python -m benchmarks.implicit_fabric --device cpu|cuda [--sizes 32,64] [--frames 240] [--rounds 3]
                                          [--tolerances 3e-2,0.1] [--methods mg,sweeps] [--self-collision]
                                          [--json OUT.jsonl]

The scene is issue 20's (1): the ``cotton`` preset, 1 m, pinned at its top corners, falling over a sphere (centre
(0, 0.45, 0.1), r 0.3, friction 0.4) onto the floor (friction 0.6), thickness 1 cm, drag 1, 60 fps. For each size,
the explicit solver (``substeps="auto"``) and the implicit one at each tolerance and method (``mg``: sweeps with the
multigrid correction, the default; ``sweeps``: vertex block descent alone, ``ImplicitSolver(multigrid=False)``) run
the same ``--frames`` after a warm-up frame (compilation timed apart), interleaved frame block by frame block over
``--rounds`` rounds so that the machine's load falls on every one alike. Recorded per run: the wall time per
simulated second over the whole run (every round's frames; a round's own figure is kept too, but the rounds are
different parts of the motion, the fall costing the implicit solver several times the rest, so their median would
weigh the rest over the fall), the cost against explicit's, the largest structural strain at the last
frame and at any frame (from positions, numpy), the RMS distance of the final shape to the explicit one's, the mean
height, and for the implicit runs the sweeps a substep, the substeps at the cap and the largest residual.
``--self-collision`` adds each implicit run again with ``self_collision = true`` (issue 20's GPU target: 512^2 cotton
with self-collision at real time, at most 16.7 ms a frame: ``wall_ms_per_frame``).

Timings are reported here, never asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from benchmarks.run import _write

FPS = 60.0


def scene(n: int, integrator: str, **simulation):
    import cloth_warp as cw

    cloth = cw.Cloth(
        name="sheet",
        resolution=(n, n),
        size=(1.0, 1.0),
        center=(0.0, 1.1, 0.0),
        orientation="xz",
        material="cotton",
        pin="top-corners",
        thickness=0.01,
    )
    return cw.Scene(
        simulation=cw.Simulation(fps=FPS, integrator=integrator, drag=1.0, **simulation),
        cloths=[cloth],
        spheres=[cw.Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)],
        planes=[cw.Plane(friction=0.6)],
    )


def structural_strain(q: np.ndarray, n: int) -> float:
    """Largest ``|e| / rest - 1`` over the grid's structural springs of an n x n, 1 m sheet."""
    g = np.asarray(q, np.float64).reshape(n, n, 3)
    rest = 1.0 / (n - 1)
    a = np.linalg.norm(g[:, 1:] - g[:, :-1], axis=-1)
    b = np.linalg.norm(g[1:, :] - g[:-1, :], axis=-1)
    return float(max(a.max(), b.max()) / rest - 1.0)


class Run:
    """One simulator of the scene, stepped in blocks and timed."""

    def __init__(self, device, n, label, integrator, tolerance=None, multigrid=True, self_collision=False):
        import warp as wp

        import cloth_warp as cw
        from cloth_warp.solvers.implicit import ImplicitSolver

        self.n, self.label = n, label
        options = {} if tolerance is None else {"tolerance": tolerance}
        if self_collision:
            options["self_collision"] = True
        self.sim = cw.Simulator.from_scene(scene(n, integrator, **options), device=device)
        if integrator == "implicit" and not multigrid:
            self.sim.solver = ImplicitSolver(self.sim.model, self.sim.control, tolerance=tolerance, multigrid=False)
            self.sim.solver.bind(self.sim.contacts)
        t0 = time.perf_counter()
        self.sim.step()
        wp.synchronize_device(self.sim.device)
        self.warmup_s = time.perf_counter() - t0
        self.times, self.wall, self.frames, self.worst = [], 0.0, 1, structural_strain(self.sim.positions(), n)

    def step_measured(self, frames: int):
        """``frames`` frames, timed as one block, the largest strain of any of them recorded (read after each)."""
        import warp as wp

        elapsed = 0.0
        for _ in range(frames):
            t0 = time.perf_counter()
            self.sim.step()
            wp.synchronize_device(self.sim.device)
            elapsed += time.perf_counter() - t0
            self.worst = max(self.worst, structural_strain(self.sim.positions(), self.n))
        self.times.append(elapsed / (frames / FPS))
        self.wall += elapsed
        self.frames += frames

    @property
    def cost(self) -> float:
        """Wall time per simulated second over the measured frames (all but the warm-up)."""
        return self.wall / ((self.frames - 1) / FPS)


def measure(device, n, frames, rounds, tolerances, methods, self_collision=False) -> list[dict]:
    runs = [Run(device, n, "explicit", "verlet")]
    for method in methods:
        for tol in tolerances:
            runs.append(Run(device, n, f"implicit-{method}-{tol:g}", "implicit", tol, multigrid=method == "mg"))
            if self_collision:
                label = f"implicit-{method}-{tol:g}-self-collision"
                runs.append(Run(device, n, label, "implicit", tol, multigrid=method == "mg", self_collision=True))
    per_round = [frames // rounds + (1 if k < frames % rounds else 0) for k in range(rounds)]
    for block in per_round:
        for run in runs:
            run.step_measured(block)
    explicit = runs[0]
    reference = explicit.sim.positions(copy=True).astype(np.float64)
    cost0 = explicit.cost
    records = []
    for run in runs:
        sim = run.sim
        q = sim.positions().astype(np.float64)
        cost = run.cost
        record = dict(
            case=f"cotton-{n}-{run.label}",
            device=str(sim.device),
            gpu=sim.device.name if sim.device.is_cuda else None,
            grid=n,
            integrator=sim.solver.name,
            substeps=sim.substeps,
            frames=run.frames,
            wall_s_per_simulated_s=cost,
            wall_ms_per_frame=cost * 1e3 / FPS,
            wall_s_per_simulated_s_rounds=run.times,
            wall_s_per_simulated_s_median_round=statistics.median(run.times),
            cost_vs_explicit=cost / cost0,
            warmup_s=run.warmup_s,
            strain_last=structural_strain(q, n),
            strain_worst=run.worst,
            strain_last_vs_explicit=structural_strain(q, n) / structural_strain(reference, n),
            rms_to_explicit_mm=float(1e3 * np.sqrt(((q - reference) ** 2).sum(1).mean())),
            mean_height=float(q[:, 1].mean()),
            max_speed=float(np.abs(sim.velocities()).max()),
        )
        c = sim.convergence()
        if c is not None:
            record.update(
                tolerance=c.tolerance,
                sweeps_per_substep=c.mean_sweeps,
                substeps_capped=c.capped,
                substeps_solved=c.steps,
                worst_residual=c.worst_residual,
                multigrid=run.label.startswith("implicit-mg"),
                self_collision=run.label.endswith("self-collision"),
            )
        records.append(record)
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="32,64")
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--tolerances", default="3e-2,0.1", help="the implicit solve's, comma-separated (default 3e-2)")
    parser.add_argument("--self-collision", action="store_true", help="also each implicit run with self-collision")
    parser.add_argument("--methods", default="mg", help="mg (the default solver) and/or sweeps (no multigrid)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    tolerances = [float(t) for t in args.tolerances.split(",")]
    methods = args.methods.split(",")
    records = []
    for n in (int(s) for s in args.sizes.split(",")):
        for r in measure(args.device, n, args.frames, args.rounds, tolerances, methods, args.self_collision):
            records.append(r)
            extra = (
                f"  {r['sweeps_per_substep']:5.1f} sweeps/substep, {r['substeps_capped']} capped, residual "
                f"{r['worst_residual']:.2g}"
                if "tolerance" in r
                else ""
            )
            print(
                f"{r['case']:28s} {r['substeps']:4d} substeps  {r['wall_s_per_simulated_s']:7.3f} s/sim-s "
                f"({r['cost_vs_explicit']:.2f}x explicit)  strain {r['strain_last'] * 100:.3f}% last "
                f"({r['strain_last_vs_explicit']:.2f}x) {r['strain_worst'] * 100:.3f}% worst  RMS "
                f"{r['rms_to_explicit_mm']:.1f} mm{extra}",
                flush=True,
            )
        _write(args.json, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

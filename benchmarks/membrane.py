"""What the triangle membrane costs: a mesh material cloth (its membrane the orthotropic triangle of
``kernels/membrane.py``) against the grid cloth of the same vertices, triangles and material (its membrane springs),
per substep, both integrators, in one run.

    python -m benchmarks.membrane [--device cpu|cuda] [--sizes 32,64] [--substeps 40] [--frames 20] [--rounds 3]
                                  [--json OUT.jsonl]

The scene: the ``cotton`` preset, 1 m square, n^2 vertices, pinned at its two top corners, hanging in the x-y plane
from rest, 60 fps, drag 1, no colliders; each cloth's triangles are the grid's (one diagonal a cell), so the two differ
only in the membrane (and the bending operator: the grid's Hessian energy, the mesh's hinges). Both kinds run at the
same substeps a frame: ``--substeps`` for the implicit integrator, for the explicit one at least the larger of the
two kinds' ``substeps = "auto"`` (their stability limits with its margin; each recorded), after a warm-up frame,
interleaved frame block by frame block over ``--rounds`` rounds. Recorded: wall milliseconds per substep, and the
mesh's over the grid's (the ratio is the claim; the absolute figures are this machine's). Timings are reported
here, never asserted.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks.run import _write

FPS = 60.0


def _cloth(n: int, kind: str):
    import cloth_warp as cw

    common = dict(name="sheet", material="cotton", thickness=0.005)
    grid = cw.Cloth(resolution=(n, n), size=(1.0, 1.0), center=(0.0, 1.5, 0.0), orientation="xy",
                    pin="top-corners", **common)  # fmt: skip
    if kind == "grid":
        return grid
    model = cw.Simulator.from_scene(cw.Scene(cloths=[grid]), device="cpu").model
    x = model.initial_q[: n * n].astype(np.float64)
    pins = [[int(k)] for k in np.flatnonzero(model.pinned[: n * n])]
    return cw.Cloth(vertices=x, faces=model.cloths[0].triangles, pin=pins, **common)


def _simulator(n: int, kind: str, integrator: str, substeps: int, device: str):
    import cloth_warp as cw

    simulation = cw.Simulation(fps=FPS, integrator=integrator, substeps=substeps, drag=1.0, allow_unstable=True)
    return cw.Simulator.from_scene(cw.Scene(simulation=simulation, cloths=[_cloth(n, kind)]), device=device)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="32,64")
    parser.add_argument("--substeps", type=int, default=40)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    import warp as wp

    import cloth_warp as cw

    wp.config.quiet = True
    records = []
    for n in (int(s) for s in args.sizes.split(",")):
        for integrator in ("verlet", "implicit"):
            substeps = args.substeps
            limits = {}
            if integrator == "verlet":  # both at the larger of the two kinds' auto substeps (the limit with margin)
                for kind in ("grid", "mesh"):
                    probe = _simulator(n, kind, "verlet", 1, args.device)
                    limits[kind] = cw.analyze(probe.model, 1.0 / FPS).auto_substeps
                substeps = max(substeps, *limits.values())
            sims = {kind: _simulator(n, kind, integrator, substeps, args.device) for kind in ("grid", "mesh")}
            wall = dict.fromkeys(sims, 0.0)
            for sim in sims.values():
                sim.step(1)  # compiles
            block = max(1, args.frames // args.rounds)
            for _ in range(args.rounds):
                for kind, sim in sims.items():
                    wp.synchronize_device(sim.model.device)
                    t0 = time.perf_counter()
                    sim.step(block)
                    wp.synchronize_device(sim.model.device)
                    wall[kind] += time.perf_counter() - t0
            count = block * args.rounds * substeps
            ms = {kind: 1e3 * wall[kind] / count for kind in sims}
            record = {
                "device": str(wp.get_device(args.device)),
                "n": n,
                "integrator": integrator,
                "substeps": substeps,
                "ms_per_substep_grid": ms["grid"],
                "ms_per_substep_mesh": ms["mesh"],
                "mesh_over_grid": ms["mesh"] / ms["grid"],
                "stability_substeps": limits or None,
            }
            records.append(record)
            print(record, flush=True)
    if args.json:
        _write(args.json, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

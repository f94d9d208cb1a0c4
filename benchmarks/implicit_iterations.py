"""How close the implicit integrator's sweeps come to the backward Euler step in a moving scene (issue 11), by
Chebyshev spectral-radius estimate and sweep count.

    python -m benchmarks.implicit_iterations [--device cpu] [--size 40] [--frames 30] [--rhos 0,0.9,0.95,0.99]
                                             [--iterations 30,60] [--reference 4000] [--stiff-frames 120] [--json OUT]

The demo cloth of ``benchmarks.implicit`` (pinned at two corners, over a sphere and the floor) runs ``--frames``
frames with the defaults, falling and draping; from that state one more frame is taken with each setting and
compared with the same frame at ``--reference`` sweeps (plain Gauss-Seidel, no acceleration, so the reference
does not rest on the estimate being tested): RMS and largest distance [mm]. ``stiff-RHO`` records run a
ke 1e5 N/m version of the cloth for ``--stiff-frames`` frames with each estimate and report whether it stayed
finite and its largest particle speed at the end (an over-estimated radius makes the acceleration diverge).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.implicit import scene
from benchmarks.run import _write


def _sim(device, n, iterations, rho, stiff=False):
    import cloth_warp as cw
    import cloth_warp.solvers.implicit as implicit

    s = scene(n, "implicit")
    s.simulation.iterations = iterations
    if stiff:
        for springs in (s.cloths[0].stretch, s.cloths[0].shear):
            springs.ke = 1e5
    saved = implicit.CHEBYSHEV_RHO
    implicit.CHEBYSHEV_RHO = rho if rho > 0.0 else 1e-9  # ~0: the weights stay 1, plain Gauss-Seidel
    try:
        return cw.Simulator.from_scene(s, device=device)
    finally:
        implicit.CHEBYSHEV_RHO = saved


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--size", type=int, default=40)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--rhos", default="0,0.9,0.95,0.98,0.99")
    p.add_argument("--iterations", default="30,60")
    p.add_argument("--reference", type=int, default=4000)
    p.add_argument("--stiff-frames", type=int, default=120)
    p.add_argument("--json")
    args = p.parse_args(argv)
    n, rhos = args.size, [float(r) for r in args.rhos.split(",")]
    base = _sim(args.device, n, 30, 0.95)
    base.step(args.frames)
    snap = base.snapshot()
    ref = _sim(args.device, n, args.reference, 0.0)
    ref.restore(snap)
    ref.step()
    q_ref = ref.positions().astype(np.float64)
    records = []
    for rho in rhos:
        for it in (int(k) for k in args.iterations.split(",")):
            sim = _sim(args.device, n, it, rho)
            sim.restore(snap)
            sim.step()
            err = np.linalg.norm(sim.positions().astype(np.float64) - q_ref, axis=1)
            records.append(
                {
                    "case": f"frame-{n}-rho{rho:g}-{it}",
                    "rho": rho,
                    "iterations": it,
                    "substeps": sim.substeps,
                    "rms_mm": float(np.sqrt((err**2).mean()) * 1e3),
                    "max_mm": float(err.max() * 1e3),
                    "reference_sweeps": args.reference,
                    "after_frames": args.frames,
                }  # fmt: skip
            )
            print(records[-1], flush=True)
        if args.stiff_frames:
            sim = _sim(args.device, n, 30, rho, stiff=True)
            q0 = sim.positions()
            try:
                sim.step(args.stiff_frames)
                speed = float(np.linalg.norm(sim.velocities(), axis=1).max())
                ok = bool(np.isfinite(sim.positions()).all())
            except Exception as err:  # the simulator's own guard: the acceleration diverged
                speed, ok = float("nan"), False
                print(f"stiff rho {rho}: {type(err).__name__}: {err}", flush=True)
            records.append({"case": f"stiff-{n}-rho{rho:g}", "rho": rho, "ke": 1e5, "frames": args.stiff_frames,
                            "finite": ok, "max_speed": speed, "particles": len(q0)})  # fmt: skip
            print(records[-1], flush=True)
    _write(args.json, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What strain limiting costs (issue 11): the same cloth with and without ``max_strain``, in both integrators.

    python -m benchmarks.strain --device cpu|cuda [--sizes 32,256] [--limit 0.01] [--seconds 0.5] [--json OUT]

The cloth is ``benchmarks.implicit``'s demo cloth (1 m, 0.2 kg, ke 400/200/10, pinned at two corners, over a
sphere and the floor, 60 fps, ``substeps = "auto"``). For each size and integrator, after one warm-up frame, both
simulators run ``--seconds`` of simulated time, interleaved over ``--rounds`` rounds; the record has the wall
time per simulated second of each, their ratio (``cost``: limited over free), the largest structural stretch at
the end of every frame of the limited run (host numpy, from the positions) and of the free one, the rounds of
the limited run's last end-of-frame loop, and how many frames reached the loop's cap. Reported, never asserted.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np

from benchmarks.implicit import FPS, scene
from benchmarks.run import _write


def max_strain(q: np.ndarray, n: int) -> float:
    """The largest stretch ``length / rest - 1`` of the structural springs of an n x n, 1 m sheet (what
    ``max_strain`` bounds; compression is not limited)."""
    g = q.reshape(n, n, 3).astype(np.float64)
    rest = 1.0 / (n - 1)
    a = np.linalg.norm(g[:, 1:] - g[:, :-1], axis=-1)
    b = np.linalg.norm(g[1:, :] - g[:-1, :], axis=-1)
    return float(max(a.max(), b.max()) / rest - 1.0)


def _sim(device, n, integrator, limit):
    import cloth_warp as cw

    s = scene(n, integrator)
    s.cloths[0].max_strain = limit
    return cw.Simulator.from_scene(s, device=device)


def measure(device: str, n: int, integrator: str, limit: float, seconds: float, rounds: int) -> dict:
    import warp as wp

    sims = {"free": _sim(device, n, integrator, None), "limited": _sim(device, n, integrator, limit)}
    for sim in sims.values():
        sim.step()
        wp.synchronize_device(sim.device)
    frames = max(1, math.ceil(seconds * FPS))
    times = {k: [] for k in sims}
    worst = {k: max_strain(s.positions(), n) for k, s in sims.items()}
    for _ in range(rounds):
        for k, sim in sims.items():
            wall = 0.0
            for _ in range(frames):
                t0 = time.perf_counter()
                sim.step()
                wp.synchronize_device(sim.device)
                wall += time.perf_counter() - t0
                worst[k] = max(worst[k], max_strain(sim.positions(), n))
            times[k].append(wall / (frames / FPS))
    limiter = sims["limited"].solver.passes[0]
    free_s, limited_s = statistics.median(times["free"]), statistics.median(times["limited"])
    return {
        "case": f"strain-{integrator}-{n}",
        "device": str(sims["free"].device),
        "particles": n * n,
        "max_strain_limit": limit,
        "substeps": {k: s.substeps for k, s in sims.items()},
        "free_s_per_sim_s": free_s,
        "limited_s_per_sim_s": limited_s,
        "cost": limited_s / free_s,
        "free_max_strain": worst["free"],
        "limited_max_strain": worst["limited"],
        "last_rounds": limiter.last_rounds,
        "capped_frames": limiter.capped_frames,
        "frames": 1 + frames * rounds,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--sizes", default="32")
    p.add_argument("--integrators", default="verlet,implicit")
    p.add_argument("--limit", type=float, default=0.01)
    p.add_argument("--seconds", type=float, default=0.5)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json")
    args = p.parse_args(argv)
    records = []
    for n in (int(s) for s in args.sizes.split(",")):
        for integrator in args.integrators.split(","):
            try:
                r = measure(args.device, n, integrator, args.limit, args.seconds, args.rounds)
            except Exception as err:  # one failing case must not lose the others
                r = {"case": f"strain-{integrator}-{n}", "error": f"{type(err).__name__}: {err}"}
            records.append(r)
            print({k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()}, flush=True)
    _write(args.json, records)
    return 1 if any("error" in r for r in records) else 0


if __name__ == "__main__":
    sys.exit(main())

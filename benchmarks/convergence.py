"""Does a cloth stay the same cloth as its resolution rises? Settled shapes at several resolutions, compared.

    python -m benchmarks.convergence --device cuda [--sizes 16,32,64,128,256] [--frames 900] [--json OUT.jsonl]
                                     [--usd-dir DIR]

Two studies, one record a case:

- *sag*: a 1 m x 1 m vertical sheet (orientation xy) of 0.2 kg pinned at its top corners, drag 1, settled for
  ``--frames`` frames; the sag of its free top edge (the pinned corners' height minus the top edge's middle),
  with the per-spring model of the demo (ke 400 / 200 / 10, kd 0.01 / 0.01 / 0.001: the model whose bend
  springs soften with resolution) and with a material (density 0.2, S 600 N/m, G 200 N/m, the demo's
  in-plane stiffness, and B 1e-4 N m).
- *drape*: the same material, and the ``cotton`` preset (and, pinned, the demo's springs), as a horizontal
  sheet pinned at two corners (whose free edge between the pins sags, recorded too), and as a
  sheet dropped over a sphere (r 0.3 m, friction 0.5) onto a floor; the RMS difference of each settled shape
  from the next finer one, sampled at the same material points (every other particle of the finer grid, whose
  size is 2n - 1).

The sizes given are rounded to 2^k + 1 particles so that the coarser grid's particles are the finer one's.
Timings are not the point here; the run's wall time is recorded for planning.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

MATERIAL = dict(density=0.2, stretch_stiffness=600.0, shear_stiffness=200.0, bending_stiffness=1e-4)


def _sheet(n, model, orientation, pin, center):
    import cloth_warp as cw

    options = dict(name="sheet", resolution=(n, n), size=(1.0, 1.0), center=center, orientation=orientation, pin=pin)
    if model == "springs":
        options.update(
            mass=0.2,
            stretch=cw.Springs(ke=400.0, kd=0.01),
            shear=cw.Springs(ke=200.0, kd=0.01),
            bend=cw.Springs(ke=10.0, kd=0.001),
        )
    elif model == "cotton":
        options.update(material="cotton")
    else:
        options.update(material=cw.Material(**MATERIAL))
    return cw.Cloth(thickness=0.005, **options)


def settle(device, n, model, case, frames, usd_dir=None):
    """The settled positions (n, n, 3) of one case, and the simulator."""
    import cloth_warp as cw

    if case == "sag":
        cloth = _sheet(n, model, "xy", "top-corners", (0.0, 1.5, 0.0))
        scene = cw.Scene(simulation=cw.Simulation(fps=60.0, drag=1.0), cloths=[cloth])
    elif case == "pinned":
        cloth = _sheet(n, model, "xz", "top-corners", (0.0, 1.2, 0.0))
        scene = cw.Scene(simulation=cw.Simulation(fps=60.0, drag=1.0), cloths=[cloth], planes=[cw.Plane()])
    else:
        cloth = _sheet(n, model, "xz", "none", (0.0, 0.8, 0.0))
        spheres = [cw.Sphere(center=(0.0, 0.45, 0.0), radius=0.3, friction=0.5)]
        scene = cw.Scene(
            simulation=cw.Simulation(fps=60.0, drag=1.0),
            cloths=[cloth],
            spheres=spheres,
            planes=[cw.Plane(friction=0.5)],
        )
    sim = cw.Simulator.from_scene(scene, device=device)
    sim.step(frames)
    if usd_dir:
        cw.simulate_to_usd(sim, os.path.join(usd_dir, f"{case}-{model}-{n}.usdc"), frames=1)
    return sim.positions().reshape(n, n, 3).astype(np.float64), sim


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.convergence", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", default="17,33,65,129,257")
    parser.add_argument("--frames", type=int, default=900)
    parser.add_argument("--json")
    parser.add_argument("--usd-dir", help="write each settled shape (one frame) as NAME.usdc here")
    parser.add_argument("--cases", default="sag,pinned,sphere", help="which studies (default all)")
    parser.add_argument("--models", default="springs,material,cotton", help="which cloth models (default all)")
    args = parser.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    from benchmarks.run import run_provenance

    sizes = sorted({2 ** round(np.log2(max(int(s) - 1, 2))) + 1 for s in args.sizes.split(",")})
    records = []
    plan = [("sag", m) for m in ("springs", "material")] + [("pinned", "springs")]
    plan += [(c, m) for c in ("pinned", "sphere") for m in ("material", "cotton")]
    plan = [(c, m) for c, m in plan if c in args.cases.split(",") and m in args.models.split(",")]
    for case, model in plan:
        shapes, record = {}, {"case": case, "model": model, "sizes": sizes, "frames": args.frames}
        for n in sizes:
            t0 = time.perf_counter()
            shapes[n], sim = settle(args.device, n, model, case, args.frames, args.usd_dir)
            record.setdefault("substeps", []).append(sim.substeps)
            record.setdefault("wall_s", []).append(time.perf_counter() - t0)
            if case in ("sag", "pinned"):  # the free edge between the two pinned corners (row j = n - 1)
                top = shapes[n][-1]
                record.setdefault("sag_mm", []).append(1e3 * float(0.5 * (top[0, 1] + top[-1, 1]) - top[n // 2, 1]))
            print(f"{case:<7}{model:<9}{n:>5}^2 substeps {sim.substeps:>5}  {record['wall_s'][-1]:.1f} s", flush=True)
        record["rms_mm"] = [
            1e3 * float(np.sqrt(np.mean(np.sum((shapes[f][::2, ::2] - shapes[c]) ** 2, axis=-1))))
            for c, f in zip(sizes[:-1], sizes[1:], strict=True)
        ]
        record["device"] = str(sim.device)
        record["gpu"] = sim.device.name if sim.device.is_cuda else None
        record.update({k: v for k, v in run_provenance().items() if k not in record})
        sag = f"sag mm {np.round(record['sag_mm'], 2).tolist()}  " if "sag_mm" in record else ""
        print(f"  {sag}rms mm {np.round(record['rms_mm'], 2).tolist()}")
        records.append(record)
        if args.json:
            with open(args.json, "w") as f:
                f.writelines(json.dumps(r) + "\n" for r in records)
    return 0


if __name__ == "__main__":
    sys.exit(main())

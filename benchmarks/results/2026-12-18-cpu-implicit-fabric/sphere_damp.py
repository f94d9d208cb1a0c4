"""Issue 20's sphere scene (benchmarks.implicit_fabric.scene), cotton with a Rayleigh damping time, both integrators:
RMS distance of the implicit cloth's final shape (240 frames) to the explicit one's."""
import sys, numpy as np, warp as wp
wp.config.quiet = True
import cloth_warp as cw
from benchmarks import implicit_fabric as F
n, damping = int(sys.argv[1]), float(sys.argv[2])
out = {}
for integ in ("verlet", "implicit"):
    sc = F.scene(n, integ)
    if damping:
        sc.cloths[0].material = cw.Material(preset="cotton", damping=damping)
    sim = cw.Simulator.from_scene(sc, device="cpu")
    sim.step(240)
    out[integ] = (sim.positions(copy=True).astype(np.float64), sim.substeps, F.structural_strain(sim.positions(), n))
q0, q1 = out["verlet"][0], out["implicit"][0]
print(f"n {n} damping {damping:g}: substeps {out['verlet'][1]} / {out['implicit'][1]}, strain {out['verlet'][2]:.4f} / {out['implicit'][2]:.4f}, "
      f"RMS {1e3 * np.sqrt(((q1 - q0) ** 2).sum(1).mean()):.1f} mm, mean height {q0[:, 1].mean():.4f} / {q1[:, 1].mean():.4f}", flush=True)

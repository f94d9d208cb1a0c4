"""Issue 20's sphere scene (benchmarks.implicit_fabric.scene), cotton, 240 frames: the RMS distance of each run's final shape
to the explicit solver's at substeps = "auto" (209), as the substeps of the run grow.

    SCHEME=bdf2 PYTHONPATH=. python benchmarks/results/2026-12-18-cpu-bdf2/substeps.py 32 implicit:2 implicit:32

Each argument INTEGRATOR:SUBSTEPS[:TOLERANCE]; DAMP=<Rayleigh damping time [s]> gives the cotton that damping; MU=<mu>
sets the sphere's and the floor's friction; SAVE=<dir> keeps each final shape (.npy); SCHEME=<euler|bdf2> the implicit runs' scheme (a copy of
2026-12-18-cpu-implicit-fabric/substeps.py with that one option)."""
import os, sys, time
import numpy as np, warp as wp
wp.config.quiet = True
import cloth_warp as cw
from benchmarks import implicit_fabric as F
n = int(sys.argv[1]); runs = sys.argv[2:]
def run(integ, **kw):
    sc = F.scene(n, integ, **kw)
    if os.environ.get("DAMP"):
        sc.cloths[0].material = cw.Material(preset="cotton", damping=float(os.environ["DAMP"]))
    if os.environ.get("MU") is not None:
        sc.spheres[0].friction = float(os.environ["MU"]); sc.planes[0].friction = float(os.environ["MU"])
    sim = cw.Simulator.from_scene(sc, device="cpu")
    t = time.time(); sim.step(240)
    return sim.positions(copy=True).astype(np.float64), sim.substeps, F.structural_strain(sim.positions(), n), time.time() - t
save = os.environ.get("SAVE")
ref = run("verlet")
if save: np.save(f"{save}/explicit-auto.npy", ref[0])
print("explicit", ref[1], f"{ref[2]:.4f}", f"h {ref[0][:,1].mean():.4f}", f"{ref[3]:.0f}s", flush=True)
for r in runs:
    integ, sub, *tol = r.split(":")
    kw = {"substeps": int(sub) if sub != "auto" else "auto"}
    if integ == "implicit" and os.environ.get("SCHEME"): kw["scheme"] = os.environ["SCHEME"]
    if tol: kw["tolerance"] = float(tol[0])
    q = run(integ, **kw)
    if save: np.save(f"{save}/{r.replace(':', '-')}.npy", q[0])
    print(r, q[1], f"{q[2]:.4f}", f"h {q[0][:,1].mean():.4f}", f"RMS {1e3*np.sqrt(((q[0]-ref[0])**2).sum(1).mean()):.1f} mm", f"{q[3]:.0f}s", flush=True)

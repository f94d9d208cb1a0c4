# PYTHONPATH=. python benchmarks/results/2026-12-18-cpu-bdf2/targets.py (from the repository root)
# Issue 20's CPU targets with scheme = "bdf2" (every implicit Simulation made bdf2), from the tests' own scenes
import sys, numpy as np, warp as wp
wp.config.quiet = True
sys.path[:0] = ["tests", "tests/physics"]
from cloth_warp.scene import scene as S
orig = S.Simulation.__post_init__
def post(self):
    orig(self)
    if self.integrator == "implicit":
        self.scheme = "bdf2"
S.Simulation.__post_init__ = post
import test_implicit as T
(e, ew), (i, iw) = T._cotton_over_sphere("verlet"), T._cotton_over_sphere("implicit")
print("cotton 32^2: strain last", round(T._strain(i, 32) / T._strain(e, 32), 3), "x explicit; worst", round(iw / ew, 3), "x; mean height diff mm", round(1e3 * abs(e.positions()[:, 1].mean() - i.positions()[:, 1].mean()), 2), "; RMS mm", round(1e3 * float(np.sqrt(((e.positions().astype(float) - i.positions()) ** 2).sum(1).mean())), 1), flush=True)
ex, _ = T._stiff_cloth("verlet", drag=2.0)
m = [T._stiff_cloth("implicit", drag=2.0, substeps=1, iterations=c)[0] for c in (200, 1000)]
print("stiff hung, last 0.5 s mm: explicit", round(ex * 1e3, 1), "bdf2 caps 200/1000", [round(x * 1e3, 1) for x in m], flush=True)
ex, _ = T._stiff_cloth("verlet", sphere=True, frames=270)
m = [T._stiff_cloth("implicit", sphere=True, frames=270, substeps=1, iterations=c)[0] for c in (30, 100, 1000)]
print("stiff on sphere, last 0.5 s mm: explicit", round(ex * 1e3, 2), "bdf2 caps 30/100/1000", [round(x * 1e3, 2) for x in m], flush=True)
for kind in ("mesh", "grid"):
    print("incline", kind, "bdf2 slid m at 20/35 deg", round(T._incline("implicit", 20.0, kind=kind), 4), round(T._incline("implicit", 35.0, kind=kind), 3), flush=True)

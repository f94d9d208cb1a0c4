# PYTHONPATH=. python benchmarks/results/2026-12-18-cpu-bdf2/targets_sc.py (from the repository root)
# Issue 20's self-collision targets with scheme = "bdf2" (every implicit Simulation made bdf2), the tests' scenes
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
import test_self_collision as T
off, c_off = T._cotton_dropped(False)
on, c_on = T._cotton_dropped(True)
lim, c_lim = T._cotton_dropped(True, max_strain=0.01)
print(f"cotton 16^2 dropped: worst strain off {off*100:.2f}% on {on*100:.2f}% on+max_strain {lim*100:.2f}%; crossings {c_off} {c_on} {c_lim}", flush=True)
off1, _ = T._cotton_dropped(False, frames=25, substeps=1)
on1, c1 = T._cotton_dropped(True, frames=25, substeps=1)
print(f"at one substep: off {off1*100:.2f}% on {on1*100:.2f}% crossings {c1}", flush=True)
for name in ("fold", "sphere"):
    counts, gaps, *_ = T._run(name, True, "implicit", "cpu", "bdf2")  # the tests' _scene sets the scheme itself
    print(f"{name}: crossings {counts.max()}, least gap {gaps.min()*1e3:.2f} mm (thickness {T.THICKNESS*1e3:g} mm, bound {1e3*(T.THICKNESS - T.IMPLICIT_TOLERANCE):.2f})", flush=True)

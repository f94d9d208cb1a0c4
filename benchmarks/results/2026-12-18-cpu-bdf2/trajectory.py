# PYTHONPATH=. python benchmarks/results/2026-12-18-cpu-bdf2/trajectory.py PRESET INTEGRATOR SUBSTEPS [TOL|-] [DAMPING]
# The falling Cusick specimen (benchmarks.cusick's, 40 cells): its DC [%] on a 1 mm raster every 0.25 s for 4 s.
# INTEGRATOR: verlet, implicit (backward Euler) or bdf2 (the implicit integrator's scheme = "bdf2").
import sys, numpy as np, warp as wp
wp.config.quiet = True
import cloth_warp as cw
from benchmarks import cusick as C
from benchmarks.cusick_specimen import drape_coefficient, shadow_area, specimen_mesh
preset, integ, sub = sys.argv[1], sys.argv[2], sys.argv[3]
scheme = "bdf2" if integ == "bdf2" else None
integ = "implicit" if integ == "bdf2" else integ
sub = sub if sub == "auto" else int(sub)
tol = float(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[4] != "-" else None
damping = float(sys.argv[5]) if len(sys.argv) > 5 else 0.0
rest, faces, rings = specimen_mesh(40)
pinned = np.flatnonzero(np.hypot(rest[:, 0], rest[:, 2]) <= C.DISC_DIAMETER / 2 + 1e-9)
cloth = cw.Cloth(name="specimen", vertices=rest, faces=faces, material=cw.Material(preset=preset, damping=damping) if damping else preset,
                 pin=[[int(k)] for k in pinned], thickness=C.THICKNESS)
kw = dict(tolerance=tol, iterations=1000) if tol else {}
if scheme:
    kw["scheme"] = scheme
scene = cw.Scene(simulation=cw.Simulation(fps=60.0, integrator=integ, drag=2.0, substeps=sub, **kw), cloths=[cloth])
sim = cw.Simulator.from_scene(scene, device="cpu")
out = []
for k in range(16):
    sim.step(15)
    out.append(round(drape_coefficient(shadow_area(sim.positions(copy=True), faces, 0.001)), 1))
print(preset, integ, sub, tol, damping, sim.substeps, out, flush=True)

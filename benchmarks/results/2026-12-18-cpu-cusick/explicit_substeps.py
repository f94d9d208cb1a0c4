import sys, numpy as np, warp as wp
wp.config.quiet = True
import cloth_warp as cw
from benchmarks import cusick as C
from benchmarks.cusick_specimen import drape_coefficient, shadow_area, specimen_mesh
sub, damping = int(sys.argv[1]), float(sys.argv[2])
rest, faces, rings = specimen_mesh(40)
pinned = np.flatnonzero(np.hypot(rest[:, 0], rest[:, 2]) <= C.DISC_DIAMETER / 2 + 1e-9)
cloth = cw.Cloth(name="specimen", vertices=rest, faces=faces, material=cw.Material(preset="cotton", damping=damping) if damping else "cotton",
                 pin=[[int(k)] for k in pinned], thickness=C.THICKNESS)
scene = cw.Scene(simulation=cw.Simulation(fps=60.0, integrator="verlet", drag=2.0, substeps=sub), cloths=[cloth])
sim = cw.Simulator.from_scene(scene, device="cpu")
out = []
for k in range(12):
    sim.step(15)
    out.append(round(drape_coefficient(shadow_area(sim.positions(copy=True), faces, 0.001)), 1))
print(sub, damping, out, flush=True)

import sys, time
import numpy as np
import cloth_warp as cw
from cloth_warp import Cloth, Scene, Simulation, Sphere, Plane, Springs, Simulator
label = sys.argv[1]
def run(name, scene, frames):
    sim = Simulator.from_scene(scene, device="cpu")
    sim.step(1)
    c0 = sim.convergence()
    t = time.perf_counter(); sim.step(frames); dt = time.perf_counter() - t
    c = sim.convergence()
    q = sim.positions()
    print(f"{label} {name}: {dt:.2f} s, sweeps {c.sweeps - c0.sweeps}, capped {getattr(c, 'capped', getattr(c, 'capped_substeps', '?'))}, residual {getattr(c,'residual','?')}, ymean {q[...,1].mean():.5f}", flush=True)
def cotton(n, frames, **kw):
    cloth = Cloth(name="sheet", resolution=(n, n), size=(1.0, 1.0), center=(0.0, 1.1, 0.0), orientation="xz",
                  material="cotton", pin="top-corners", thickness=0.01)
    scene = Scene(simulation=Simulation(fps=60.0, integrator="implicit", drag=1.0, **kw), cloths=[cloth],
                  spheres=[Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)], planes=[Plane(friction=0.6)])
    run(f"cotton{n}", scene, frames)
def stiff(frames):
    s = Springs(ke=1e5, kd=10.0)
    cloth = Cloth(name="s", resolution=(24, 24), size=(1.0, 1.0), center=(0.0, 1.1, 0.0), orientation="xz",
                  pin="top-corners", mass=0.2, stretch=s, shear=s, bend=Springs(ke=10.0, kd=0.01), thickness=0.01)
    scene = Scene(simulation=Simulation(fps=60.0, integrator="implicit", drag=1.0, substeps=1, iterations=1000),
                  cloths=[cloth], spheres=[Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)], planes=[Plane(friction=0.6)])
    run("stiff24", scene, frames)
def sc(frames):
    cloth = Cloth(name="sheet", resolution=(24, 24), size=(1.0, 1.0), center=(0.0, 1.2, 0.0), orientation="xz",
                  material="cotton", thickness=0.01, max_strain=0.01)
    scene = Scene(simulation=Simulation(fps=60.0, integrator="implicit", drag=1.0, self_collision=True), cloths=[cloth],
                  spheres=[Sphere(center=(0.0, 0.45, 0.0), radius=0.3, friction=0.4)], planes=[Plane(friction=0.6)])
    run("sc24", scene, frames)
for f in sys.argv[2].split(","):
    {"c32": lambda: cotton(32, 60), "stiff": lambda: stiff(120), "sc": lambda: sc(60), "c64": lambda: cotton(64, 20)}[f]()

"""How often cloths pass through themselves, without self-collision and with it: folding scenes, crossing counts.

    python -m benchmarks.crossings --device cpu [--frames N] [--json OUT] [--usd DIR] [--scenes NAME,...]
                                   [--fabric cotton|springs] [--self-collision] [--resolution N]

Each scene runs with the current simulator and, at every output frame (time code 0, the initial state,
through N), counts the pairs of triangles that intersect with the exact test of ``tests/geometry.py``
(imported by path; numpy only, independent of the simulator): within each cloth, pairs sharing no vertex;
between two cloths of the scene, every pair. A pair counts while it intersects, so layers that went through
each other keep counting frame after frame. Intersections are closed: two triangles lying exactly in one
plane and overlapping count too, and they are counted apart (``coplanar``): that is what two layers pressed
onto the floor at the same height (the collision thickness) give. Reported per scene and count: the frames
with crossings, the first such frame, the maximum (and its frame), the final count and how many of those are
coplanar, and the most piercing (not coplanar) crossings at any one frame. ``--usd DIR`` also writes each
scene to ``DIR/<scene>.usdc`` (through ``cw.simulate_to_usd``, counting in its frame hook), to look at with
``cloth-warp render DIR/<scene>.usdc --out <scene>.png --frames 0:N+1:30``.

Scenes: 24 x 24 sheets of 0.6 m of ``--fabric`` (default the ``cotton`` material preset; ``springs``: a
per-spring sheet of 50 g, stretch/shear/bend ke 1000/500/2 N/m), collision thickness 5 mm,
``substeps = "auto"``, a floor with friction 0.5, air drag 0.2/s, 60 fps:

- ``fold``: one sheet standing vertically ("xy") with its lower edge 3 cm above the floor, tipped by an initial
  velocity of 0.4 m/s along z: it lands on its lower edge, buckles and collapses onto itself.
- ``stack``: two horizontal sheets 4 cm apart (the upper one shifted 0.1 m along x and 0.05 m along z), dropped
  from 0.3 m: the lower one stops on the floor and the upper one falls through it into the same plane.
- ``stack_tilted``: the same two sheets parallel and 4 cm apart but tilted 75 degrees from the floor (mesh
  cloths: the grid's vertices and triangles rotated about z), the lower edge 3 cm up, moving 0.3 m/s towards
  their lower side: they fall over, each folding onto itself and into the other.
- ``sphere``: one sheet 0.3 m above the floor (centre), dropped onto a sphere of radius 0.1 m resting on the
  floor (friction 0.4), draping around it into folds.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import sys
import time

import numpy as np

_GEOMETRY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "geometry.py")


def _geometry():
    spec = importlib.util.spec_from_file_location("cloth_warp_tests_geometry", _GEOMETRY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


RESOLUTION = 24
SIZE = 0.6
THICKNESS = 0.005
TILT_DEG = 75.0
GAP = 0.04


def _fabric(fabric: str) -> dict:
    import cloth_warp as cw

    if fabric == "springs":
        return dict(
            mass=0.05,
            stretch=cw.Springs(ke=1000.0, kd=0.05),
            shear=cw.Springs(ke=500.0, kd=0.05),
            bend=cw.Springs(ke=2.0, kd=0.001),
        )
    return dict(material=fabric)


def _grid_sheet(fabric, name, center, orientation="xz", velocity=(0.0, 0.0, 0.0), resolution=RESOLUTION):
    import cloth_warp as cw

    return cw.Cloth(
        name=name,
        resolution=(resolution, resolution),
        size=(SIZE, SIZE),
        center=center,
        orientation=orientation,
        velocity=velocity,
        thickness=THICKNESS,
        **_fabric(fabric),
    )


def _rotation_z(degrees):
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _tilted_sheet(fabric, name, center, degrees, velocity, resolution=RESOLUTION):
    """A horizontal grid sheet (the builder's vertices and triangles) rotated by ``degrees`` about z, as a mesh."""
    import cloth_warp as cw
    from cloth_warp.builder import grid_triangles, grid_vertices

    res = (resolution, resolution)
    vertices = grid_vertices(res, (SIZE, SIZE), (0.0, 0.0, 0.0), "xz") @ _rotation_z(degrees).T + center
    faces = grid_triangles(res, "xz").astype(np.int64)
    if fabric == "springs":  # a mesh has no shear springs: its diagonals are edges (stretch)
        model = {k: v for k, v in _fabric(fabric).items() if k != "shear"}
    else:
        model = _fabric(fabric)
    return cw.Cloth(name=name, vertices=vertices, faces=faces, velocity=velocity, thickness=THICKNESS, **model)


def scenes(
    frames: int,
    fabric: str = "cotton",
    *,
    resolution: int = RESOLUTION,
    self_collision: bool = False,
    integrator: str = "verlet",
    substeps="auto",
) -> dict:
    """The scenes by name; ``resolution`` particles along each side of every sheet, the simulation's
    ``self_collision``, ``integrator`` and ``substeps``."""
    import cloth_warp as cw

    def make(cloths, spheres=()):
        simulation = cw.Simulation(
            fps=60, frames=frames, substeps=substeps, drag=0.2, self_collision=self_collision, integrator=integrator
        )
        return cw.Scene(
            simulation=simulation,
            cloths=cloths,
            spheres=list(spheres),
            planes=[cw.Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction=0.5)],
        )

    res = resolution
    half = 0.5 * SIZE
    normal = _rotation_z(TILT_DEG) @ np.array([0.0, 1.0, 0.0])
    low = np.array([0.0, half * np.sin(np.radians(TILT_DEG)) + 0.03, 0.0])  # lower edge 3 cm up
    return {
        "fold": make(
            [_grid_sheet(fabric, "sheet", (0.0, half + 0.03, 0.0), "xy", velocity=(0.0, 0.0, 0.4), resolution=res)]
        ),
        "stack": make(
            [
                _grid_sheet(fabric, "lower", (0.0, 0.30, 0.0), resolution=res),
                _grid_sheet(fabric, "upper", (0.1, 0.30 + GAP, 0.05), resolution=res),
            ]
        ),
        "stack_tilted": make(
            [
                _tilted_sheet(fabric, "lower", low, TILT_DEG, (-0.3, 0.0, 0.0), res),
                _tilted_sheet(fabric, "upper", low + GAP * normal + [0.0, 0.0, 0.03], TILT_DEG, (-0.3, 0.0, 0.0), res),
            ]
        ),
        "sphere": make(
            [_grid_sheet(fabric, "sheet", (0.0, 0.30, 0.0), resolution=res)],
            spheres=[cw.Sphere(center=(0.0, 0.1, 0.0), radius=0.1, friction=0.4)],
        ),
    }


class Counter:
    """Counts the crossings of every cloth (key: its name) and of every pair of cloths (key ``"a|b"``), and how
    many of them are coplanar overlaps, at each frame it is called for (world 0 of a batch)."""

    def __init__(self, sim, geometry):
        self.geometry = geometry
        self.cloths = [(c.name, c.particle_start + np.asarray(c.triangles, dtype=np.int64)) for c in sim.model.cloths]
        self.keys = [name for name, _ in self.cloths]
        self.keys += [f"{a}|{b}" for k, (a, _) in enumerate(self.cloths) for b, _ in self.cloths[k + 1 :]]
        self.counts = {key: [] for key in self.keys}
        self.coplanar = {key: [] for key in self.keys}
        self.frames = []
        self.seconds = 0.0

    def __call__(self, sim):
        start = time.perf_counter()
        x = sim.positions(world=0) if sim.model.world_count > 1 else sim.positions()
        x = np.asarray(x, dtype=np.float64)
        g = self.geometry
        for name, tris in self.cloths:
            self._add(name, x, tris, tris, g.crossing_pairs(x, tris))
        for k, (a, ta) in enumerate(self.cloths):
            for b, tb in self.cloths[k + 1 :]:
                self._add(f"{a}|{b}", x, ta, tb, g.crossing_pairs_between(x, ta, tb))
        self.frames.append(sim.frame)
        self.seconds += time.perf_counter() - start

    def _add(self, key, x, ta, tb, pairs):
        self.counts[key].append(len(pairs))
        self.coplanar[key].append(int(self.geometry.coplanar_mask(x, ta, tb, pairs).sum()))

    def summary(self) -> dict:
        out = {}
        for key, counts in self.counts.items():
            c = np.asarray(counts)
            hit = np.flatnonzero(c > 0)
            out[key] = dict(
                frames_with_crossings=int(len(hit)),
                first_frame_with_crossings=int(self.frames[hit[0]]) if len(hit) else None,
                max_crossings=int(c.max()),
                max_at_frame=int(self.frames[int(c.argmax())]),
                final_crossings=int(c[-1]),
                final_coplanar=int(self.coplanar[key][-1]),
                max_piercing=int((c - np.asarray(self.coplanar[key])).max()),
            )
        return out


def run_scene(name, scene, frames, device, geometry, usd_dir=None) -> dict:
    import cloth_warp as cw

    start = time.perf_counter()
    sim = cw.Simulator.from_scene(scene, device=device)
    sim.load_kernels()
    setup = time.perf_counter() - start
    counter = Counter(sim, geometry)
    start = time.perf_counter()
    usd = None
    if usd_dir is None:
        counter(sim)
        for _ in range(frames):
            sim.step()
            counter(sim)
    else:
        os.makedirs(usd_dir, exist_ok=True)
        usd = os.path.join(usd_dir, f"{name}.usdc")
        if os.path.exists(usd):
            os.remove(usd)
        usd = cw.simulate_to_usd(sim, usd, frames=frames, on_frame=counter, scene=scene)
    wall = time.perf_counter() - start
    triangles = {c.name: len(c.triangles) for c in sim.model.cloths}
    return dict(
        scene=name,
        device=str(sim.device),
        date=datetime.date.today().isoformat(),
        frames=frames,
        fps=sim.fps,
        substeps=sim.substeps,
        particles=sim.model.particle_count,
        triangles=triangles,
        setup_s=round(setup, 3),
        run_s=round(wall, 3),
        counting_s=round(counter.seconds, 3),
        usd=usd,
        counts=counter.summary(),
        per_frame=counter.counts,
        per_frame_coplanar=counter.coplanar,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--fabric", default="cotton", help="a material preset name, or 'springs' (per-spring model)")
    parser.add_argument("--json", help="write the records (one JSON object per scene and line) here")
    parser.add_argument("--usd", help="also write each scene to DIR/<scene>.usdc")
    parser.add_argument("--scenes", help="comma-separated subset of: fold, stack, stack_tilted, sphere")
    parser.add_argument("--verbose", action="store_true", help="show Warp's own messages")
    parser.add_argument("--self-collision", action="store_true", help="with [simulation] self_collision = true")
    parser.add_argument("--resolution", type=int, default=RESOLUTION, help="particles along each side of a sheet")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error("--frames must be >= 1")

    import warp as wp

    if not args.verbose:
        wp.config.quiet = True
        wp.config.log_level = wp.LOG_ERROR
    geometry = _geometry()
    all_scenes = scenes(args.frames, args.fabric, resolution=args.resolution, self_collision=args.self_collision)
    names = args.scenes.split(",") if args.scenes else list(all_scenes)
    unknown = [n for n in names if n not in all_scenes]
    if unknown:
        parser.error(f"unknown scene(s) {', '.join(unknown)}; choose from {', '.join(all_scenes)}")
    records = []
    sc = "on" if args.self_collision else "off"
    print(f"fabric {args.fabric}, {args.frames} frames (counted at time codes 0..{args.frames}), self-collision {sc}")
    header = ("scene", "count", "frames w/", "first", "max", "at", "final", "coplanar", "max pierce")
    print(f"{header[0]:13} {header[1]:13}" + "".join(f"{h:>11}" for h in header[2:]))
    for name in names:
        rec = run_scene(name, all_scenes[name], args.frames, args.device, geometry, args.usd)
        rec["fabric"] = args.fabric
        rec["self_collision"] = args.self_collision
        records.append(rec)
        for key, s in rec["counts"].items():
            first = "-" if s["first_frame_with_crossings"] is None else s["first_frame_with_crossings"]
            values = (
                s["frames_with_crossings"],
                first,
                s["max_crossings"],
                s["max_at_frame"],
                s["final_crossings"],
                s["final_coplanar"],
                s["max_piercing"],
            )
            print(f"{name:13} {key:13}" + "".join(f"{v:>11}" for v in values))
        usd = f", {rec['usd']}" if rec["usd"] else ""
        print(
            f"{'':13} {rec['substeps']} substeps/frame, {rec['particles']} particles, run {rec['run_s']:.1f} s "
            f"(counting {rec['counting_s']:.1f} s), setup {rec['setup_s']:.1f} s{usd}"
        )
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as f:
            for rec in records:
                f.write(json.dumps(rec) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

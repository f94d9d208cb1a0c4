"""The Cusick drape test (BS 5058:1973; ISO 9073-9 for nonwovens) on every fabric preset, in both integrators.

    python -m benchmarks.cusick [--device cpu] [--cells 40] [--presets cotton,...] [--integrators verlet,implicit]
                                [--drag 2] [--settle-speed 0.002] [--max-seconds 30] [--pixel 0.0005]
                                [--out DIR [--name NAME]] [--usd DIR] [--cross] [--imperfection MM --seeds 0,1,2]
                                [--damping S] [--gravity-ramp S]
                                [--implicit-substeps N] [--iterations N] [--tolerance T]   # diagnosis only
                                [--scheme euler|bdf2]   # the implicit integrator's scheme (default: its own)

A circular specimen of 30 cm diameter is clamped between two discs of 18 cm diameter and drapes under its own
weight; the test measures the area ``A_s`` of its shadow cast vertically and reports the drape coefficient
``DC = (A_s - A_d) / (A_0 - A_d)``, ``A_d`` the disc's area and ``A_0`` the flat specimen's (Cusick 1968, "The
measurement of fabric drape", J. Text. Inst. 59). Here, with the package's public API only:

- The specimen is a triangle mesh (``cw.Cloth(vertices=..., faces=..., material=preset)``) of concentric rings,
  ``--cells`` across the diameter (ring spacing ``h = 30 cm / cells``, ring ``k`` of ``6 k`` vertices: nearly
  equilateral triangles, side about ``h``), each ring turned by a random phase (seed 0) so that the mesh has no
  six-fold symmetry of its own to impose on the folds. Its membrane is the orthotropic triangle of README
  "Materials" (warp along x, weft along z: stiff along both, soft in shear, so its bias directions drape most, as
  a woven specimen's do); the folds start from that and from the mesh's irregularity.
- The clamp: every vertex within 9 cm of the centre is pinned (the two discs hold that area flat). The specimen
  starts flat, horizontal and at rest, and falls under gravity with air drag ``--drag`` [1/s] (``Simulation.drag``)
  until settled: checked every ``CHECK_SECONDS``, the largest distance a particle moved in the last frame, times
  the frame rate, below ``--settle-speed`` [m/s] and the DC within ``DC_STEADY_PP`` of its value a simulated second
  before, after at least ``MIN_SECONDS``; or ``--max-seconds`` of simulated time (then ``settled: false``). The
  frame's displacement, not ``sim.velocities()``: the explicit solver's membrane modes keep a float32 round-off
  jitter of 1-5 cm/s (micrometres of amplitude, more the farther from the origin) that no drag settles. No colliders,
  no self-collision (off by default in the package); the record counts the settled mesh's crossing triangle pairs
  (``crossings``: pairs sharing no vertex that intersect, the exact test of ``tests/geometry.py``), so a fold
  that passed through another shows.
- Integrators: ``"verlet"`` with ``substeps="auto"`` and ``"implicit"`` with its defaults (``substeps="auto"``,
  its iteration cap and tolerance); the implicit record has ``sim.convergence().describe()``.
- The shadow: the union of the settled triangles projected on the horizontal plane, rasterised with numpy on a
  grid of ``--pixel`` (a pixel counts when its centre is inside a triangle); ``A_0`` and ``A_d`` are the nominal
  areas of the 30 cm and 18 cm circles. The same raster of the flat mesh is recorded as a check of the method
  (``flat_raster_area_error``: the mesh's inscribed 6k-gon plus the pixels, against the nominal circle).
- Nodes (folds): the projected radius of the outer ring's vertices as a function of their angle, resampled on 720
  angles and low-passed (Fourier modes up to 16), counted as rises of more than ``NODE_HYSTERESIS`` of its
  peak-to-peak range (at least 1 mm).
- Strain: the largest stretch ``|e| / |e_0| - 1`` over the mesh's edges (the structural springs), and the largest
  compression.
- Time: wall seconds per simulated second of the frames after the first (the first, which compiles, is
  recorded apart as ``first_frame_s``), over the whole run and over its first ``ACTIVE_SECONDS`` (where the
  cloth moves most and the implicit solve takes most sweeps); the settling test's own numpy work is not in it.
- ``--cross``: each integrator restarted, at rest, from the other's settled shape (``Simulator.restore`` of a
  ``cw.Snapshot``) and settled again: whether the other's drape is an equilibrium of this one too.
- ``--imperfection MM --seeds 0,1,...``: one specimen a seed, each laid on the clamp not quite flat: it starts at
  rest with the out-of-plane offsets of ``flatness_imperfection`` (zero on the clamp, growing as the square of the
  distance from the clamp's edge to ``MM`` RMS around the specimen's edge, angular modes 3-15 with random weights
  and phases), its rest shape flat. The same seed gives both integrators the same specimen; with more than one seed
  the table adds each integrator's mean DC over the specimens and their difference, paired by specimen.
- ``--damping S``: the material's Rayleigh damping time (``cw.Material(preset=..., damping=S)``; the presets have
  none), for both integrators and the restarts.
- ``--gravity-ramp S``: a quasi-static drape instead of a fall: gravity grows from 0 to its full value over ``S``
  simulated seconds (smoothstep, ``Simulator.set_gravity`` every frame), then the specimen settles as above. A
  drape that depends on its path only through the dynamics of the fall comes out the same for both integrators.

Published bands (``BANDS``, in ``benchmarks/cusick_report.py`` with the tables): the drape coefficients of the
fabric families, with where each comes from; a preset without a source says so (``band: null``; so far every one:
see ``BANDS``). The issue's own bands, quoted there without a source, are printed beside them marked uncited
(``ISSUE_BANDS``). Targets (from the issue): per preset,
the explicit and implicit DC within ``AGREEMENT_PP`` percentage points; each DC is printed beside its band.
Nothing is asserted or tuned: the figures are what the physics gives. Each record also has the settled drape's
energy against the flat specimen (gravity, membrane, bending: ``energy_mJ``), to say which of two drapes lies
lower. Records, one JSON object a line, go to ``--out DIR/cusick.jsonl`` with the provenance of
``benchmarks.run`` (commit, Warp version, date) and the SHA-1 of the uncommitted changes (``diff_sha1``); the
settled positions of every run go to ``DIR/cusick_positions.npz`` (by case). ``--usd DIR`` also writes each
settled specimen (two frames: the settled one first) to ``DIR/<preset>-<integrator>.usdc``, to look at with
``cloth-warp render FILE --out FILE.png --frames 0:1:1 --camera top|side``.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
import time

import numpy as np

from benchmarks.cusick_report import BANDS, ISSUE_BANDS, table
from benchmarks.cusick_specimen import (
    DISC_DIAMETER,
    SPECIMEN_DIAMETER,
    count_nodes,
    drape_coefficient,
    edges_of,
    flatness_imperfection,
    shadow_area,
    specimen_mesh,
    strains,
)

HEIGHT = 0.0  # m, the clamp's height (no floor: only the shape matters; near 0, float32 positions are finest)
THICKNESS = 0.001  # m, collision distance (no colliders here; kept small)
FPS = 60.0
MIN_SECONDS = 1.0  # settled only after this much simulated time (it starts at rest)
CHECK_SECONDS = 0.25  # how often the settling test runs (simulated time)
CHECK_PIXEL = 0.001  # m, the raster of the DC history (the final DC uses --pixel)
DC_STEADY_PP = 0.1  # settled only when the DC changed less than this over the last simulated second
ACTIVE_SECONDS = 2.0  # the cost is also timed over the drape's first seconds, where the cloth moves most
# Presets with all four values (density, S, G, B); denim and silk lack published stiffnesses (README, Materials).
PRESETS = ("cotton", "cotton_suiting", "jersey", "polyester", "wool")


# ------------------------------------------------------------------------------------------------------------
# One test.


def specimen(
    preset: str,
    integrator: str,
    *,
    device="cpu",
    cells=40,
    drag=2.0,
    implicit=None,
    imperfection=0.0,
    seed=0,
    damping=0.0,
):
    """The test's simulator, at rest: ``(sim, flat positions, faces, rings, pinned, options)``; flat, or with
    ``imperfection`` [m] > 0 started from the flat shape plus :func:`flatness_imperfection` of ``seed`` (its rest
    shape flat either way). ``damping`` [s]: the material's Rayleigh damping time (the presets': 0)."""
    import cloth_warp as cw

    rest, faces, rings = specimen_mesh(cells)
    pinned = np.flatnonzero(np.hypot(rest[:, 0], rest[:, 2]) <= DISC_DIAMETER / 2 + 1e-9)
    start = rest + np.array([0.0, HEIGHT, 0.0])
    cloth = cw.Cloth(
        name="specimen",
        vertices=start,
        faces=faces,
        material=cw.Material(preset=preset, damping=damping) if damping else preset,
        pin=[[int(k)] for k in pinned],
        thickness=THICKNESS,
    )
    options = dict(implicit or {}) if integrator == "implicit" else {}
    options.setdefault("substeps", "auto")
    scene = cw.Scene(simulation=cw.Simulation(fps=FPS, integrator=integrator, drag=drag, **options), cloths=[cloth])
    sim = cw.Simulator.from_scene(scene, device=device)
    if imperfection > 0.0:
        q0 = start.astype(np.float32)
        q0[:, 1] += flatness_imperfection(start, imperfection, seed).astype(np.float32)
        restart(sim, q0)
    return sim, start, faces, rings, pinned, options


def restart(sim, q0) -> None:
    """``sim`` at rest at positions ``q0`` (frame 0), through ``Simulator.restore`` of a ``cw.Snapshot``."""
    import cloth_warp as cw

    q0 = np.asarray(q0, np.float32)
    sim.restore(
        cw.Snapshot(
            particle_q=q0,
            particle_dq=np.zeros_like(q0),
            frame=0,
            time=0.0,
            substeps=sim.substeps,
            control=sim.control.snapshot(),
        )
    )


def settle(sim, faces, pinned, *, settle_speed=2e-3, max_seconds=30.0) -> dict:
    """Steps ``sim`` until settled (module docstring) or ``max_seconds``: what happened (the history every
    ``CHECK_SECONDS``: time, DC on the ``CHECK_PIXEL`` raster, frame-averaged and instantaneous largest speed,
    cumulative wall seconds of the frames after the first)."""
    import warp as wp

    free = np.ones(sim.model.particle_count, bool)
    free[pinned] = False
    t0 = time.perf_counter()
    sim.step()
    wp.synchronize_device(sim.device)
    first_frame_s = time.perf_counter() - t0
    max_frames = sim.frame - 1 + max(2, math.ceil(max_seconds * FPS))
    every, back = round(FPS * CHECK_SECONDS), round(1.0 / CHECK_SECONDS)
    start_frame = sim.frame
    previous = sim.positions(copy=True)
    wall, settled, speed, active_wall = 0.0, False, math.inf, None
    history = {"t": [], "dc": [], "speed": [], "instant_speed": [], "wall_s": []}
    while sim.frame < max_frames:
        t0 = time.perf_counter()
        sim.step()
        wp.synchronize_device(sim.device)
        wall += time.perf_counter() - t0
        q = sim.positions(copy=True)
        # Speed from the frame's displacement, not sim.velocities(): the explicit solver's membrane modes (about
        # 1e4 rad/s) keep a float32 round-off jitter of a few cm/s but micrometres of amplitude, which drag
        # cannot settle and which moves nothing; a frame's displacement averages it out.
        speed = float(np.linalg.norm((q - previous)[free], axis=1).max()) * FPS
        previous = q
        if sim.frame - start_frame == round(ACTIVE_SECONDS * FPS):
            active_wall = wall
        if sim.frame % every:
            continue
        history["t"].append(round(sim.frame / FPS, 4))
        history["dc"].append(round(drape_coefficient(shadow_area(q, faces, CHECK_PIXEL)), 3))
        history["speed"].append(speed)
        history["instant_speed"].append(float(np.linalg.norm(sim.velocities()[free], axis=1).max()))
        history["wall_s"].append(round(wall, 3))
        steady = len(history["dc"]) > back and abs(history["dc"][-1] - history["dc"][-1 - back]) < DC_STEADY_PP
        if sim.frame - start_frame >= MIN_SECONDS * FPS and speed < settle_speed and steady:
            settled = True
            break
    frames = sim.frame - start_frame
    return {
        "settled": settled,
        "simulated_s": (frames + 1) / FPS,
        "final_speed_m_per_s": speed,
        "final_instant_speed_m_per_s": history["instant_speed"][-1] if history["instant_speed"] else None,
        "first_frame_s": first_frame_s,
        "wall_s_per_sim_s": wall / (frames / FPS),
        "wall_s_per_sim_s_active": None if active_wall is None else active_wall / ACTIVE_SECONDS,
        "history": history,
    }


def _geometry():
    """``tests/geometry.py`` (the exact triangle-triangle test, numpy only), imported by path as
    ``benchmarks.crossings`` does."""
    import importlib.util

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "geometry.py")
    spec = importlib.util.spec_from_file_location("cloth_warp_tests_geometry", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def energies(q, start, faces, material) -> dict:
    """The drape's energy against the flat specimen [mJ]: gravity (lumped masses), membrane (the triangles'
    orthotropic energy in their material frames, ``cloth_warp.membrane`` and ``kernels/membrane.py``) and bending
    (the mesh's hinge operator), with numpy forms of what the simulator builds (``cloth_warp.material``,
    ``cloth_warp.bending``). Which of two settled drapes lies lower."""
    from cloth_warp.bending import mesh_bending_operator, operator_energy
    from cloth_warp.material import Material, lumped_masses
    from cloth_warp.membrane import rest_frames

    m = Material(preset=material) if isinstance(material, str) else material
    q, x0 = np.asarray(q, np.float64), np.asarray(start, np.float64)
    f = np.asarray(faces, np.int64)
    gravity = float(np.sum(lumped_masses(x0, faces, m.density) * 9.8 * (q[:, 1] - x0[:, 1])))
    dinv, area = rest_frames(x0, f)
    big_f = np.stack([q[f[:, 1]] - q[f[:, 0]], q[f[:, 2]] - q[f[:, 0]]], 2) @ dinv
    f1, f2 = big_f[:, :, 0], big_f[:, :, 1]
    e1, e2, shear = np.linalg.norm(f1, axis=1) - 1.0, np.linalg.norm(f2, axis=1) - 1.0, np.sum(f1 * f2, axis=1)
    s, g = m.stretch_stiffness, m.shear_stiffness
    membrane = float(np.sum(0.5 * area * (s * (e1**2 + e2**2) + 2.0 * g * e1 * e2 + g * shear**2)))
    bending = float(operator_energy(q, *mesh_bending_operator(x0, faces), m.bending_stiffness))
    parts = {"gravity": gravity, "membrane": membrane, "bending": bending}
    return {k: v * 1e3 for k, v in {**parts, "total": sum(parts.values())}.items()}


def measure(q, start, faces, rings, pixel, material) -> dict:
    """The settled specimen's figures: shadow area, DC, nodes, strains, self-crossings, energy."""
    q = np.asarray(q, np.float64)
    area = shadow_area(q, faces, pixel)
    stretch, compression = strains(q, start, edges_of(faces))
    return {
        "energy_mJ": energies(q, start, faces, material),
        "crossings": len(_geometry().crossing_pairs(q, faces)),
        "shadow_area_m2": area,
        "dc_percent": drape_coefficient(area),
        "nodes": count_nodes(q, rings[-1]),
        "max_stretch": stretch,
        "max_compression": compression,
        "lowest_drop_m": float(HEIGHT - q[:, 1].min()),
    }


def ramp_gravity(sim, faces, seconds: float) -> dict:
    """Steps ``sim`` for ``seconds`` with gravity growing from 0 to its full value (smoothstep of the time, set every
    frame), then leaves it full: the DC every ``CHECK_SECONDS`` on the way (``t``, ``dc``)."""
    full = np.array(sim.control.gravity_host[0], np.float64)
    frames = max(1, round(seconds * FPS))
    every = round(FPS * CHECK_SECONDS)
    history = {"t": [], "dc": []}
    for f in range(frames):
        s = (f + 0.5) / frames
        sim.set_gravity(tuple(full * (s * s * (3.0 - 2.0 * s))))
        sim.step()
        if (f + 1) % every == 0:
            history["t"].append(round((f + 1) / FPS, 4))
            history["dc"].append(round(drape_coefficient(shadow_area(sim.positions(), faces, CHECK_PIXEL)), 3))
    sim.set_gravity(tuple(full))
    return history


def drape(
    preset: str,
    integrator: str,
    *,
    device: str = "cpu",
    cells: int = 40,
    drag: float = 2.0,
    settle_speed: float = 2e-3,
    max_seconds: float = 30.0,
    pixel: float = 0.0005,
    usd_dir: str | None = None,
    implicit: dict | None = None,
    imperfection: float = 0.0,
    seed: int = 0,
    damping: float = 0.0,
    gravity_ramp: float = 0.0,
) -> dict:
    """Drapes ``preset`` with ``integrator`` until settled; the record. ``implicit``: options of the implicit
    integrator other than its defaults (``substeps``, ``iterations``, ``tolerance``), for diagnosis;
    ``imperfection`` [m] and ``seed``: the specimen's flatness imperfection; ``damping`` [s]: the material's
    Rayleigh damping time (:func:`specimen`); ``gravity_ramp`` [s]: gravity grown over that time first
    (:func:`ramp_gravity`), a quasi-static drape."""
    import cloth_warp as cw

    t0 = time.perf_counter()
    sim, start, faces, rings, pinned, options = specimen(
        preset,
        integrator,
        device=device,
        cells=cells,
        drag=drag,
        implicit=implicit,
        imperfection=imperfection,
        seed=seed,
        damping=damping,
    )
    build_s = time.perf_counter() - t0
    ramp = ramp_gravity(sim, faces, gravity_ramp) if gravity_ramp > 0.0 else None
    run = settle(sim, faces, pinned, settle_speed=settle_speed, max_seconds=max_seconds)
    q = sim.positions(copy=True)
    variant = "".join(f"-{k}{v}" for k, v in sorted(options.items()) if k != "substeps" or v != "auto")
    if damping:
        variant += f"-damping{damping:g}"
    if imperfection > 0.0:
        variant += f"-imperfection{imperfection * 1e3:g}mm-seed{seed}"
    if ramp is not None:
        variant += f"-ramp{gravity_ramp:g}s"
    record = {
        "case": f"cusick-{preset}-{integrator}{variant}",
        "preset": preset,
        "integrator": integrator,
        "device": str(sim.device),
        "cells": cells,
        "particles": len(start),
        "triangles": len(faces),
        "pinned": len(pinned),
        "drag_per_s": drag,
        "imperfection_m": imperfection,
        "damping_s": damping,
        "seed": seed,
        "options": options,
        "substeps": sim.substeps,
        "stability": sim.stability_summary(),
        "settle_speed_m_per_s": settle_speed,
        "frame": sim.frame,
        **measure(q, start, faces, rings, pixel, preset),
        "pixel_m": pixel,
        "flat_raster_area_error": shadow_area(start, faces, pixel) / (math.pi * (SPECIMEN_DIAMETER / 2) ** 2) - 1.0,
        "build_s": build_s,
        **run,
        "band": BANDS.get(preset),
        "issue_band_uncited": ISSUE_BANDS.get(preset),
    }
    if ramp is not None:
        record["gravity_ramp_s"] = gravity_ramp
        record["ramp_history"] = ramp  # the settling's own history (``history``) starts after the ramp
    convergence = sim.convergence()
    if convergence is not None:
        record["convergence"] = convergence.describe()
        record["mean_sweeps"] = convergence.mean_sweeps
        record["capped_substeps"] = convergence.capped
    warnings = sim.warnings()
    if warnings:
        record["warnings"] = warnings
    record["positions"] = q.astype(np.float64).round(6).tolist()  # the settled shape, for --cross and checks
    if usd_dir:
        os.makedirs(usd_dir, exist_ok=True)
        path = os.path.join(usd_dir, f"{preset}-{integrator}{variant}.usdc")
        record["usd"] = cw.simulate_to_usd(sim, path, frames=1)
    return record


def cross(
    preset: str,
    integrator: str,
    positions,
    *,
    source: str,
    device: str = "cpu",
    cells: int = 40,
    drag: float = 2.0,
    settle_speed: float = 2e-3,
    max_seconds: float = 30.0,
    pixel: float = 0.0005,
    implicit: dict | None = None,
    damping: float = 0.0,
    seed: int = 0,
    label: str = "",
) -> dict:
    """Is another run's settled shape at rest an equilibrium of ``integrator`` too? Starts from ``positions``
    (the settled shape of the run ``source``) at rest, through ``Simulator.restore``, settles, and records the
    DC it ends at."""
    sim, start, faces, rings, pinned, options = specimen(
        preset, integrator, device=device, cells=cells, drag=drag, implicit=implicit, damping=damping
    )
    q0 = np.asarray(positions, np.float32)
    restart(sim, q0)
    run = settle(sim, faces, pinned, settle_speed=settle_speed, max_seconds=max_seconds)
    return {
        "case": f"cusick-cross-{preset}-{integrator}-from-{source}{label}",
        "preset": preset,
        "integrator": integrator,
        "source": source,
        "specimen": label.lstrip("-") or "flat",
        "seed": seed,
        "damping_s": damping,
        "device": str(sim.device),
        "cells": cells,
        "drag_per_s": drag,
        "options": options,
        "substeps": sim.substeps,
        "start_dc_percent": drape_coefficient(shadow_area(q0, faces, pixel)),
        **measure(sim.positions(copy=True), start, faces, rings, pixel, preset),
        **run,
    }


def _working_tree() -> dict:
    """The uncommitted changes the run measured (the provenance's commit says only ``-dirty``): the SHA-1 of
    ``git diff HEAD`` and the files it touches."""
    import hashlib
    import subprocess

    here = os.path.dirname(os.path.abspath(__file__))
    try:
        diff = subprocess.run(["git", "diff", "HEAD"], cwd=here, capture_output=True, timeout=30, check=True).stdout
        names = subprocess.run(
            ["git", "diff", "HEAD", "--name-only"], cwd=here, capture_output=True, text=True, timeout=30, check=True
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"diff_sha1": hashlib.sha1(diff).hexdigest() if diff else None, "diff_files": names}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--cells", type=int, default=40, help="cells across the specimen's diameter (even)")
    p.add_argument("--presets", default=",".join(PRESETS))
    p.add_argument("--integrators", default="verlet,implicit")
    p.add_argument("--drag", type=float, default=2.0, help="air drag rate [1/s]")
    p.add_argument("--settle-speed", type=float, default=2e-3, help="settled below this frame-averaged speed [m/s]")
    p.add_argument("--max-seconds", type=float, default=30.0, help="simulated seconds at most")
    p.add_argument("--pixel", type=float, default=0.0005, help="raster pixel of the shadow [m]")
    p.add_argument("--implicit-substeps", type=int, help="diagnosis: the implicit integrator's substeps (not auto)")
    p.add_argument("--iterations", type=int, help="diagnosis: the implicit integrator's sweep cap")
    p.add_argument("--tolerance", type=float, help="diagnosis: the implicit integrator's tolerance")
    p.add_argument("--scheme", choices=("euler", "bdf2"), help="the implicit integrator's scheme (default: its own)")
    p.add_argument(
        "--imperfection",
        type=float,
        default=0.0,
        help="RMS flatness imperfection of the specimen's edge at the start [mm] (0: flat, the test as before)",
    )
    p.add_argument(
        "--damping", type=float, default=0.0, help="the material's Rayleigh damping time [s] (the presets': 0)"
    )
    p.add_argument(
        "--gravity-ramp", type=float, default=0.0, help="grow gravity from 0 over this many seconds first [s]"
    )
    p.add_argument("--seeds", default="0", help="with --imperfection: one specimen a seed, e.g. 0,1,2")
    p.add_argument("--out", help="write DIR/cusick.jsonl (DIR/NAME.jsonl with --name)")
    p.add_argument("--name", default="cusick", help="the records' file name in --out, without .jsonl")
    p.add_argument("--usd", help="also write each settled specimen to DIR/<preset>-<integrator>.usdc")
    p.add_argument(
        "--cross",
        action="store_true",
        help="also restart each integrator from the other's settled shape at rest (is it an equilibrium of both?)",
    )
    p.add_argument("--verbose", action="store_true", help="show Warp's own messages")
    args = p.parse_args(argv)
    if not args.verbose:
        import warp as wp

        wp.config.quiet = True
    from benchmarks.run import _write

    tree = _working_tree()

    records, shapes = [], {}
    path = os.path.join(args.out, f"{args.name}.jsonl") if args.out else None
    implicit = {"substeps": args.implicit_substeps, "iterations": args.iterations, "tolerance": args.tolerance,
                "scheme": args.scheme}  # fmt: skip
    implicit = {k: v for k, v in implicit.items() if v is not None}
    common = dict(
        device=args.device,
        cells=args.cells,
        drag=args.drag,
        settle_speed=args.settle_speed,
        max_seconds=args.max_seconds,
        pixel=args.pixel,
        implicit=implicit,
    )
    if args.out:
        os.makedirs(args.out, exist_ok=True)

    def run(case, call):
        t0 = time.perf_counter()
        try:
            r = call()
        except Exception as err:  # one failing case must not lose the others
            r = {**case, "error": f"{type(err).__name__}: {err}"}
        r["run_s"] = time.perf_counter() - t0
        r.update(tree)
        if "positions" in r:
            shapes[r["case"]] = np.asarray(r.pop("positions"), np.float32)
        records.append(r)
        _write(path, records)  # after every case: a run cut short keeps what it finished
        if args.out and shapes:
            np.savez_compressed(os.path.join(args.out, f"{args.name}_positions.npz"), **shapes)
        short = {k: v for k, v in r.items() if k not in ("stability", "history", "band")}
        print({k: (round(v, 5) if isinstance(v, float) else v) for k, v in short.items()}, flush=True)
        return r

    integrators = args.integrators.split(",")
    if args.seeds != "0" and not args.imperfection > 0.0:
        p.error(f"--seeds {args.seeds}: needs --imperfection > 0 (a flat specimen has no seed)")
    seeds = [int(k) for k in args.seeds.split(",")] if args.imperfection > 0.0 else [0]
    if args.gravity_ramp < 0.0:
        p.error(f"--gravity-ramp {args.gravity_ramp:g}: must be >= 0 seconds")
    specimen_args = {"imperfection": args.imperfection * 1e-3, "damping": args.damping}
    drape_args = {**specimen_args, "gravity_ramp": args.gravity_ramp}
    for preset in args.presets.split(","):
        for seed in seeds:
            done = {}
            label = f"-seed{seed}" if args.imperfection > 0.0 else ""
            for integrator in integrators:
                case = {"case": f"cusick-{preset}-{integrator}{label}", "preset": preset, "integrator": integrator}
                r = run(case, functools.partial(drape, preset, integrator, usd_dir=args.usd, seed=seed,
                                                **drape_args, **common))  # fmt: skip
                if "error" not in r:
                    done[integrator] = r["case"]
            if args.cross and len(done) == 2:
                for integrator in integrators:
                    other = next(i for i in integrators if i != integrator)
                    case = {"case": f"cusick-cross-{preset}-{integrator}-from-{other}{label}", "preset": preset}
                    restart_args = dict(source=other, damping=args.damping, seed=seed, label=label, **common)
                    run(case, functools.partial(cross, preset, integrator, shapes[done[other]], **restart_args))
    print(table(records))
    return 1 if any("error" in r for r in records) else 0


if __name__ == "__main__":
    sys.exit(main())

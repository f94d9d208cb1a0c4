"""Self-collision (``cloth_warp/self_collision.py``): folding scenes end every output frame with no crossing
triangle pairs (the exact test of ``tests/geometry.py``) and their layers apart, with the explicit and the implicit
integrator; the same scenes cross without it, so the tests can fail. Batch copies at the same coordinates do not
see each other, runs are bitwise reproducible, and the scene option is parsed and checked.

Scenes are ``benchmarks/crossings.py``'s at 12 x 12 particles, 60 frames (one second): ``fold`` (a vertical sheet
tipped over onto the floor, folding onto itself), ``stack`` (two sheets dropped one onto the other) and ``sphere``
(a sheet draped over a small sphere).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np
import pytest
from cloth_warp.kernels.self_respond import FLOOR

import cloth_warp as cw
from benchmarks import crossings
from cloth_warp import SceneError

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import geometry  # noqa: E402
import proximity  # noqa: E402

RESOLUTION = 12
FRAMES = 60
THICKNESS = crossings.THICKNESS
IMPLICIT_SUBSTEPS = 4
# Frames after which two runs are compared bit for bit.
COMPARED_FRAMES = 20
# Layer separation at the output frames, below the thickness: the explicit solver's substeps are short, one Jacobi
# response pass a substep restores a pair within a few substeps of an impact (measured: 4.86 mm at worst of 5).
EXPLICIT_TOLERANCE = 0.2 * THICKNESS
# The implicit integrator's substeps (4 a frame) move the layers about a thickness each, more than the response
# restores in a substep; the bound keeps a listed pair at least FLOOR (a quarter) of its thickness apart
# (measured: 1.85 mm at worst with backward Euler, 2.47 mm with BDF2, against the bound's 1.25 mm).
IMPLICIT_TOLERANCE = (1.0 - FLOOR) * THICKNESS


def _scene(name, on, integrator="verlet", scheme="euler"):
    substeps = IMPLICIT_SUBSTEPS if integrator == "implicit" else "auto"
    scenes = crossings.scenes(
        FRAMES, resolution=RESOLUTION, self_collision=on, integrator=integrator, substeps=substeps
    )
    scene = scenes[name]
    scene.simulation.scheme = scheme
    return scene


def _triangles(model):
    return [c.particle_start + np.asarray(c.triangles, np.int64) for c in model.cloths]


def _crossings(x, cloths) -> int:
    n = sum(len(geometry.crossing_pairs(x, t)) for t in cloths)
    for k, a in enumerate(cloths):
        for b in cloths[k + 1 :]:
            n += len(geometry.crossing_pairs_between(x, a, b))
    return n


@functools.cache
def _run(name, on, integrator="verlet", device="cpu", scheme="euler"):
    """Crossing pairs and least layer separation at every output frame (frame 0, the initial state, to FRAMES), the
    positions after COMPARED_FRAMES frames (a copy), and the lowest height of a particle at an output frame [m]."""
    sim = cw.Simulator.from_scene(_scene(name, on, integrator, scheme), device=device)
    cloths = _triangles(sim.model)
    separation = proximity.Separation(np.concatenate(cloths), sim.model.initial_q, THICKNESS, cutoff=2 * THICKNESS)
    counts, gaps, lowest, compared = [], [], np.inf, None
    for frame in range(FRAMES + 1):
        if frame:
            sim.step()
        x = sim.positions().astype(np.float64)
        counts.append(_crossings(x, cloths))
        gaps.append(separation(x) if on else np.nan)
        lowest = min(lowest, x[:, 1].min())
        if frame == COMPARED_FRAMES:
            compared = sim.positions(copy=True)
    return np.array(counts), np.array(gaps), compared, lowest


@pytest.mark.parametrize("name", ["fold", "stack", "sphere"])
def test_folding_scenes_cross_without_self_collision(name, device):
    counts, *_ = _run(name, False, device=device)
    assert counts.max() > 0, "the scene does not fold through itself: it cannot show that self-collision works"


@pytest.mark.parametrize("name", ["fold", "stack", "sphere"])
def test_no_crossings_and_layers_apart_with_self_collision(name, device):
    counts, gaps, *_ = _run(name, True, device=device)
    assert counts.max() == 0, f"crossing pairs at frames {np.flatnonzero(counts).tolist()}"
    assert gaps.min() >= THICKNESS - EXPLICIT_TOLERANCE, f"layers {gaps.min() * 1e3:.2f} mm apart"


def test_implicit_fold_crosses_without_self_collision(device):
    """The fold is the scene that shows the implicit integrator's self-collision working: without it, the implicit
    cloth crosses itself there. (Not so in the other two at 12^2: the sheet on the small sphere hangs in two broad
    folds that never meet, and the stacked sheets, both stopped on the floor at one height, differ by nanometres
    there where the explicit solver's projection puts both at exactly the same height, so that the exact test counts
    their coplanar overlap as crossings.)"""
    off, *_ = _run("fold", False, "implicit", device)
    assert off.max() > 0


@pytest.mark.parametrize("name, scheme", [("fold", "euler"), ("sphere", "euler"), ("fold", "bdf2")])
def test_implicit_integrator_no_crossings(name, scheme, device):
    """No crossings and the layers kept apart (within ``IMPLICIT_TOLERANCE`` of the thickness), with either scheme
    in the fold (BDF2's layers ended 0.30 mm apart while its self-contact penalty was a share of backward Euler's
    inertia term, half of its own; measured 2.47 mm since, backward Euler 1.85)."""
    counts, gaps, *_ = _run(name, True, "implicit", device, scheme)
    assert counts.max() == 0, f"crossing pairs at frames {np.flatnonzero(counts).tolist()}"
    assert gaps.min() >= THICKNESS - IMPLICIT_TOLERANCE, f"layers {gaps.min() * 1e3:.2f} mm apart"


@pytest.mark.parametrize("method", ["gather", "atomic"])
def test_other_explicit_solvers_no_crossings(method, device):
    """The pass runs after every substep of every solver (serial above, gather and atomic here)."""
    sim = cw.Simulator.from_scene(_scene("fold", True), device=device, method=method)
    cloths = _triangles(sim.model)
    for _ in range(FRAMES // 2):
        sim.step()
        assert _crossings(sim.positions().astype(np.float64), cloths) == 0


def _batch_scene(thicknesses, frames=20):
    scene = _scene("stack", True)
    scene.simulation.frames = frames
    vary = {"cloth.lower.thickness": list(thicknesses), "cloth.upper.thickness": list(thicknesses)}
    scene.batch = cw.Batch(count=len(thicknesses), spacing=(0.0, 0.0, 0.0), vary=vary)
    return scene


def test_batch_copies_at_the_same_place_do_not_see_each_other(device):
    """Two copies at identical coordinates (different thicknesses) give bitwise each one's result alone. Copy 0 has
    the scene's own thickness: its run alone is the one the crossing tests made (``_run``)."""
    thicknesses = [THICKNESS, 0.008]
    sim = cw.Simulator.from_scene(_batch_scene(thicknesses, frames=COMPARED_FRAMES), device=device)
    sim.step(COMPARED_FRAMES)
    both = sim.positions(copy=True)
    other = cw.Simulator.from_scene(_batch_scene(thicknesses[1:], frames=COMPARED_FRAMES), device=device)
    other.step(COMPARED_FRAMES)
    for world, alone in enumerate([_run("stack", True, device=device)[2], other.positions()]):
        assert np.array_equal(both[world], alone), f"copy {world} differs from its run alone"
    assert not np.array_equal(both[0], both[1])


def test_deterministic(device):
    """A second run of the stacked sheets gives the bits of the first (the one the crossing tests made)."""
    _, _, first, _ = _run("stack", True, device=device)
    again = cw.Simulator.from_scene(_scene("stack", True), device=device)
    again.step(COMPARED_FRAMES)
    assert np.array_equal(again.positions(), first)


def test_pinned_particles_never_move(device):
    scene = _scene("sphere", True)
    scene.cloths[0].pin = "corners"
    sim = cw.Simulator.from_scene(scene, device=device)
    pinned = sim.model.pinned
    start = sim.positions(copy=True)[pinned]
    sim.step(30)
    assert np.array_equal(sim.positions()[pinned], start)


def test_scene_option(tmp_path, device):
    path = tmp_path / "scene.toml"
    path.write_text('[simulation]\nself_collision = true\n\n[[cloth]]\nname = "sheet"\nresolution = [4, 4]\n')
    scene = cw.load_scene(path)
    assert scene.simulation.self_collision is True
    sim = cw.Simulator.from_scene(scene, device=device)
    assert [p.name for p in sim.solver.passes] == ["self_collision"]
    sim.step()
    assert cw.Simulation().self_collision is False
    assert not cw.Simulator.from_scene(cw.Scene(cloths=[cw.Cloth(resolution=(4, 4))]), device=device).solver.passes
    path.write_text('[simulation]\nself_collision = "yes"\n\n[[cloth]]\nname = "sheet"\n')
    with pytest.raises(SceneError, match=r"simulation\.self_collision: must be true or false, got 'yes'"):
        cw.load_scene(path)
    with pytest.raises(SceneError, match="self_collision: must be true or false"):
        cw.Simulation(self_collision=1)


def test_kernels_compile_for_cuda():
    """The CUDA build (sm_90, through the NVRTC warp-lang ships) compiles on every CI run, GPU or not."""
    import warp as wp
    from warp._src.context import runtime

    if 90 not in (getattr(runtime, "nvrtc_supported_archs", None) or set()):
        pytest.skip("this warp-lang build has no NVRTC for sm_90")
    from cloth_warp.kernels import self_collide

    # Into Warp's kernel cache (compiled once per version of the module; test_cuda_compile.py compiles it too).
    (cubin,) = wp.compile_aot_module(self_collide, arch=90, use_ptx=False)
    assert cubin.is_file() and cubin.suffix == ".cubin"


def test_cuda_graph_no_crossings_deterministic(has_cuda):
    """On CUDA a frame is one captured graph (the hash grids are rebuilt inside it): no crossings, and two runs
    (and the CPU's count of crossings) agree."""
    if not has_cuda:
        pytest.skip("no CUDA device")
    runs = []
    for _ in range(2):
        sim = cw.Simulator.from_scene(_scene("fold", True), device="cuda:0")
        assert sim.use_graph
        cloths = _triangles(sim.model)
        for _ in range(FRAMES):
            sim.step()
            assert _crossings(sim.positions().astype(np.float64), cloths) == 0
        runs.append(sim.positions(copy=True))
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("integrator", ["implicit", "verlet"])
def test_a_sheet_falling_alone_falls_as_without_it(integrator, device):
    """The bounds hold the motion relative to the copy's common motion: a flat sheet in free fall, its own
    vertices and triangles within the detection range of each other, falls as it does without self-collision
    (held in absolute terms, the implicit integrator's 2 substeps a frame left it 0.36 m behind after 20 frames)."""

    def fall(on):
        cloth = cw.Cloth(name="c", resolution=(16, 16), size=(0.3, 0.3), center=(0.0, 1.5, 0.0), orientation="xz",
                         mass=0.05, thickness=0.01)  # fmt: skip
        scene = cw.Scene(simulation=cw.Simulation(integrator=integrator, self_collision=on), cloths=[cloth])
        sim = cw.Simulator.from_scene(scene, device=device)
        sim.step(20)
        return sim.positions()

    # Explicit: the same motion to float32 rounding. Implicit: the rounds of sweeps between detections end at other
    # sweep counts than without (each within the solve's tolerance), 1.5e-5 m apart in 20 frames.
    np.testing.assert_allclose(fall(True), fall(False), atol=1e-5 if integrator == "verlet" else 1e-4)


@pytest.mark.parametrize("integrator", ["verlet", "implicit"])
def test_pins_stay_put_beside_a_cloth_falling_in_the_same_copy(integrator, device):
    """The bounds are relative to a motion every particle of the copy shares: a pin shares none, so the pinned
    curtain's top edge stays where it is while another cloth of its copy falls far from it (relative to the
    copy's mean, the clamp dragged the pins 0.5 m (explicit) and 1.4 m (implicit) down in 40 frames; the check is
    exact, so the 20 frames run here, in which the other cloth falls half a metre, show any drag at all)."""
    hung = cw.Cloth(name="hung", resolution=(4, 4), size=(0.2, 0.2), center=(0.0, 1.0, 0.0), orientation="xy",
                    pin="top-edge", mass=0.02)  # fmt: skip
    drop = cw.Cloth(name="drop", resolution=(16, 16), size=(0.3, 0.3), center=(2.0, 3.0, 0.0), mass=0.05)
    scene = cw.Scene(simulation=cw.Simulation(integrator=integrator, self_collision=True), cloths=[hung, drop])
    sim = cw.Simulator.from_scene(scene, device=device)
    pinned = sim.model.pinned
    start = sim.positions(copy=True)[pinned]
    sim.step(20)
    assert np.array_equal(sim.positions()[pinned], start)


def test_implicit_fold_stays_above_the_floor(device):
    """The clamp never moves a vertex out of the box spanned by its substep's start and the solver's proposal, so
    a vertex the floor holds is not dragged through it (relative to the copy's mean motion, the implicit fold
    ended frames 3.5 cm below the floor)."""
    *_, lowest = _run("fold", True, "implicit", device)
    assert lowest >= 0.0, f"a particle {-lowest * 1e3:.1f} mm below the floor"


def test_a_cloth_swinging_from_its_pins_swings_as_without_it(device):
    """Nothing near: a sheet swinging down from two pinned corners (its free edge past 3 m/s) moves as without
    self-collision; the detection range follows the fastest particle (a fixed 3 m/s range held the swing back)."""

    def swing(on):
        cloth = cw.Cloth(name="c", resolution=(12, 12), size=(1.0, 1.0), center=(0.0, 1.5, 0.0), orientation="xz",
                         mass=0.2, thickness=0.005, pin="top-corners")  # fmt: skip
        scene = cw.Scene(simulation=cw.Simulation(self_collision=on), cloths=[cloth])
        sim = cw.Simulator.from_scene(scene, device=device)
        sim.step(30)
        return sim.positions(), float(np.linalg.norm(sim.velocities(), axis=1).max())

    (with_it, _), (without, speed) = swing(True), swing(False)
    assert speed > 3.5
    np.testing.assert_allclose(with_it, without, atol=1e-4)


def _cotton_dropped(self_collision, max_strain=None, n=16, frames=45, substeps="auto"):
    """Issue 20's (2) at 16^2: cotton, 1 m, unpinned, dropped onto a sphere and the floor, implicit, drag 1. The
    largest structural strain at any frame (numpy, from positions) and the most crossing pairs at every fifth."""
    cloth = cw.Cloth(name="sheet", resolution=(n, n), size=(1.0, 1.0), center=(0.0, 1.1, 0.0), orientation="xz",
                     material="cotton", pin="none", thickness=0.01, max_strain=max_strain)  # fmt: skip
    scene = cw.Scene(
        simulation=cw.Simulation(
            fps=60.0, integrator="implicit", drag=1.0, self_collision=self_collision, substeps=substeps
        ),
        cloths=[cloth],
        spheres=[cw.Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)],
        planes=[cw.Plane(friction=0.6)],
    )
    sim = cw.Simulator.from_scene(scene, device="cpu")
    cloths = _triangles(sim.model)
    pairs, kinds = cw.builder.grid_springs((n, n), bend=False)
    structural = pairs[kinds == 0]
    worst, crossed = 0.0, 0
    for frame in range(1, frames + 1):
        sim.step()
        q = sim.positions().astype(np.float64)
        length = np.linalg.norm(q[structural[:, 0]] - q[structural[:, 1]], axis=1)
        worst = max(worst, float((length * (n - 1) - 1.0).max()))
        if frame % 5 == 0:
            crossed = max(crossed, _crossings(q, cloths))
    return worst, crossed


def test_implicit_self_collision_and_max_strain_inside_the_solve():
    """Issue 20's (2): self-collision no longer stretches the cloth (before: 33% at 24^2, 56% with max_strain 0.01;
    now within 1.5x of the run without it), with max_strain = 0.01 every frame within 1.05%, and no crossings (the
    run without self-collision crosses). Measured at 16^2 (8b7ecd4): 0.21% off, 0.19% on, 0.18% on with the bound."""
    off, crossed_off = _cotton_dropped(False)
    on, crossed_on = _cotton_dropped(True)
    limited, crossed_limited = _cotton_dropped(True, max_strain=0.01)
    assert on <= 1.5 * off, (on, off)
    assert limited <= 0.0105, limited
    assert crossed_off > 0 and crossed_on == 0 and crossed_limited == 0, (crossed_off, crossed_on, crossed_limited)
    assert off > 1e-3  # the cloth is loaded: a strain to compare


def test_implicit_self_collision_at_one_substep_a_frame():
    """The same drop at one substep a frame (2 m/s onto the sphere, 35 mm a substep): self-collision still does not
    stretch the cloth at the impact, within 1.5x of the run without it (measured 0.18% against 0.19%; 9.6% when the
    bounds' common motion was the inertial targets', which fall on through the sphere)."""
    off, _ = _cotton_dropped(False, frames=25, substeps=1)
    on, crossed = _cotton_dropped(True, frames=25, substeps=1)
    assert on <= 1.5 * off and crossed == 0, (on, off, crossed)

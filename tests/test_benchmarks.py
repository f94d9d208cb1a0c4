"""The benchmark command works in its CI-sized form, and its fast reference cloth is Warp's own."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks import reference  # noqa: E402

REQUIRED = (
    "case",
    "device",
    "gpu",
    "grid",
    "batch",
    "particles",
    "springs",
    "substeps",
    "frame_ms_median",
    "particle_substeps_per_s",
    "commit",
    "warp",
)


@pytest.mark.parametrize("dim", [2, 3, 7])
def test_fast_reference_cloth_is_the_reference(dim):
    slow = reference.reference_cloth(dim)
    fast = reference.reference_cloth_fast(dim)
    for name in (
        "positions",
        "velocities",
        "inv_masses",
        "spring_indices",
        "spring_lengths",
        "spring_stiffness",
        "spring_damping",
    ):
        a, b = getattr(slow, name), getattr(fast, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b), name  # the same bits, in the same order
    assert (slow.num_particles, slow.num_springs, slow.num_tris) == (
        fast.num_particles,
        fast.num_springs,
        fast.num_tris,
    )


def test_quick_benchmark_runs(tmp_path):
    out = tmp_path / "bench.jsonl"
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--device", "cpu", "--quick", "--rounds", "1", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    records = [json.loads(line) for line in out.read_text().splitlines()]
    cases = {r["case"]: r for r in records}
    assert {"single-32", "single-64", "batch-8x32", "collide-32", "export-32", "render-128-512px"} <= set(cases)
    import warp as wp

    for r in records:
        assert "error" not in r, r
        assert r["warp"] == wp.__version__ and r["commit"], r  # every record says what produced it
        if r["case"].startswith("render-"):
            assert r["frame_ms_median"] > 0.0 and r["image"] == [512, 512]
            continue
        for key in REQUIRED:
            assert key in r, (r["case"], key)
        assert r["device"] == "cpu" and r["gpu"] is None
        assert r["particles"] == r["grid"] ** 2 * r["batch"]
        assert r["substeps"] == reference.SUBSTEPS
        rate = r["particles"] * r["substeps"] / (r["frame_ms_median"] * 1e-3)
        assert r["particle_substeps_per_s"] == pytest.approx(rate, rel=1e-9)
    for name in ("single-32", "single-64", "batch-8x32"):  # the cases timed beside Warp's reference
        r = cases[name]
        assert r["speedup"] == pytest.approx(r["ref_frame_ms_median"] / r["frame_ms_median"], rel=1e-9)
    assert "target_met" in cases["single-32"] and "target_met" in cases["single-64"]  # the CPU targets
    assert "targets:" in proc.stdout


def test_writer_diagnostic_runs():
    """``python -m benchmarks.writer`` (the USD writer timed alone) runs and reports a time a frame."""
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.writer", "--grid", "16", "--frames", "70"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    ).stdout
    assert "16^2 (256 points" in out and "ms a frame" in out, out


def test_cusick_imperfection_is_zero_on_the_clamp_and_its_amplitude_at_the_edge():
    from benchmarks.cusick_specimen import DISC_DIAMETER, flatness_imperfection, specimen_mesh

    vertices, _faces, rings = specimen_mesh(40)
    r = np.hypot(vertices[:, 0], vertices[:, 2])
    dy = flatness_imperfection(vertices, 1e-3, seed=3)
    assert np.all(dy[r <= DISC_DIAMETER / 2 + 1e-9] == 0.0)
    edge = dy[rings[-1]]  # 120 evenly spaced vertices: modes 3-15 are orthogonal on them, so the RMS is exact
    assert np.sqrt(np.mean(edge**2)) == pytest.approx(1e-3, rel=1e-9)
    assert np.array_equal(dy, flatness_imperfection(vertices, 1e-3, seed=3))
    assert not np.allclose(dy, flatness_imperfection(vertices, 1e-3, seed=4))


def test_cusick_mean_difference_pairs_the_same_specimens():
    from benchmarks.cusick_report import mean_difference

    explicit, implicit = {0: 40.0, 1: 50.0, 2: 60.0}, {0: 45.0, 1: 53.0, 2: 67.0}
    d, se, paired = mean_difference(explicit, implicit)  # differences 5, 3, 7: mean 5, SD 2
    assert paired and d == pytest.approx(5.0) and se == pytest.approx(2.0 / np.sqrt(3.0))
    d, se, paired = mean_difference(explicit, {3: 45.0, 4: 53.0, 5: 67.0})  # other specimens: two samples
    assert not paired and d == pytest.approx(5.0)
    assert se == pytest.approx(np.sqrt(np.var([40, 50, 60], ddof=1) / 3 + np.var([45, 53, 67], ddof=1) / 3))


def test_cusick_gravity_ramp_grows_gravity_and_leaves_it_full():
    """``--gravity-ramp``: every frame's gravity, set before it, grows as the smoothstep of the time from nearly
    nothing to the full value, which the simulator keeps after the ramp; the DC is recorded on the way."""
    from benchmarks import cusick

    sim, _start, faces, *_ = cusick.specimen("cotton", "implicit", cells=6)
    full = sim.control.gravity_host[0].copy()
    seen, set_gravity = [], sim.set_gravity
    sim.set_gravity = lambda g: (seen.append((sim.frame, np.asarray(g, np.float64))), set_gravity(g))
    history = cusick.ramp_gravity(sim, faces, 0.25)
    assert [frame for frame, _ in seen] == [*range(15), 15] and sim.frame == 15
    share = np.array([g[1] / full[1] for _, g in seen])
    t = (np.arange(15) + 0.5) / 15
    np.testing.assert_allclose(share[:-1], t * t * (3 - 2 * t), rtol=1e-6)
    assert share[0] < 0.01 and share[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(sim.control.gravity_host[0], full)
    assert history["t"] == [0.25] and 0.0 < history["dc"][0] <= 100.0

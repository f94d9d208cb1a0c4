"""Benchmarks of cloth_warp against Warp's own cloth benchmark, side by side in one run.

    python -m benchmarks.run --device cpu|cuda [--quick] [--json OUT.jsonl] [--cases NAME,...]

Every case runs Warp's reference cloth (see ``benchmarks/reference.py``) through our simulator and, where a
reference exists, through the reference integrator, interleaved round by round after a warm-up; JIT
compilation (and CUDA graph capture) is timed apart. A frame is what the reference's ``simulate`` does:
16 substeps and a copy of the positions to the host. The table goes to stdout, one JSON object per case
to ``--json``. Timings are asserted here, never in tests.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import tempfile
import time

from . import reference


def _cases(device: str, quick: bool):
    """(name, grid, batch, collisions, export, references) per case."""
    if quick:
        return [
            ("single-32", 32, 1, False, False, True),
            ("single-64", 64, 1, False, False, True),
            ("batch-8x32", 32, 8, False, False, True),
            ("collide-32", 32, 1, True, False, False),
            ("export-32", 32, 1, False, True, False),
        ]
    cases = [(f"single-{n}", n, 1, False, False, True) for n in (32, 64, 128, 256, 512, 1024)]
    cases += [("batch-4096x32", 32, 4096, False, False, True), ("batch-256x128", 128, 256, False, False, True)]
    cases += [
        ("collide-128", 128, 1, True, False, False),
        ("collide-1024", 1024, 1, True, False, False),
        ("collide-4096x32", 32, 4096, True, False, False),
        ("collide-256x128", 128, 256, True, False, False),
        ("export-off-256", 256, 1, False, False, False),
        ("export-256", 256, 1, False, True, False),
        ("export-off-256x128", 128, 256, False, False, False),
        ("export-256x128", 128, 256, False, True, False),
    ]
    if device == "cpu":
        cases = [c for c in cases if c[1] * c[1] * c[2] <= 128 * 128]
    return cases


def _our_simulator(device, dim, batch, collisions, method):
    import cloth_warp as cw

    springs = cw.Springs(ke=reference.KE, kd=reference.KD)
    size = reference.SPACING * (dim - 1)
    cloth = cw.Cloth(
        name="cloth",
        resolution=(dim, dim),
        size=(size, size),
        center=(0.5 * size, 0.0, 0.5 * size),  # the reference's grid starts at the origin
        mass=reference.PARTICLE_MASS * dim * dim,
        pin=[[0, 0], [dim - 1, 0]],
        stretch=springs,
        shear=springs,
        bend=springs,
        thickness=0.0 if not collisions else 0.01,
    )
    builder = cw.ModelBuilder()
    builder.add_cloth(cloth)
    if collisions:
        builder.add_sphere(cw.Sphere(center=(0.5 * size, -0.4 * size, 0.5 * size), radius=0.3 * size, friction=0.3))
        builder.add_plane(cw.Plane(point=(0.0, -size, 0.0), normal=(0.0, 1.0, 0.0), friction=0.5))
    model = builder.finalize(device, worlds=batch)
    return cw.Simulator(model, fps=reference.FPS, substeps=reference.SUBSTEPS, gravity=reference.GRAVITY, method=method)


def _layout(sim) -> str:
    """How the solver reads the springs: implicit grid, compressed rows (gather) or spring lists."""
    return sim.solver.layout


def _model_bytes(sim) -> int:
    """Device bytes of everything the simulation holds: the model, both states, the control and the solver's
    own arrays (its topology layout, force buffers), each array counted once."""
    import warp as wp

    seen: set = set()

    def walk(obj, depth=0) -> int:
        if isinstance(obj, wp.array):
            if id(obj) in seen:
                return 0
            seen.add(id(obj))
            return obj.capacity
        if isinstance(obj, (list, tuple)):
            return sum(walk(v, depth + 1) for v in obj)
        if isinstance(obj, dict):
            return sum(walk(v, depth + 1) for v in obj.values())
        if depth < 4 and hasattr(obj, "__dict__") and not isinstance(obj, type):
            return sum(walk(v, depth + 1) for k, v in vars(obj).items() if k not in ("model", "device"))
        return 0

    return walk([sim.model, sim.control, sim.states, sim.solver])


class _Ours:
    def __init__(self, device, dim, batch, collisions, export, method):
        import warp as wp

        t0 = time.perf_counter()
        self.sim = _our_simulator(device, dim, batch, collisions, method)
        self.sim.step()  # compiles and captures
        wp.synchronize_device(device)
        self.jit_s = time.perf_counter() - t0
        n = self.sim.model.particle_count
        # Only for the plain copy that sim.positions() is measured against (time_results): the frame itself
        # copies through the public API.
        self.host = wp.empty(n, dtype=wp.vec3, device="cpu", pinned=self.sim.device.is_cuda)
        self.exporter = None
        if export:
            # The product's export path (what simulate_to_usd does): an asynchronous copy into pinned memory
            # and USD writing on a background thread, value clips of 64 frames, .usdc.
            from cloth_warp.run import FrameExporter
            from cloth_warp.usd import UsdWriter

            self.tmp = tempfile.mkdtemp()
            self.writer = UsdWriter(
                os.path.join(self.tmp, "bench.usdc"), self.sim.model, fps=reference.FPS, chunk_frames=64
            )
            self.exporter = FrameExporter(self.writer, self.sim)
            self.time_code = 0
        self.copy_out = True  # False: the simulation alone, to show how close the kernels are to their bound

    @property
    def frame_api(self) -> str:
        """The calls a timed frame makes (the record's ``frame_api``)."""
        if self.exporter is not None:
            return "sim.step(); FrameExporter.submit(...) (simulate_to_usd's export path)"
        return "sim.step(); sim.positions()"

    def frame(self):
        self.sim.step()
        if self.exporter is not None:
            # Returns once the copy is queued; at most three frames in flight, so over many frames this
            # times the slower of simulating and writing.
            state = self.sim.state
            if getattr(self.exporter, "velocity_buffers", None) is not None:  # a writer that writes velocities
                self.exporter.submit(self.time_code, state.particle_q, state.particle_dq, self.sim.dt)
            else:
                self.exporter.submit(self.time_code, state.particle_q)
            self.time_code += 1
        elif self.copy_out:
            # What a user calls: the positions as numpy, out of the simulator's reused (pinned on CUDA) buffer,
            # one asynchronous copy and one synchronisation.
            self.sim.positions()

    def sync(self):
        import warp as wp

        if self.exporter is not None:
            self.exporter.wait()  # a timing ends when its last frame is written
        else:
            wp.synchronize_device(self.sim.device)

    def time_without_copy(self, frames: int) -> float:
        """Seconds a frame of the simulation alone: no host copy, one synchronisation at the end."""
        self.copy_out = False
        try:
            return _time(self, frames)
        finally:
            self.copy_out = True

    def time_results(self, frames: int, times: dict):
        """One round of the results' own timings, appended to ``times`` (seconds): a frame through the frame
        iterator (``sim.frames``, the copy overlapping the next frame), and on the current state, call by call,
        ``sim.positions()``, the plain copy it is measured against (``wp.copy`` into a host buffer allocated
        once, pinned on CUDA, and one stream synchronisation) and ``state.particle_q.numpy()`` (a fresh array a
        call: what ``positions()`` did before issue 16)."""
        import warp as wp

        sim = self.sim
        t0 = time.perf_counter()
        for _ in sim.frames(frames):
            pass
        wp.synchronize_device(sim.device)
        times.setdefault("iter", []).append((time.perf_counter() - t0) / frames)

        def plain_copy():
            wp.copy(self.host, sim.state.particle_q)
            if sim.device.is_cuda:
                wp.synchronize_stream(sim.device.stream)

        calls = max(3, frames)
        for name, call in (
            ("positions", sim.positions),
            ("plain_copy", plain_copy),
            ("fresh_numpy", sim.state.particle_q.numpy),
        ):
            times.setdefault(name, []).append(_per_call(call, calls))

    def results_fields(self, times: dict) -> dict:
        """The record's fields of the results' timings (``time_results``); GB/s of particle positions copied."""
        fields = {"frame_api": self.frame_api}
        if "iter" not in times:
            return fields
        nbytes = self.sim.model.particle_count * 12
        fields.update(iter_frame_ms_median=statistics.median(times["iter"]) * 1e3, copy_bytes=nbytes)
        for name in ("positions", "plain_copy", "fresh_numpy"):
            s = statistics.median(times[name])
            fields[f"{name}_ms_median"] = s * 1e3
            fields[f"{name}_gb_per_s"] = nbytes / s / 1e9
        fields["positions_vs_plain_copy"] = fields["positions_ms_median"] / fields["plain_copy_ms_median"]
        fields["fresh_numpy_vs_positions"] = fields["fresh_numpy_ms_median"] / fields["positions_ms_median"]
        if times.get("sim"):  # the iterator's frame over the simulation alone (no copy): what the copy still costs
            fields["iter_vs_sim_frame"] = fields["iter_frame_ms_median"] / (statistics.median(times["sim"]) * 1e3)
        return fields

    def close(self):
        if self.exporter is not None:
            import shutil

            self.exporter.finish()
            self.writer.close()
            shutil.rmtree(self.tmp, ignore_errors=True)


class _Reference:
    def __init__(self, factory, device, dim, batch):
        cloth = reference.make_reference_cloth(dim, batch)
        t0 = time.perf_counter()
        self.integrator = factory(cloth, device)
        self.frame()  # the reference script's own warm-up never runs (it sits after a raise): warm up here
        self.jit_s = time.perf_counter() - t0

    def frame(self):
        self.integrator.simulate(1.0 / reference.FPS, reference.SUBSTEPS)

    def sync(self):
        pass  # simulate() returns the positions as a host array: nothing is in flight


def _per_call(call, calls: int, budget_s: float = 0.1) -> float:
    """Seconds a call of ``call`` (its first call not timed): ``calls`` calls, or fewer once ``budget_s`` is spent
    (at least 3)."""
    call()
    t0 = time.perf_counter()
    k = 0
    while k < calls and (k < 3 or time.perf_counter() - t0 < budget_s):
        call()
        k += 1
    return (time.perf_counter() - t0) / k


def _time(runner, frames: int) -> float:
    t0 = time.perf_counter()
    for _ in range(frames):
        runner.frame()
    runner.sync()
    return (time.perf_counter() - t0) / frames


def run_case(case, device, factories, rounds, target_s, method="auto"):
    name, dim, batch, collisions, export, with_refs = case
    ours = _Ours(device, dim, batch, collisions, export, method)
    refs = {}
    ref_errors = {}
    if with_refs:
        for ref_name, factory in factories.items():
            if ref_name != "warp" and (dim > 128 or batch > 1):
                continue  # the array-library references take seconds a frame there
            try:
                refs[ref_name] = _Reference(factory, device, dim, batch)
            except Exception as err:  # noqa: BLE001 - e.g. a JAX newer than Warp's script: skip that one
                if ref_name == "warp":
                    raise
                ref_errors[ref_name] = f"{type(err).__name__}: {str(err)[:200]}"
    # Frames per timing: enough for about target_s each, from one warm frame.
    warm = _time(ours, 1)
    frames = max(3, min(2000, int(target_s / max(warm, 1e-6))))
    ref_frames = {k: max(2, min(2000, int(target_s / max(_time(r, 1), 1e-6)))) for k, r in refs.items()}
    times = {"ours": [], "sim": []}
    times.update({k: [] for k in refs})
    for _ in range(rounds):  # interleaved
        times["ours"].append(_time(ours, frames))
        if not export:
            times["sim"].append(ours.time_without_copy(frames))
            ours.time_results(frames, times)
        for k, r in refs.items():
            times[k].append(_time(r, ref_frames[k]))
    ours.close()

    import warp as wp

    sim = ours.sim
    dev = wp.get_device(device)
    frame_s = statistics.median(times["ours"])
    model_bytes = _model_bytes(sim)
    record = {
        "case": name,
        "device": str(dev),
        "gpu": dev.name if dev.is_cuda else None,
        "date": datetime.date.today().isoformat(),
        "method": sim.method,
        "layout": _layout(sim),
        "grid": dim,
        "batch": batch,
        "collisions": collisions,
        "export": export,
        "particles": sim.model.particle_count,
        "springs": sim.model.spring_count,
        "substeps": sim.substeps,
        "frames_timed": frames * rounds,
        "frame_ms_median": frame_s * 1e3,
        "frame_ms_all": [t * 1e3 for t in times["ours"]],
        "particle_substeps_per_s": sim.model.particle_count * sim.substeps / frame_s,
        "jit_s": ours.jit_s,
        "bytes_per_particle": model_bytes / sim.model.particle_count,
        "bytes_per_world": model_bytes / batch,
        **ours.results_fields(times),
    }
    if times["sim"]:
        # The same frames without the copy to the host that the reference's frame includes.
        sim_s = statistics.median(times["sim"])
        record.update(
            sim_frame_ms_median=sim_s * 1e3, sim_particle_substeps_per_s=sim.model.particle_count * sim.substeps / sim_s
        )
    if "warp" in refs:
        ref_s = statistics.median(times["warp"])
        record.update(
            ref="warp benchmark_cloth_warp.WpIntegrator", ref_frame_ms_median=ref_s * 1e3, speedup=ref_s / frame_s
        )
        record["ref_jit_s"] = refs["warp"].jit_s
    for k, message in ref_errors.items():
        record[f"{k}_error"] = message
    for k in refs:
        if k != "warp":
            s = statistics.median(times[k])
            record[f"{k}_frame_ms_median"] = s * 1e3
            record[f"speedup_vs_{k}"] = s / frame_s
    return record


def run_render_case(device, dim=128, size=512, rounds=5):
    """Time of one preview frame (size x size pixels) of a dim x dim cloth draped on a sphere."""
    import cloth_warp as cw
    from cloth_warp.render import Renderer, capture_frame, frames_from_simulator, make_camera

    soft = cw.Springs(ke=50.0, kd=0.001)
    cloth = cw.Cloth(
        name="c",
        resolution=(dim, dim),
        size=(1.0, 1.0),
        center=(0, 0.85, 0),
        mass=2.0,
        stretch=soft,
        shear=soft,
        bend=soft,
    )
    scene = cw.Scene(cloths=[cloth], spheres=[cw.Sphere(center=(0, 0.5, 0), radius=0.3)], planes=[cw.Plane()])
    sim = cw.Simulator.from_scene(scene, device=device)
    sim.step(6)  # the cloth reaches the sphere: a draped, folded shape to render
    frames = frames_from_simulator(sim)
    capture_frame(frames, sim)
    renderer = Renderer(device, size, size)
    camera = make_camera("auto", frames.points[0].min(0), frames.points[0].max(0), size, size)

    def once():
        renderer.render(
            camera,
            frames.triangles,
            sim.state.particle_q,
            frames.sphere_centers[0],
            frames.sphere_radius,
            frames.planes,
            0.1,
        )

    t0 = time.perf_counter()
    once()
    jit = time.perf_counter() - t0
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    import warp as wp

    dev = wp.get_device(device)
    return {
        "case": f"render-{dim}-{size}px",
        "device": str(dev),
        "gpu": dev.name if dev.is_cuda else None,
        "date": datetime.date.today().isoformat(),
        "grid": dim,
        "image": [size, size],
        "samples_per_pixel": renderer.ss * renderer.ss,
        "frame_ms_median": statistics.median(times) * 1e3,
        "frame_ms_all": [t * 1e3 for t in times],
        "jit_s": jit,
    }


# The targets (asserted here, never in tests): (case names, minimum speedup over Warp's reference,
# minimum particle-substeps/s) per device kind. The throughput floor is an H100's: on another GPU it is
# reported, not applied.
TARGETS = {
    "cuda": [
        (("single-32", "single-64", "single-128"), 10.0, None),
        (("single-512", "single-1024", "batch-4096x32", "batch-256x128"), 3.0, 3e10),
    ],
    "cpu": [(("single-32",), 2.0, None), (("single-64", "single-128"), 1.25, None)],
}
# Export on at most this many times the export-off frame (issue 13: 3x, at 256^2 and for 256 x 128^2; the writer
# takes ~0.5 GB/s where the simulation makes ~4.6 GB/s of positions, and velocities double what it writes).
EXPORT_MAX_SLOWDOWN = 3.0
RENDER_MAX_MS = {"cuda": 20.0, "cpu": 2000.0}  # a 512 x 512 frame of a 128^2 cloth


def check_targets(records: list[dict], device_kind: str) -> list[str]:
    """Adds ``target`` and ``target_met`` to the records that have one; returns a line per target."""
    lines = []
    by_case = {r["case"]: r for r in records if "error" not in r}
    for names, min_speedup, min_rate in TARGETS.get(device_kind, []):
        for name in names:
            r = by_case.get(name)
            if r is None or "speedup" not in r:
                continue
            met = r["speedup"] >= min_speedup
            text = f"speedup >= {min_speedup:g}x"
            if min_rate is not None and "H100" in (r.get("gpu") or ""):
                met = met and r["particle_substeps_per_s"] >= min_rate
                text += f" and >= {min_rate:.0e} particle-substeps/s"
            r.update(target=text, target_met=met)
            lines.append(
                f"{name}: {text}: {'met' if met else 'MISSED'} ({r['speedup']:.2f}x, "
                f"{r['particle_substeps_per_s']:.3g}/s)"
            )
    for size in ("256", "256x128"):
        off, on = by_case.get(f"export-off-{size}"), by_case.get(f"export-{size}")
        if off and on:
            ratio = on["frame_ms_median"] / off["frame_ms_median"]
            met = ratio <= EXPORT_MAX_SLOWDOWN
            on.update(export_slowdown=ratio, target=f"<= {EXPORT_MAX_SLOWDOWN:.2f}x export off", target_met=met)
            lines.append(f"export-{size}: {on['target']}: {'met' if met else 'MISSED'} ({ratio:.2f}x)")
    for r in records:
        if r.get("case", "").startswith("render-") and "error" not in r:
            limit = RENDER_MAX_MS[device_kind]
            met = r["frame_ms_median"] < limit
            r.update(target=f"< {limit:g} ms a frame", target_met=met)
            lines.append(f"{r['case']}: {r['target']}: {'met' if met else 'MISSED'} ({r['frame_ms_median']:.1f} ms)")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help='"cpu" or "cuda" (cuda:0)')
    parser.add_argument("--quick", action="store_true", help="a CPU-sized subset, under a minute")
    parser.add_argument("--json", help="write one JSON object per case to this file (JSON lines)")
    parser.add_argument("--cases", help="comma-separated case names to run (default: all of the mode)")
    parser.add_argument("--method", default="auto", help="simulator method for our runs (default auto)")
    parser.add_argument("--rounds", type=int, help="interleaved timing rounds (default 5, quick 3)")
    args = parser.parse_args(argv)

    device = "cuda:0" if args.device == "cuda" else args.device
    is_cuda = device.startswith("cuda")
    factories = reference.load_integrators(is_cuda)

    import warp as wp

    wp.config.log_level = wp.LOG_ERROR
    wp.init()
    if is_cuda and wp.get_cuda_device_count() == 0:
        print("benchmarks: no CUDA device on this machine", file=sys.stderr)
        return 2
    cases = _cases(device, args.quick)
    if args.cases:
        wanted = set(args.cases.split(","))
        cases = [c for c in cases if c[0] in wanted]
    rounds = args.rounds or (3 if args.quick else 5)
    target = 0.15 if args.quick else 0.3
    header = (
        f"{'case':<18}{'particles':>10}{'ms/frame':>10}{'ref ms':>10}{'speedup':>9}{'p-substeps/s':>14}{'jit s':>7}"
        f"{'sim ms':>9}"
    )
    print(header)
    records = []
    if not args.cases or "render" in args.cases.split(","):  # first: it is quick, the big cases are not
        record = run_render_case(device, rounds=3 if args.quick else 5)
        print(
            f"{record['case']:<18}{'':>10}{record['frame_ms_median']:>10.3f}{'':>33}{record['jit_s']:>7.1f}", flush=True
        )
        records.append(record)
        _write(args.json, records)
    for case in cases:
        try:
            record = run_case(case, device, factories, rounds, target, args.method)
        except Exception as err:  # noqa: BLE001 - one failing case must not lose the others' results
            print(f"{case[0]:<18} FAILED: {type(err).__name__}: {err}", flush=True)
            records.append({"case": case[0], "device": device, "error": f"{type(err).__name__}: {err}"})
            _write(args.json, records)
            continue
        ref = record.get("ref_frame_ms_median")
        ref_text = f"{ref:.3f}" if ref else "-"
        speedup_text = f"{record['speedup']:.2f}x" if ref else "-"
        print(
            f"{record['case']:<18}{record['particles']:>10}{record['frame_ms_median']:>10.3f}"
            f"{ref_text:>10}{speedup_text:>9}{record['particle_substeps_per_s']:>14.3g}{record['jit_s']:>7.1f}"
            f"{record.get('sim_frame_ms_median', float('nan')):>9.3f}",
            flush=True,
        )
        records.append(record)
        _write(args.json, records)  # after every case: a run cut short keeps what it measured
    lines = check_targets(records, "cuda" if is_cuda else "cpu")
    if lines:
        print("targets:")
        for line in lines:
            print("  " + line)
    _write(args.json, records)
    return 1 if any("error" in r for r in records) else 0


def provenance() -> dict:
    """What produced a record: the git commit of this checkout (``-dirty`` with uncommitted changes, None
    outside a checkout), the Warp and cloth_warp versions and the date."""
    import subprocess

    import warp as wp

    import cloth_warp

    def git(*args):
        try:
            out = subprocess.run(
                ["git", *args],
                cwd=os.path.dirname(os.path.abspath(__file__)),
                capture_output=True,
                text=True,
                timeout=10,
            )
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit and git("status", "--porcelain", "--untracked-files=no"):
        commit += "-dirty"
    return {
        "commit": commit,
        "warp": wp.__version__,
        "cloth_warp": cloth_warp.__version__,
        "date": datetime.date.today().isoformat(),
    }


_PROVENANCE: dict = {}


def run_provenance() -> dict:
    """:func:`provenance` as of this process's first call (made when this module is imported): the code a long run
    loaded, not the checkout as it is when the run writes its records (a commit made meanwhile is not the run's)."""
    if not _PROVENANCE:
        _PROVENANCE.update(provenance())
    return _PROVENANCE


def _write(path, records):
    """Writes the records as JSON lines, atomically (a temporary file renamed over the target), stamped with
    :func:`run_provenance`."""
    if not path:
        return
    tmp = path + ".tmp"
    stamp = run_provenance()
    with open(tmp, "w") as f:
        for r in records:
            f.write(json.dumps({**r, **{k: v for k, v in stamp.items() if k not in r}}) + "\n")
    os.replace(tmp, path)


run_provenance()  # at import: every benchmark imports this module before it runs

if __name__ == "__main__":
    sys.exit(main())

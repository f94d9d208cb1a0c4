"""Sharding overhead (issue 14): N shards of one batch on one device against one process, side by side.

    python -m benchmarks.shard --device cpu|cuda [--copies 4096] [--grid 32] [--frames 60] [--shards 1,2,4]
                               [--rounds 3] [--out-dir DIR] [--end-to-end-frames 30]

The batch is Warp's reference cloth as ``benchmarks.run`` has it (``--grid``^2 particles, 16 substeps a frame,
no colliders) in ``--copies`` copies, with a stretch stiffness swept across the copies. Records, one JSON object
each, to ``DIR/shard.jsonl`` (and the table to stdout):

- ``memory-SxN``: :class:`cloth_warp.ShardedSimulator` with N shards on the one device (a thread each) against
  one :class:`cloth_warp.Simulator` of the whole batch, both stepping a frame and gathering every position to
  numpy, interleaved round by round after a warm-up frame; ``overhead`` is the sharded frame time over the
  single one (1.0: none). The positions are checked equal bitwise.
- ``zarr-N``: ``cloth_warp.run_sharded`` of ``--end-to-end-frames`` frames to a zarr store, N local worker
  processes on the one device (N = 1: in this process), wall seconds including setup, compilation (cached after
  the first run) and output; ``overhead`` is over N = 1.

Timings are reported here, never asserted. On one GPU the shards share it, so no speed-up is expected: the
number is what sharding costs (the multi-GPU scaling run is a separate issue).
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


def batch_scene(copies: int, grid: int, frames: int):
    import cloth_warp as cw

    return cw.Scene(
        simulation=cw.Simulation(fps=60.0, frames=frames, substeps=16),
        cloths=[
            cw.Cloth(
                name="cloth",
                resolution=(grid, grid),
                size=(1.0, 1.0),
                center=(0.0, 1.0, 0.0),
                mass=0.1 * grid * grid,
                stretch=cw.Springs(ke=1000.0, kd=10.0),
                shear=cw.Springs(ke=1000.0, kd=10.0),
                bend=cw.Springs(ke=1000.0, kd=10.0),
                pin="top-corners",
            )
        ],
        batch=cw.Batch(count=copies, vary={"cloth.cloth.stretch.ke": {"linspace": [500.0, 1000.0]}}),
    )


def _frame_times(step_and_read, frames: int) -> float:
    started = time.perf_counter()
    for _ in range(frames):
        step_and_read()
    return (time.perf_counter() - started) / frames


def memory_case(device: str, copies: int, grid: int, frames: int, shards: int, rounds: int) -> dict:
    """One process against ``shards`` simulators on the same device, interleaved."""
    import numpy as np

    import cloth_warp as cw

    scene = batch_scene(copies, grid, frames)
    started = time.perf_counter()
    single = cw.Simulator.from_scene(scene, device=device)
    single_setup = time.perf_counter() - started
    started = time.perf_counter()
    sharded = cw.ShardedSimulator(scene, [device], shards=shards)
    sharded_setup = time.perf_counter() - started
    buffer = np.empty((copies, grid * grid, 3), np.float32)
    for warm in (lambda: (single.step(), single.positions()), lambda: (sharded.step(), sharded.positions(out=buffer))):
        t0 = time.perf_counter()
        warm()
        jit = time.perf_counter() - t0
    assert np.array_equal(sharded.positions(out=buffer), single.positions()), "sharded positions differ"
    times = {"single": [], "sharded": []}
    for _ in range(rounds):
        times["single"].append(_frame_times(lambda: (single.step(), single.positions()), frames))
        times["sharded"].append(_frame_times(lambda: (sharded.step(), sharded.positions(out=buffer)), frames))
    assert np.array_equal(sharded.positions(out=buffer), single.positions()), "sharded positions differ"
    sharded.close()
    s, p = statistics.median(times["single"]), statistics.median(times["sharded"])
    return {
        "case": f"memory-{copies}x{grid}-{shards}",
        "shards": shards,
        "substeps": single.substeps,
        "single_frame_ms_median": s * 1e3,
        "frame_ms_median": p * 1e3,
        "frame_ms_all": [t * 1e3 for t in times["sharded"]],
        "single_frame_ms_all": [t * 1e3 for t in times["single"]],
        "overhead": p / s,
        "setup_s": sharded_setup,
        "single_setup_s": single_setup,
        "last_warmup_s": jit,
        "frames_timed": frames * rounds,
    }


def zarr_case(device: str, copies: int, grid: int, frames: int, shards: int, folder: str) -> dict:
    import cloth_warp as cw

    scene = batch_scene(copies, grid, frames)
    out = os.path.join(folder, f"run-{shards}.zarr")
    started = time.perf_counter()
    result = cw.run_sharded(
        scene, out, shards=shards, devices=None if shards == 1 else [device] * shards, device=device
    )
    seconds = time.perf_counter() - started
    return {
        "case": f"zarr-{copies}x{grid}-{shards}",
        "shards": shards,
        "frames": frames,
        "substeps": result.substeps,
        "wall_s": seconds,
        "shard_seconds": [r["seconds"] for r in result.results],
        "shard_setup_s": [r["setup_s"] for r in result.results],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.shard", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help='"cpu" or "cuda" (cuda:0)')
    parser.add_argument("--copies", type=int, default=4096)
    parser.add_argument("--grid", type=int, default=32)
    parser.add_argument("--frames", type=int, default=60, help="frames a timing round (in memory)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--shards", default="2,4,8", help="comma-separated shard counts")
    parser.add_argument("--end-to-end-frames", type=int, default=30, help="frames of the zarr runs (0: none)")
    parser.add_argument("--out-dir", default=".", help="where shard.jsonl (and the zarr stores, removed) go")
    args = parser.parse_args(argv)

    import warp as wp

    from cloth_warp import resolve_device

    from .run import run_provenance

    wp.config.log_level = wp.LOG_ERROR
    resolve_device("cpu")  # Warp initialised quietly
    device = "cuda:0" if args.device == "cuda" else args.device
    if device.startswith("cuda") and wp.get_cuda_device_count() == 0:
        print("benchmarks: no CUDA device on this machine", file=sys.stderr)
        return 2
    dev = wp.get_device(device)
    stamp = {"device": str(dev), "gpu": dev.name if dev.is_cuda else None, "date": datetime.date.today().isoformat()}
    stamp.update(copies=args.copies, grid=args.grid, **run_provenance())
    os.makedirs(args.out_dir, exist_ok=True)
    path = os.path.join(args.out_dir, "shard.jsonl")
    records = []
    counts = [int(n) for n in args.shards.split(",")]
    for n in counts:
        r = memory_case(device, args.copies, args.grid, args.frames, n, args.rounds)
        print(
            f"{r['case']:<22} single {r['single_frame_ms_median']:9.3f} ms  sharded {r['frame_ms_median']:9.3f} ms"
            f"  overhead {r['overhead']:.3f}x",
            flush=True,
        )
        records.append({**r, **stamp})
        _write(path, records)
    if args.end_to_end_frames:
        with tempfile.TemporaryDirectory(dir=args.out_dir) as folder:
            base = None
            for n in [1] + [c for c in counts if c != 1]:
                r = zarr_case(device, args.copies, args.grid, args.end_to_end_frames, n, folder)
                base = r["wall_s"] if n == 1 else base
                r["overhead"] = r["wall_s"] / base
                print(f"{r['case']:<22} wall {r['wall_s']:8.2f} s  overhead {r['overhead']:.3f}x", flush=True)
                records.append({**r, **stamp})
                _write(path, records)
    print(f"-> {path}")
    return 0


def _write(path: str, records: list[dict]):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    os.replace(tmp, path)


if __name__ == "__main__":
    sys.exit(main())

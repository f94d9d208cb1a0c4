"""The USD writer's own cost a frame, without a simulation: what bounds the export case on a fast GPU.

    python -m benchmarks.writer [--grid 256] [--frames 256]

Writes ``frames`` frames of a ``grid`` x ``grid`` cloth through ``UsdWriter`` (``.usdc``, value clips of 64
frames, as the export case) from the calling thread and reports milliseconds a frame, split into the
per-frame samples and the clip saves. A frame's positions are prepared before timing.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.writer", description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=256)
    parser.add_argument("--frames", type=int, default=256)
    args = parser.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    from cloth_warp.usd import UsdWriter

    from .run import _our_simulator

    model = _our_simulator("cpu", args.grid, 1, False, "auto").model
    frames = [model.initial_q + 1e-3 * k for k in range(8)]
    folder = tempfile.mkdtemp()
    try:
        writer = UsdWriter(os.path.join(folder, "w.usdc"), model, fps=60.0, chunk_frames=64)
        flush, flush_s = writer._flush_chunk, [0.0]

        def timed_flush():
            t = time.perf_counter()
            flush()
            flush_s[0] += time.perf_counter() - t

        writer._flush_chunk = timed_flush
        t0 = time.perf_counter()
        for k in range(args.frames):
            writer.write_frame(k, frames[k % len(frames)])
        writer.close()
        total = time.perf_counter() - t0
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    n = args.frames
    mb = model.particle_count * 12 / 1e6
    print(
        f"{args.grid}^2 ({model.particle_count} points, {mb:.2f} MB a frame): {total / n * 1e3:.3f} ms a frame, "
        f"of which clip saves {flush_s[0] / n * 1e3:.3f} ms ({mb * n / total / 1e3:.2f} GB/s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

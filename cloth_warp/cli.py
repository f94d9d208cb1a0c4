"""The ``cloth-warp`` command: ``run`` a scene file or the built-in ``demo``, written to USD.

Exit status: 0 done; 1 the simulation failed while running (the frames so far are kept); 2 bad input
(one line naming the field and value, nothing written); 130 interrupted (the frames so far are kept).
"""

from __future__ import annotations

import argparse
import sys
import time

from . import __version__
from .errors import ClothWarpError, SceneError, SimulationError, StabilityError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cloth-warp", description="Mass-spring cloth on NVIDIA Warp, written to USD.")
    parser.add_argument("--version", action="version", version=f"cloth-warp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("--out", required=True, help="output file: .usda (text), .usdc (binary) or .usd")
        p.add_argument("--frames", type=int, help="frames to simulate (default: the scene's)")
        p.add_argument("--device", help='Warp device: "auto" (default: CUDA when present, else CPU), "cpu", "cuda:0"')
        p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")

    run = sub.add_parser("run", help="simulate a scene file (TOML)")
    run.add_argument("scene", help="scene file (.toml)")
    common(run)
    demo = sub.add_parser("demo", help="simulate the built-in demo: a cloth pinned at two corners falls onto a sphere")
    common(demo)
    return parser


def _fail(message: str, status: int) -> int:
    print(f"cloth-warp: error: {message}", file=sys.stderr)
    return status


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    import warp as wp

    # Warp logs every kernel load at INFO level; the command prints its own summary instead.
    wp.config.log_level = wp.LOG_ERROR
    from .scene import demo_scene, load_scene
    from .simulator import Simulator
    from .usd import check_output_path, simulate_to_usd

    try:
        if args.frames is not None and args.frames < 1:
            raise SceneError("--frames", f"must be >= 1, got {args.frames}")
        check_output_path(args.out)
        scene = load_scene(args.scene) if args.command == "run" else demo_scene()
        frames = args.frames if args.frames is not None else scene.simulation.frames
        started = time.perf_counter()
        sim = Simulator.from_scene(scene, device=args.device)
    except (SceneError, StabilityError) as err:
        return _fail(str(err), 2)

    if not args.quiet:
        print(f"cloth-warp: {sim.stability_summary()}, device {sim.device}", file=sys.stderr)
    try:
        spacing = scene.batch.spacing if scene.batch is not None else (0.0, 0.0, 0.0)
        path = simulate_to_usd(sim, args.out, frames, progress=not args.quiet, spacing=spacing)
    except KeyboardInterrupt as err:
        kept = getattr(err, "partial_output", None)
        return _fail(
            f"interrupted at frame {sim.frame}" + (f"; frames 0-{sim.frame} kept in {kept}" if kept else ""), 130
        )
    except (SimulationError, ClothWarpError) as err:
        kept = getattr(err, "partial_output", None)
        return _fail(str(err) + (f"; frames 0-{sim.frame - 1} kept in {kept}" if kept else ""), 1)
    seconds = time.perf_counter() - started
    if not args.quiet:
        m = sim.model
        print(
            f"cloth-warp: {m.particle_count} particles, {m.spring_count} springs"
            + (f" in {m.world_count} copies" if m.world_count > 1 else "")
            + f", {sim.substeps} substeps/frame, "
            f"{frames} frames in {seconds:.2f} s -> {path}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``cloth-warp`` command: ``run`` a scene file, the built-in ``demo``, ``resume`` a checkpoint, or
``render`` a USD file to pictures.

Exit status: 0 done; 1 the simulation failed while running (the frames so far are kept); 2 bad input
(one line naming the field and value, nothing written); 130 interrupted, 143 terminated (SIGTERM) (the frames so
far are kept).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

import warp as wp

from ._version import __version__
from .checkpoint import read_checkpoint, restore, scene_hash
from .errors import ClothWarpError, SceneError, SimulationError, StabilityError
from .render import check_image_path, load_usd_frames, render_frames, write_images
from .run import Checkpoints, Preview, simulate_to_usd
from .scaleout import RetriableShardError, run_sharded
from .scaleout.api import CHECKPOINT_EVERY  # frames between checkpoints without --checkpoint-every
from .scaleout.ray_runner import import_ray
from .scene import demo_scene, load_scene, scene_from_dict, tomllib
from .simulator import Simulator, resolve_device
from .stability import slow_substeps_warning
from .usd import check_join, check_output_path


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cloth-warp", description="Mass-spring cloth on NVIDIA Warp, written to USD.")
    parser.add_argument("--version", action="version", version=f"cloth-warp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p, frames_help="frames to simulate (default: the scene's)"):
        p.add_argument("--out", required=True, help="output file: .usda (text), .usdc (binary) or .usd")
        p.add_argument("--frames", type=int, help=frames_help)
        p.add_argument("--device", help='Warp device: "auto" (default: CUDA when present, else CPU), "cpu", "cuda:0"')
        p.add_argument("--quiet", action="store_true", help="no progress bar, no summary and no warnings")
        p.add_argument("--verbose", action="store_true", help="also Warp's own messages (version, module loads)")
        p.add_argument("--preview", help="also render the frames while simulating, to this .gif or .png")
        p.add_argument("--checkpoint", help="save the full state to this file (.npz) every --checkpoint-every frames")
        p.add_argument(
            "--checkpoint-every",
            type=int,
            metavar="N",
            help=f"frames between checkpoints (default {CHECKPOINT_EVERY}; needs --checkpoint)",
        )

    run = sub.add_parser("run", help="simulate a scene file (TOML)")
    run.add_argument("scene", help="scene file (.toml)")
    common(run)
    _shard_options(run)
    demo = sub.add_parser("demo", help="simulate the built-in demo: a cloth pinned at two corners falls onto a sphere")
    common(demo)
    _shard_options(demo)
    resume = sub.add_parser("resume", help="continue a run from a checkpoint")
    resume.add_argument("checkpoint_file", metavar="CHECKPOINT", help="a checkpoint written by --checkpoint")
    common(resume, frames_help="frames in total, counted from the run's start (default: the scene's)")
    resume.add_argument("--scene", help="refuse the checkpoint unless it was made from this scene file")
    resume.add_argument(
        "--join",
        metavar="FIRST",
        help="write the whole run: the frames of FIRST (the file of the run's first part) before the checkpoint, "
        "then the resumed ones (--out may be FIRST itself: it is replaced when the run ends)",
    )
    render = sub.add_parser("render", help="render frames of a USD file to a PNG (contact sheet) or GIF")
    render.add_argument("input", help="a .usda/.usdc file written by cloth-warp (or any with meshes)")
    render.add_argument("--out", required=True, help="output image: .png or .gif")
    render.add_argument("--frames", help="START:STOP:STEP of time codes (default: all for a GIF, the last for a PNG)")
    render.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), default=(512, 512), help="pixels")
    render.add_argument("--camera", default="auto", help="auto, front, side or top")
    render.add_argument("--copy", type=int, help="render only this batch copy")
    render.add_argument("--device", help='Warp device (default "auto")')
    render.add_argument("--verbose", action="store_true", help="also Warp's own messages (version, module loads)")
    return parser


def _shard_options(p):
    p.add_argument(
        "--shards", type=int, metavar="N", help="split the batch's copies into N shards, one worker each (OUT.shards/)"
    )
    p.add_argument("--devices", metavar="LIST", help="local workers, one per device: cuda:0,cuda:1 or cpu,cpu")
    p.add_argument(
        "--ray",
        nargs="?",
        const=True,
        metavar="ADDRESS",
        help="run the shards as Ray tasks (a GPU each where the cluster has GPUs), on the cluster at ADDRESS "
        "(default: RAY_ADDRESS or a new local one)",
    )


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler's time limit, ``kill``): handled as Ctrl-C is, the frames so far kept."""


def _on_sigterm(signum, frame):
    raise Terminated


def _interrupt_status(err: BaseException) -> tuple[str, int]:
    """How an interruption is named, and its exit status (128 + the signal, as a shell reports it)."""
    return ("terminated (SIGTERM)", 143) if isinstance(err, Terminated) else ("interrupted", 130)


def _fail(message: str, status: int) -> int:
    print(f"cloth-warp: error: {message}", file=sys.stderr)
    return status


def main(argv=None) -> int:
    args = _parser().parse_args(argv)

    # Warp logs every kernel load at INFO level; the command prints its own summary instead. Warp is
    # initialised here, quietly unless --verbose (see resolve_device).
    wp.config.log_level = wp.LOG_INFO if args.verbose else wp.LOG_ERROR
    if args.verbose:
        resolve_device("cpu", verbose=True)

    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        if args.command == "render":
            return _render(args)
        return _simulate(args)
    except KeyboardInterrupt as err:  # anywhere else (both commands write their output atomically, at the end)
        what, status = _interrupt_status(err)
        return _fail(f"{what}; nothing written", status)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _load(args):
    """(scene, scene source, base_dir, checkpoint or None) for run, demo and resume."""
    if args.command == "demo":
        return demo_scene(), "demo", ".", None
    if args.command == "run":
        scene = load_scene(args.scene)
        with open(args.scene, encoding="utf-8") as f:
            return scene, f.read(), os.path.dirname(os.path.abspath(args.scene)), None
    meta, arrays = read_checkpoint(args.checkpoint_file)
    source = arrays["scene_source"].tobytes().decode()
    if args.scene is not None:
        load_scene(args.scene)  # a bad scene file is reported as such
        with open(args.scene, encoding="utf-8") as f:
            if scene_hash(f.read()) != meta["scene_sha256"]:
                raise SceneError(
                    "checkpoint", f"{args.checkpoint_file!r} was made from another scene than {args.scene!r}"
                )
    scene = demo_scene() if source == "demo" else scene_from_dict(tomllib.loads(source), base_dir=meta["base_dir"])
    return scene, source, meta["base_dir"], (meta, arrays)


def _check_outputs(args):
    """The command's own options and output paths, before anything is loaded or simulated."""
    if args.frames is not None and args.frames < 1:
        raise SceneError("--frames", f"must be >= 1, got {args.frames}")
    if args.checkpoint_every is not None:
        if not args.checkpoint:
            raise SceneError("--checkpoint-every", f"{args.checkpoint_every} needs --checkpoint FILE to save to")
        if args.checkpoint_every < 1:
            raise SceneError("--checkpoint-every", f"must be >= 1, got {args.checkpoint_every}")
    check_output_path(args.out)
    if args.preview:
        check_image_path(args.preview, "--preview")
    if getattr(args, "join", None) is not None:
        if not os.path.isfile(args.join):
            raise SceneError("--join", f"no such file: {args.join!r}")
    if args.checkpoint:
        folder = os.path.dirname(os.path.abspath(args.checkpoint))
        if not os.path.isdir(folder):
            raise SceneError("--checkpoint", f"folder of {args.checkpoint!r} does not exist")


def _prepare(args):
    """(scene, source, base_dir, simulator, frames to run, setup seconds, compile seconds) for run, demo and
    resume; raises SceneError or StabilityError for bad input."""
    _check_outputs(args)
    scene, source, base_dir, checkpoint = _load(args)
    total = args.frames if args.frames is not None else scene.simulation.frames
    started = time.perf_counter()
    sim = Simulator.from_scene(scene, device=args.device)
    if checkpoint is not None:
        restore(sim, *checkpoint)
        if total <= sim.frame:
            raise SceneError(
                "--frames", f"the checkpoint is at frame {sim.frame}; ask for more than {sim.frame} in total"
            )
    if getattr(args, "join", None) is not None:
        check_join(args.join, sim.model, sim.fps, sim.frame)
    setup = time.perf_counter() - started
    # Compiled (or loaded from Warp's cache) here, so that the summary can tell it from the simulation.
    started = time.perf_counter()
    sim.load_kernels()
    return scene, source, base_dir, sim, total - sim.frame, setup, time.perf_counter() - started


def _is_sharded(args) -> bool:
    return args.command in ("run", "demo") and (
        args.shards is not None
        or args.devices is not None
        or args.ray is not None
        or args.out.rstrip("/").lower().endswith(".zarr")
    )


def _check_sharded(args):
    """The options a sharded run refuses, before anything is loaded."""
    if args.preview:
        raise SceneError("--preview", "is not available with --shards, --devices, --ray or a .zarr output")
    if args.checkpoint:
        raise SceneError(
            "--checkpoint", "a sharded run checkpoints each shard under OUT.shards/ (set how often: --checkpoint-every)"
        )
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise SceneError("--checkpoint-every", f"must be >= 0, got {args.checkpoint_every}")
    if args.frames is not None and args.frames < 1:
        raise SceneError("--frames", f"must be >= 1, got {args.frames}")
    if args.devices is not None and args.device is not None:
        raise SceneError("--devices", f"give --device or --devices, not both (got --device {args.device})")
    if args.shards is not None and args.shards < 1:
        raise SceneError("--shards", f"must be >= 1, got {args.shards}")
    if args.ray is not None:
        import_ray()


def _simulate_sharded(args) -> int:
    printed = []

    def started(stability, warnings):
        # As the single run: the stability line and the slow-substeps warning before the run.
        printed.extend(warnings)
        if not args.quiet:
            print(f"cloth-warp: {stability}", file=sys.stderr)
            for warning in warnings:
                print(f"cloth-warp: warning: {warning}", file=sys.stderr)

    try:
        _check_sharded(args)
        scene, source, _, _ = _load(args)
        every = args.checkpoint_every if args.checkpoint_every is not None else CHECKPOINT_EVERY
        result = run_sharded(
            scene,
            args.out,
            shards=args.shards,
            devices=args.devices,
            ray=args.ray,
            device=args.device,
            frames=args.frames,
            checkpoint_every=every,
            progress=not args.quiet,
            scene_source=source,
            verbose=args.verbose,
            on_start=started,
        )
    except (SceneError, StabilityError) as err:
        return _fail(str(err), 2)
    except KeyboardInterrupt as err:
        what, status = _interrupt_status(err)
        kept = getattr(err, "partial_output", None)
        return _fail(f"{what}; " + (f"kept in {kept}: {err.kept}" if kept else "nothing written"), status)
    except (SimulationError, ClothWarpError, RetriableShardError) as err:
        return _fail(str(err), 1)
    if not args.quiet:
        print(f"cloth-warp: {result.summary()}", file=sys.stderr)
        for warning in result.warnings[len(printed) :]:
            print(f"cloth-warp: warning: {warning}", file=sys.stderr)
    return 0


def _simulate(args) -> int:
    if _is_sharded(args):
        return _simulate_sharded(args)

    try:
        scene, source, base_dir, sim, frames, setup, compile_s = _prepare(args)
    except (SceneError, StabilityError) as err:
        return _fail(str(err), 2)
    except KeyboardInterrupt as err:
        what, status = _interrupt_status(err)
        return _fail(f"{what} before the first frame (while preparing the simulation); nothing written", status)

    if not args.quiet:
        print(f"cloth-warp: {sim.stability_summary()}, device {sim.device}", file=sys.stderr)
        warning = slow_substeps_warning(sim)
        for line in ([warning] if warning else []) + sim.notes():
            print(f"cloth-warp: warning: {line}", file=sys.stderr)
    spacing = scene.batch.spacing if scene.batch is not None else (0.0, 0.0, 0.0)
    preview = Preview(sim, spacing) if args.preview else None
    hooks = [preview] if preview is not None else []
    if args.checkpoint:
        every = args.checkpoint_every if args.checkpoint_every is not None else CHECKPOINT_EVERY
        hooks.append(Checkpoints(args.checkpoint, every, source, base_dir))

    started = time.perf_counter()
    try:
        path = simulate_to_usd(
            sim,
            args.out,
            frames,
            progress=not args.quiet,
            spacing=spacing,
            on_frame=hooks,
            scene=scene,
            join=getattr(args, "join", None),
        )
    except KeyboardInterrupt as err:
        what, status = _interrupt_status(err)
        return _fail(f"{what} at frame {sim.frame}" + _kept(err), status)
    except (SimulationError, ClothWarpError) as err:
        return _fail(str(err) + _kept(err), 1)
    seconds = time.perf_counter() - started
    if preview is not None:
        status = _write_preview(args, preview, sim, path)
        if status:
            return status
    if not args.quiet:
        m = sim.model
        print(
            f"cloth-warp: {m.particle_count} particles, {_elements(m)}"
            + (f" in {m.world_count} copies" if m.world_count > 1 else "")
            + f", {sim.substeps_summary()}, {_count(frames, 'frame')} in {seconds:.2f} s "
            f"(setup {setup:.2f} s and kernel compilation {compile_s:.2f} s before), {sim.fps:g} fps -> {path}",
            file=sys.stderr,
        )
        for warning in sim.warnings(notes=False):  # the notes were said before the run
            print(f"cloth-warp: warning: {warning}", file=sys.stderr)
    return 0


def _kept(err) -> str:
    """``; frames A-B kept in PATH`` for the file a failed or interrupted run left (its own time codes), or ``""``."""
    kept = getattr(err, "partial_output", None)
    if not kept:
        return ""
    first, last = err.kept_frames
    return f"; frames {first}-{last} kept in {kept}"


def _write_preview(args, preview, sim, path) -> int:
    """Renders and writes the preview picture; 0, or the exit status of an interruption."""
    try:
        images = render_frames(preview.frames, size=(320, 240), device=sim.device, view="auto")
        if args.preview.lower().endswith(".png"):
            images = images[-1:]
        written = write_images(args.preview, images, sim.fps)
    except KeyboardInterrupt as err:
        what, status = _interrupt_status(err)
        return _fail(f"{what} while rendering the preview; the simulation is complete in {path}", status)
    if not args.quiet:
        print(
            f"cloth-warp: preview: {_preview_summary(written, len(images), sim.fps)} -> {args.preview}", file=sys.stderr
        )
    return 0


def _elements(m) -> str:
    """The model's force elements for the summary: its springs that carry a force, and the mesh material cloths'
    membrane triangles (their edges, springs without stiffness, are not counted)."""
    springs = int(m.force_springs_local.sum()) * m.world_count
    text = f"{springs} springs"
    if m.membrane is not None:
        text += f", {len(m.membrane['area']) * m.world_count} membrane triangles"
    return text


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _preview_summary(written: int, rendered: int, fps: float) -> str:
    """What the preview file holds: ``written`` frames of the ``rendered`` (a GIF keeps every k-th above 50 fps)."""
    if written == rendered:
        return _count(written, "frame")
    step = -(-rendered // written) if written else 0
    return (
        f"{_count(written, 'frame')} (one in {step} of {rendered}: GIF players show at most 50 fps, "
        f"the file has {fps:g})"
    )


def _render(args) -> int:
    started = time.perf_counter()
    try:
        check_image_path(args.out)
        if args.camera not in ("auto", "front", "side", "top"):
            raise SceneError("--camera", f"must be auto, front, side or top, got {args.camera!r}")
        frames_arg = args.frames
        if frames_arg is None and args.out.lower().endswith(".png"):
            frames_arg = "-1"
        frames = load_usd_frames(args.input, frames_arg, args.copy)
        device = resolve_device(args.device, verbose=args.verbose)
        images = render_frames(frames, view=args.camera, size=tuple(args.size), device=device)
    except SceneError as err:
        return _fail(str(err), 2)
    written = write_images(args.out, images, frames.fps)
    print(
        f"cloth-warp: rendered {_preview_summary(written, len(images), frames.fps)} ({args.size[0]}x{args.size[1]}) "
        f"on {device} in {time.perf_counter() - started:.2f} s -> {args.out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

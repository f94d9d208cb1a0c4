"""One shard's run, the same in a local worker process, a Ray task and in-process: build the shard's sub-scene on
its device at the batch's substep count, resume from the shard's checkpoint when an earlier attempt left one,
simulate, stream the frames to the shard's output (a USD layer or its copies of a zarr store) and checkpoint.

Errors come out in two kinds: :class:`~cloth_warp.errors.ClothWarpError` (bad input, a simulation that blows up)
is final, its message naming the shard and the batch copy, the frames so far kept; anything else (a device or
file-system failure, a dead worker) is :class:`RetriableShardError`, and the runners retry it from the checkpoint.
An interruption (``KeyboardInterrupt``: Ctrl-C, SIGTERM through the runner, a cancelled Ray task) stops the shard
after its current frame and keeps its frames so far, as a final error does.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import re
import shutil
import time
import types
from dataclasses import dataclass, field

import numpy as np

from cloth_warp.builder import ModelBuilder
from cloth_warp.checkpoint import read_checkpoint, restore, save_checkpoint
from cloth_warp.errors import ClothWarpError, SimulationError
from cloth_warp.run import ColliderSampler, FrameExporter
from cloth_warp.simulator import Simulator, resolve_device
from cloth_warp.usd import CHUNK_BYTES

from .plan import Shard, sub_scene
from .usd_layers import ShardUsdWriter
from .zarr_store import ZarrShardWriter, frame_chunk

# Testing hook (fault injection): "SHARD:FRAME:MARKER" makes the worker of shard SHARD exit at once (os._exit)
# after frame FRAME unless the file MARKER exists, which it creates first: only the first attempt dies. With
# FAULT_REPORTS_ENV = N (read in the worker) it reports its progress N times first, to die with messages in flight.
FAULT_ENV = "CLOTH_WARP_SHARD_FAULT"
FAULT_REPORTS_ENV = "CLOTH_WARP_SHARD_FAULT_REPORTS"
# Exit status of a worker process that found itself importing a script which calls run_sharded at its top level.
MAIN_GUARD_EXIT = 75
MAIN_GUARD_MESSAGE = (
    "run_sharded() was called at the top level of the script {script}: each worker process imports the script "
    'again (multiprocessing starts them with "spawn"), so put the call under if __name__ == "__main__":'
)


class RetriableShardError(RuntimeError):
    """A shard failed for a reason that another attempt may not meet (the runners retry it)."""


class ShardError(ClothWarpError):
    """A shard failed for a reason that retrying cannot fix (bad input); the message names the shard."""


@dataclass
class ShardJob:
    """Everything a worker needs to run one shard (pickled to worker processes and Ray tasks)."""

    scene: object
    shard: Shard
    copies: int
    """Copies in the whole batch."""
    substeps: int
    frames: int
    device: str
    output: str
    """``"usd"``, ``"zarr"`` or ``"none"``."""
    path: str
    """The shard's USD layer, or the zarr store (shared by every shard)."""
    checkpoint: str | None
    checkpoint_every: int
    velocities: bool = True
    fault: str | None = None
    scene_source: str = ""
    options: dict = field(default_factory=dict)
    redo: bool = False
    """Redo a frame that runs away with twice the substeps (the batch asked for ``substeps = "auto"``)."""


def check_main_guard():
    """Exits at once (status ``MAIN_GUARD_EXIT``, nothing printed) in a worker process that is importing the main
    script of its parent: the script called run_sharded at its top level, and would start workers of its own (which
    multiprocessing refuses with a RuntimeError in every worker). The parent names the fix."""
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        raise SystemExit(MAIN_GUARD_EXIT)


def _fault_check(job: ShardJob, frame: int, report):
    if not job.fault:
        return
    shard, at, marker = job.fault.split(":", 2)
    if int(shard) == job.shard.index and int(at) == frame and not os.path.exists(marker):
        with open(marker, "w") as f:
            f.write(f"shard {shard} died at frame {at}\n")
        for _ in range(int(os.environ.get(FAULT_REPORTS_ENV, 0)) if report is not None else 0):
            report(job.shard.index, frame)
        os._exit(17)


def _global_copy_message(message: str, shard: Shard) -> str:
    """A simulator's error names its own copy; the batch's is ``shard.start`` further."""
    text = re.sub(r"\(batch copy (\d+)\)", lambda m: f"(batch copy {int(m.group(1)) + shard.start})", message)
    if text == message and shard.copies == 1:
        text = re.sub(r"^(frame \d+: cloth '[^']*')", rf"\1 (batch copy {shard.start})", message)
    return f"{shard.describe()}: {text}"


def _make_sink(job: ShardJob, sim, chunk_frames: int | None):
    if job.output == "zarr":
        return ZarrShardWriter(job.path, sim.model, job.shard, velocities=job.velocities)
    if job.output == "none":
        return None

    return ShardUsdWriter(
        job.path,
        sim.model,
        offset=job.shard.start,
        copies=job.copies,
        clip_dir=os.path.splitext(job.path)[0] + ".chunks",
        fps=sim.fps,
        spacing=job.scene.batch.spacing if job.scene.batch is not None else (0.0, 0.0, 0.0),
        chunk_frames=chunk_frames,
        total_frames=job.frames,
        velocities=job.velocities,
        planes=sim.control.planes,
        workers=job.options.get("workers"),
        mesh_colliders=sim.control.meshes,
    )


def checkpoint_plan(job: ShardJob, model) -> tuple[int | None, int]:
    """(USD clip frames or None, frames between checkpoints): a shard that checkpoints keeps its frames so far in
    finished clip layers (or zarr chunks), so checkpoints fall on their boundaries."""
    every = job.checkpoint_every
    if job.checkpoint is None or every <= 0 or every >= job.frames:
        return None, 0
    if job.output == "zarr":
        step = frame_chunk(job.path)
        return None, -(-every // step) * step
    if job.output == "none":
        return None, every

    per_frame = model.particle_count * 12 * (2 if job.velocities else 1)
    chunk = max(1, min(every, CHUNK_BYTES // max(per_frame, 1)))
    return chunk, -(-every // chunk) * chunk


def _state_path(job: ShardJob, frame: int) -> str:
    return f"{job.checkpoint}.writer_{frame:08d}.npz"


def _resume(job: ShardJob, sim, sink) -> int:
    """Restores the shard's last checkpoint (and its writer's state) when there is one; the frame to start at."""
    if job.checkpoint is None or not os.path.isfile(job.checkpoint):
        return 0
    meta, arrays = read_checkpoint(job.checkpoint)
    frame = int(meta["frame"])
    state_file = _state_path(job, frame)
    if sink is not None and not os.path.isfile(state_file):
        return 0  # the output of the frames before it is unknown: start again
    restore(sim, meta, arrays)
    if sink is not None:
        with np.load(state_file, allow_pickle=False) as data:
            state = {k: data[k] for k in data.files}
        sink.adopt({k: (v.item() if v.ndim == 0 else v) for k, v in state.items()}, frame)
    return frame


def _save_checkpoint(job: ShardJob, sim, exporter, sink):
    """The shard's checkpoint at the current frame, after every frame before it is in finished files."""
    if sink is not None:
        exporter.wait()
        sink.sync()
        state = {k: np.asarray(-1 if v is None else v) for k, v in sink.state().items()}
        tmp = _state_path(job, sim.frame) + ".tmp.npz"
        np.savez(tmp, **state)
        os.replace(tmp, _state_path(job, sim.frame))
    save_checkpoint(job.checkpoint, sim, job.scene_source or "sharded", job.scene.base_dir)
    folder, base = os.path.split(job.checkpoint)
    for name in os.listdir(folder or "."):
        old = os.path.join(folder, name)
        if name.startswith(base + ".writer_") and old != _state_path(job, sim.frame):
            os.remove(old)


def run_shard(job: ShardJob, report=None) -> dict:
    """Runs one shard to its end; ``report(shard index, frame)`` is told of progress. Returns a summary (copies,
    frames, seconds, device, where it started). Raises ClothWarpError (final) or RetriableShardError."""
    try:
        return _run(job, report)
    except ClothWarpError as err:
        # Re-made with one message argument: these errors cross process boundaries pickled.
        # The shard's frames so far are in its partial layer, which run_sharded composes and names.
        if isinstance(err, SimulationError):
            raise SimulationError(_global_copy_message(str(err), job.shard)) from None
        raise ShardError(f"{job.shard.describe()}: {err}") from None
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as err:  # noqa: BLE001 - anything else may not happen again
        raise RetriableShardError(f"{job.shard.describe()}: {type(err).__name__}: {err}") from None


def _run(job: ShardJob, report) -> dict:
    started = time.perf_counter()
    device = resolve_device(job.device)
    scene = sub_scene(job.scene, job.shard, job.substeps)
    sim = Simulator.from_scene(scene, device=device, redo=job.redo)
    chunk_frames, every = checkpoint_plan(job, sim.model)
    sink = _make_sink(job, sim, chunk_frames)
    try:
        first = _resume(job, sim, sink if every else None)
    except BaseException:
        if sink is not None:
            sink.discard()
        raise
    sim.load_kernels()
    setup = time.perf_counter() - started
    _loop(job, sim, sink, every, report)
    return {
        "shard": job.shard.index,
        "copies": job.shard.copies,
        "frames": job.frames - first,
        "resumed_at": first,
        "device": str(device),
        "setup_s": setup,
        "seconds": time.perf_counter() - started,
        "path": job.path,
        "substeps": sim.substeps,
        "notes": sim.notes(),
        "warnings": sim.warnings(notes=False),
    }


def _loop(job: ShardJob, sim, sink, every: int, report):
    exporter = FrameExporter(sink, sim) if sink is not None else None
    colliders = ColliderSampler(sim)

    def emit():
        if exporter is not None:
            exporter.submit(sim.frame, sim.state.particle_q, sim.state.particle_dq, sim.dt, colliders())
        if every and sim.frame % every == 0 and 0 < sim.frame < job.frames:
            _save_checkpoint(job, sim, exporter, sink)
        if report is not None:
            report(job.shard.index, sim.frame)

    try:
        emit()
        while sim.frame < job.frames:
            sim.step()
            emit()
            _fault_check(job, sim.frame, report)
        if exporter is not None:
            exporter.finish()
            sink.close()
    except (ClothWarpError, KeyboardInterrupt) as err:  # final, or stopped: the frames so far are kept
        if exporter is not None:
            _keep_partial(exporter, sink, err)
        raise
    except BaseException:
        # Another attempt resumes from the checkpoint and keeps the clip layers written so far.
        if exporter is not None:
            try:
                exporter.finish()
            except BaseException:  # noqa: BLE001 - the first error is the one to report
                pass
            sink.abandon()
        raise
    _cleanup_checkpoints(job)


def _keep_partial(exporter, sink, err):
    """The frames handed over so far, in a valid file, its path attached to ``err`` as ``partial_output``."""
    try:
        exporter.finish()
    except BaseException:  # noqa: BLE001 - the first error is the one to report
        pass
    try:
        err.partial_output = sink.close(sink.partial_path())
    except Exception:  # noqa: BLE001
        sink.discard()


def stitch_abandoned(job: ShardJob) -> str | None:
    """After a shard's last attempt failed for a retriable reason, its clip layers of the frames before its last
    checkpoint (kept for a resumption that will not come) stitched into its partial layer, as an interrupted
    shard's; the path, or None where there is nothing to keep (the clip layers are then removed). USD only: a zarr
    shard's chunks are in the store already."""
    if job.output != "usd":
        return None
    clip_dir = os.path.splitext(job.path)[0] + ".chunks"
    try:
        if job.checkpoint is None or not os.path.isfile(job.checkpoint):
            return None
        frame = int(read_checkpoint(job.checkpoint)[0]["frame"])
        if not os.path.isfile(_state_path(job, frame)):
            return None
        scene = sub_scene(job.scene, job.shard, job.substeps)
        model = ModelBuilder.from_scene(scene).finalize("cpu", worlds=job.shard.copies)
        like_sim = types.SimpleNamespace(model=model, fps=scene.simulation.fps, control=model.control())
        chunk_frames, _ = checkpoint_plan(job, model)
        sink = _make_sink(dataclasses.replace(job, options={**job.options, "workers": 0}), like_sim, chunk_frames)
        with np.load(_state_path(job, frame), allow_pickle=False) as data:
            state = {k: (data[k].item() if data[k].ndim == 0 else data[k]) for k in data.files}
        sink.adopt(state, frame)
        return sink.close(sink.partial_path())
    finally:
        shutil.rmtree(clip_dir, ignore_errors=True)


def _cleanup_checkpoints(job: ShardJob):
    if job.checkpoint is None:
        return
    folder, base = os.path.split(job.checkpoint)
    for name in os.listdir(folder or "."):
        if name == base or name.startswith(base + ".writer_"):
            os.remove(os.path.join(folder, name))

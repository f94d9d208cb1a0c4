"""``run_sharded``: a batch split into contiguous shards of copies, each run by one worker on one device (local
processes, or Ray tasks), written as one USD stage (a layer a shard, composed) or one zarr store, with the same
bits as the single-process run of the whole batch."""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from dataclasses import dataclass, field

import warp as wp

from cloth_warp._warp import init_warp_quietly
from cloth_warp.errors import SceneError
from cloth_warp.simulator import resolve_device
from cloth_warp.usd import check_output_path, partial_path

from .local import LocalRunner
from .plan import Shard, batch_substeps, split
from .ray_runner import RayRunner
from .usd_layers import compose, name_clip_set
from .worker import FAULT_ENV, ShardJob, check_main_guard, run_shard, stitch_abandoned
from .zarr_store import _import_zarr, create_store, finish_store, frames_written

# Frames between a shard's checkpoints (a retried shard resumes from its last).
CHECKPOINT_EVERY = 100
# Attempts of a shard beyond the first.
MAX_RETRIES = 3


@dataclass
class ShardedRun:
    """What :func:`run_sharded` did."""

    path: str
    """The output: the composed USD stage or the zarr store."""
    copies: int
    shards: int
    devices: list[str]
    """Where the shards ran (device names, or the Ray cluster)."""
    substeps: int
    frames: int
    seconds: float
    """Wall time of the whole run [s], setup included."""
    stability: str = ""
    """The whole batch's stability summary."""
    fps: float = 0.0
    """Frames per second of the output (a viewer's frame rate)."""
    results: list[dict] = field(default_factory=list)
    """Per shard: copies, frames, seconds, device, resumed_at (the frame a retried shard resumed from), substeps
    (at the end: a shard that redid a frame raised its count), warnings."""
    warnings: list[str] = field(default_factory=list)
    """What went wrong and was handled: the batch's slow-substeps warning, then each shard's
    (``Simulator.warnings``), named by shard."""

    def summary(self) -> str:
        where = ", ".join(self.devices)
        raised = sorted({(r["shard"], r["substeps"]) for r in self.results if r.get("substeps", 0) > self.substeps})
        more = "; ".join(f"shard {k} ended at {n}" for k, n in raised)
        return (
            f"{self.copies} copies in {self.shards} shard{'s' if self.shards != 1 else ''} on {where}, "
            f"{self.substeps} substeps/frame" + (f" ({more})" if more else "") + f", {self.frames} frames in "
            f"{self.seconds:.2f} s, {self.fps:g} fps -> {self.path}"
        )


def output_kind(path) -> str:
    """``"zarr"`` for a ``.zarr`` path (zarr must be installed), else ``"usd"`` (checked as the single-process writer
    checks it)."""
    path = os.fspath(path)
    if path.rstrip("/").lower().endswith(".zarr"):
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise SceneError("out", f"folder {os.path.dirname(path) or '.'!r} of {path!r} does not exist")
        _import_zarr()  # before anything is made
        return "zarr"
    check_output_path(path)
    return "usd"


def shard_folder(path) -> str:
    """Where the shards' layers of the stage ``path`` are kept: ``OUT.shards/`` beside ``OUT``."""
    return os.path.splitext(os.path.abspath(os.fspath(path).rstrip("/")))[0] + ".shards"


def _work_folder(out: str) -> str:
    """Where the shards write their layers and checkpoints while the run lasts: a folder of this run alone beside
    ``out``, moved into place at the end, so that a failed run never touches the ``OUT.shards/`` that an earlier
    ``OUT`` sublayers."""
    folder, base = os.path.split(os.path.abspath(out))
    return os.path.join(folder, f".{os.path.splitext(base)[0]}.tmp{os.getpid()}.shards")


def check_devices(devices) -> list[str]:
    """The device list, each entry checked (SceneError naming ``--devices``)."""
    if isinstance(devices, str):
        devices = [d.strip() for d in devices.split(",")]
    devices = list(devices)
    if not devices or any(not d for d in devices):
        raise SceneError("--devices", f"must be a comma-separated list of devices, got {','.join(devices)!r}")
    for d in devices:
        try:
            resolve_device(d)
        except SceneError as err:
            raise SceneError("--devices", err.reason) from None
    return devices


def _default_devices(scene, device) -> list[str]:

    init_warp_quietly()  # asking for the CUDA devices starts Warp: quietly, unless the caller started it

    name = device if device is not None else scene.simulation.device
    if name in (None, "auto") and wp.get_cuda_device_count() > 0:
        return [f"cuda:{k}" for k in range(wp.get_cuda_device_count())]
    return [str(resolve_device(name))]


def _jobs(scene, shards: list[Shard], folder: str, kind: str, substeps: int, frames: int, options: dict):
    every = options.get("checkpoint_every", CHECKPOINT_EVERY)
    jobs = []
    for shard in shards:
        layer = os.path.join(folder, f"{shard.name}.usdc") if kind == "usd" else options["store"]
        jobs.append(
            ShardJob(
                scene=scene,
                shard=shard,
                copies=scene.copies,
                substeps=substeps,
                frames=frames,
                device="cpu",
                output=kind,
                path=layer,
                checkpoint=os.path.join(folder, f"{shard.name}.checkpoint.npz") if every else None,
                checkpoint_every=every or 0,
                velocities=options.get("velocities", True),
                fault=options.get("fault") or os.environ.get(FAULT_ENV),
                scene_source=options.get("scene_source", ""),
                options={"workers": options.get("workers")},
                redo=options.get("redo", False),
            )
        )
    return jobs


class _Progress:
    """One bar across shards, in frames: the mean frame of every copy."""

    def __init__(self, shards: list[Shard], frames: int, enabled: bool):
        from tqdm import tqdm

        self.shards = {s.index: s for s in shards}
        self.frame = dict.fromkeys(self.shards, 0)
        self.copies = sum(s.copies for s in shards)
        self.bar = tqdm(total=frames, unit="frame", disable=not enabled, dynamic_ncols=True, leave=False)

    def __call__(self, index: int, frame: int):
        self.frame[index] = frame
        # Whole frames: the mean over copies, rounded down (0.5 of a frame is no frame anyone can open).
        done = sum(self.frame[i] * s.copies for i, s in self.shards.items()) // self.copies
        if done != self.bar.n:
            self.bar.n = done
            self.bar.refresh()

    def close(self):
        self.bar.close()


class _InProcess:
    """One shard in this process (no worker to die, so no retries): a zarr output of an unsharded run."""

    def __init__(self, device: str):
        self.device = device
        self.report = None

    def batch_substeps(self, scene):
        return batch_substeps(scene, self.device)

    def run(self, jobs):
        return [run_shard(dataclasses.replace(job, device=self.device), self.report) for job in jobs]

    def close(self):
        pass


def _runner(scene, *, ray, devices, device, shards, max_retries, verbose):
    """(runner, device names, shard count)."""
    if ray is not None and ray is not False:
        if devices is not None:
            raise SceneError(
                "--devices", "with --ray, Ray places the shards on its nodes' devices: give one or the other"
            )

        runner = RayRunner(
            None if ray is True else ray,
            gpus=None if device in (None, "auto") else int(device != "cpu"),
            max_retries=max_retries,
        )
        return runner, [runner.describe()], shards if shards is not None else 1
    if devices is None and (shards is None or shards == 1):
        names = _default_devices(scene, device)[:1]
        return _InProcess(names[0]), names, 1

    names = check_devices(devices) if devices is not None else _default_devices(scene, device)
    runner = LocalRunner(names, max_retries=max_retries, verbose=verbose)

    def analyse(scene, first=names[0]):
        return batch_substeps(scene, first)

    runner.batch_substeps = analyse
    runner.close = lambda: None
    return runner, names, shards if shards is not None else len(names)


def _shard_notes(results: list[dict]) -> list[str]:
    """The shards' solvers' notes (``Simulator.notes`` of the solver: a mesh cloth without a useful coarse grid, the
    same in every shard), once each: a note every shard gave as it is, one some shards gave named by shard."""
    notes = {}
    for r in results:
        for n in r.get("notes", []):
            notes.setdefault(n, []).append(r["shard"])
    return [n if len(shards) == len(results) else f"shard {', '.join(map(str, shards))}: {n}"
            for n, shards in notes.items()]  # fmt: skip


def run_sharded(
    scene,
    out,
    *,
    shards: int | None = None,
    devices=None,
    ray=None,
    device: str | None = None,
    frames: int | None = None,
    velocities: bool = True,
    checkpoint_every: int = CHECKPOINT_EVERY,
    max_retries: int = MAX_RETRIES,
    progress: bool = False,
    scene_source: str = "",
    verbose: bool = False,
    workers: int | None = None,
    on_start=None,
) -> ShardedRun:
    """Runs the batch of ``scene`` in ``shards`` contiguous shards of copies and writes ``out``: a ``.usda``/``.usdc``
    stage composed of one layer a shard (under ``OUT.shards/``), or a ``.zarr`` store of arrays.

    A script calls it under ``if __name__ == "__main__":``: local workers are started with multiprocessing's
    "spawn", which imports the script again in each (a call at its top level is a ShardError at once).

    Args:
        shards: how many (default: one a device).
        devices: local worker processes, one per entry (``["cuda:0", "cuda:1"]``, ``"cpu,cpu"``); default every
            CUDA device, else the CPU.
        ray: ``True`` (``RAY_ADDRESS``, an initialised Ray, or a new local cluster) or a cluster address: shards
            are Ray tasks, one GPU each where the cluster has GPUs (or ``device`` is CUDA), else one CPU.
        device: ``"cpu"`` or ``"cuda"`` for Ray tasks; the device of an unsharded run.
        frames: frames to simulate (default the scene's).
        checkpoint_every: frames between a shard's checkpoints (0: none); a retried shard resumes from its last.
        max_retries: attempts of a shard beyond the first (Ray's ``max_retries``; the local runner's the same).
        progress: one progress bar across shards, on stderr.
        on_start: called as ``on_start(stability summary, warnings)`` once the batch's substeps are chosen, before
            any shard starts (the command prints them as the single run does).

    The output read back copy by copy has the bits of the single-process run of the whole batch (deterministic
    methods): the substeps are chosen once for the whole batch and every shard gets its copies' values; but a
    shard redoes a frame that runs away (``substeps = "auto"``) for its own copies only (``ShardedRun.warnings``).
    After a shard's final error, and on an interruption (Ctrl-C, SIGTERM), the running shards stop after their
    frame and keep their frames so far, and no other starts (local and Ray alike): the exception's
    ``partial_output`` holds them composed, its ``kept`` (interruptions) or message says which.

    Raises:
        SceneError: bad input (nothing written). SimulationError, ShardError: a shard failed for good; the message
            names the shard and the copy, and the frames of the shards so far are kept.
        RetriableShardError: a shard still failed after its retries.
    """
    check_main_guard()
    started = time.perf_counter()
    out, kind, frames = _checked(scene, out, frames, shards)
    runner, names, count = _runner(
        scene, ray=ray, devices=devices, device=device, shards=shards, max_retries=max_retries, verbose=verbose
    )
    try:
        plan = split(scene.copies, count)
        scene = dataclasses.replace(scene, base_dir=os.path.abspath(scene.base_dir))
        substeps, stability, slow = runner.batch_substeps(scene)
        warnings = [slow] if slow else []
        if on_start is not None:
            on_start(stability, list(warnings))
        options = dict(
            checkpoint_every=checkpoint_every,
            velocities=velocities,
            scene_source=scene_source,
            workers=workers,
            redo=scene.simulation.substeps == "auto",
        )
        path, results = _execute(runner, scene, plan, out, kind, substeps, frames, options, progress)
    finally:
        runner.close()
    warnings += _shard_notes(results)
    warnings += [f"shard {r['shard']}: {w}" for r in results for w in r.get("warnings", [])]
    seconds = time.perf_counter() - started
    return ShardedRun(
        path=path, copies=scene.copies, shards=len(plan), devices=names, substeps=substeps, frames=frames,
        seconds=seconds, stability=stability, fps=scene.simulation.fps, results=results, warnings=warnings,
    )  # fmt: skip


def _checked(scene, out, frames, shards) -> tuple[str, str, int]:
    """(output path, its kind, frames) of a run, checked before anything starts (SceneError)."""
    out = os.fspath(out).rstrip("/")
    kind = output_kind(out)
    frames = scene.simulation.frames if frames is None else frames
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise SceneError("--frames", f"must be >= 1, got {frames!r}")
    if shards is not None:
        split(scene.copies, shards)
    return out, kind, frames


def _execute(runner, scene, plan, out, kind, substeps, frames, options, progress):
    """Writes the output of the run: the work folder, the store, the shards' runs, the composed stage. Whatever
    fails, nothing of the run is left but its output (or its kept frames)."""
    work = _work_folder(out)
    store = _tmp_store(out) if kind == "zarr" else None
    _remove(work, store)  # an earlier run's of the same process id
    try:
        os.makedirs(work)
        if kind == "zarr":
            options["store"] = create_store(
                store, scene, plan, frames, substeps, options["velocities"], options["checkpoint_every"]
            )
        jobs = _jobs(scene, plan, work, kind, substeps, frames, options)
        bar = _Progress(plan, frames, progress)
        runner.report = bar
        try:
            results = runner.run(jobs)
        finally:
            bar.close()
    except BaseException as err:
        kept, what = None, ""
        try:
            kept, what = _keep(out, kind, plan, scene, options, work, failed=True, abandoned=_abandoned(runner))
        except Exception:  # noqa: BLE001 - the run's own error is the one to report
            pass
        finally:
            _remove(work, store)  # what _keep did not move into place
        if kept is not None and isinstance(err, Exception):
            raise type(err)(f"{err}; the frames written so far are kept in {kept} ({what})") from None
        err.partial_output = kept  # an interruption: the command line says where, and what
        err.kept = what
        raise
    return _keep(out, kind, plan, scene, options, work, failed=False)[0], results


def _abandoned(runner) -> list:
    return list(getattr(runner, "abandoned", []))


def _remove(*paths):
    for path in paths:
        if path is not None and os.path.lexists(path):
            shutil.rmtree(path, ignore_errors=True)


def _tmp_store(out: str) -> str:
    folder, base = os.path.split(os.path.abspath(out))
    return os.path.join(folder, f".{os.path.splitext(base)[0]}.tmp{os.getpid()}.zarr")


def _keep(out, kind, plan, scene, options, work, *, failed: bool, abandoned=()) -> tuple[str | None, str]:
    """Puts the output in place: ``out``, or after a failure a free ``OUT.partial.EXT`` where ``out`` exists (its
    own shard layers, under ``OUT.shards/``, untouched), the shards' layers moved from ``work`` beside it. Returns
    the path (None where no frame was kept) and which frames of which copies it holds."""
    target = partial_path(out) if failed and os.path.exists(out) else out
    if kind == "zarr":
        shutil.rmtree(work, ignore_errors=True)  # only checkpoints went there: of no use once the run has ended
        written = frames_written(options["store"])
        if failed and not any(written):
            return None, ""
        ends = {shard.index: n - 1 if n else None for shard, n in zip(plan, written, strict=True)}
        return finish_store(options["store"], target, complete=not failed), _kept_summary(plan, ends)

    for job in abandoned:
        try:
            stitch_abandoned(job)
        except Exception:  # noqa: BLE001 - its frames are lost, not the others'
            pass
    names, ends = [], {}
    for shard in plan:
        for name in (f"{shard.name}.usdc", f"{shard.name}.partial.usdc"):
            layer = os.path.join(work, name)
            if os.path.isfile(layer):
                name_clip_set(layer, shard.name)
                names.append(name)
                ends[shard.index] = _end_time(layer)
                break
    if failed:
        _drop_leftovers(work)
    if not names:
        shutil.rmtree(work, ignore_errors=True)
        return None, ""
    folder = shard_folder(target)
    if os.path.isdir(folder):
        shutil.rmtree(folder)
    os.replace(work, folder)  # the layers name their clips and companions relative to themselves
    layers = [os.path.relpath(os.path.join(folder, n), os.path.dirname(os.path.abspath(target))) for n in names]
    path = compose(target, layers, fps=scene.simulation.fps, start=0, end=max(ends.values()))
    return path, _kept_summary(plan, ends)


def _drop_leftovers(work: str):
    """A failed run's checkpoints (no later run resumes from them) and clip layers no stitched layer names (a
    worker killed in the middle of its run)."""
    for name in os.listdir(work):
        path = os.path.join(work, name)
        if ".checkpoint.npz" in name:
            os.remove(path)
        elif name.endswith(".chunks"):
            shutil.rmtree(path, ignore_errors=True)


def _kept_summary(plan: list[Shard], ends: dict) -> str:
    """Which frames of which copies were kept, e.g. ``frames 0-352 of copies 0-3, frames 0-340 of copies 4-7, no
    frame of copies 8-11``: shards side by side with the same last frame are named together."""
    groups: list[list] = []
    for shard in plan:
        end = ends.get(shard.index)
        if groups and groups[-1][0] == end:
            groups[-1][2] = shard.stop
        else:
            groups.append([end, shard.start, shard.stop])
    parts = []
    for end, lo, hi in groups:
        copies = f"copy {lo}" if hi - lo == 1 else f"copies {lo}-{hi - 1}"
        parts.append(f"no frame of {copies}" if end is None else f"frames 0-{end} of {copies}")
    return ", ".join(parts)


def _end_time(path: str) -> int:
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(path)
    return int(layer.endTimeCode) if layer is not None and layer.HasEndTimeCode() else 0

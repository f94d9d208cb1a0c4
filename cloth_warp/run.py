"""The run loop: simulate frames, export them to USD on a background thread, show progress, capture a
preview and save checkpoints, keeping the frames so far in a valid file when a run fails or is interrupted.

The driver (:class:`~cloth_warp.simulator.Simulator`) only advances frames; the writer
(:class:`~cloth_warp.usd.UsdWriter`) only writes them. This module joins the two.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import threading
from dataclasses import dataclass

import numpy as np
import warp as wp

from .checkpoint import save_checkpoint
from .render import capture_frame, frames_from_simulator
from .usd import UsdWriter, check_join, check_output_path, join_frames, partial_path

_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_WAKE_INTERVAL = 0.5
"""Seconds between the writer thread's checks of its queue when no wake-up came."""


@contextlib.contextmanager
def _signals_held():
    """Ctrl-C and SIGTERM held while the simulating thread hands a frame over: a Python signal handler raises in the
    middle of whatever runs, and raised inside a queue's locking it can leave the writer thread waiting for a frame
    that was queued without its wake-up (seen: a run that never exited after SIGTERM). Held, a signal is delivered
    as the block ends, between two hand-overs. Elsewhere than in the main thread, or without POSIX signal masks
    (Windows), nothing to hold."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


class FrameExporter:
    """Writes frames to a :class:`~cloth_warp.usd.UsdWriter` on a background thread, so export does not stall
    simulation.

    :meth:`submit` starts an asynchronous device-to-host copy of the positions (and of the displacements,
    for velocities) into one of a few pinned host buffers (on CUDA) and returns at once; the thread waits for
    that copy and writes the frame while the simulation runs the next one. At most ``depth`` frames are in
    flight; an error in the writer is raised in the simulating thread at the next :meth:`submit` or at
    :meth:`finish`.
    """

    def __init__(self, writer, sim, depth: int = 3):
        self.writer = writer
        self.device = sim.device
        n = sim.model.particle_count
        pinned = self.device.is_cuda
        self.buffers = [wp.empty(n, dtype=wp.vec3, device="cpu", pinned=pinned) for _ in range(depth)]
        self.velocity_buffers = (
            [wp.empty(n, dtype=wp.vec3, device="cpu", pinned=pinned) for _ in range(depth)]
            if writer.velocities
            else None
        )
        self.free = queue.Queue()
        for k in range(depth):
            self.free.put(k)
        self.work = queue.Queue()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="cloth-warp-usd", daemon=True)
        self.thread.start()

    def submit(self, time_code: int, positions, displacements=None, dt: float = 1.0, colliders=None):
        """Queues one frame: ``positions`` and ``displacements`` (over the last substep of length ``dt`` [s]:
        velocity = displacement / dt) are device arrays; ``colliders`` is ``(centres, radii, mesh poses)`` per world
        (numpy; :class:`ColliderSampler`), or None for the model's."""
        if self.error is not None:
            raise self.error
        with _signals_held():
            k = self.free.get()
        wp.copy(self.buffers[k], positions)
        if self.velocity_buffers is not None:
            wp.copy(self.velocity_buffers[k], displacements)
        event = wp.Event(self.device) if self.device.is_cuda else None
        if event is not None:
            wp.record_event(event)
        with _signals_held():
            self.work.put((time_code, k, event, dt, colliders))

    def _run(self):
        while True:
            # A timed wait: a signal whose Python handler was already pending when the simulating thread held the
            # signals still raises inside its queue operation, and can leave a frame (or the final None) queued
            # without its wake-up (seen under load: a run that never exited after Ctrl-C). The item is in the
            # queue all the same; waking every half second, the thread finds it.
            try:
                item = self.work.get(timeout=_WAKE_INTERVAL)
            except queue.Empty:
                continue
            if item is None:
                return
            time_code, k, event, dt, colliders = item
            try:
                if self.error is None:
                    if event is not None:
                        wp.synchronize_event(event)
                    velocities = None
                    if self.velocity_buffers is not None:
                        # In place in the host buffer (its next copy overwrites it), as Simulator.velocities divides.
                        velocities = self.velocity_buffers[k].numpy()
                        np.divide(velocities, np.float32(dt), out=velocities)
                    centers, radii, poses = colliders if colliders is not None else (None, None, None)
                    self.writer.write_frame(
                        time_code,
                        self.buffers[k].numpy(),
                        centers,
                        velocities=velocities,
                        sphere_radii=radii,
                        mesh_poses=poses,
                    )
            except BaseException as err:  # noqa: BLE001 - handed to the simulating thread
                self.error = err
            finally:
                self.free.put(k)

    def wait(self):
        """Waits until every submitted frame is written, keeping the thread; re-raises a writer error."""
        with _signals_held():
            taken = [self.free.get() for _ in self.buffers]
            for k in taken:
                self.free.put(k)
        if self.error is not None:
            raise self.error

    def finish(self):
        """Waits until every submitted frame is written; re-raises a writer error."""
        with _signals_held():
            self.work.put(None)
        self.thread.join()
        if self.error is not None:
            raise self.error


class ColliderSampler:
    """The spheres' centres and radii and the mesh colliders' poses of every world at the simulator's current time,
    from its control (the live values: batch sweeps, ``Simulator.set``), as numpy ``(centres (worlds, spheres, 3),
    radii (worlds, spheres), poses (worlds, meshes, 7) or None)``.

    A sphere is recomputed only when it moves along keyframes or its control entry was replaced (``set``
    replaces it), so a batch of thousands of copies costs an identity check a sphere a frame.
    """

    def __init__(self, sim):
        self.sim = sim
        m = sim.model
        self.centers = np.zeros((m.world_count, m.spheres_per_world, 3))
        self.radii = np.zeros((m.world_count, m.spheres_per_world))
        self._known: list = []
        self._moving: list = []

    def __call__(self):
        sim = self.sim
        spheres = [s for world in sim.control.spheres for s in world]
        poses = self._poses()
        if not spheres:
            return None if poses is None else (None, None, poses)
        per_world = sim.model.spheres_per_world
        if len(spheres) != len(self._known) or any(a is not b for a, b in zip(spheres, self._known, strict=True)):
            for i, s in enumerate(spheres):
                w, k = divmod(i, per_world)
                self.centers[w, k] = s.center_at(sim.time)
                self.radii[w, k] = s.radius
            self._known = spheres
            self._moving = [(i, s) for i, s in enumerate(spheres) if s.moves]
        else:
            for i, s in self._moving:
                self.centers[divmod(i, per_world)] = s.center_at(sim.time)
        return self.centers.copy(), self.radii.copy(), poses

    def _poses(self):
        meshes = self.sim.control.meshes
        if not meshes.count:
            return None
        poses = np.zeros((self.sim.model.world_count, meshes.count, 7))
        for w in range(poses.shape[0]):
            for k in range(meshes.count):
                p, q = meshes.pose(w, k, self.sim.time)
                poses[w, k, :3], poses[w, k, 3:] = p, q
        return poses


@dataclass
class Checkpoints:
    """Save a checkpoint to ``path`` every ``every`` frames; ``scene_source`` (the scene's TOML, or ``demo``)
    and ``base_dir`` (where its relative paths point) go into it so that ``resume`` can rebuild the scene."""

    path: str
    every: int
    scene_source: str
    base_dir: str = "."

    def __call__(self, sim):
        if sim.frame % self.every == 0:
            save_checkpoint(self.path, sim, self.scene_source, self.base_dir)


class Preview:
    """Collects every frame of a run from device memory for a preview picture (``cloth_warp.render``)."""

    def __init__(self, sim, spacing=(0.0, 0.0, 0.0)):
        self.frames = frames_from_simulator(sim)
        self.spacing = spacing

    def __call__(self, sim):
        capture_frame(self.frames, sim, self.spacing)


def simulate_to_usd(
    sim,
    path,
    frames: int,
    *,
    progress: bool = False,
    chunk_frames: int | None = None,
    spacing=(0.0, 0.0, 0.0),
    on_frame=None,
    scene=None,
    velocities: bool = True,
    workers: int | None = None,
    join=None,
) -> str:
    """Simulates ``frames`` frames with ``sim`` and streams them to ``path``; returns the written path.

    The file holds the current state at time code ``sim.frame`` and each following frame, with velocities
    (unless ``velocities=False``), UVs (grids; mesh cloths read from USD files with ``st``, which the model keeps
    from its build: ``ClothInfo.uvs``), a material per cloth, and the colliders of every batch copy as its control
    has them frame by frame; ``on_frame(sim)`` (a callable or a list of them, e.g. a :class:`Preview` and
    :class:`Checkpoints`) is called after each frame is simulated. Frames are written on a background thread
    (:class:`FrameExporter`); clip layers on ``workers`` processes (:class:`~cloth_warp.usd.UsdWriter`). ``join``: a
    file of the same run whose frames before ``sim.frame`` go first (a run resumed from a checkpoint, written
    whole). If the run fails or is interrupted, the frames so far are kept as a valid file (at ``path`` if nothing
    was there, else at :func:`~cloth_warp.usd.partial_path`) whose path is attached to the exception as
    ``partial_output`` and its first and last time codes as ``kept_frames``. ``scene`` is not needed and not read
    (the UVs come with the model); it is accepted so that calls that still pass it run.
    """
    from tqdm import tqdm

    hooks = [] if on_frame is None else list(on_frame) if isinstance(on_frame, (list, tuple)) else [on_frame]
    check_output_path(path)
    sim.load_kernels()  # compiled before the file exists: see Simulator.load_kernels
    options = dict(
        fps=sim.fps,
        spacing=spacing,
        chunk_frames=chunk_frames,
        velocities=velocities,
        planes=sim.control.planes,
        workers=workers,
        mesh_colliders=sim.control.meshes,
    )
    start = check_join(join, sim.model, sim.fps, sim.frame) if join is not None else sim.frame
    writer = UsdWriter(path, sim.model, total_frames=frames + sim.frame - start, **options)
    if join is not None:
        try:
            join_frames(join, writer, sim.frame)
        except BaseException:
            writer.discard()
            raise
    exporter = FrameExporter(writer, sim)
    colliders = ColliderSampler(sim)

    def emit():
        exporter.submit(sim.frame, sim.state.particle_q, sim.state.particle_dq, sim.dt, colliders())
        for hook in hooks:
            hook(sim)

    try:
        emit()
        with tqdm(total=frames, unit="frame", disable=not progress, dynamic_ncols=True, leave=False) as bar:
            for _ in range(frames):
                sim.step()
                emit()
                bar.update()
        exporter.finish()
    except BaseException as err:
        _keep_partial(err, exporter, writer, partial_path(path) if os.path.exists(path) else path)
        raise
    return writer.close()


def _keep_partial(err: BaseException, exporter, writer, target: str):
    """The frames handed over before ``err``, written to ``target``: its path attached to ``err`` as
    ``partial_output`` and its first and last time codes as ``kept_frames`` (not ``sim.frame``: an interruption may
    land after a frame was simulated and before it was handed over). Where they cannot be written, ``err`` is raised
    as it is and the writer's temporary files are removed."""
    try:
        exporter.finish()  # the frames already handed over are good: write them
    except BaseException:  # noqa: BLE001 - the first error is the one to report
        pass
    try:
        err.partial_output = writer.close(target)
        err.kept_frames = (writer.first_time, writer.last_time)
    except Exception:
        writer.discard()
        raise err from None

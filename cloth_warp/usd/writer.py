"""The USD writer: frames of one model streamed to a ``.usda``/``.usdc``/``.usd`` file as they are simulated.

An Sdf layer keeps every time sample in memory until it is saved, so a long run is written as value clips: each
chunk of frames becomes its own layer under ``NAME.clips/``, built and saved as soon as it is full (large chunks on
the worker processes of :mod:`cloth_warp.usd.workers`), and the layers are stitched with ``UsdUtils.StitchClips``
at the end. A run whose samples fit in ``FLAT_LIMIT_BYTES`` is written as one self-contained file instead.
"""

from __future__ import annotations

import os
import shutil

import numpy as np

from .authoring import NEVER, author_samples, save_chunk
from .prims import collider_paths, define_static, prim_paths
from .workers import ChunkWorkers, frame_views, workers_available

# Runs whose samples fit in this many bytes are written as one flat layer; longer ones as clips.
FLAT_LIMIT_BYTES = 64 << 20
# Bytes of samples (points and velocities) per clip layer.
CHUNK_BYTES = 64 << 20
# Worker processes for clip layers at most, and the smallest chunk worth sending to one.
MAX_WORKERS = 8
WORKER_MIN_CHUNK_BYTES = 8 << 20


class UsdWriter:
    """Writes frames of one model to a ``.usda``/``.usdc``/``.usd`` file as they are simulated.

    Args:
        path: the output file; its extension picks the format.
        model: the simulated model (topology, colliders, world count).
        fps: frames per second, also the file's time codes per second.
        spacing: offset [m] between batch copies in the file.
        chunk_frames: frames per clip layer; default from ``CHUNK_BYTES``. ``0`` forces one flat file.
        total_frames: frames expected (with the initial state: ``total_frames + 1`` samples); decides
            between a flat file and clips.
        velocities: write ``velocities`` [m/s] with the points (motion blur); each frame then needs them.
        planes: per world, its planes (the box's six walls last), as the control holds them; default the
            model's. Planes and the box are written once when every copy has the same, else per copy.
        workers: processes that build clip layers; ``None`` picks (some for large chunks, none for small
            ones or flat files), ``0`` builds them in this process. The files are the same either way.
        first_copy: the batch copy that the model's world 0 is (a shard of a batch writes copies
            ``first_copy ..``): its prim paths ``/World/copy_NNNN`` and translations ``NNNN * spacing`` are those
            of the single-process file of the whole batch.
        batch_copies: copies in the whole batch (default: the model's worlds); above 1 every world gets a copy
            root, even a model of one world.
        clip_dir: the folder of the clip layers while the run lasts (default: a temporary one beside the file);
            :meth:`close` moves it to ``STEM.clips/``. A writer resumed with :meth:`adopt` names the folder of the
            writer it continues.
        mesh_colliders: the control's :class:`~cloth_warp.colliders.MeshColliders` (each copy's poses; default:
            the model's colliders on their keyframed paths, at their scene ``translate``).

    A run that checkpoints at clip boundaries resumes its writer: :meth:`sync` then :meth:`state` after the
    checkpoint's frame is written; after a failure :meth:`abandon` keeps the clip layers saved so far, and a new
    writer on the same ``clip_dir`` continues with :meth:`adopt`, writing the same files as an uninterrupted one.
    """

    def __init__(
        self,
        path,
        model,
        *,
        fps: float,
        spacing=(0.0, 0.0, 0.0),
        chunk_frames: int | None = None,
        total_frames: int | None = None,
        velocities: bool = True,
        planes=None,
        workers: int | None = None,
        first_copy: int = 0,
        batch_copies: int | None = None,
        clip_dir=None,
        mesh_colliders=None,
    ):
        from pxr import Usd

        self.path = os.fspath(path)
        self.first_copy = int(first_copy)
        self.batch_copies = model.world_count if batch_copies is None else int(batch_copies)
        self.model = model
        self.fps = float(fps)
        self.spacing = np.asarray(spacing, np.float64)
        self.velocities = bool(velocities)
        self.planes = [list(p) for p in planes] if planes is not None else [list(model.planes)] * model.world_count
        self._Usd = Usd  # USD is loaded when the writer is made, not at its first close
        sample_bytes = model.particle_count * 12 * (2 if self.velocities else 1)
        bytes_per_frame = sample_bytes + 64 * len(model.cloths) * model.world_count
        if chunk_frames is None:
            expected = (total_frames + 1 if total_frames else 1) * bytes_per_frame
            chunk_frames = 0 if expected <= FLAT_LIMIT_BYTES else max(1, CHUNK_BYTES // bytes_per_frame)
        self.chunk_frames = int(chunk_frames)
        self.clips = self.chunk_frames > 0
        # Everything is written under temporary names beside the target and moved into place by close():
        # a run that fails never leaves a half-written file at the target, nor clobbers one there.
        folder, base = os.path.split(os.path.abspath(self.path))
        stem, self.ext = os.path.splitext(base)
        self._tmp_stem = os.path.join(folder, f".{stem}.tmp{os.getpid()}")
        self.clip_dir = os.path.abspath(os.fspath(clip_dir)) if clip_dir is not None else self._tmp_stem + ".clips"
        self.clip_files: list[str] = []
        self.first_time: int | None = None
        self.last_time: int | None = None
        self._closed = False

        w_count, s_count = model.world_count, model.spheres_per_world
        self.roots, self.mesh_paths, self.sphere_paths = prim_paths(model, self.first_copy, self.batch_copies)
        ppw = model.particles_per_world
        self._meshes = [
            (self.mesh_paths[w][k], w * ppw + c.particle_start, w * ppw + c.particle_start + c.particle_count)
            for w in range(w_count)
            for k, c in enumerate(model.cloths)
        ]
        self._spheres = [(self.sphere_paths[w][k], w, k) for w in range(w_count) for k in range(s_count)]
        self._init_colliders(mesh_colliders)

        self._workers = None
        self._chunk = None  # the frames not yet handed to a layer
        if self.clips:
            os.makedirs(self.clip_dir, exist_ok=True)
            count = self._worker_count(workers, sample_bytes, total_frames)
            if count:
                self._workers = ChunkWorkers(count, self.chunk_frames, model.particle_count, self.velocities)
            else:
                self._buffer = frame_views(
                    np.empty(self.chunk_frames * model.particle_count * 3 * (2 if self.velocities else 1), np.float32),
                    self.chunk_frames,
                    model.particle_count,
                    self.velocities,
                )

    def _init_colliders(self, mesh_colliders):
        """What the writer keeps of the colliders between frames."""
        m = self.model
        w_count, s_count = m.world_count, m.spheres_per_world
        # Per sphere: the first frame's values, the last frame's, and from which time code each is sampled.
        self._first_centers = self._first_radii = None
        self._last_centers = self._last_radii = None
        self.center_from = np.full((w_count, s_count), NEVER, np.int64)
        self.radius_from = np.full((w_count, s_count), NEVER, np.int64)
        self._default_radii = np.tile([s.radius for s in m.spheres], (w_count, 1)).reshape(w_count, s_count)
        self.collider_paths = collider_paths(m, self.roots)
        self._mesh_part = mesh_colliders
        self._mesh_poses: dict[int, np.ndarray] = {}
        """Time code -> the mesh colliders' poses (worlds, meshes, 7: translation, quaternion) of the frames written."""

    def _worker_count(self, workers, sample_bytes: int, total_frames) -> int:
        if workers is not None:
            if workers > 0 and not workers_available():
                return 0
            return max(0, int(workers))
        if not workers_available() or self.chunk_frames * sample_bytes < WORKER_MIN_CHUNK_BYTES:
            return 0
        chunks = None if not total_frames else -(-(total_frames + 1) // self.chunk_frames)
        if chunks is not None and chunks < 2:
            return 0
        try:
            cpus = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cpus = os.cpu_count() or 1
        # Leave a core to the simulating thread and one to the export thread that feeds the workers.
        return max(1, min(MAX_WORKERS, cpus - 2, chunks or MAX_WORKERS))

    # ------------------------------------------------------------------------------------------------
    # Frames.

    def write_frame(
        self,
        time_code: int,
        positions: np.ndarray,
        sphere_centers=None,
        *,
        velocities=None,
        sphere_radii=None,
        mesh_poses=None,
    ):
        """Adds one time sample.

        Args:
            time_code: the frame; each call follows the previous one by 1.
            positions: particle positions [m], shape (particle_count, 3).
            sphere_centers: per world, its sphere centres [m] (a list of lists, or shape (worlds, spheres, 3));
                default: the model's spheres on their keyframed paths.
            velocities: particle velocities [m/s], shape (particle_count, 3); needed when the writer writes
                velocities.
            sphere_radii: per world, its sphere radii [m] (worlds, spheres); default: the model's.
            mesh_poses: per world and mesh collider, its pose (translation [m], quaternion x y z w), shape (worlds,
                meshes, 7); default: from ``mesh_colliders`` (or the model) at the frame's time.
        """
        if self._closed:
            raise RuntimeError("the USD writer is closed")
        if self.velocities and velocities is None:
            raise ValueError("this writer writes velocities: pass velocities= (or make it with velocities=False)")
        m = self.model
        w_count, s_count = m.world_count, m.spheres_per_world
        if sphere_centers is None:
            centers = np.tile([s.center_at(time_code / self.fps) for s in m.spheres], (w_count, 1))
        else:
            centers = np.asarray(sphere_centers, np.float64)
        centers = centers.reshape(w_count, s_count, 3)
        radii = self._default_radii if sphere_radii is None else np.asarray(sphere_radii, np.float64)
        radii = radii.reshape(w_count, s_count)
        if self._last_centers is None:
            self._first_centers, self._first_radii = centers.copy(), radii.copy()
        else:
            # A value that changes is sampled from the last frame before the change on.
            moved = np.any(centers != self._last_centers, axis=-1) & (self.center_from == NEVER)
            self.center_from[moved] = self.last_time
            resized = (radii != self._last_radii) & (self.radius_from == NEVER)
            self.radius_from[resized] = self.last_time
        self._last_centers, self._last_radii = centers.copy(), radii.copy()
        if m.mesh_colliders:
            poses = self._poses_at(time_code) if mesh_poses is None else np.asarray(mesh_poses, np.float64)
            self._mesh_poses[int(time_code)] = poses.reshape(w_count, len(m.mesh_colliders), 7)

        chunk = self._chunk
        if chunk is None:
            chunk = self._chunk = self._new_chunk()
        f = len(chunk["times"])
        q = np.asarray(positions, np.float32).reshape(m.particle_count, 3)
        v = np.asarray(velocities, np.float32).reshape(m.particle_count, 3) if self.velocities else None
        if chunk["points"] is None:  # a flat file: every frame kept until close
            chunk["frames"].append(q.copy())
            if v is not None:
                chunk["frame_velocities"].append(v.copy())
        else:
            np.copyto(chunk["points"][f], q)
            if v is not None:
                np.copyto(chunk["velocities"][f], v)
        chunk["times"].append(int(time_code))
        chunk["centers"].append(self._last_centers)
        chunk["radii"].append(self._last_radii)
        if self.first_time is None:
            self.first_time = int(time_code)
        self.last_time = int(time_code)
        if self.clips and f + 1 >= self.chunk_frames:
            self._flush_chunk()

    def _new_chunk(self) -> dict:
        chunk = {"times": [], "centers": [], "radii": [], "buffer": None}
        if not self.clips:
            chunk.update(points=None, velocities=None, frames=[], frame_velocities=[])
        elif self._workers is not None:
            chunk["buffer"] = self._workers.buffer_for_next_job()
            chunk["points"], chunk["velocities"] = self._workers.views[chunk["buffer"]]
        else:
            chunk["points"], chunk["velocities"] = self._buffer
        return chunk

    def _job(self, chunk: dict, path: str) -> dict:
        return {
            "path": path,
            "times": list(chunk["times"]),
            "meshes": self._meshes,
            "spheres": self._spheres,
            "centers": np.asarray(chunk["centers"], np.float64),
            "radii": np.asarray(chunk["radii"], np.float64),
            "center_from": self.center_from.copy(),
            "radius_from": self.radius_from.copy(),
        }

    def _flush_chunk(self):
        chunk, self._chunk = self._chunk, None
        if chunk is None or not chunk["times"]:
            return
        path = os.path.join(self.clip_dir, f"chunk_{len(self.clip_files):05d}.usdc")
        job = self._job(chunk, path)
        n = len(job["times"])
        if self._workers is not None:
            self._workers.submit(job, chunk["buffer"])
        else:
            vel = chunk["velocities"][:n] if chunk["velocities"] is not None else None
            save_chunk(job, chunk["points"][:n], vel)
        self.clip_files.append(path)

    def _poses_at(self, time_code: float) -> np.ndarray:
        """Every copy's mesh collider poses at ``time_code``, from the control's colliders or the model's."""
        m = self.model
        t = float(time_code) / self.fps
        poses = np.zeros((m.world_count, len(m.mesh_colliders), 7))
        for w in range(m.world_count):
            for k, info in enumerate(m.mesh_colliders):
                p, q = (
                    self._mesh_part.pose(w, k, t)
                    if self._mesh_part is not None
                    else info.pose_at(t, info.spec.translate)
                )
                poses[w, k, :3], poses[w, k, 3:] = p, q
        return poses

    # ------------------------------------------------------------------------------------------------

    def close(self, path=None) -> str:
        """Finishes the file at ``path`` (default: the target): saves the flat layer and moves it into place,
        or saves the last clip layer, moves the clip layers to ``STEM.clips/`` beside it and stitches them.
        Returns the path."""
        from pxr import Sdf, UsdUtils

        if self._closed:
            raise RuntimeError("the USD writer is already closed")
        if self.first_time is None:
            raise RuntimeError("no frame was written")
        self._closed = True
        path = os.path.abspath(os.fspath(path or self.path))
        if not self.clips:
            chunk, self._chunk = self._chunk, None
            tmp = self._tmp_stem + self.ext
            if os.path.exists(tmp):
                os.remove(tmp)
            layer = Sdf.Layer.CreateNew(tmp)
            vel = chunk["frame_velocities"] if self.velocities else None
            author_samples(layer, self._job(chunk, tmp), chunk["frames"], vel)
            del chunk
            define_static(self, self._Usd.Stage.Open(layer), defaults=True)
            layer.startTimeCode = self.first_time
            layer.endTimeCode = self.last_time
            layer.Save()
            written = layer.realPath
            del layer
            os.replace(written, path)
            return path

        self._flush_chunk()
        if self._workers is not None:
            try:
                self._workers.wait()
            finally:
                self._workers.stop()
                self._workers = None
        final_dir = os.path.splitext(path)[0] + ".clips"
        if os.path.isdir(final_dir):
            shutil.rmtree(final_dir)
        os.replace(self.clip_dir, final_dir)
        clips = [os.path.join(final_dir, os.path.basename(f)) for f in self.clip_files]
        if os.path.exists(path):
            os.remove(path)
        result = Sdf.Layer.CreateNew(path)
        if not UsdUtils.StitchClips(result, clips, Sdf.Path("/World"), float(self.first_time), float(self.last_time)):
            raise RuntimeError(f"UsdUtils.StitchClips failed for {path}")
        self._set_manifest_defaults(UsdUtils.GenerateClipManifestName(result.identifier))
        stage = self._Usd.Stage.Open(result)
        define_static(self, stage, defaults=False)
        result.startTimeCode = self.first_time
        result.endTimeCode = self.last_time
        # StitchClips leaves the stitched layer at the default 24 time codes per second.
        result.timeCodesPerSecond = self.fps
        result.framesPerSecond = self.fps
        result.Save()
        return path

    def _set_manifest_defaults(self, manifest_path: str):
        """A sphere value first sampled in a later clip reads, in the clips before, the manifest's default:
        its value before it changed (USD's rule for attributes that a clip lacks)."""
        from pxr import Gf, Sdf, Vt

        sampled = [(w, k) for w in range(self.model.world_count) for k in range(self.model.spheres_per_world)]
        sampled = [(w, k) for w, k in sampled if self.center_from[w, k] != NEVER or self.radius_from[w, k] != NEVER]
        if not sampled:
            return
        manifest = Sdf.Layer.FindOrOpen(manifest_path)
        if manifest is None:
            raise RuntimeError(f"UsdUtils.StitchClips wrote no manifest {manifest_path}")
        for w, k in sampled:
            prim = self.sphere_paths[w][k]
            translate = manifest.GetAttributeAtPath(f"{prim}.xformOp:translate")
            if translate is not None and self.center_from[w, k] != NEVER:
                translate.default = Gf.Vec3d(*map(float, self._first_centers[w, k]))
            radius = manifest.GetAttributeAtPath(f"{prim}.radius")
            extent = manifest.GetAttributeAtPath(f"{prim}.extent")
            if radius is not None and self.radius_from[w, k] != NEVER:
                r = float(self._first_radii[w, k])
                radius.default = r
                if extent is not None:
                    extent.default = Vt.Vec3fArray([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)])
        manifest.Save()

    # ------------------------------------------------------------------------------------------------
    # Resuming at a clip boundary.

    # What a writer knows of the spheres so far, besides the clip layers saved.
    _STATE = ("center_from", "radius_from", "_first_centers", "_first_radii", "_last_centers", "_last_radii")

    def sync(self):
        """Waits until every clip layer handed over so far is saved (before a checkpoint is taken)."""
        if self._workers is not None:
            self._workers.wait()

    def state(self) -> dict:
        """What a writer resumed after the last frame written needs to write the same files (numpy arrays and
        numbers; call :meth:`sync` first so that the clip layers it counts are on disk)."""
        state = {k.strip("_"): getattr(self, k) for k in self._STATE if getattr(self, k) is not None}
        state.update(first_time=self.first_time, last_time=self.last_time, clip_count=len(self.clip_files))
        return state

    def adopt(self, state: dict, frame: int):
        """Continues the writer whose :meth:`state` was taken right after time code ``frame`` was written, on the
        same ``clip_dir``: its clip layers of the time codes before ``frame`` are kept, and the frames from
        ``frame`` on are written anew. ``frame`` must start a clip.

        Raises:
            ValueError: ``frame`` is not a clip boundary. FileNotFoundError: a kept clip layer is missing.
        """
        if not self.clips or self.chunk_frames <= 0 or (frame - int(state["first_time"])) % self.chunk_frames:
            raise ValueError("a writer resumes at a clip boundary only")
        for key in self._STATE:
            if key.strip("_") in state:
                setattr(self, key, np.asarray(state[key.strip("_")]).copy())
        self.first_time = int(state["first_time"])
        self.last_time = int(frame) - 1
        count = (frame - self.first_time) // self.chunk_frames
        self.clip_files = [os.path.join(self.clip_dir, f"chunk_{k:05d}.usdc") for k in range(count)]
        missing = [f for f in self.clip_files if not os.path.isfile(f)]
        if missing:
            raise FileNotFoundError(f"clip layers of the earlier writer are missing: {missing[0]}")

    def abandon(self):
        """Stops the clip workers and leaves the clip layers saved so far in ``clip_dir`` for a writer that
        continues this one (:meth:`adopt`); the writer is closed."""
        self._closed = True
        self._chunk = None
        if self._workers is not None:
            self._workers.stop()
            self._workers = None

    def wait_for_workers(self):
        """Waits until the worker processes (if any) have started: they import USD, a second or so, while the
        first chunk fills. For benchmarks of the steady state."""
        if self._workers is not None:
            self._workers.wait_ready()

    def discard(self):
        """Removes every temporary file of an unfinished writer."""
        self._closed = True
        self._chunk = None
        if self._workers is not None:
            self._workers.stop()
            self._workers = None
        for tmp in (self._tmp_stem + self.ext,):
            if os.path.exists(tmp):
                os.remove(tmp)
        if os.path.isdir(self.clip_dir):
            shutil.rmtree(self.clip_dir)

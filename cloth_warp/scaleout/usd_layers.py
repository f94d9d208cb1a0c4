"""USD output of a sharded run: each shard writes its copies as one layer (value clips for long runs) under the
batch's own prim paths (``/World/copy_NNNN`` with copy ``k`` translated by ``k * spacing``, as the single-process
file has them), and a root layer sublayers every shard's layer, so a viewer opens one stage with every copy at
its place.

Shard layers are written by :class:`ShardUsdWriter`, the package's :class:`~cloth_warp.usd.UsdWriter` with the
batch's prim paths and a fixed folder for its clip layers: a shard that checkpoints writes a clip layer at each
checkpoint boundary, so a retried shard keeps the layers of the frames before its checkpoint and writes the rest
(the files are the same as an uninterrupted shard's). A stitched shard layer's clip set is renamed after its
shard: USD takes one clip set of a name per prim, and every shard's is on ``/World``.
"""

from __future__ import annotations

import os

import numpy as np

from cloth_warp.usd import UsdWriter


class ShardUsdWriter(UsdWriter):
    """A :class:`~cloth_warp.usd.UsdWriter` for copies ``offset ..`` of a ``copies``-copy batch: the prim paths and
    translations of those copies in the single-process file. ``clip_dir``: where clip layers are written (kept
    across attempts of one shard). Other arguments as UsdWriter's."""

    def __init__(self, path, model, *, offset: int, copies: int, clip_dir: str | None = None, **options):
        super().__init__(path, model, **options)
        self.offset, self.copies = int(offset), int(copies)
        if copies > 1:
            roots = [f"/World/copy_{offset + w:04d}" for w in range(model.world_count)]
            self.roots = roots
            self.mesh_paths = [
                [f"{r}/{p.rsplit('/', 1)[1]}" for p in row] for r, row in zip(roots, self.mesh_paths, strict=True)
            ]
            self.sphere_paths = [
                [f"{r}/{p.rsplit('/', 1)[1]}" for p in row] for r, row in zip(roots, self.sphere_paths, strict=True)
            ]
            ppw = model.particles_per_world
            self._meshes = [
                (self.mesh_paths[w][k], w * ppw + c.particle_start, w * ppw + c.particle_start + c.particle_count)
                for w in range(model.world_count)
                for k, c in enumerate(model.cloths)
            ]
            self._spheres = [
                (self.sphere_paths[w][k], w, k)
                for w in range(model.world_count)
                for k in range(model.spheres_per_world)
            ]
        if self.clips and clip_dir is not None:
            os.rmdir(self.clip_dir)  # made empty by UsdWriter; this shard's layers go to a folder of its own
            self.clip_dir = os.path.abspath(clip_dir)
            os.makedirs(self.clip_dir, exist_ok=True)

    def _define_static(self, stage, *, defaults: bool):
        from pxr import Gf, UsdGeom

        super()._define_static(stage, defaults=defaults)
        if self.copies <= 1:
            return
        for w, root in enumerate(self.roots):
            xf = UsdGeom.Xform.Define(stage, root)
            ops = xf.GetOrderedXformOps()
            op = ops[0] if ops else xf.AddTranslateOp()
            op.Set(Gf.Vec3d(*(self.spacing * (self.offset + w))))

    # ------------------------------------------------------------------------------------------------
    # Checkpoints and failures.

    def partial_path(self) -> str:
        """Where a failed shard's frames so far go."""
        from cloth_warp.usd import partial_path

        return partial_path(self.path)

    def abandon(self):
        """Stops the clip workers and leaves the clip layers saved so far for another attempt."""
        self._closed = True
        if self._workers is not None:
            self._workers.stop()
            self._workers = None

    def sync(self):
        """Waits until every clip layer handed over is saved (before a checkpoint is taken)."""
        if self._workers is not None:
            self._workers.wait()

    _STATE = ("center_from", "radius_from", "_first_centers", "_first_radii", "_last_centers", "_last_radii")

    def state(self) -> dict:
        """What a writer resumed at the next frame needs to write the same files: the saved clip layers and what
        it knows of the spheres so far (numpy arrays and numbers)."""
        state = {k.strip("_"): getattr(self, k) for k in self._STATE if getattr(self, k) is not None}
        state.update(first_time=self.first_time, last_time=self.last_time, clip_count=len(self.clip_files))
        return state

    def adopt(self, state: dict, frame: int):
        """Continues a shard's earlier writer whose ``state`` was taken right after frame ``frame`` was written: its
        clip layers of the frames before ``frame`` are kept, and the frames from ``frame`` on are written anew."""
        if not self.clips or self.chunk_frames <= 0 or frame % self.chunk_frames:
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
            raise FileNotFoundError(f"clip layers of the earlier attempt are missing: {missing[0]}")


def name_clip_set(path: str, name: str):
    """Renames the ``default`` clip set of ``/World`` in the stitched layer at ``path`` to ``name`` (nothing for a
    flat layer)."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(path)
    spec = layer.GetPrimAtPath("/World") if layer is not None else None
    if spec is None or not spec.HasInfo("clips"):
        return
    clips = dict(spec.GetInfo("clips"))
    if "default" in clips:
        clips[name] = clips.pop("default")
        spec.SetInfo("clips", clips)
        layer.Save()


def compose(path: str, layers: list[str], *, fps: float, start: int, end: int) -> str:
    """Writes the root layer at ``path`` that sublayers ``layers`` (paths relative to its folder): one stage of
    every shard's copies, time codes ``start`` to ``end`` at ``fps``. Written beside and moved into place."""
    from pxr import Sdf

    folder, base = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(base)
    tmp = os.path.join(folder, f".{stem}.tmp{os.getpid()}{ext}")
    if os.path.exists(tmp):
        os.remove(tmp)
    layer = Sdf.Layer.CreateNew(tmp)
    layer.subLayerPaths = [p.replace(os.sep, "/") for p in layers]
    layer.defaultPrim = "World"
    layer.timeCodesPerSecond = fps
    layer.framesPerSecond = fps
    layer.startTimeCode = start
    layer.endTimeCode = end
    layer.pseudoRoot.SetInfo("upAxis", "Y")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    layer.customLayerData = {"cloth_warp:shards": len(layers)}
    if not layer.Save():
        raise RuntimeError(f"USD could not save {tmp}")
    os.replace(tmp, path)
    return path

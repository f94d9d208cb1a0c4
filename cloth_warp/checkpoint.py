"""Checkpoints: the full state of a run, so that a long job can stop and resume exactly where it was.

A checkpoint is one ``.npz`` file holding the positions and displacements, the frame and time, every
live parameter (materials, masses, radii, gravity, drag, colliders), the scene it came from (its TOML
source, or ``demo``) with a hash, the substep count and the versions of cloth_warp and Warp. It is written
to a temporary file and renamed into place, so a crash while saving leaves the previous checkpoint whole.
A SHA-256 over the contents catches corrupted files. Resumed on the CPU, a run continues bitwise
identically to one that never stopped.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import asdict

import numpy as np

from .errors import SceneError

FORMAT = 1


def scene_hash(source: str) -> str:
    return hashlib.sha256(source.encode()).hexdigest()


def _digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        value = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(value.dtype).encode() + str(value.shape).encode())
        h.update(value.tobytes())
    return h.hexdigest()


def save_checkpoint(path: str, sim, scene_source: str, base_dir: str = "."):
    """Writes ``sim``'s complete state and parameters to ``path`` atomically."""
    import warp as wp

    from . import __version__

    m = sim.model
    state = sim.state
    meta = {
        "format": FORMAT,
        "cloth_warp": __version__,
        "warp": wp.__version__,
        "frame": sim.frame,
        "time": sim.time,
        "substeps": sim.substeps,
        "fps": sim.fps,
        "method": sim.method,
        "worlds": m.world_count,
        "scene_sha256": scene_hash(scene_source),
        "base_dir": os.path.abspath(base_dir),
        "spheres": [[asdict(s) for s in world] for world in sim._spheres],
        "planes": [[asdict(p) for p in world] for world in sim._planes],
        "world_mass": [[w, c, v] for (w, c), v in m._world_mass.items()],
    }
    arrays = {
        "particle_q": state.particle_q.numpy(),
        "particle_dq": state.particle_dq.numpy(),
        "material_ke": m.material_ke_host,
        "material_kd": m.material_kd_host,
        "inv_mass": m.inv_mass_host,
        "radius": m.radius_host,
        "gravity": sim._gravity,
        "drag": sim._drag,
        "scene_source": np.frombuffer(scene_source.encode(), np.uint8),
    }
    meta["sha256"] = _digest(arrays)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    folder, base = os.path.split(os.path.abspath(path))
    tmp = os.path.join(folder, f".{base}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_checkpoint(path: str) -> tuple[dict, dict]:
    """(meta, arrays) of a checkpoint; SceneError if it is missing, corrupted or of another format."""
    if not os.path.isfile(path):
        raise SceneError("checkpoint", f"no such file: {path!r}")
    try:
        with open(path, "rb") as f:
            data = np.load(io.BytesIO(f.read()), allow_pickle=False)
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, UnicodeDecodeError, EOFError):
        raise SceneError("checkpoint", f"{path!r} is not a cloth-warp checkpoint or is corrupted") from None
    if meta.get("format") != FORMAT:
        raise SceneError(
            "checkpoint", f"{path!r} has checkpoint format {meta.get('format')!r}; this version reads {FORMAT}"
        )
    if _digest(arrays) != meta.get("sha256"):
        raise SceneError("checkpoint", f"{path!r} is corrupted: its contents do not match their checksum")
    return meta, arrays


def restore(sim, meta: dict, arrays: dict):
    """Puts a checkpoint's state and parameters into ``sim`` (built from the same scene)."""
    from .scene import Plane, Sphere

    m = sim.model
    if meta["worlds"] != m.world_count or arrays["particle_q"].shape != (m.particle_count, 3):
        raise SceneError("checkpoint", "it belongs to another scene: the model's size differs")
    m.material_ke_host[:] = arrays["material_ke"]
    m.material_kd_host[:] = arrays["material_kd"]
    m.inv_mass_host[:] = arrays["inv_mass"]
    m.radius_host[:] = arrays["radius"]
    m._world_mass = {(w, c): v for w, c, v in meta["world_mass"]}
    sim._gravity[:] = arrays["gravity"]
    sim._drag[:] = arrays["drag"]
    sim._spheres = [[Sphere(**s) for s in world] for world in meta["spheres"]]
    sim._planes = [[Plane(**p) for p in world] for world in meta["planes"]]
    sim._upload_all()
    sim._set_substeps(int(meta["substeps"]))
    sim.cur = 0
    sim.states[0].particle_q.assign(arrays["particle_q"])
    sim.states[0].particle_dq.assign(arrays["particle_dq"])
    sim.frame = int(meta["frame"])
    sim.time = float(meta["time"])

"""Checkpoints: the full state of a run, so that a long job can stop and resume exactly where it was.

A checkpoint is one ``.npz`` file holding the positions and displacements, the frame and time, every
live parameter (materials, masses, radii, gravity, drag, colliders), the scene it came from (its TOML
source, or ``demo``) with a hash, the substep count, what the run has counted so far (frames redone with more
substeps, strain limiting's capped frames: ``Simulator.counters``) and the versions of cloth_warp and Warp. It
is written to a temporary file and renamed into place, so a crash while saving leaves the previous checkpoint whole.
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
import warp as wp

from ._version import __version__
from .control import ControlSnapshot
from .errors import SceneError
from .material import Material
from .scene import Plane, Sphere
from .simulator import Snapshot

FORMAT = 2
# Format 1 (cloth_warp 0.1) kept the changed cloth masses as a list of [world, cloth, kg] in the metadata;
# format 2 keeps every cloth's mass per world as an array. Both are read.
READABLE_FORMATS = (1, 2)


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
    """Writes ``sim``'s complete state and parameters (:meth:`Simulator.snapshot`) to ``path`` atomically."""
    snap = sim.snapshot()
    control = snap.control
    meta = {
        "format": FORMAT,
        "cloth_warp": __version__,
        "warp": wp.__version__,
        "frame": snap.frame,
        "time": snap.time,
        "substeps": snap.substeps,
        "fps": sim.fps,
        "method": sim.method,
        "worlds": sim.model.world_count,
        "scene_sha256": scene_hash(scene_source),
        "base_dir": os.path.abspath(base_dir),
        "spheres": [[asdict(s) for s in world] for world in control.spheres],
        "planes": [[asdict(p) for p in world] for world in control.planes],
        "materials": [[asdict(m) if m is not None else None for m in world] for world in control.materials],
        "counters": snap.counters,
        "parts": _part_meta(control.parts),
    }
    arrays = {
        "particle_q": snap.particle_q,
        "particle_dq": snap.particle_dq,
        "particle_dq_prev": snap.particle_dq_prev,
        "material_ke": control.material_ke,
        "material_kd": control.material_kd,
        "inv_mass": control.inv_mass,
        "radius": control.radius,
        "gravity": control.gravity,
        "drag": control.drag,
        "cloth_mass": control.cloth_mass,
        "bend_ke": control.bend_ke,
        "bend_kd": control.bend_kd,
        "scene_source": np.frombuffer(scene_source.encode(), np.uint8),
        **_part_arrays(control.parts),
    }
    if control.wind is not None:
        arrays["wind"] = control.wind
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


def _part_arrays(parts: dict) -> dict:
    """The array values of the Control's parts (mesh colliders, handles) as ``part/NAME/KEY`` arrays."""
    return {
        f"part/{name}/{key}": v for name, part in parts.items() for key, v in part.items() if isinstance(v, np.ndarray)
    }


def _part_meta(parts: dict) -> dict:
    """The other values of the parts (numbers; per copy, per handle: targets set from Python or None), for JSON."""
    meta = {}
    for name, part in parts.items():
        for key, v in part.items():
            if not isinstance(v, np.ndarray):
                rows = v if isinstance(v, list) else None
                value = [[None if t is None else np.asarray(t).tolist() for t in row] for row in rows] if rows else v
                meta.setdefault(name, {})[key] = value
    return meta


def _parts(meta: dict, arrays: dict) -> dict:
    """The inverse of :func:`_part_arrays` and :func:`_part_meta`."""
    parts: dict = {}
    for key, v in arrays.items():
        if key.startswith("part/"):
            _, name, field = key.split("/", 2)
            parts.setdefault(name, {})[field] = v
    for name, fields in meta.get("parts", {}).items():
        for key, v in fields.items():
            if isinstance(v, list):
                v = [[None if t is None else np.asarray(t, np.float64) for t in row] for row in v]
            parts.setdefault(name, {})[key] = v
    return parts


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
    if meta.get("format") not in READABLE_FORMATS:
        raise SceneError(
            "checkpoint",
            f"{path!r} has checkpoint format {meta.get('format')!r}; this version reads "
            + " and ".join(map(str, READABLE_FORMATS)),
        )
    if _digest(arrays) != meta.get("sha256"):
        raise SceneError("checkpoint", f"{path!r} is corrupted: its contents do not match their checksum")
    return meta, arrays


def restore(sim, meta: dict, arrays: dict):
    """Puts a checkpoint's state and parameters into ``sim`` (built from the same scene)."""
    m = sim.model
    if meta["worlds"] != m.world_count or arrays["particle_q"].shape != (m.particle_count, 3):
        raise SceneError("checkpoint", "it belongs to another scene: the model's size differs")
    slots = sim.control.material_ke_host.shape
    if arrays["material_ke"].shape != slots:
        # Mesh material cloths had one material slot per edge before their triangle membrane (3 now).
        raise SceneError(
            "checkpoint",
            f"it has {arrays['material_ke'].shape[0]} material slots where this model has {slots[0]}: written by "
            "another scene, or by a cloth_warp whose mesh material cloths had edge springs; rerun from the start",
        )
    if "cloth_mass" in arrays:
        cloth_mass = arrays["cloth_mass"]
    else:  # format 1
        cloth_mass = np.tile([c.mass for c in m.cloths], (m.world_count, 1)).astype(np.float64)
        for w, name, value in meta["world_mass"]:
            cloth_mass[w, m.cloth_index(name)] = value
    defaults = sim.model.control()  # what a checkpoint of an older format has no record of
    materials = meta.get("materials")
    materials = (
        defaults.materials
        if materials is None
        else [[Material(**m) if m is not None else None for m in world] for world in materials]
    )
    control = ControlSnapshot(
        gravity=arrays["gravity"],
        drag=arrays["drag"],
        material_ke=arrays["material_ke"],
        material_kd=arrays["material_kd"],
        inv_mass=arrays["inv_mass"],
        radius=arrays["radius"],
        cloth_mass=cloth_mass,
        bend_ke=arrays.get("bend_ke", defaults.bend_ke_host),
        bend_kd=arrays.get("bend_kd", defaults.bend_kd_host),
        materials=materials,
        spheres=[[Sphere(**s) for s in world] for world in meta["spheres"]],
        planes=[[Plane(**p) for p in world] for world in meta["planes"]],
        wind=arrays.get("wind"),
        parts=_parts(meta, arrays),
    )
    sim.restore(
        Snapshot(
            particle_q=arrays["particle_q"],
            particle_dq=arrays["particle_dq"],
            particle_dq_prev=arrays.get("particle_dq_prev"),  # none in older checkpoints: a steady motion
            frame=int(meta["frame"]),
            time=float(meta["time"]),
            substeps=int(meta["substeps"]),
            control=control,
            counters=meta.get("counters", {}),  # none in older checkpoints: counted from zero
        )
    )

"""The whole scene: simulation settings, cloths, colliders and a batch of copies; loaded from TOML or the demo."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field

import numpy as np

from cloth_warp.errors import SceneError

from .cloth import Cloth, Springs
from .colliders import Box, MeshCollider, Plane, Sphere
from .parameters import resolve_parameter
from .values import (
    describe,
    integer,
    make,
    non_negative,
    positive,
    sequence,
    string,
    suggest,
    vector,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib


@dataclass(kw_only=True)
class Simulation:
    """Time stepping and global forces."""

    fps: float = 60.0
    """Output frames per second [1/s]."""
    frames: int = 120
    """Number of frames to simulate."""
    substeps: int | str = "auto"
    """Substeps per frame, or ``"auto"`` to pick enough for the explicit stability limit."""
    allow_unstable: bool = False
    """Accept an explicit ``substeps`` beyond the stability limit (the run may explode)."""
    deterministic: bool = False
    """Bitwise reproducible runs: refuses the one method (``atomic``) whose float sums depend on thread
    timing. The default methods are deterministic already, so this costs nothing unless atomic was asked."""
    gravity: tuple[float, float, float] = (0.0, -9.8, 0.0)
    """Gravitational acceleration [m/s^2]."""
    drag: float = 0.0
    """Air drag rate [1/s]: free velocity decays as exp(-drag t)."""
    device: str = "auto"
    """Warp device: ``"auto"`` (CUDA when present, else CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``."""
    integrator: str = "verlet"
    """``"verlet"`` (explicit, bounded by its stability limit) or ``"implicit"`` (backward Euler, any step)."""
    iterations: int | None = None
    """Most vertex block descent sweeps a substep of the implicit integrator (the cap; default 200)."""
    tolerance: float | None = None
    """The residual the implicit integrator sweeps each substep to: no vertex's own Newton correction above this
    fraction of the step's largest motion, both per rest spacing (default 0.03; :mod:`cloth_warp.solvers.implicit`)."""
    scheme: str = "euler"
    """The implicit integrator's time discretisation: ``"euler"`` (backward Euler, first order: it damps a mode of
    frequency ``w`` by ``exp(-w^2 h / 2)`` a second) or ``"bdf2"`` (second order: ``exp(-w^4 h^3 / 2)``, so a swing
    keeps its energy as with the explicit solver; the README's "The implicit integrator" says when to choose it)."""
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Wind velocity [m/s]. Where it is not zero, every cloth triangle feels the air's force on its velocity relative
    to the wind (:mod:`cloth_warp.forces`: normal and tangential drag); zero wind adds no force (air resistance is
    then ``drag``'s)."""
    air_density: float = 1.225
    """Density of the air [kg/m^3] (1.225: the ISA standard atmosphere at sea level)."""
    normal_drag: float = 1.17
    """Pressure drag coefficient of the relative wind across a triangle (1.17: a square flat plate normal to the flow,
    Matthews, Aeronautical Engineer Data Book, fig. 5.13(b))."""
    tangential_drag: float = 0.005
    """Skin-friction coefficient of the relative wind along a triangle (0.005: a turbulent flat plate at Re 1e6, the
    same table)."""
    turbulence: float = 0.0
    """Gusts: the amplitude of the wind's fluctuation as a fraction of its speed (a deterministic noise field of
    ``turbulence_seed`` carried along by the wind); 0: a steady wind."""
    turbulence_scale: float = 0.5
    """Size [m] of the gusts."""
    turbulence_seed: int = 0
    """Seed of the gusts' noise field: the same seed gives the same gusts."""
    self_collision: bool = False
    """Every cloth collides with itself and with the other cloths of its batch copy (never with another copy),
    layers kept at least their ``thickness`` apart (:mod:`cloth_warp.self_collision`). Off by default: it costs
    more than the rest of a frame on the CPU device (see the README)."""

    def __post_init__(self):
        self.fps = positive("fps", self.fps)
        self.frames = integer("frames", self.frames, 1)
        if isinstance(self.substeps, str):
            if self.substeps != "auto":
                raise SceneError("substeps", f'must be "auto" or an integer >= 1, got {self.substeps!r}')
        else:
            self.substeps = integer("substeps", self.substeps, 1)
        for name in ("allow_unstable", "deterministic", "self_collision"):
            if not isinstance(getattr(self, name), bool):
                raise SceneError(name, f"must be true or false, got {describe(getattr(self, name))}")
        self.gravity = vector("gravity", self.gravity)
        self.drag = non_negative("drag", self.drag)
        self.wind = vector("wind", self.wind)
        self.air_density = non_negative("air_density", self.air_density)
        self.normal_drag = non_negative("normal_drag", self.normal_drag)
        self.tangential_drag = non_negative("tangential_drag", self.tangential_drag)
        self.turbulence = non_negative("turbulence", self.turbulence)
        self.turbulence_scale = positive("turbulence_scale", self.turbulence_scale)
        self.turbulence_seed = integer("turbulence_seed", self.turbulence_seed, 0)
        self.device = string("device", self.device)
        self.integrator = string("integrator", self.integrator, ("verlet", "implicit"))
        if self.iterations is not None:
            self.iterations = integer("iterations", self.iterations, 1)
        if self.tolerance is not None:
            self.tolerance = positive("tolerance", self.tolerance)
        self.scheme = string("scheme", self.scheme, ("bdf2", "euler"))


@dataclass(kw_only=True)
class Batch:
    """``count`` independent copies of the scene, simulated together, optionally with per-copy values."""

    count: int = 1
    """Number of copies ("worlds")."""
    spacing: tuple[float, float, float] = (3.0, 0.0, 0.0)
    """Offset [m] between copies in the USD output only; the copies never interact."""
    vary: dict = field(default_factory=dict)
    """Parameter path -> a list of ``count`` values, or ``{ linspace = [first, last] }``. Paths:
    ``simulation.drag``, ``simulation.gravity``, ``cloth.NAME.{stretch,shear,bend}.{ke,kd}``,
    ``cloth.NAME.{mass,thickness}``, ``cloth.NAME.material.{density,stretch_stiffness,shear_stiffness,
    bending_stiffness,damping}`` (material cloths), ``sphere.K.{radius,friction,restitution,center}``,
    ``plane.K.{friction,restitution}``, ``box.{friction,restitution}``."""

    def __post_init__(self):
        self.count = integer("count", self.count, 1)
        self.spacing = vector("spacing", self.spacing)
        if not isinstance(self.vary, dict):
            raise SceneError("vary", f"must be a table of parameter paths, got {describe(self.vary)}")
        values = {}
        for path, spec in self.vary.items():
            values[path] = self._values(path, spec)
        self.vary = values

    def _values(self, path: str, spec) -> list:
        name = f"vary.{path!r}" if "." in path else f"vary.{path}"
        if isinstance(spec, dict):
            if set(spec) != {"linspace"}:
                raise SceneError(
                    name, f"must be a list of values or {{ linspace = [first, last] }}, got {describe(spec)}"
                )
            ends = sequence(f"{name}.linspace", spec["linspace"], 2)
            lo, hi = (np.asarray(e, dtype=float) for e in ends)
            spec = [tuple(v) if v.ndim else float(v) for v in np.linspace(lo, hi, self.count)]
        if isinstance(spec, (str, bytes)) or not isinstance(spec, (list, tuple)):
            raise SceneError(
                name, f"must be a list of {self.count} values or {{ linspace = [first, last] }}, got {describe(spec)}"
            )
        if len(spec) != self.count:
            raise SceneError(name, f"has {len(spec)} values but batch.count is {self.count}; give exactly {self.count}")
        return list(spec)

    def check_paths(self, scene: Scene):
        """Resolves every vary path against ``scene``: unknown paths and bad values are errors."""
        for path, values in self.vary.items():
            _, check = resolve_parameter(scene, path)
            self.vary[path] = [check(f"vary.{path!r}[{i}]", v) for i, v in enumerate(values)]


@dataclass(kw_only=True)
class Scene:
    """A whole scene: simulation settings, cloths and colliders, and optionally a batch of copies."""

    simulation: Simulation = field(default_factory=Simulation)
    cloths: list[Cloth] = field(default_factory=list)
    spheres: list[Sphere] = field(default_factory=list)
    planes: list[Plane] = field(default_factory=list)
    box: Box | None = None
    mesh_colliders: list[MeshCollider] = field(default_factory=list)
    batch: Batch | None = None
    base_dir: str = "."
    """Folder that relative paths (mesh files) are resolved against."""

    def __post_init__(self):
        if not self.cloths:
            raise SceneError("cloth", "the scene needs at least one [[cloth]]")
        names = set()
        for i, cloth in enumerate(self.cloths):
            if cloth.name in names:
                raise SceneError(
                    f"cloth[{i}].name", f"{cloth.name!r} is used by an earlier cloth; names must be unique"
                )
            names.add(cloth.name)
        colliders = set()
        for i, m in enumerate(self.mesh_colliders):
            if not isinstance(m, MeshCollider):
                raise SceneError(f"mesh_collider[{i}]", f"must be a MeshCollider, got {describe(m)}")
            name = m.name or f"mesh_collider_{i}"
            if name in colliders or name in names:
                used = "a cloth" if name in names else "an earlier mesh collider"
                raise SceneError(f"mesh_collider[{i}].name", f"{name!r} is used by {used} (names are USD prim names)")
            colliders.add(name)
        if self.batch is not None:
            try:
                self.batch.check_paths(self)
            except SceneError as err:
                raise err.under("batch") from None

    @property
    def copies(self) -> int:
        return self.batch.count if self.batch is not None else 1

    def all_planes(self) -> list[Plane]:
        """The planes followed by the box's six walls."""
        return list(self.planes) + (self.box.planes() if self.box is not None else [])

    def cloth(self, name: str) -> Cloth:
        for c in self.cloths:
            if c.name == name:
                return c
        raise KeyError(f"no cloth named {name!r}; cloths: {', '.join(c.name for c in self.cloths)}")


# ----------------------------------------------------------------------------------------------------
# TOML loading.

_TABLES = {
    "simulation": Simulation,
    "cloth": Cloth,
    "sphere": Sphere,
    "plane": Plane,
    "box": Box,
    "mesh_collider": MeshCollider,
    "batch": Batch,
}
_ARRAY_TABLES = {"cloth", "sphere", "plane", "mesh_collider"}


def scene_from_dict(data: dict, base_dir: str = ".") -> Scene:
    """Builds and validates a :class:`Scene` from a parsed TOML document."""
    for key in data:
        if key not in _TABLES:
            raise SceneError(key, "unknown table" + suggest(key, _TABLES))
    simulation = make(Simulation, data.get("simulation", {}), "simulation")
    lists = {}
    for key in _ARRAY_TABLES:
        entries = data.get(key, [])
        if isinstance(entries, dict):
            raise SceneError(key, f"must be an array of tables: write [[{key}]], not [{key}]")
        lists[key] = [make(_TABLES[key], entry, f"{key}[{i}]") for i, entry in enumerate(entries)]
    box = make(Box, data["box"], "box") if "box" in data else None
    batch = make(Batch, data["batch"], "batch") if "batch" in data else None
    scene = Scene(
        simulation=simulation,
        cloths=lists["cloth"],
        spheres=lists["sphere"],
        planes=lists["plane"],
        box=box,
        mesh_colliders=lists["mesh_collider"],
        batch=batch,
        base_dir=base_dir,
    )
    files = [(f"cloth[{i}].mesh", c.mesh) for i, c in enumerate(scene.cloths)]
    files += [(f"mesh_collider[{i}].file", m.file) for i, m in enumerate(scene.mesh_colliders)]
    for name, file in files:
        if file is not None:
            path = file if os.path.isabs(file) else os.path.join(base_dir, file)
            if not os.path.isfile(path):
                raise SceneError(name, f"no such file: {file!r}")
    return scene


def load_scene(path: str | os.PathLike) -> Scene:
    """Reads and validates a scene file.

    Raises:
        SceneError: the file is missing, unreadable, not valid TOML (the message gives the line), or
            describes an invalid scene (the message names the field and value).
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise SceneError("", f"scene file not found: {path}") from None
    except OSError as err:
        raise SceneError("", f"cannot read scene file {path}: {err.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise SceneError("", f"{path}: not a text (UTF-8) file") from None
    except tomllib.TOMLDecodeError as err:
        raise SceneError("", f"{path}: TOML syntax error: {err}") from None
    return scene_from_dict(data, base_dir=os.path.dirname(os.path.abspath(path)))


def demo_scene(frames: int = 120) -> Scene:
    """The built-in demo: a cloth pinned at two corners swings down onto a sphere above a floor."""
    return Scene(
        simulation=Simulation(fps=60.0, frames=frames),
        cloths=[
            Cloth(
                name="sheet",
                resolution=(40, 40),
                size=(1.2, 1.2),
                center=(0.0, 1.1, 0.0),
                orientation="xz",
                mass=0.3,
                pin="top-corners",
                stretch=Springs(ke=400.0, kd=0.01),
                shear=Springs(ke=200.0, kd=0.01),
                bend=Springs(ke=10.0, kd=0.001),
                thickness=0.01,
            )
        ],
        spheres=[Sphere(center=(0.0, 0.45, 0.1), radius=0.3, friction=0.4)],
        planes=[Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction=0.6)],
    )

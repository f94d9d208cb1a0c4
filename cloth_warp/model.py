"""Model (the fixed description: topology and the parameters as built) and State (what a step changes); the live
parameters are the :class:`~cloth_warp.control.Control` that :meth:`Model.control` makes.

A model holds ``world_count`` copies of one scene: world ``w`` owns particles
``[w * particles_per_world, (w + 1) * particles_per_world)``, the materials, spheres and planes in the same
blocks. The model never changes after ``ModelBuilder.finalize``; its topology is kept in numpy, and each solver
makes the device layout it reads (an implicit grid, compressed rows, spring lists) once, from it. What users tune
lives in the control's small device arrays, so a change is a copy of a few numbers: no rebuild, no recompilation,
and a recorded launch or captured CUDA graph stays valid because the arrays keep their addresses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ._warp import init_warp_quietly
from .control import Control
from .errors import SceneError
from .membrane import vertex_rows
from .motion import IDENTITY, Keyframes, quat_rotate

STRETCH, SHEAR, BEND = 0, 1, 2
SPRING_KINDS = ("stretch", "shear", "bend")


def tile_worlds(a: np.ndarray, worlds: int, offset: int = 0) -> np.ndarray:
    """Repeats ``a`` once per world, adding ``w * offset`` to copy ``w``."""
    return np.concatenate([a + w * offset for w in range(worlds)]) if offset else np.concatenate([a] * worlds)


@dataclass
class ClothInfo:
    """Where one cloth lives in the model's flat arrays (of world 0; world w adds w * particles_per_world)."""

    name: str
    particle_start: int
    particle_count: int
    triangles: np.ndarray
    """Triangle vertex indices local to the cloth, shape (t, 3), int32."""
    resolution: tuple[int, int] | None
    """Grid resolution, or None for a mesh."""
    material_start: int
    """Index of this cloth's stretch material; shear and bend follow."""
    mass: float = 0.0
    """Total mass [kg] as built."""
    material: object = None
    """The :class:`~cloth_warp.material.Material` it is made of, or None (the per-spring model)."""
    slots: tuple | None = None
    """A material cloth's springs: (modulus code per material slot, factor per slot), ``ke = factor * modulus``
    (``builder.slot_stiffness``); None for the per-spring model (three slots: stretch, shear, bend)."""
    uvs: tuple | None = None
    """A mesh cloth's texture coordinates as read from its USD file's ``primvars:st``, laid out for
    :attr:`triangles`: ``(values (k, 2) float32, interpolation)``, the interpolation a ``UsdGeom`` token
    (``vertex``, ``faceVarying``, ``uniform`` or ``constant``); None for a grid (its UVs are its grid coordinates)
    and for a mesh without ``st`` or given as arrays."""

    @property
    def material_count(self) -> int:
        """Material slots of this cloth (from ``material_start``)."""
        return 3 if self.slots is None else len(self.slots[0])


@dataclass
class HandleInfo:
    """One handle of one cloth (:class:`~cloth_warp.scene.Handle`) as built, world 0's particles."""

    cloth: str
    cloth_index: int
    name: str
    particles: np.ndarray
    """The held particles (world 0's indices), shape (h,), int64."""
    rest: np.ndarray
    """Their rest positions [m], shape (h, 3), float64."""
    pivot: np.ndarray
    """The point [m] the rotations turn about, shape (3,)."""
    keyframes: Keyframes | None
    """The group's motion from rest (translation, rotation about ``pivot``), or None: it stays."""
    release: float | None
    """Time [s] it lets go, or None."""
    mass_fraction: np.ndarray
    """Each held particle's share of its cloth's mass, shape (h,): its inverse mass once released is
    ``1 / (share * cloth mass)``."""

    def targets(self, t: float, translate=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Where the held particles are at time ``t`` [s] on the keyframed path, moved by ``translate`` [m]."""
        if self.keyframes is None:
            return self.rest + np.asarray(translate, np.float64)
        translation, rotation = self.keyframes.at(t)
        return self.pivot + quat_rotate(rotation, self.rest - self.pivot) + translation + np.asarray(translate)


@dataclass
class MeshColliderInfo:
    """One mesh collider as built (:class:`~cloth_warp.scene.MeshCollider`), shared by every world."""

    name: str
    vertices: np.ndarray
    """Points [m] in the mesh's own frame (the source file's world space), at rest, shape (n, 3), float64."""
    faces: np.ndarray
    """Triangles, shape (m, 3), int32."""
    two_sided: bool
    """Open (two-sided, unsigned distance) or closed."""
    spec: object
    """The :class:`~cloth_warp.scene.MeshCollider` it was built from (its defaults and keyframes)."""
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Times [s] of the animated points, shape (k,); empty for a rigid mesh."""
    samples: np.ndarray | None = None
    """The animated points [m] at those times, shape (k, n, 3), float64."""
    source: tuple | None = None
    """``(file, prim path, parent's local-to-world 4 x 4)`` of a mesh read from USD (the output references it)."""
    keyframes: Keyframes | None = None
    """Its rigid motion, or None."""

    @property
    def animated(self) -> bool:
        return len(self.times) > 1

    def points_at(self, t: float) -> np.ndarray:
        """The mesh's points [m] in its frame at time ``t`` [s]: the samples interpolated linearly, held outside."""
        if not self.animated:
            return self.vertices
        times = self.times
        if t <= times[0]:
            return self.samples[0]
        if t >= times[-1]:
            return self.samples[-1]
        k = int(np.searchsorted(times, t, side="right")) - 1
        a = (t - times[k]) / (times[k + 1] - times[k])
        return self.samples[k] + (self.samples[k + 1] - self.samples[k]) * a

    def pose_at(self, t: float, translate=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        """(translation [m], rotation quaternion) placing the mesh's frame at time ``t`` [s], moved by ``translate``."""
        if self.keyframes is None:
            return np.asarray(translate, np.float64).copy(), IDENTITY.copy()
        translation, rotation = self.keyframes.at(t)
        return translation + np.asarray(translate, np.float64), rotation


@dataclass(frozen=True)
class GridLayout:
    """A world that is exactly one grid cloth with one rest length and material per spring direction: its
    springs are the grid's fixed neighbour offsets, so kernels need no spring lists."""

    resolution: tuple[int, int]
    rest: tuple[float, ...]
    """Six rest lengths [m]: stretch along i, along j, shear (i+1, j+1), (i-1, j+1), bend along i, along j."""
    material: tuple[int, int, int]
    """Material index local to the world of the stretch, shear and bend springs."""
    bend_springs: bool = True
    """Whether the grid has bend springs (a material cloth bends through the bending operator instead)."""


def _bending_rows(parts: list, particles: int):
    """The cloths' bending rows (``ModelBuilder.bending``) as one set of compressed rows over the world."""
    if not parts:
        return None
    counts = np.zeros(particles, np.int64)
    cloth = np.full(particles, -1, np.int32)
    neighbors, weights = [], []
    for start, index, offsets, neighbor, weight in parts:
        n = len(offsets) - 1
        counts[start : start + n] = np.diff(offsets)
        cloth[start : start + n] = index
        neighbors.append(neighbor)
        weights.append(weight)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    # The parts come in particle order (cloths are contiguous and added in turn), so their rows concatenate.
    neighbor = np.concatenate(neighbors).astype(np.int32)
    weight = np.concatenate(weights).astype(np.float32)
    return offsets, neighbor, weight, np.maximum(cloth, 0)


def _membrane(parts: list, particles: int) -> dict | None:
    """The mesh material cloths' membrane triangles (``ModelBuilder.membrane``) as one set over the world."""
    if not parts:
        return None
    vertices = np.concatenate([p[0] for p in parts]).astype(np.int32)
    offsets, tri, corner = vertex_rows(vertices, particles)
    return {
        "vertices": vertices,
        "dinv": np.concatenate([p[1] for p in parts]).astype(np.float32),
        "area": np.concatenate([p[2] for p in parts]).astype(np.float32),
        "material": np.concatenate([np.full(len(p[0]), p[3]) for p in parts]).astype(np.int32),
        "offsets": offsets,
        "tri": tri,
        "corner": corner,
    }


class Model:
    """The fixed description of the simulated system on one device (made by ``ModelBuilder.finalize``).

    Attributes:
        initial_q: initial positions [m], shape (particle_count, 3), float32.
        initial_velocity: initial velocities [m/s], shape (particle_count, 3), float32.
        default_inv_mass: inverse particle masses as built [1/kg], shape (particle_count,), float32; 0 = pinned.
        default_radius: collision thickness as built [m], shape (particle_count,), float32.
        default_material_ke / default_material_kd: stiffness [N/m] and damping [N s/m] as built per
            (world, cloth, kind), shape (material_count,), float32.
        springs_local: world 0's particle pairs, shape (springs_per_world, 2), int32; world ``w``'s are these plus
            ``w * particles_per_world``.
        materials_local: world 0's spring materials, shape (springs_per_world,), int32.
        rest_length_local: world 0's rest lengths [m], shape (springs_per_world,), float32.
        grid: the world's :class:`GridLayout`, or None when it is not one uniform grid cloth.
    """

    def __init__(self, builder, *, device=None, worlds: int = 1, grid: GridLayout | None = None):
        if worlds < 1:
            raise ValueError(f"worlds must be >= 1, got {worlds}")
        init_warp_quietly()  # a no-op once Warp has started, however it was started
        self.device = wp.get_device(device)
        self.world_count = worlds
        self.particles_per_world = builder.particle_count
        self.particle_count = builder.particle_count * worlds
        self.cloths: list[ClothInfo] = list(builder.cloths)
        self.spheres = list(builder.spheres)
        self.planes = list(builder.planes)
        self.box = builder.box
        self.spheres_per_world = len(builder.spheres)
        self.planes_per_world = len(builder.planes)
        self.mesh_colliders: list[MeshColliderInfo] = list(builder.mesh_colliders)
        self.handles: list[HandleInfo] = list(builder.handles)

        q = np.concatenate(builder.positions)
        springs = np.concatenate(builder.springs) if builder.springs else np.zeros((0, 2), np.int64)
        self.materials_per_world = len(builder.material_ke)
        self.springs_per_world = len(springs)
        self.spring_count = len(springs) * worlds
        self.springs_local = springs.astype(np.int32)
        self.materials_local = np.asarray(np.concatenate(builder.spring_material), np.int32)
        self.rest_length_local = np.linalg.norm(q[springs[:, 0]] - q[springs[:, 1]], axis=1).astype(np.float32)
        self.grid = grid
        self.bending = _bending_rows(builder.bending, builder.particle_count)
        """World 0's bending operator per unit flexural rigidity, as compressed rows over its particles
        ``(offsets, neighbor, weight [1/m^2], cloth per particle)``, or None when no cloth is a material cloth
        (``cloth_warp.bending.bending_operator``): ``f_i = -B sum_j Q_ij (x_j - x_i)``."""

        self.membrane = _membrane(builder.membrane, builder.particle_count)
        """World 0's membrane triangles of mesh material cloths: ``vertices`` (t, 3), ``dinv`` (t, 2, 2) [1/m],
        ``area`` (t,) [m^2], ``material`` (t,) (the slot of S; G's is the next) and each vertex's triangles as rows
        (``offsets``, ``tri``, ``corner``), or None (``cloth_warp.membrane``)."""
        self.penalty_materials_local = np.asarray(np.concatenate(builder.penalty_material), np.int32)
        """World 0's slot whose stiffness scales a strain bound along each spring (its own, or its membrane's S)."""
        self.force_springs_local = np.concatenate(builder.force_springs).astype(bool)
        """Which of world 0's springs carry a force: all but a mesh material cloth's edges (its membrane's
        triangles carry it), which the force loops skip."""
        self.strain_edges = _strain_edges(builder.strain_edges)
        self.tethers = _tethers(builder.tethers, builder.particle_count) if builder.tethers else None
        """World 0's long-range tethers of strain-limited cloths as compressed rows over its particles
        ``(offsets, pin, rest distance [m], max strain)``, or None (``cloth_warp.builder.tethers``)."""
        """World 0's strain-limited edges ``(pairs (e, 2) int32, colour (e,) int32, rest [m] (e,), max strain (e,))``
        sorted by colour, or None when no cloth has ``max_strain``."""

        self.initial_q = tile_worlds(q, worlds).astype(np.float32)
        self.initial_velocity = tile_worlds(np.concatenate(builder.velocities), worlds).astype(np.float32)
        self.default_inv_mass = tile_worlds(np.concatenate(builder.masses), worlds).astype(np.float32)
        self.default_radius = tile_worlds(np.concatenate(builder.radii), worlds).astype(np.float32)
        self.default_material_ke = np.tile(np.asarray(builder.material_ke, np.float32), worlds)
        self.default_material_kd = np.tile(np.asarray(builder.material_kd, np.float32), worlds)
        for a in vars(self).values():
            if isinstance(a, np.ndarray):
                a.flags.writeable = False  # fixed after finalize: live values are the control's

    @property
    def spring_indices_host(self) -> np.ndarray:
        """Particle pairs of every world's springs, shape (spring_count, 2) (made on each call)."""
        return tile_worlds(self.springs_local, self.world_count, self.particles_per_world)

    @property
    def spring_material_host(self) -> np.ndarray:
        """Material of every world's springs, shape (spring_count,) (made on each call)."""
        return tile_worlds(self.materials_local, self.world_count, self.materials_per_world)

    @property
    def pinned(self) -> np.ndarray:
        """Which particles are pinned, shape (particle_count,), bool."""
        return self.default_inv_mass == 0.0

    @property
    def colliders_per_world(self) -> int:
        """Colliders of each world: spheres, planes (the box's six walls among them) and mesh colliders."""
        return self.spheres_per_world + self.planes_per_world + len(self.mesh_colliders)

    @property
    def triangle_count(self) -> int:
        return sum(len(c.triangles) for c in self.cloths) * self.world_count

    def cloth_index(self, name: str) -> int:
        for k, c in enumerate(self.cloths):
            if c.name == name:
                return k
        raise KeyError(f"no cloth named {name!r}; cloths: {', '.join(c.name for c in self.cloths)}")

    def material_index(self, cloth: str, kind: str, world: int = 0) -> int:
        """Index into the material arrays of one spring kind of one cloth in one world."""
        if kind not in SPRING_KINDS:
            raise KeyError(f"unknown spring kind {kind!r}; kinds: {', '.join(SPRING_KINDS)}")
        start = self.cloths[self.cloth_index(cloth)].material_start
        return world * self.materials_per_world + start + SPRING_KINDS.index(kind)

    def state(self) -> State:
        """A new state at the initial positions, at rest (see :meth:`State.set_velocity`)."""
        return State(self)

    def control(self, **kwargs) -> Control:
        """A new control holding the model's parameters as built (``Control``'s keywords override them)."""
        return Control(self, **kwargs)


def set_per_world(control, per_world: dict | None):
    """Sets a value a world for each parameter path of ``per_world`` (a batch's ``vary``: path -> one value per
    world) in ``control``'s host mirror (``Control.set``; ``Control.upload`` makes them live). Raises SceneError
    naming ``vary.PATH`` for a list that is not one value a world, or a value the path does not take."""
    w = control.model.world_count
    for path, values in (per_world or {}).items():
        if len(values) != w:
            raise SceneError(f"vary.{path!r}", f"has {len(values)} values for {w} worlds")
        for world, value in enumerate(values):
            control.set(path, value, world, field=f"vary.{path!r}")


def _tethers(parts: list[tuple], particles: int):
    particle = np.concatenate([p[0] for p in parts]).astype(np.int64)
    pin = np.concatenate([p[1] for p in parts])
    length = np.concatenate([p[2] for p in parts])
    limit = np.concatenate([np.full(len(p[0]), p[3]) for p in parts])
    order = np.argsort(particle, kind="stable")
    offsets = np.concatenate([[0], np.cumsum(np.bincount(particle, minlength=particles))])
    return (
        offsets.astype(np.int32),
        pin[order].astype(np.int32),
        length[order].astype(np.float32),
        limit[order].astype(np.float32),
    )


def _strain_edges(parts: list[tuple]):
    if not parts:
        return None
    pairs = np.concatenate([p[0] for p in parts])
    colour = np.concatenate([p[1] for p in parts])
    rest = np.concatenate([p[2] for p in parts])
    limit = np.concatenate([np.full(len(p[0]), p[3]) for p in parts])
    order = np.argsort(colour, kind="stable")
    return (
        pairs[order].astype(np.int32),
        colour[order].astype(np.int32),
        rest[order].astype(np.float32),
        limit[order].astype(np.float32),
    )


class State:
    """What a step changes.

    Attributes:
        particle_q: positions [m], shape (particle_count,), vec3.
        particle_dq: displacement over the last substep [m], ``q - q_prev``, shape (particle_count,), vec3.
        particle_dq_prev: displacement over the substep before it [m] (the implicit integrator's BDF2 reads two
            steps of history; the explicit solvers leave it alone), shape (particle_count,), vec3.
    """

    def __init__(self, model: Model):
        d = model.device
        self.particle_q = wp.array(model.initial_q, dtype=wp.vec3, device=d)
        self.particle_dq = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)
        self.particle_dq_prev = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)

    def set_velocity(self, velocity: np.ndarray, dt: float):
        """Sets the displacement so that the state moves at ``velocity`` [m/s] with substep ``dt`` [s], and has
        moved so (its history: a steady motion)."""
        dq = (np.asarray(velocity, np.float32) * np.float32(dt)).astype(np.float32)
        self.particle_dq.assign(dq)
        self.particle_dq_prev.assign(dq)

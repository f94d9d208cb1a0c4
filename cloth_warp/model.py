"""Model (static topology and parameters on a device), State (what changes each substep) and Control
(per-frame inputs: gravity, drag, collider poses and coefficients).

A model holds ``world_count`` copies of one scene in flat arrays: world ``w`` owns particles
``[w * particles_per_world, (w + 1) * particles_per_world)``, the springs, materials, spheres and planes
in the same blocks. Parameters that users tune live in small device arrays (materials, gravity, colliders),
so changing them is a copy of a few numbers: no rebuild, no recompilation, and a captured CUDA graph
stays valid because the arrays keep their addresses.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .builder import SPRING_KINDS, ClothInfo, ModelBuilder


def tile_worlds(a: np.ndarray, worlds: int, offset: int = 0) -> np.ndarray:
    """Repeats ``a`` once per world, adding ``w * offset`` to copy ``w``."""
    reps = np.concatenate([a + w * offset for w in range(worlds)]) if offset else np.concatenate([a] * worlds)
    return reps


def _no_rows(adj, device):
    """Fills an adjacency's compressed rows with one-element placeholders (a kernel argument needs arrays)."""
    adj.offsets = wp.zeros(1, dtype=int, device=device)
    adj.neighbor = wp.zeros(1, dtype=int, device=device)
    adj.rest = wp.zeros(1, dtype=float, device=device)
    adj.material = wp.zeros(1, dtype=int, device=device)


class Model:
    """Static description of the simulated system on one device.

    Attributes:
        particle_inv_mass: inverse particle masses [1/kg], shape (particle_count,), float; 0 = pinned.
        particle_radius: collision thickness [m], shape (particle_count,), float.
        particle_world: world index of each particle, shape (particle_count,), int.
        spring_indices: particle pairs, shape (spring_count,), vec2i (this and the next four: made on
            first use, see ``_springs``).
        spring_rest_length: rest lengths [m], shape (spring_count,), float.
        spring_material: index into ``material_ke``/``material_kd``, shape (spring_count,), int.
        material_ke: stiffness [N/m] per (world, cloth, kind), shape (material_count,), float.
        material_kd: damping [N s/m] per (world, cloth, kind), shape (material_count,), float.
    """

    def __init__(self, builder: ModelBuilder, *, device=None, worlds: int = 1):
        if worlds < 1:
            raise ValueError(f"worlds must be >= 1, got {worlds}")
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

        q = np.concatenate(builder.positions)
        springs = np.concatenate(builder.springs) if builder.springs else np.zeros((0, 2), np.int64)
        rest = np.linalg.norm(q[springs[:, 0]] - q[springs[:, 1]], axis=1)
        materials = np.concatenate(builder.spring_material)
        self.materials_per_world = len(builder.material_ke)
        self.springs_per_world = len(springs)
        self.spring_count = len(springs) * worlds

        inv_mass = np.concatenate(builder.masses)
        self.initial_q = tile_worlds(q, worlds).astype(np.float32)
        self.initial_velocity = tile_worlds(np.concatenate(builder.velocities), worlds).astype(np.float32)
        self.inv_mass_host = tile_worlds(inv_mass, worlds).astype(np.float32)
        self.material_ke_host = np.tile(np.asarray(builder.material_ke, np.float32), worlds)
        self.material_kd_host = np.tile(np.asarray(builder.material_kd, np.float32), worlds)
        self._springs_local = springs.astype(np.int32)  # world 0's; the others' are offset copies
        self._materials_local = np.asarray(materials, np.int32)

        d = self.device
        self.particle_inv_mass = wp.array(self.inv_mass_host, dtype=float, device=d)
        self.radius_host = tile_worlds(np.concatenate(builder.radii), worlds).astype(np.float32)
        self.particle_radius = wp.array(self.radius_host, dtype=float, device=d)
        self.particle_world = wp.array(np.repeat(np.arange(worlds), builder.particle_count), dtype=int, device=d)
        self.rest_length_host = rest.astype(np.float32)
        """Rest lengths of world 0's springs (host copy: the adjacency is built without device reads)."""
        self.material_ke = wp.array(self.material_ke_host, dtype=float, device=d)
        self.material_kd = wp.array(self.material_kd_host, dtype=float, device=d)

        self._spring_arrays = None
        self._adjacency = None
        self._no_adjacency = None
        self._grid = False  # not looked for yet (None: not a grid)
        self._world_mass: dict = {}

    # The per-spring arrays of every world: only the per-spring kernels read them (the "atomic" method and,
    # for a world that is not one grid, the "serial" CPU frame). The gather method, the serial frame of a
    # grid cloth and the stability estimate never do, so they are made on first use: a 32^2 copy then takes
    # 60 bytes a particle with gather and 84 with serial instead of 221.

    @property
    def spring_indices_host(self) -> np.ndarray:
        """Particle pairs of every world's springs, shape (spring_count, 2) (made on each call: world 0's
        are ``spring_indices_host[:springs_per_world]``, cheaper as ``springs_local``)."""
        return tile_worlds(self._springs_local, self.world_count, self.particles_per_world)

    @property
    def spring_material_host(self) -> np.ndarray:
        """Material of every world's springs, shape (spring_count,) (made on each call)."""
        return tile_worlds(self._materials_local, self.world_count, self.materials_per_world)

    @property
    def springs_local(self) -> np.ndarray:
        """World 0's particle pairs, shape (springs_per_world, 2): every world's, less its particle offset."""
        return self._springs_local

    @property
    def materials_local(self) -> np.ndarray:
        """World 0's spring materials, shape (springs_per_world,)."""
        return self._materials_local

    def _springs(self, name: str):
        if self._spring_arrays is None:
            d, worlds = self.device, self.world_count
            material = self.spring_material_host
            self._spring_arrays = {
                "indices": wp.array(self.spring_indices_host, dtype=wp.vec2i, device=d),
                "rest": wp.array(np.tile(self.rest_length_host, worlds), dtype=float, device=d),
                "material": wp.array(material, dtype=int, device=d),
                # Stiffness and damping per spring (an indirection through the material costs ~15% on the CPU).
                "ke": wp.array(self.material_ke_host[material], dtype=float, device=d),
                "kd": wp.array(self.material_kd_host[material], dtype=float, device=d),
            }
        return self._spring_arrays[name]

    @property
    def spring_indices(self):
        return self._springs("indices")

    @property
    def spring_rest_length(self):
        return self._springs("rest")

    @property
    def spring_material(self):
        return self._springs("material")

    @property
    def spring_ke(self):
        return self._springs("ke")

    @property
    def spring_kd(self):
        return self._springs("kd")

    def world_mass(self, world: int, cloth: str) -> float:
        """Total mass [kg] of a cloth in one world (as built unless changed per world)."""
        return self._world_mass.get((world, cloth), self.cloths[self.cloth_index(cloth)].mass)

    def set_world_mass(self, world: int, cloth: str, mass: float):
        self._world_mass[(world, cloth)] = float(mass)

    adjacency_layout = "auto"
    """``"auto"``: a world that is one grid cloth uses the implicit grid layout (no per-spring lists),
    anything else compressed rows; ``"rows"`` forces compressed rows. Set before the first step."""

    @property
    def adjacency(self):
        """Per-particle spring lists of world 0 (built on first use), for the gather kernels."""
        if self._adjacency is None:
            from .kernels.fused import Adjacency, vec6

            grid = self._grid_layout() if self.adjacency_layout == "auto" else None
            adj = Adjacency()
            d = self.device
            if grid is not None:
                resolution, rest, material = grid
                _no_rows(adj, d)
                adj.grid_nx, adj.grid_ny = int(resolution[0]), int(resolution[1])
                adj.grid_rest = vec6(*rest)
                adj.grid_material = wp.vec3i(*material)
            else:
                n = self.particles_per_world
                pairs = self._springs_local.astype(np.int64)
                rest = self.rest_length_host
                material = self._materials_local
                # Each spring appears in the rows of both its particles.
                owner = np.concatenate([pairs[:, 0], pairs[:, 1]])
                other = np.concatenate([pairs[:, 1], pairs[:, 0]])
                order = np.argsort(owner, kind="stable")
                counts = np.bincount(owner, minlength=n)
                adj.offsets = wp.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32), dtype=int, device=d)
                adj.neighbor = wp.array(other[order].astype(np.int32), dtype=int, device=d)
                adj.rest = wp.array(np.tile(rest, 2)[order].astype(np.float32), dtype=float, device=d)
                adj.material = wp.array(np.tile(material, 2)[order].astype(np.int32), dtype=int, device=d)
                adj.grid_nx = 0
                adj.grid_ny = 0
            self._adjacency = adj
        return self._adjacency

    @property
    def grid_adjacency(self):
        """The implicit grid layout where it applies, else an empty one (``grid_nx == 0``) that costs no
        memory: for the serial CPU kernel, which reads the spring list unless the world is a grid."""
        if self.adjacency_layout == "auto" and self._grid_layout() is not None:
            return self.adjacency
        if self._no_adjacency is None:
            from .kernels.fused import Adjacency

            adj = Adjacency()
            _no_rows(adj, self.device)
            adj.grid_nx = 0
            adj.grid_ny = 0
            self._no_adjacency = adj
        return self._no_adjacency

    @property
    def adjacency_is_grid(self) -> bool:
        return self.adjacency.grid_nx > 0

    def _grid_layout(self):
        """(resolution, six rest lengths, three materials) when world 0 is exactly one grid cloth whose
        springs are those of ``grid_springs`` with one rest length and material per direction; else None.
        Found once (the topology never changes): the serial launch asks every frame."""
        if self._grid is False:
            self._grid = self._find_grid_layout()
        return self._grid

    def _find_grid_layout(self):
        from .builder import grid_springs

        if len(self.cloths) != 1 or self.cloths[0].resolution is None:
            return None
        n0, n1 = self.cloths[0].resolution
        if n0 * n1 != self.particles_per_world:
            return None
        pairs, _ = grid_springs((n0, n1))
        s = self.springs_per_world
        if len(pairs) != s or not np.array_equal(pairs, self._springs_local):
            return None
        # The direction classes, in the order grid_springs builds them.
        sizes = [n1 * (n0 - 1), (n1 - 1) * n0, (n1 - 1) * (n0 - 1), (n1 - 1) * (n0 - 1), n1 * (n0 - 2), (n1 - 2) * n0]
        bounds = np.concatenate([[0], np.cumsum(np.maximum(sizes, 0))])
        rest, material = [], []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            r = self.rest_length_host[a:b]
            m = self._materials_local[a:b]
            if b > a and (np.any(r != r[0]) or np.any(m != m[0])):
                return None
            rest.append(float(r[0]) if b > a else 0.0)
            material.append(int(m[0]) if b > a else 0)
        kinds = []
        for classes in ((0, 1), (2, 3), (4, 5)):  # stretch, shear, bend
            used = {material[c] for c in classes if sizes[c] > 0}
            if len(used) > 1:
                return None
            kinds.append(used.pop() if used else 0)
        return (n0, n1), rest, kinds

    # ------------------------------------------------------------------------------------------------

    def cloth_index(self, name: str) -> int:
        for k, c in enumerate(self.cloths):
            if c.name == name:
                return k
        raise KeyError(f"no cloth named {name!r}; cloths: {', '.join(c.name for c in self.cloths)}")

    def material_index(self, cloth: str, kind: str, world: int = 0) -> int:
        """Index into ``material_ke``/``material_kd`` of one spring kind of one cloth in one world."""
        if kind not in SPRING_KINDS:
            raise KeyError(f"unknown spring kind {kind!r}; kinds: {', '.join(SPRING_KINDS)}")
        return (
            world * self.materials_per_world
            + self.cloths[self.cloth_index(cloth)].material_start
            + SPRING_KINDS.index(kind)
        )

    def set_materials(self, ke: np.ndarray, kd: np.ndarray):
        """Replaces every material's stiffness and damping (host arrays of shape (material_count,))."""
        self.material_ke_host[:] = ke
        self.material_kd_host[:] = kd
        self.material_ke.assign(self.material_ke_host)
        self.material_kd.assign(self.material_kd_host)
        if self._spring_arrays is not None:
            material = self.spring_material_host
            self.spring_ke.assign(self.material_ke_host[material])
            self.spring_kd.assign(self.material_kd_host[material])

    def upload_particles(self):
        """Copies the host inverse masses and radii (after a per-world change) to the device."""
        self.particle_inv_mass.assign(self.inv_mass_host)
        self.particle_radius.assign(self.radius_host)

    def state(self) -> State:
        """A new state at the initial positions and velocities."""
        return State(self)

    def control(self) -> Control:
        """A new control holding the scene's gravity-free defaults (the simulator fills it)."""
        return Control(self)

    @property
    def triangle_count(self) -> int:
        return sum(len(c.triangles) for c in self.cloths) * self.world_count


class State:
    """What changes every substep.

    Attributes:
        particle_q: positions [m], shape (particle_count,), vec3.
        particle_dq: displacement over the last substep [m], ``q - q_prev``, shape (particle_count,), vec3.
        particle_f: accumulated spring forces [N], shape (particle_count,), vec3; zeroed by the integrator.
            Made on first use: only the per-spring kernels accumulate forces (the gather method keeps
            them in registers), which saves 12 bytes a particle a state.
    """

    def __init__(self, model: Model, dt: float = 1.0):
        d = model.device
        self.particle_q = wp.array(model.initial_q, dtype=wp.vec3, device=d)
        self.particle_dq = wp.zeros(model.particle_count, dtype=wp.vec3, device=d)
        self._particle_f = None

    @property
    def particle_f(self):
        if self._particle_f is None:
            self._particle_f = wp.zeros(self.particle_q.shape[0], dtype=wp.vec3, device=self.particle_q.device)
        return self._particle_f

    def set_velocity(self, velocity: np.ndarray, dt: float):
        """Sets the displacement so that the state moves at ``velocity`` [m/s] with substep ``dt`` [s]."""
        self.particle_dq.assign((np.asarray(velocity, np.float32) * np.float32(dt)).astype(np.float32))


class Control:
    """Per-frame inputs, all in device arrays so that a captured graph sees their updates.

    Attributes:
        world_gravity: gravity [m/s^2] per world, shape (world_count,), vec3.
        world_drag: air drag rate [1/s] per world, shape (world_count,), float.
        sphere_center_start / sphere_center_end: sphere centres [m] at the start and end of the frame,
            shape (world_count * spheres_per_world,), vec3.
        sphere_radius, sphere_friction, sphere_restitution: per sphere, float.
        plane: ``(nx, ny, nz, d)`` with ``n . x = d`` on the plane, shape (world_count * planes_per_world,), vec4.
        plane_friction, plane_restitution: per plane, float.
    """

    def __init__(self, model: Model):
        d = model.device
        w = model.world_count
        ns = max(model.spheres_per_world * w, 1)  # zero-size arrays are fine, but one keeps launches uniform
        npl = max(model.planes_per_world * w, 1)
        self.world_gravity = wp.zeros(w, dtype=wp.vec3, device=d)
        self.world_drag = wp.zeros(w, dtype=float, device=d)
        self.sphere_center_start = wp.zeros(ns, dtype=wp.vec3, device=d)
        self.sphere_center_end = wp.zeros(ns, dtype=wp.vec3, device=d)
        self.sphere_radius = wp.zeros(ns, dtype=float, device=d)
        self.sphere_friction = wp.zeros(ns, dtype=float, device=d)
        self.sphere_restitution = wp.zeros(ns, dtype=float, device=d)
        self.plane = wp.zeros(npl, dtype=wp.vec4, device=d)
        self.plane_friction = wp.zeros(npl, dtype=float, device=d)
        self.plane_restitution = wp.zeros(npl, dtype=float, device=d)

        from .kernels.collide import Colliders

        self.colliders = Colliders()
        self.colliders.spheres_per_world = model.spheres_per_world
        self.colliders.planes_per_world = model.planes_per_world
        for name in (
            "sphere_center_start",
            "sphere_center_end",
            "sphere_radius",
            "sphere_friction",
            "sphere_restitution",
            "plane",
            "plane_friction",
            "plane_restitution",
        ):
            setattr(self.colliders, name, getattr(self, name))
        """All collider arrays in one struct, the form the kernels take."""

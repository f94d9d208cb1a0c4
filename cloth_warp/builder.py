"""Topology in numpy: grids and triangle meshes become particles and springs, then a :class:`Model`.

The builder is plain numpy; :meth:`ModelBuilder.finalize` moves everything onto a Warp device once. A
grid cloth gets structural springs between neighbours, shear springs along both diagonals of every cell
and bend springs between particles two apart (the spring set of Warp's own cloth benchmark). A triangle
mesh gets structural springs along its edges and a bend spring across every interior edge, joining the
two vertices opposite it. ``worlds`` copies of everything can be built at once (a batch); copies share
no particle, spring or collider.
"""

from __future__ import annotations

import heapq
import os

import numpy as np

from .bending import grid_bending_operator, mesh_bending_operator
from .errors import SceneError
from .material import MEMBRANE, NONE, SHEAR_MODULUS, TENSION, lumped_masses, slot_stiffness
from .membrane import rest_frames, triangle_uvs
from .model import BEND, SHEAR, STRETCH, ClothInfo, GridLayout, HandleInfo, MeshColliderInfo, Model
from .motion import Keyframes
from .scene import Cloth, MeshCollider, Plane, Scene, Sphere, check_mesh_arrays
from .usd.reading import read_usd_cloth_mesh, read_usd_mesh_samples

# ----------------------------------------------------------------------------------------------------
# Grids.


def grid_vertices(resolution, size, center, orientation: str) -> np.ndarray:
    """Particle positions [m] of a grid, shape (n0 * n1, 3); particle ``(i, j)`` has index ``j * n0 + i``."""
    n0, n1 = resolution
    u = (np.arange(n0) / (n0 - 1) - 0.5) * size[0]
    v = (np.arange(n1) / (n1 - 1) - 0.5) * size[1]
    uu, vv = np.meshgrid(u, v)  # shape (n1, n0): row j, column i
    pos = np.zeros((n1, n0, 3))
    pos[..., 0] = uu
    if orientation == "xz":
        pos[..., 2] = vv
    else:
        pos[..., 1] = vv
    return (pos + np.asarray(center, dtype=np.float64)).reshape(-1, 3)


def grid_triangles(resolution, orientation: str) -> np.ndarray:
    """Two triangles a cell, wound so that the normal is +y for ``xz`` and +z for ``xy``."""
    n0, n1 = resolution
    i, j = np.meshgrid(np.arange(n0 - 1), np.arange(n1 - 1))
    a = (j * n0 + i).ravel()
    b, c, d = a + 1, a + 1 + n0, a + n0  # (i+1, j), (i+1, j+1), (i, j+1)
    if orientation == "xz":
        tris = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])
    else:
        tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return tris.astype(np.int32)


def grid_springs(resolution, bend: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Spring index pairs, shape (s, 2), and their kind (STRETCH, SHEAR, BEND), shape (s,); without ``bend``,
    no bend springs (a material cloth bends through the bending operator instead)."""
    n0, n1 = resolution
    idx = np.arange(n0 * n1).reshape(n1, n0)
    pairs, kinds = [], []

    def add(p, q, kind):
        pairs.append(np.stack([p.ravel(), q.ravel()], 1))
        kinds.append(np.full(p.size, kind, np.int32))

    add(idx[:, :-1], idx[:, 1:], STRETCH)
    add(idx[:-1, :], idx[1:, :], STRETCH)
    add(idx[:-1, :-1], idx[1:, 1:], SHEAR)
    add(idx[:-1, 1:], idx[1:, :-1], SHEAR)
    if bend:
        add(idx[:, :-2], idx[:, 2:], BEND)
        add(idx[:-2, :], idx[2:, :], BEND)
    return np.concatenate(pairs).astype(np.int32), np.concatenate(kinds)


def grid_pins(resolution, pin) -> np.ndarray:
    """Indices of the pinned particles of a grid."""
    n0, n1 = resolution
    if isinstance(pin, str):
        ij = {
            "none": [],
            "corners": [(0, 0), (n0 - 1, 0), (0, n1 - 1), (n0 - 1, n1 - 1)],
            "top-corners": [(0, n1 - 1), (n0 - 1, n1 - 1)],
            "top-edge": [(i, n1 - 1) for i in range(n0)],
        }[pin]
    else:
        ij = pin
    return np.unique(np.array([j * n0 + i for i, j in ij], dtype=np.int64))


# ----------------------------------------------------------------------------------------------------
# Triangle meshes.


def mesh_springs(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Structural springs along the edges and bend springs across interior edges of a triangle mesh."""
    faces = np.asarray(faces, dtype=np.int64)
    # Each triangle's three edges, with the vertex opposite each.
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    opposite = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, opposite = key[order], opposite[order]
    first = np.ones(len(key), bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    structural = key[first]
    # An interior edge appears twice in a row after sorting: its two opposite vertices make a bend spring.
    twin = ~first
    bend = np.stack([opposite[np.flatnonzero(twin) - 1], opposite[twin]], 1)
    bend = bend[bend[:, 0] != bend[:, 1]]
    pairs = np.concatenate([structural, bend]).astype(np.int32)
    kinds = np.concatenate([np.full(len(structural), STRETCH, np.int32), np.full(len(bend), BEND, np.int32)])
    return pairs, kinds


def mesh_masses(vertices: np.ndarray, faces: np.ndarray, total: float) -> np.ndarray:
    """Lumped masses [kg]: each triangle's area share goes a third to each of its vertices."""
    v = vertices
    area = 0.5 * np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]), axis=1)
    lumped = np.zeros(len(v))
    for k in range(3):
        np.add.at(lumped, faces[:, k], area / 3.0)
    if np.any(lumped <= 0.0):
        raise SceneError("faces", f"vertex {int(np.flatnonzero(lumped <= 0)[0])} belongs to no triangle")
    return lumped * (total / lumped.sum())


# ----------------------------------------------------------------------------------------------------
# The builder.


def _cloth_geometry(cloth: Cloth, base_dir: str):
    """(rest vertices, triangles, pinned indices, grid resolution or None, UVs or None) of a cloth: a mesh read
    from USD brings its ``st`` laid out for its triangles (:attr:`ClothInfo.uvs`)."""
    if cloth.is_grid:
        x = grid_vertices(cloth.resolution, cloth.size, cloth.center, cloth.orientation)
        tris = grid_triangles(cloth.resolution, cloth.orientation)
        return x, tris, grid_pins(cloth.resolution, cloth.pin), cloth.resolution, None
    uvs = None
    if cloth.vertices is not None:
        x, tris = cloth.vertices, cloth.faces
    else:
        path = cloth.mesh if os.path.isabs(cloth.mesh) else os.path.join(base_dir, cloth.mesh)
        try:
            x, tris, uvs = read_usd_cloth_mesh(path, cloth.prim)
            x, tris = check_mesh_arrays(x, tris)
        except SceneError as err:
            raise err if err.field in ("mesh", "prim") else SceneError("mesh", f"{path!r}: {err}") from None
    if isinstance(cloth.pin, str) and cloth.pin != "none":
        raise SceneError("pin", f"{cloth.pin!r} applies to grid cloths; give vertex indices for a mesh")
    pinned = np.array([p[0] for p in cloth.pin] if not isinstance(cloth.pin, str) else [], dtype=np.int64)
    if len(pinned) and pinned.max() >= len(x):
        raise SceneError("pin", f"vertex {int(pinned.max())} is out of range (mesh has {len(x)})")
    return x, np.asarray(tris, np.int64), pinned, None, uvs


def structural_edges(x, tris, resolution) -> tuple[np.ndarray, np.ndarray]:
    """The edges strain limiting holds, shape (e, 2), and a colour for each, shape (e,): no two edges of a colour
    share a particle. A grid's are its neighbour springs in four colours (rows and columns, by parity); a mesh's
    its triangle edges, coloured greedily."""
    pairs, kinds = grid_springs(resolution, bend=False) if resolution is not None else mesh_springs(tris)
    pairs = pairs[kinds == STRETCH].astype(np.int64)
    if resolution is not None:
        # Particle (i, j) is j * n0 + i; a row edge joins (i, j) to (i + 1, j), a column edge (i, j) to (i, j + 1).
        n0 = resolution[0]
        first = pairs[:, 0]
        colour = np.where(pairs[:, 1] - first == 1, first % n0 % 2, 2 + first // n0 % 2)
        return pairs, colour.astype(np.int32)
    used = [set() for _ in range(len(x))]
    colour = np.zeros(len(pairs), np.int32)
    for k, (a, b) in enumerate(pairs):
        c = 0
        while c in used[a] or c in used[b]:
            c += 1
        colour[k] = c
        used[a].add(c)
        used[b].add(c)
    return pairs, colour


TETHERS = 4
"""Long-range tethers a free particle of a strain-limited, pinned grid cloth gets: to its nearest pins."""


def tethers(x, tris, resolution, pinned, limit_edges) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Long-range attachments (Kim, Chentanez and Mueller 2012) of a strain-limited cloth: (particle, pin, rest
    distance [m]), each particle with at most ``TETHERS`` of its nearest pins. A grid's rest shape is flat, so the
    distance in the rest shape is straight; a mesh's is the shortest path along its edges (never shorter than
    the true one, so a tether never asks for more than the edges' bound allows), to its one nearest pin."""
    free = np.setdiff1d(np.arange(len(x)), pinned)
    if len(pinned) == 0 or len(free) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    if resolution is not None:
        d = np.linalg.norm(x[free][:, None, :] - x[pinned][None, :, :], axis=2)
        k = min(TETHERS, len(pinned))
        near = np.argsort(d, axis=1, kind="stable")[:, :k]
        return np.repeat(free, k), pinned[near].ravel(), np.take_along_axis(d, near, axis=1).ravel()
    length = np.linalg.norm(x[limit_edges[:, 0]] - x[limit_edges[:, 1]], axis=1)
    neighbours = [[] for _ in range(len(x))]
    for (a, b), w in zip(limit_edges.tolist(), length.tolist(), strict=True):
        neighbours[a].append((b, w))
        neighbours[b].append((a, w))
    dist = np.full(len(x), np.inf)
    source = np.full(len(x), -1)
    heap = [(0.0, int(p), int(p)) for p in pinned]
    while heap:
        d0, v, src = heapq.heappop(heap)
        if d0 >= dist[v]:
            continue
        dist[v], source[v] = d0, src
        for u, w in neighbours[v]:
            if d0 + w < dist[u]:
                heapq.heappush(heap, (d0 + w, u, src))
    free = free[np.isfinite(dist[free])]
    return free, source[free], dist[free]


def _material_model(material, x, tris, resolution):
    """(spring pairs, their slot within the cloth, particle masses [kg], (slot moduli, slot factors)) of a
    cloth made of ``material`` (``cloth_warp.material`` derives the conversion)."""
    mass = lumped_masses(x, tris, material.density)
    if resolution is not None:
        pairs, kinds = grid_springs(resolution, bend=False)
        # The usual three slots (stretch, shear, bend): the grid layout reads them by kind; bend has no springs.
        return pairs, kinds, mass, (np.array([TENSION, SHEAR_MODULUS, NONE]), np.ones(3))
    pairs, kinds = mesh_springs(tris)
    pairs = pairs[kinds == STRETCH]  # edges only: the bending operator replaces the bend springs
    # Three slots: the membrane triangles' S and G (kernels/membrane.py), and the edges', which carry no force: they
    # are the cloth's topology for the solvers (spacing, colours, coarse grid) and its strain bounds' edges.
    slots = (np.array([MEMBRANE, SHEAR_MODULUS, NONE]), np.array([1.0, 1.0, 0.0]))
    return pairs, np.full(len(pairs), MESH_EDGE_SLOT, np.int32), mass, slots


MESH_MEMBRANE_SLOT, MESH_EDGE_SLOT = 0, 2
"""A mesh material cloth's slots: its membrane's ``S`` (``G`` the next), its edges' (no stiffness)."""


class ModelBuilder:
    """Accumulates cloths and colliders in numpy, then :meth:`finalize` makes a :class:`Model`."""

    def __init__(self):
        self.positions: list[np.ndarray] = []
        self.velocities: list[np.ndarray] = []
        self.masses: list[np.ndarray] = []
        self.radii: list[np.ndarray] = []
        self.springs: list[np.ndarray] = []
        self.spring_material: list[np.ndarray] = []
        self.material_ke: list[float] = []
        self.material_kd: list[float] = []
        self.cloths: list[ClothInfo] = []
        self.handles: list[HandleInfo] = []
        self.mesh_colliders: list[MeshColliderInfo] = []
        self.spheres: list[Sphere] = []
        self.planes: list[Plane] = []
        self.box = None
        self.particle_count = 0
        self.strain_edges: list[tuple] = []
        self.tethers: list[tuple] = []
        """Per strain-limited cloth: (particles, their pins, rest distances [m], max strain) (:func:`tethers`)."""
        """Per strain-limited cloth: (edge pairs from its first particle, colours, rest lengths [m], max strain)."""
        self.penalty_material: list[np.ndarray] = []
        self.force_springs: list[np.ndarray] = []
        self.membrane: list[tuple] = []
        """Per mesh material cloth: (triangles from particle 0, inverse rest edge matrices, rest areas, the material
        slot of its S) of its membrane (``cloth_warp.membrane``)."""
        self.bending: list[tuple] = []
        """Per material cloth: (first particle, cloth index, row offsets, neighbours, weights) of its bending
        operator (``cloth_warp.bending.bending_operator``)."""

    def add_cloth(self, cloth: Cloth, *, base_dir: str = ".") -> ClothInfo:
        """Adds a grid or mesh cloth and returns where it lives."""
        x, tris, pinned, resolution, uvs = _cloth_geometry(cloth, base_dir)
        start = self.particle_count
        material_start = len(self.material_ke)
        if cloth.material is None:
            pairs, kinds = grid_springs(resolution) if resolution else mesh_springs(tris)
            mass = np.full(len(x), cloth.mass / len(x)) if resolution else mesh_masses(x, tris, cloth.mass)
            slots = None
            for params in (cloth.stretch, cloth.shear, cloth.bend):
                self.material_ke.append(params.ke)
                self.material_kd.append(params.kd)
        else:
            pairs, kinds, mass, slots = _material_model(cloth.material, x, tris, resolution)
            ke = slot_stiffness(cloth.material, *slots)
            self.material_ke.extend(ke.tolist())
            self.material_kd.extend((cloth.material.damping * ke).tolist())
            self._add_bending(cloth, x, tris, start, len(self.cloths))
            if resolution is None:
                dinv, area = rest_frames(x, tris, triangle_uvs(uvs, tris))
                self.membrane.append((tris + start, dinv, area, material_start + MESH_MEMBRANE_SLOT))
        held = self._add_handles(cloth, x, resolution, start, mass)
        inv_mass = 1.0 / mass
        inv_mass[pinned] = 0.0
        inv_mass[held] = 0.0
        velocity = np.tile(np.asarray(cloth.velocity, np.float64), (len(x), 1))
        velocity[pinned] = 0.0
        velocity[held] = 0.0
        self.positions.append(np.asarray(x, np.float64))
        self.velocities.append(velocity)
        self.masses.append(inv_mass)
        self.radii.append(np.full(len(x), cloth.thickness))
        self.springs.append(pairs.astype(np.int64) + start)
        if cloth.max_strain is not None:
            edges, colour = structural_edges(x, tris, resolution)
            rest = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
            self.strain_edges.append((edges + start, colour, rest, float(cloth.max_strain)))
            particle, pin, length = tethers(x, tris, resolution, pinned, edges)
            self.tethers.append((particle + start, pin + start, length, float(cloth.max_strain)))
        self.spring_material.append(kinds + material_start)
        # The slot whose stiffness scales a strain bound's penalty along each spring: a mesh material cloth's edges
        # carry none, its membrane's S does.
        membrane = cloth.material is not None and resolution is None
        self.penalty_material.append(np.full(len(pairs), material_start) if membrane else kinds + material_start)
        self.force_springs.append(np.full(len(pairs), not membrane))
        info = ClothInfo(
            cloth.name,
            start,
            len(x),
            np.asarray(tris, np.int32),
            resolution,
            material_start,
            float(cloth.mass) if cloth.material is None else float(mass.sum()),
            material=cloth.material,
            slots=slots,
            uvs=None if uvs is None else (uvs[0], str(uvs[1])),
        )
        self.cloths.append(info)
        self.particle_count += len(x)
        return info

    def _add_handles(self, cloth: Cloth, x, resolution, start: int, mass) -> np.ndarray:
        """Records the cloth's handles (particles from ``start``); returns the held vertices (local)."""
        held = []
        for h, handle in enumerate(cloth.handles):
            if resolution is not None:
                local = np.array([j * resolution[0] + i for i, j in handle.vertices], np.int64)
            else:
                local = np.array([v[0] for v in handle.vertices], np.int64)
                bad = np.flatnonzero(local >= len(x))
                if len(bad):
                    raise SceneError(
                        f"handle[{h}].vertices[{int(bad[0])}]",
                        f"vertex {int(local[bad[0]])} is out of range (mesh has {len(x)})",
                    )
            rest = np.asarray(x, np.float64)[local]
            pivot = np.asarray(handle.pivot, np.float64) if handle.pivot is not None else rest.mean(axis=0)
            info = HandleInfo(
                cloth=cloth.name,
                cloth_index=len(self.cloths),
                name=handle.name,
                particles=local + start,
                rest=rest,
                pivot=pivot,
                keyframes=Keyframes(handle.keyframes) if handle.keyframes else None,
                release=handle.release,
                mass_fraction=np.asarray(mass, np.float64)[local] / float(np.sum(mass)),
            )
            self.handles.append(info)
            held.append(local)
        return np.concatenate(held) if held else np.zeros(0, np.int64)

    def add_mesh_collider(self, collider: MeshCollider, *, base_dir: str = ".") -> MeshColliderInfo:
        """Adds a triangle-mesh collider (read from its USD file, with its time-sampled points, or from arrays)."""
        name = collider.name or f"mesh_collider_{len(self.mesh_colliders)}"
        times, samples, source = np.zeros(0), None, None
        if collider.vertices is not None:
            vertices, faces = collider.vertices, collider.faces
        else:
            path = collider.file if os.path.isabs(collider.file) else os.path.join(base_dir, collider.file)
            try:
                vertices, faces, times, samples, prim, parent = read_usd_mesh_samples(path, collider.prim)
                vertices, faces = check_mesh_arrays(vertices, faces)
            except SceneError as err:
                field = "prim" if collider.prim is not None and err.field in ("mesh", "prim") else "file"
                raise SceneError(field, err.reason) from None
            source = (os.path.abspath(path), prim, parent)
        faces = np.asarray(faces, np.int32)
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        _, uses = np.unique(edges, axis=0, return_counts=True)
        two_sided = bool(np.any(uses != 2)) if collider.two_sided is None else collider.two_sided
        info = MeshColliderInfo(
            name=name,
            vertices=np.asarray(vertices, np.float64),
            faces=faces,
            two_sided=two_sided,
            spec=collider,
            times=np.asarray(times, np.float64),
            samples=samples,
            source=source,
            keyframes=Keyframes(collider.keyframes) if collider.keyframes else None,
        )
        self.mesh_colliders.append(info)
        return info

    def _add_bending(self, cloth: Cloth, x, tris, start: int, index: int):
        """The bending operator's rows of a material cloth (particles from ``start``): the Hessian energy on a
        grid, the hinges on a mesh (``cloth_warp.bending``)."""
        if cloth.is_grid:
            offsets, neighbor, weight = grid_bending_operator(cloth.resolution, cloth.size)
        else:
            offsets, neighbor, weight = mesh_bending_operator(x, tris)
        self.bending.append((start, index, offsets, neighbor + start, weight))

    def add_sphere(self, sphere: Sphere):
        self.spheres.append(sphere)

    def add_plane(self, plane: Plane):
        if self.box is not None:
            raise ValueError("add planes before the box: its six walls come last")
        self.planes.append(plane)

    def add_box(self, box):
        """Adds the six inward-facing walls of ``box`` (at most one box)."""
        if self.box is not None:
            raise ValueError("a model holds at most one box")
        self.planes.extend(box.planes())
        self.box = box

    @classmethod
    def from_scene(cls, scene: Scene) -> ModelBuilder:
        builder = cls()
        for i, cloth in enumerate(scene.cloths):
            try:
                builder.add_cloth(cloth, base_dir=scene.base_dir)
            except SceneError as err:
                raise err.under(f"cloth[{i}]") from None
        for sphere in scene.spheres:
            builder.add_sphere(sphere)
        for plane in scene.planes:
            builder.add_plane(plane)
        if scene.box is not None:
            builder.add_box(scene.box)
        for i, collider in enumerate(scene.mesh_colliders):
            try:
                builder.add_mesh_collider(collider, base_dir=scene.base_dir)
            except SceneError as err:
                raise err.under(f"mesh_collider[{i}]") from None
        return builder

    def finalize(self, device=None, *, worlds: int = 1) -> Model:
        """Moves the topology onto ``device`` as a :class:`~cloth_warp.model.Model` of ``worlds`` copies."""
        if self.particle_count == 0:
            raise SceneError("cloth", "the model has no particles")
        return Model(self, device=device, worlds=worlds, grid=self.grid_layout())

    def grid_layout(self) -> GridLayout | None:
        """The world's :class:`GridLayout` when it is exactly one grid cloth whose springs are those of
        ``grid_springs`` with one rest length and material per direction; else None."""
        if len(self.cloths) != 1 or self.cloths[0].resolution is None:
            return None
        n0, n1 = self.cloths[0].resolution
        q = self.positions[0]
        springs, material = self.springs[0], self.spring_material[0]
        bend = self.cloths[0].material is None  # a material grid has no bend springs
        pairs, _ = grid_springs((n0, n1), bend=bend)
        if len(pairs) != len(springs) or not np.array_equal(pairs, springs):
            return None
        rest = np.linalg.norm(q[springs[:, 0]] - q[springs[:, 1]], axis=1).astype(np.float32)
        # The direction classes, in the order grid_springs builds them.
        sizes = [n1 * (n0 - 1), (n1 - 1) * n0, (n1 - 1) * (n0 - 1), (n1 - 1) * (n0 - 1)]
        sizes += [n1 * (n0 - 2), (n1 - 2) * n0] if bend else [0, 0]
        bounds = np.concatenate([[0], np.cumsum(np.maximum(sizes, 0))])
        rests, materials = [], []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            r, m = rest[a:b], material[a:b]
            if b > a and (np.any(r != r[0]) or np.any(m != m[0])):
                return None
            rests.append(float(r[0]) if b > a else 0.0)
            materials.append(int(m[0]) if b > a else 0)
        kinds = []
        for classes in ((0, 1), (2, 3), (4, 5)):  # stretch, shear, bend
            used = {materials[c] for c in classes if sizes[c] > 0}
            if len(used) > 1:
                return None
            kinds.append(used.pop() if used else 0)
        return GridLayout(resolution=(n0, n1), rest=tuple(rests), material=tuple(kinds), bend_springs=bend)

"""Headless preview pictures (PNG, GIF) of a simulation, rendered by Warp on the simulation's device.

Frames come from a USD file written by cloth_warp (or any file with ``UsdGeom.Mesh`` and ``UsdGeom.Sphere``
prims), or straight from a running :class:`~cloth_warp.simulator.Simulator` (no USD round trip). The
camera frames the scene's bounds over all rendered frames. Several frames make a contact sheet in a PNG,
or an animation in a GIF that plays at the file's frame rate. Images are written with Pillow.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .colors import CLOTH_BACK, CLOTH_FRONT
from .errors import SceneError
from .kernels.render import Camera, Scene, Shading, render_samples, resolve_pixels
from .usd.reading import open_stage

CAMERAS = ("auto", "front", "side", "top")
FOV_DEGREES = 40.0


@dataclass
class Frames:
    """What to draw: one triangle set, per-frame points and sphere centres, static spheres radii and planes."""

    triangles: np.ndarray
    """Triangle vertex indices into each frame's points, shape (t, 3), int32."""
    points: list = field(default_factory=list)
    """Per frame: positions [m], shape (n, 3), float32."""
    sphere_radius: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    """Sphere radii [m], shape (s,), of every frame unless ``sphere_radii`` has a frame's own."""
    sphere_centers: list = field(default_factory=list)
    """Per frame: sphere centres [m], shape (s, 3)."""
    sphere_radii: list = field(default_factory=list)
    """Per frame: sphere radii [m], shape (s,), where they change over the frames (else empty)."""
    planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    """Planes ``(nx, ny, nz, d)`` with ``n . x = d``; drawn where the camera sees their free side."""
    fps: float = 24.0
    time_codes: list = field(default_factory=list)
    collider_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int32))
    """Mesh colliders' triangles into each frame's ``collider_points``, shape (t, 3), int32 (drawn grey)."""
    collider_points: list = field(default_factory=list)
    """Per frame: the mesh colliders' points [m] in world space, shape (n, 3), float32."""


def _look_at(eye, target, up_hint):
    forward = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up_hint)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(forward, (0.0, 0.0, -1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return forward, right, up


def make_camera(view: str, bounds_lo, bounds_hi, width: int, height: int):
    """A camera of ``view`` (auto, front, side, top) that frames the box ``[bounds_lo, bounds_hi]``."""
    if view not in CAMERAS:
        raise SceneError("camera", f"must be one of {', '.join(CAMERAS)}, got {view!r}")
    lo, hi = np.asarray(bounds_lo, np.float64), np.asarray(bounds_hi, np.float64)
    center = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 1e-3)
    aspect = width / height
    cam = Camera()
    cam.width, cam.height = width, height
    if view == "top":
        # Orthographic, looking down -y with +x to the right and -z up the image.
        forward, right, up = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
        cam.orthographic = 1
        cam.tan_half_fov = float(max(half[2], half[0] / aspect) * 1.05)
        eye = center + np.array([0.0, half[1] + 10.0 * max(half), 0.0])
    else:
        azimuth, elevation = {"auto": (35.0, 25.0), "front": (0.0, 15.0), "side": (90.0, 15.0)}[view]
        a, e = math.radians(azimuth), math.radians(elevation)
        direction = np.array([math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e)])
        tan_half = math.tan(math.radians(FOV_DEGREES) / 2.0)
        forward, right, up = _look_at(center + direction, center, (0.0, 1.0, 0.0))
        # The nearest eye on that line that sees all eight corners of the box: a corner at r from the
        # centre lies (r.right, r.up) off the axis at depth distance - r.direction, and must be within
        # tan_half (times the aspect across) of it. Tighter than fitting the bounding sphere, which leaves a
        # long row of batch copies small in the middle of the picture.
        rel = half * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])  # corners - centre
        need = np.maximum(np.abs(rel @ right) / (tan_half * aspect), np.abs(rel @ up) / tan_half) + rel @ direction
        distance = float(need.max()) * 1.05 + 1e-3
        eye = center + direction * distance
        cam.orthographic = 0
        cam.tan_half_fov = tan_half
    cam.eye = wp.vec3(*eye)
    cam.forward = wp.vec3(*forward)
    cam.right = wp.vec3(*right)
    cam.up = wp.vec3(*up)
    return cam


class Renderer:
    """Renders frames of one triangle set on a Warp device.

    Args:
        device: Warp device.
        width, height: image size in pixels.
        supersample: samples per pixel along each axis (anti-aliasing).
    """

    def __init__(self, device, width: int = 512, height: int = 512, *, supersample: int = 2):
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, int) or not 8 <= value <= 8192:
                raise SceneError("size", f"{name} must be an integer in [8, 8192], got {value!r}")
        self.device = wp.get_device(device)
        self.width, self.height, self.ss = width, height, supersample
        self.samples = wp.zeros((height * supersample, width * supersample), dtype=wp.vec3, device=self.device)
        self.image = wp.zeros((height, width, 3), dtype=wp.uint8, device=self.device)
        self._mesh = None
        self._collider = None

    def _refit(self, mesh, triangles, points):
        """``mesh`` (or a new one) holding ``points`` over ``triangles``."""
        d = self.device
        pts = (
            points
            if isinstance(points, wp.array)
            else wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=d)
        )
        if mesh is None or mesh.points.shape[0] != pts.shape[0]:
            indices = wp.array(np.ascontiguousarray(triangles, np.int32).ravel(), dtype=int, device=d)
            return wp.Mesh(points=wp.clone(pts), indices=indices)
        mesh.points.assign(pts)
        mesh.refit()
        return mesh

    def render(
        self,
        camera,
        triangles,
        points,
        sphere_centers,
        sphere_radius,
        planes,
        checker: float,
        collider_triangles=None,
        collider_points=None,
    ) -> np.ndarray:
        """One image, uint8 of shape (height, width, 3)."""
        d = self.device
        has_mesh = int(len(triangles) > 0)
        if has_mesh:
            self._mesh = self._refit(self._mesh, triangles, points)
        mesh_id = self._mesh.id if has_mesh else wp.uint64(0)
        has_collider = int(collider_triangles is not None and len(collider_triangles) > 0)
        if has_collider:
            self._collider = self._refit(self._collider, collider_triangles, collider_points)
        collider_id = self._collider.id if has_collider else wp.uint64(0)
        scene = Scene()
        scene.mesh, scene.has_mesh = mesh_id, has_mesh
        scene.collider, scene.has_collider = collider_id, has_collider
        scene.sphere_center = wp.array(np.asarray(sphere_centers, np.float32).reshape(-1, 3), dtype=wp.vec3, device=d)
        scene.sphere_radius = wp.array(np.asarray(sphere_radius, np.float32).reshape(-1), dtype=float, device=d)
        scene.plane = wp.array(np.asarray(planes, np.float32).reshape(-1, 4), dtype=wp.vec4, device=d)
        shading = Shading()
        shading.key_dir = wp.vec3(*(np.array([-0.45, -1.0, -0.35]) / np.linalg.norm([-0.45, -1.0, -0.35])))
        shading.fill_dir = wp.vec3(*(np.array([0.6, -0.3, 0.7]) / np.linalg.norm([0.6, -0.3, 0.7])))
        shading.cloth_front, shading.cloth_back = wp.vec3(*CLOTH_FRONT), wp.vec3(*CLOTH_BACK)
        shading.checker = float(checker)
        cam = camera
        cam.width, cam.height = self.width * self.ss, self.height * self.ss
        wp.launch(
            render_samples,
            dim=(self.height * self.ss, self.width * self.ss),
            inputs=[scene, cam, shading],
            outputs=[self.samples],
            device=d,
        )
        cam.width, cam.height = self.width, self.height
        wp.launch(
            resolve_pixels,
            dim=(self.height, self.width),
            inputs=[self.samples, self.ss],
            outputs=[self.image],
            device=d,
        )
        return self.image.numpy().copy()  # on the CPU numpy() is a view of the buffer the next frame reuses


def render_frames(frames: Frames, *, view: str = "auto", size=(512, 512), device=None, supersample: int = 2):
    """Renders every frame of ``frames`` with one camera that frames them all; a list of uint8 images."""
    width, height = size
    renderer = Renderer(device if device is not None else "cpu", width, height, supersample=supersample)
    lo = np.min([p.min(0) for p in frames.points], axis=0)
    hi = np.max([p.max(0) for p in frames.points], axis=0)
    for p in frames.collider_points:
        if len(p):
            lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
    for k, centers in enumerate(frames.sphere_centers):
        if len(centers):
            radius = _radii(frames, k)[:, None]
            lo = np.minimum(lo, (np.asarray(centers) - radius).min(0))
            hi = np.maximum(hi, (np.asarray(centers) + radius).max(0))
    camera = make_camera(view, lo, hi, width, height)
    checker = _checker_size(hi - lo)
    images = []
    for k, points in enumerate(frames.points):
        centers = frames.sphere_centers[k] if frames.sphere_centers else np.zeros((0, 3))
        colliders = frames.collider_points[k] if frames.collider_points else None
        images.append(
            renderer.render(
                camera,
                frames.triangles,
                points,
                centers,
                _radii(frames, k),
                frames.planes,
                checker,
                frames.collider_triangles,
                colliders,
            )
        )
    return images


def _radii(frames: Frames, k: int) -> np.ndarray:
    return np.asarray(frames.sphere_radii[k] if frames.sphere_radii else frames.sphere_radius, np.float32)


def _checker_size(extent) -> float:
    """Floor squares of a round size (1, 2 or 5 times a power of ten), about an eighth of the scene."""
    target = max(float(np.max(extent)), 1e-3) / 8.0
    decade = 10.0 ** math.floor(math.log10(target))
    return decade * min((1.0, 2.0, 5.0, 10.0), key=lambda m: abs(m * decade - target))


# ----------------------------------------------------------------------------------------------------
# Sources of frames.


def parse_frame_range(text: str | None, count: int) -> list[int]:
    """Indices selected by ``START:STOP:STEP`` (Python slice rules, STOP exclusive) or a single index."""
    if text is None:
        return list(range(count))
    try:
        if ":" in text:
            parts = [int(p) if p.strip() else None for p in text.split(":")]
            if len(parts) > 3 or (len(parts) == 3 and parts[2] == 0):
                raise ValueError
            selected = list(range(count))[slice(*parts)]
        else:
            index = int(text)
            selected = [list(range(count))[index]]
    except (ValueError, IndexError):
        raise SceneError("frames", f"{text!r} is not START:STOP:STEP or a frame index within 0..{count - 1}") from None
    if not selected:
        raise SceneError("frames", f"{text!r} selects no frame of the {count} in the file")
    return selected


def load_usd_frames(path: str, frames: str | None = None, copy: int | None = None) -> Frames:
    """Reads meshes (with their time samples), spheres and cloth_warp's planes from a USD file.

    Raises SceneError (field ``input``) for a file that is missing, not USD, a value-clip file without its
    companion files, or that holds no mesh with points to draw.
    """
    from pxr import UsdGeom

    if not os.path.isfile(path):
        raise SceneError("input", f"no such file: {path!r}")
    stage = open_stage(path, "input")
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    codes = [float(t) for t in range(int(math.floor(start)), int(math.floor(end)) + 1)] if end >= start else [0.0]
    selected = [codes[i] for i in parse_frame_range(frames, len(codes))]
    root = f"/World/copy_{copy:04d}" if copy is not None else None
    if copy is not None and not stage.GetPrimAtPath(root):
        raise SceneError("copy", f"{path!r} has no batch copy {copy} ({root})")

    cache = UsdGeom.XformCache(selected[0])
    meshes, spheres, planes, empty, colliders = _collect_prims(stage, root, cache, selected[0])
    if not meshes and not empty:
        raise SceneError("input", f"{path!r} contains no UsdGeom.Mesh to render")
    if not meshes:
        raise SceneError(
            "input",
            f"{path!r} contains only meshes without points ({empty[0].GetPath()}) at time code {selected[0]:g}: "
            "nothing to render",
        )

    tris, counts = _triangles(meshes, selected[0], path)
    collider_tris, collider_counts = _triangles(colliders, selected[0], path)
    result = Frames(
        triangles=tris,
        planes=np.asarray(planes, np.float32).reshape(-1, 4),
        fps=float(stage.GetTimeCodesPerSecond()),
        time_codes=selected,
        collider_triangles=collider_tris,
    )
    radii = []
    for t in selected:
        cache.SetTime(t)
        result.points.append(_world_points(meshes, counts, cache, t, path, selected[0]))
        if colliders:
            result.collider_points.append(_world_points(colliders, collider_counts, cache, t, path, selected[0]))
        result.sphere_centers.append(
            np.array(
                [np.array(cache.GetLocalToWorldTransform(s.GetPrim()))[3, :3] for s in spheres], np.float32
            ).reshape(-1, 3)
        )
        radii.append(np.array([float(s.GetRadiusAttr().Get(t)) for s in spheres], np.float32))
    result.sphere_radius = radii[0]
    if any(not np.array_equal(r, radii[0]) for r in radii):
        result.sphere_radii = radii
    return result


def _triangles(meshes, t0, path):
    """The fan triangulation of ``meshes`` (UsdGeom.Mesh) as one triangle set, and their point counts at ``t0``."""
    tris, counts, offset = [], [], 0
    for mesh in meshes:
        fvc = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
        n = len(mesh.GetPointsAttr().Get(t0) or [])
        if fvc.sum() != len(fvi) or (len(fvi) and (fvi.min() < 0 or fvi.max() >= n)):
            raise SceneError(
                "input", f"mesh {mesh.GetPath()} in {path!r} has face indices that do not fit its {n} points"
            )
        starts = np.concatenate([[0], np.cumsum(fvc)[:-1]]) if len(fvc) else np.zeros(0, np.int64)
        for s, c in zip(starts, fvc, strict=True):
            k = np.arange(1, c - 1)
            tris.append(np.stack([np.full(len(k), fvi[s]), fvi[s + k], fvi[s + k + 1]], 1) + offset)
        counts.append(n)
        offset += n
    return (np.concatenate(tris).astype(np.int32) if tris else np.zeros((0, 3), np.int32)), counts


def _world_points(meshes, counts, cache, t, path, t0) -> np.ndarray:
    """The points of ``meshes`` at time code ``t`` in world space, float32 (n, 3); each must have its ``counts``."""
    pts = []
    for mesh, n in zip(meshes, counts, strict=True):
        p = mesh.GetPointsAttr().Get(t)
        if p is None or len(p) != n:
            raise SceneError(
                "input",
                f"mesh {mesh.GetPath()} in {path!r} has {0 if p is None else len(p)} points at time code {t:g}, "
                f"{n} at {t0:g}",
            )
        m = np.array(cache.GetLocalToWorldTransform(mesh.GetPrim()))
        pts.append(np.asarray(p, np.float64).reshape(-1, 3) @ m[:3, :3] + m[3, :3])
    return np.concatenate(pts).astype(np.float32)


def _collect_prims(stage, root, cache, t0):
    """(meshes with points at ``t0``, spheres, planes (nx, ny, nz, d) in world space, meshes without points, mesh
    colliders) of ``stage``, only batch copy ``root``'s when given (shared prims too)."""
    from pxr import UsdGeom

    meshes, spheres, planes, empty, colliders = [], [], [], [], []
    for prim in stage.Traverse():
        if root is not None and not str(prim.GetPath()).startswith(root + "/") and "copy_" in str(prim.GetPath()):
            continue
        role = prim.GetCustomDataByKey("cloth_warp:role")
        # Planes and boxes are stored in their prim's space: a batch copy's are moved with it.
        to_world = np.array(cache.GetLocalToWorldTransform(prim)) if role in ("plane", "box") else None
        if prim.IsA(UsdGeom.Mesh):
            if role == "plane":
                planes.append(_moved_plane(prim.GetCustomDataByKey("cloth_warp:plane"), to_world))
            elif role == "mesh_collider":
                colliders.append(UsdGeom.Mesh(prim))
            elif role != "box":
                mesh = UsdGeom.Mesh(prim)
                (meshes if len(mesh.GetPointsAttr().Get(t0) or []) else empty).append(mesh)
        elif prim.IsA(UsdGeom.Sphere):
            spheres.append(UsdGeom.Sphere(prim))
        if role == "box":
            lo = np.asarray(prim.GetCustomDataByKey("cloth_warp:box_min"), np.float32)
            hi = np.asarray(prim.GetCustomDataByKey("cloth_warp:box_max"), np.float32)
            for axis in range(3):
                for sign, corner in ((1.0, lo), (-1.0, hi)):
                    n = np.zeros(3, np.float32)
                    n[axis] = sign
                    planes.append(_moved_plane((*n, sign * corner[axis]), to_world))
    return meshes, spheres, planes, empty, colliders


def _moved_plane(plane, to_world) -> np.ndarray:
    """A plane ``(nx, ny, nz, d)`` (``n . x = d``) of a prim's space in world space (``to_world``: USD's row-vector
    4x4 matrix, rigid)."""
    n, d = np.asarray(plane[:3], np.float64), float(plane[3])
    if to_world is None:
        return np.array([*n, d], np.float32)
    n_world = n @ to_world[:3, :3]
    n_world /= np.linalg.norm(n_world)
    return np.array([*n_world, d + float(np.dot(n_world, to_world[3, :3]))], np.float32)


def frames_from_simulator(sim) -> Frames:
    """An empty :class:`Frames` for ``sim``'s model; :func:`capture_frame` appends its current state."""
    m = sim.model
    tris = []
    for w in range(m.world_count):
        for c in m.cloths:
            tris.append(c.triangles + w * m.particles_per_world + c.particle_start)
    planes = [(*p.normal, float(np.dot(p.normal, p.point))) for p in m.planes]
    collider_tris, offset = [], 0
    for _w in range(m.world_count):
        for info in m.mesh_colliders:
            collider_tris.append(info.faces + offset)
            offset += len(info.vertices)
    return Frames(
        triangles=np.concatenate(tris).astype(np.int32),
        sphere_radius=_sim_radii(sim),
        planes=np.asarray(planes, np.float32).reshape(-1, 4),
        fps=sim.fps,
        collider_triangles=np.concatenate(collider_tris).astype(np.int32)
        if collider_tris
        else np.zeros((0, 3), np.int32),
    )


def _sim_radii(sim) -> np.ndarray:
    """The radii of every world's spheres as the simulator's control has them now, shape (worlds * spheres,)."""
    return np.array([s.radius for world in sim.control.spheres for s in world], np.float32)


def capture_frame(frames: Frames, sim, spacing=(0.0, 0.0, 0.0)):
    """Appends the simulator's current positions (with batch copies offset by ``spacing``) to ``frames``."""
    m = sim.model
    offsets = np.repeat(np.arange(m.world_count)[:, None] * np.asarray(spacing, np.float32), m.particles_per_world, 0)
    frames.points.append((sim.positions().reshape(-1, 3) + offsets).astype(np.float32))
    if m.mesh_colliders:
        meshes = sim.control.meshes
        frames.collider_points.append(
            np.concatenate(
                [
                    meshes.world_points(w, k, sim.time) + w * np.asarray(spacing)
                    for w in range(m.world_count)
                    for k in range(meshes.count)
                ]
            ).astype(np.float32)
        )
    centers = [np.asarray(c) + w * np.asarray(spacing) for w in range(m.world_count) for c in sim.sphere_centers(w)]
    frames.sphere_centers.append(np.asarray(centers, np.float32).reshape(-1, 3))
    # Radii changed live (Simulator.set) get a list per frame from the frame they change on.
    radii = _sim_radii(sim)
    if frames.sphere_radii or not np.array_equal(radii, frames.sphere_radius):
        if not frames.sphere_radii:
            frames.sphere_radii = [frames.sphere_radius.copy() for _ in frames.time_codes]
        frames.sphere_radii.append(radii)
    frames.time_codes.append(sim.frame)


# ----------------------------------------------------------------------------------------------------
# Output.


def check_image_path(path, field: str = "out") -> str:
    """Validates an image output path (``.png`` or ``.gif`` in an existing folder); errors name ``field``."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".png", ".gif"):
        raise SceneError(field, f"unsupported image extension {ext or '(none)'!r} in {path!r}; use .png or .gif")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SceneError(field, f"folder {os.path.dirname(path) or '.'!r} of {path!r} does not exist")
    return path


def contact_sheet(images: list[np.ndarray], labels=None) -> np.ndarray:
    """Images in a grid of about square shape, 4 px apart on white."""
    if len(images) == 1:
        return images[0]
    cols = math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / cols)
    h, w, _ = images[0].shape
    gap = 4
    sheet = np.full((rows * h + (rows + 1) * gap, cols * w + (cols + 1) * gap, 3), 255, np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, cols)
        sheet[gap + r * (h + gap) : gap + r * (h + gap) + h, gap + c * (w + gap) : gap + c * (w + gap) + w] = img
    return sheet


def write_images(path: str, images: list[np.ndarray], fps: float) -> int:
    """A PNG (one image, or a contact sheet of several) or an animated GIF at ``fps``; written atomically.
    Returns the frames in the file (a GIF above 50 fps keeps every k-th: see below)."""
    from PIL import Image

    ext = os.path.splitext(path)[1].lower()
    folder, base = os.path.split(os.path.abspath(path))
    tmp = os.path.join(folder, f".{base}.tmp{os.getpid()}{ext}")
    try:
        if ext == ".png":
            Image.fromarray(contact_sheet(images)).save(tmp, format="PNG")
            written = len(images)
        else:
            # GIF delays are whole centiseconds, and players show delays under 2 cs as 10 cs: above 50 fps
            # every k-th frame is kept, and the delays alternate (e.g. 3, 3, 4 cs) so that the animation
            # keeps the file's frame rate on average.
            step = max(1, math.ceil(fps / 50.0))
            kept = images[::step]
            ticks = [round(k * step * 100.0 / fps) for k in range(len(kept) + 1)]
            durations = [10 * max(2, b - a) for a, b in zip(ticks, ticks[1:], strict=False)]
            pil = [Image.fromarray(img).convert("P", palette=Image.Palette.ADAPTIVE, colors=255) for img in kept]
            pil[0].save(tmp, format="GIF", save_all=True, append_images=pil[1:], duration=durations, loop=0)
            written = len(kept)
        os.replace(tmp, path)
        return written
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)

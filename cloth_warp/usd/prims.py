"""The prims of an output file that are not sampled per frame: stage metadata, each cloth's topology, UVs and
material, the spheres' defaults, the planes and the box, and the mesh colliders (prototypes and their copies).

:class:`~cloth_warp.usd.writer.UsdWriter` calls :func:`define_static` when it closes a file; the functions read the
writer's model, paths and the collider values it has gathered from the frames.
"""

from __future__ import annotations

import os

import numpy as np

from cloth_warp.colors import CLOTH_BACK, CLOTH_FRONT

from .authoring import NEVER, extent, prim_name

# Half-size [m] of the quad that draws an infinite plane.
PLANE_DRAW_SIZE = 5.0
# UsdPreviewSurface roughness of the cloth material (matte fabric).
CLOTH_ROUGHNESS = 0.8

PROTOTYPES = "/ColliderPrototypes"
"""Where mesh colliders' geometry is written once (a class prim: not drawn, referenced by each copy's collider)."""


def collider_paths(model, roots) -> list[list[str]]:
    """Per world (its root prim), its mesh colliders' Xform paths (the mesh is the child ``mesh``)."""
    return [[f"{root}/{prim_name(info.name)}" for info in model.mesh_colliders] for root in roots]


def prim_paths(model, first_copy: int = 0, batch_copies: int | None = None):
    """``(roots, mesh paths, sphere paths)``: per world its root prim (``/World``, or ``/World/copy_NNNN`` in a
    batch), its cloths' mesh paths and its spheres' paths. World ``w`` is copy ``first_copy + w`` of a batch of
    ``batch_copies`` (default: the model's own worlds)."""
    batched = (model.world_count if batch_copies is None else batch_copies) > 1
    roots = [f"/World/copy_{first_copy + w:04d}" if batched else "/World" for w in range(model.world_count)]
    meshes = [[f"{root}/{prim_name(c.name)}" for c in model.cloths] for root in roots]
    spheres = [[f"{root}/sphere_{k}" for k in range(model.spheres_per_world)] for root in roots]
    return roots, meshes, spheres


def grid_uvs(resolution) -> np.ndarray:
    """Texture coordinates of a grid cloth in [0, 1]: particle ``(i, j)`` (index ``j * n0 + i``) gets
    ``(i / (n0 - 1), j / (n1 - 1))``; shape (n0 * n1, 2), float32."""
    n0, n1 = resolution
    u, v = np.meshgrid(np.arange(n0) / (n0 - 1), np.arange(n1) / (n1 - 1))
    return np.stack([u.ravel(), v.ravel()], 1).astype(np.float32)


def plane_worlds(writer) -> list[int]:
    """The worlds whose planes and box are written: [0] when every copy has the same, else all."""

    def geometry(planes):
        return [(tuple(p.point), tuple(p.normal)) for p in planes]

    first = geometry(writer.planes[0])
    return [0] if all(geometry(p) == first for p in writer.planes[1:]) else list(range(writer.model.world_count))


def define_static(writer, stage, *, defaults: bool):
    """Topology, UVs, materials, colliders and stage metadata: what is not sampled per frame. With
    ``defaults`` (a flat file) a sampled sphere also gets its first value as default; in a stitched clip
    file a default would hide the clips' samples (the manifest holds it instead)."""
    from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

    m = writer.model
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(writer.fps)
    stage.SetFramesPerSecond(writer.fps)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Looks")
    materials = []
    for c in m.cloths:
        # UsdPreviewSurface has one colour for both sides: the front one; the back one (the preview's) is
        # kept on the material's interface for pipelines that shade the two sides apart.
        material = UsdShade.Material.Define(stage, f"/World/Looks/{prim_name(c.name)}")
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/{prim_name(c.name)}/PreviewSurface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*CLOTH_FRONT))
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(CLOTH_ROUGHNESS)
        shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
        material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        material.CreateInput("frontColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*CLOTH_FRONT))
        material.CreateInput("backColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*CLOTH_BACK))
        materials.append(material)
    colors = [(0.85, 0.25, 0.2), (0.2, 0.45, 0.85), (0.9, 0.7, 0.2), (0.3, 0.7, 0.35)]
    # A grid's UVs are its grid coordinates; a mesh cloth's were read with it (ClothInfo.uvs), or it has none.
    uvs = [(grid_uvs(c.resolution), UsdGeom.Tokens.vertex) if c.resolution is not None else c.uvs for c in m.cloths]
    for w in range(m.world_count):
        if writer.batch_copies > 1:
            xf = UsdGeom.Xform.Define(stage, writer.roots[w])
            xf.AddTranslateOp().Set(Gf.Vec3d(*(writer.spacing * (writer.first_copy + w))))
        for k, c in enumerate(m.cloths):
            mesh = UsdGeom.Mesh.Define(stage, writer.mesh_paths[w][k])
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(c.triangles), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(c.triangles.ravel(), np.int32)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateDoubleSidedAttr(True)
            mesh.CreateDisplayColorAttr([Gf.Vec3f(*colors[k % len(colors)])])
            if uvs[k] is not None:
                values, interpolation = uvs[k]
                st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
                st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(values, np.float32)))
            UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(materials[k])
            mesh.GetPrim().SetCustomDataByKey("cloth_warp:role", "cloth")
        for k in range(m.spheres_per_world):
            sphere = UsdGeom.Sphere.Define(stage, writer.sphere_paths[w][k])
            sphere.CreateDisplayColorAttr([Gf.Vec3f(0.6, 0.6, 0.65)])
            op = sphere.AddTranslateOp()
            r = float(writer._first_radii[w, k])
            if writer.radius_from[w, k] == NEVER or defaults:
                sphere.CreateRadiusAttr(r)
                sphere.CreateExtentAttr([Gf.Vec3f(-r, -r, -r), Gf.Vec3f(r, r, r)])
            if writer.center_from[w, k] == NEVER or defaults:
                op.Set(Gf.Vec3d(*map(float, writer._first_centers[w, k])))
    walls = 6 if m.box is not None else 0
    worlds = plane_worlds(writer)
    for w in worlds:
        root = "/World" if worlds == [0] else writer.roots[w]
        planes = writer.planes[w]
        for k, p in enumerate(planes[: len(planes) - walls]):
            define_plane(stage, f"{root}/plane_{k}", p)
        if m.box is not None:
            define_box(stage, f"{root}/box", planes[len(planes) - walls :])
    define_mesh_colliders(writer, stage)


def define_mesh_colliders(writer, stage):
    """The mesh colliders: each one's geometry once under ``PROTOTYPES``, each copy's Xform referencing it with
    its pose (written once where it never changes, else sampled at every frame written: a rigid motion)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    m = writer.model
    if not m.mesh_colliders:
        return
    stage.CreateClassPrim(PROTOTYPES)
    protos = []
    for info in m.mesh_colliders:
        path = f"{PROTOTYPES}/{prim_name(info.name)}"
        protos.append(path)
        UsdGeom.Xform.Define(stage, path)  # no ops of its own: each copy's prim puts its pose there
        if info.source is not None and info.animated:
            # The file's own animated points, by reference (USD retimes them to this file's time codes), under
            # the transform of the prim's parents there.
            file, prim, parent = info.source
            xf = UsdGeom.Xform.Define(stage, f"{path}/parent")
            xf.AddTransformOp().Set(Gf.Matrix4d(parent.tolist()))
            mesh_prim = stage.DefinePrim(f"{path}/parent/mesh")
            rel = os.path.relpath(file, os.path.dirname(os.path.abspath(writer.path))).replace(os.sep, "/")
            mesh_prim.GetReferences().AddReference(rel, prim)
        else:
            mesh = UsdGeom.Mesh.Define(stage, f"{path}/mesh")
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(info.faces), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(info.faces.ravel())))
            points = np.ascontiguousarray(info.vertices, np.float32)
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
            mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(Vt.Vec3fArray.FromNumpy(points)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh_prim = mesh.GetPrim()
        mesh_prim.SetCustomDataByKey("cloth_warp:role", "mesh_collider")
        UsdGeom.Gprim(mesh_prim).CreateDisplayColorAttr([Gf.Vec3f(0.62, 0.62, 0.66)])
    times = sorted(t for t in writer._mesh_poses if writer.first_time <= t <= writer.last_time)
    recorded = {t: writer._mesh_poses[t] for t in times}
    codes = list(range(writer.first_time, writer.last_time + 1))
    poses = np.stack([recorded[t] if t in recorded else writer._poses_at(t) for t in codes])
    for w in range(m.world_count):
        for k in range(len(m.mesh_colliders)):
            xf = UsdGeom.Xform.Define(stage, writer.collider_paths[w][k])
            xf.GetPrim().GetReferences().AddInternalReference(Sdf.Path(protos[k]))
            translate = xf.AddTranslateOp(opSuffix="pose")
            orient = xf.AddOrientOp(opSuffix="pose")
            series = poses[:, w, k]
            if np.all(series == series[0]):
                translate.Set(Gf.Vec3d(*series[0, :3]))
                orient.Set(Gf.Quatf(float(series[0, 6]), *map(float, series[0, 3:6])))
                continue
            for code, pose in zip(codes, series, strict=True):
                translate.Set(Gf.Vec3d(*pose[:3]), Usd.TimeCode(code))
                orient.Set(Gf.Quatf(float(pose[6]), *map(float, pose[3:6])), Usd.TimeCode(code))


def define_plane(stage, path, plane):
    """An infinite plane, drawn as a quad of ``PLANE_DRAW_SIZE`` wound so that its normal is the plane's."""
    from pxr import Gf, UsdGeom, Vt

    n = np.asarray(plane.normal)
    p0 = np.asarray(plane.point)
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    s = PLANE_DRAW_SIZE
    corners = np.array([p0 + s * (a * t1 + b * t2) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))], np.float32)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(corners))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(extent(corners)))
    mesh.CreateFaceVertexCountsAttr([4])
    # Wound so that the face normal is the plane normal.
    order = [0, 1, 2, 3] if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) > 0 else [0, 3, 2, 1]
    mesh.CreateFaceVertexIndicesAttr(order)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDisplayColorAttr([Gf.Vec3f(0.75, 0.75, 0.7)])
    # The infinite plane behind the drawn quad (in the prim's space), for renderers that know it
    # (cloth-warp render).
    mesh.GetPrim().SetCustomDataByKey("cloth_warp:role", "plane")
    mesh.GetPrim().SetCustomDataByKey("cloth_warp:plane", Gf.Vec4f(*map(float, n), float(np.dot(n, p0))))


def define_box(stage, path, walls):
    """The box as one mesh of six quads wound inward: viewers that cull back faces show its inside.
    ``walls``: its six planes (``Box.planes`` order: per axis the min wall, then the max wall)."""
    from pxr import Gf, UsdGeom, Vt

    lo = np.array([walls[2 * a].point[a] for a in range(3)], np.float32)
    hi = np.array([walls[2 * a + 1].point[a] for a in range(3)], np.float32)
    corners = np.array([[(hi if (c >> a) & 1 else lo)[a] for a in range(3)] for c in range(8)], np.float32)
    # Corner c has bit a set when it sits at max along axis a. Each face is listed counter-clockwise
    # as seen from inside the box.
    faces = [[0, 2, 6, 4], [1, 5, 7, 3], [0, 4, 5, 1], [2, 3, 7, 6], [0, 1, 3, 2], [4, 6, 7, 5]]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(corners))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(extent(corners)))
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(False)
    mesh.CreateDisplayColorAttr([Gf.Vec3f(0.75, 0.75, 0.7)])
    mesh.GetPrim().SetCustomDataByKey("cloth_warp:role", "box")
    mesh.GetPrim().SetCustomDataByKey("cloth_warp:box_min", Gf.Vec3f(*lo.tolist()))
    mesh.GetPrim().SetCustomDataByKey("cloth_warp:box_max", Gf.Vec3f(*hi.tolist()))

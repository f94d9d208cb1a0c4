"""Reading USD files: a stage opened with its value-clip companions checked, the builder's meshes (a cloth's with
its UVs laid out for the triangles the builder makes of it, a collider's with its animation). The one module that
the builder, the writer's join and the renderer read USD through."""

from __future__ import annotations

import os

import numpy as np

from cloth_warp.errors import SceneError


def open_stage(path: str, field: str):
    """Opens a USD file for reading; a value-clip file whose companions are missing, or a file USD cannot
    read, is a SceneError naming ``field`` (checked before USD composes it, so USD prints no warnings)."""
    from pxr import Sdf, Usd

    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Exception:  # noqa: BLE001 - pxr raises its own error types
        layer = None
    if layer is None:
        raise SceneError(field, f"cannot open {path!r} as USD")
    missing = missing_companions(layer)
    if missing:
        raise SceneError(
            field,
            f"{path!r} is a value-clip file whose companion files are missing ({', '.join(missing[:3])}"
            + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
            + "): keep the .topology, .manifest and .clips/ files beside it",
        )
    try:
        stage = Usd.Stage.Open(layer)
    except Exception:  # noqa: BLE001
        stage = None
    if stage is None:
        raise SceneError(field, f"cannot open {path!r} as USD")
    return stage


def missing_companions(layer) -> list[str]:
    """The sublayers, clip manifests and clip layers that ``layer`` names but that are not on disk (relative to
    the layer's folder), as written in the layer."""
    folder = os.path.dirname(layer.realPath or "")
    named = list(layer.subLayerPaths)

    def visit(spec):
        clips = spec.GetInfo("clips") if spec.HasInfo("clips") else {}
        for clip_set in dict(clips).values():
            clip_set = dict(clip_set)
            if clip_set.get("manifestAssetPath"):
                named.append(clip_set["manifestAssetPath"].path)
            named.extend(a.path for a in clip_set.get("assetPaths", []))
        for child in spec.nameChildren:
            visit(child)

    for root in layer.rootPrims:
        visit(root)
    missing = []
    for name in named:
        if not name or "://" in name or name.startswith("anon:"):
            continue
        full = name if os.path.isabs(name) else os.path.join(folder, name)
        if not os.path.exists(full):
            missing.append(name)
    return missing


# ----------------------------------------------------------------------------------------------------
# Meshes for the builder.


def _mesh_prim(path: str, prim_path: str | None):
    """The stage of ``path`` and its ``UsdGeom.Mesh`` at ``prim_path`` (default: the first one)."""
    from pxr import Tf, Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException:
        stage = None
    if stage is None:
        raise SceneError("mesh", f"cannot open USD file {path!r}")
    if prim_path is not None:
        prim = stage.GetPrimAtPath(prim_path) if prim_path.startswith("/") else None
        if prim is None or not prim.IsValid() or not prim.IsA(UsdGeom.Mesh):
            raise SceneError("prim", f"{prim_path!r} is not a UsdGeom.Mesh in {path!r}")
    else:
        prim = next((p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)), None)
        if prim is None:
            raise SceneError("mesh", f"{path!r} contains no UsdGeom.Mesh")
    return stage, prim


def _mesh_faces(prim, path: str, points: int) -> np.ndarray:
    """The triangles of a mesh prim with ``points`` points (polygons split into fans)."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    if len(counts) == 0:
        raise SceneError("mesh", f"mesh {prim.GetPath()} in {path!r} has no faces")
    if points < 3:
        have = "no points" if points == 0 else f"only {points} point{'s' if points > 1 else ''}"
        raise SceneError(
            "mesh", f"mesh {prim.GetPath()} in {path!r} has {len(counts)} face(s) but {have}: a triangle needs 3"
        )
    if np.any(counts < 3):
        bad = int(np.flatnonzero(counts < 3)[0])
        raise SceneError(
            "mesh", f"face {bad} of {prim.GetPath()} has {counts[bad]} vertices and cannot be triangulated"
        )
    if counts.sum() != len(indices) or indices.min() < 0 or indices.max() >= points:
        raise SceneError("mesh", f"mesh {prim.GetPath()} in {path!r} has inconsistent face indices")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [
        np.stack(
            [
                indices[s + np.zeros(c - 2, np.int64)],
                indices[s + 1 + np.arange(c - 2)],
                indices[s + 2 + np.arange(c - 2)],
            ],
            1,
        )
        for s, c in zip(starts, counts, strict=True)
    ]
    return np.concatenate(tris)


def _mesh_uvs(prim, points: int):
    """The ``primvars:st`` of a ``UsdGeom.Mesh`` prim of ``points`` points, laid out for the triangles
    :func:`_mesh_faces` makes of it: ``(values (k, 2) float32, interpolation)``, or None when the mesh has no ``st``
    (or one whose size does not match its interpolation). Face-varying values are re-ordered for the fan
    triangulation of each polygon, uniform ones repeated for each triangle of a polygon."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    if not primvar or not primvar.HasValue():
        return None
    values = primvar.ComputeFlattened()
    if values is None:
        return None
    values = np.asarray(values, np.float32).reshape(-1, 2)
    interpolation = primvar.GetInterpolation()
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    if interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return (values, UsdGeom.Tokens.vertex) if len(values) == points else None
    if interpolation == UsdGeom.Tokens.constant:
        return (values[:1], UsdGeom.Tokens.constant) if len(values) else None
    if interpolation == UsdGeom.Tokens.uniform:
        if len(values) != len(counts):
            return None
        return np.repeat(values, np.maximum(counts - 2, 0), axis=0), UsdGeom.Tokens.uniform
    if interpolation == UsdGeom.Tokens.faceVarying:
        if len(values) != counts.sum():
            return None
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        corners = [
            np.stack([np.full(c - 2, s), s + 1 + np.arange(c - 2), s + 2 + np.arange(c - 2)], 1)
            for s, c in zip(starts, counts, strict=True)
            if c >= 3
        ]
        return values[np.concatenate(corners).ravel()], UsdGeom.Tokens.faceVarying
    return None


def _world_points(prim, time) -> np.ndarray:
    """A mesh prim's points at USD time ``time`` in world space, float64 (n, 3)."""
    from pxr import UsdGeom

    points = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(time) or [], dtype=np.float64).reshape(-1, 3)
    xform = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    return points @ xform[:3, :3] + xform[3, :3]


def read_usd_mesh(path: str, prim_path: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (in world space) and triangles of a ``UsdGeom.Mesh`` in a USD file.

    Polygons are split into fans of triangles. Raises :class:`SceneError` when the file cannot be opened,
    holds no mesh, or has faces of fewer than three vertices.
    """
    _, prim = _mesh_prim(path, prim_path)
    return _rest_mesh(prim, path)


def read_usd_cloth_mesh(path: str, prim_path: str | None = None):
    """What the builder reads of a mesh cloth's file, opened once: :func:`read_usd_mesh`'s vertices and triangles,
    and the mesh's UVs laid out for those triangles (``(values, interpolation)`` or None: :func:`_mesh_uvs`)."""
    _, prim = _mesh_prim(path, prim_path)
    points, faces = _rest_mesh(prim, path)
    return points, faces, _mesh_uvs(prim, len(points))


def _rest_mesh(prim, path: str) -> tuple[np.ndarray, np.ndarray]:
    """A mesh prim's world points at the default time and its triangles."""
    from pxr import Usd

    points = _world_points(prim, Usd.TimeCode.Default())
    return points, _mesh_faces(prim, path, len(points))


def read_usd_mesh_samples(path: str, prim_path: str | None = None):
    """A ``UsdGeom.Mesh`` with its animation: ``(rest points (n, 3), triangles (m, 3), sample times [s] (k,),
    world points at each (k, n, 3), prim path, its parent's local-to-world matrix (4 x 4, USD's row-vector
    convention))``; k = 0 when its points are not time-sampled (the rest points are then the default's, else the
    only sample's). Sample times are the time codes over the file's time codes per second."""
    from pxr import Usd, UsdGeom

    stage, prim = _mesh_prim(path, prim_path)
    codes = UsdGeom.Mesh(prim).GetPointsAttr().GetTimeSamples()
    tcps = float(stage.GetTimeCodesPerSecond())
    parent = np.array(UsdGeom.Xformable(prim).ComputeParentToWorldTransform(Usd.TimeCode.Default()))
    where = str(prim.GetPath())
    if len(codes) < 2:
        time = Usd.TimeCode(codes[0]) if codes else Usd.TimeCode.Default()
        points = _world_points(prim, time)
        faces = _mesh_faces(prim, path, len(points))
        return points, faces, np.zeros(0), np.zeros((0, len(points), 3)), where, parent
    samples = [_world_points(prim, Usd.TimeCode(c)) for c in codes]
    if any(len(p) != len(samples[0]) for p in samples):
        raise SceneError("prim", f"mesh {where} in {path!r} changes its point count between time samples")
    faces = _mesh_faces(prim, path, len(samples[0]))
    return samples[0], faces, np.asarray(codes, np.float64) / tcps, np.stack(samples), where, parent

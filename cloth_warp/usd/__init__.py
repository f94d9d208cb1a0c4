"""USD in and out: streaming output of a run, and the reading of USD files that the builder, the renderer and a
resumed run need.

The output is one ``UsdGeom.Mesh`` per cloth with time-sampled points and velocities, UVs and a
``UsdPreviewSurface`` material; spheres, planes and the box as Gprims, per batch copy, from the live values. Time
code 0 is the initial state and time code ``k`` the state after frame ``k``. Frames are buffered in numpy and
authored with the Sdf API; a long run is written as value clips (large chunks built by worker processes), a short
one as one flat file. Either way the output opens in any USD viewer.

Colliders come from the simulator's control, per copy and per frame: a sphere's translate and radius are written
once when they never change, and time-sampled from the last frame before their first change on (keyframes, or a
live ``Simulator.set``). A mesh collider's geometry is written once, as a prototype under ``/ColliderPrototypes``
(a class, which viewers do not draw; one read from a USD file references that file's prim, so its animated points
come from there, retimed to this file's frame rate by USD), and each copy has an Xform ``ROOT/NAME`` holding a
reference to it, with its pose (translate, orient) time-sampled where it moves.

One job a module:

- :mod:`~cloth_warp.usd.authoring`: a layer's time samples (the serial writer's and the workers' one code path);
- :mod:`~cloth_warp.usd.workers`: the processes that build clip layers from shared memory;
- :mod:`~cloth_warp.usd.prims`: what is not sampled per frame (topology, UVs, materials, colliders, metadata);
- :mod:`~cloth_warp.usd.writer`: :class:`UsdWriter`, frames to a flat file or value clips;
- :mod:`~cloth_warp.usd.join`: a resumed run joined to the file of its first part;
- :mod:`~cloth_warp.usd.paths`: output paths checked, and where a failed run's frames go;
- :mod:`~cloth_warp.usd.reading`: stages and meshes read from USD files (a cloth's with its UVs, for the builder).

``pxr`` is imported inside functions only, so ``import cloth_warp`` stays light. The run loop that feeds the
writer (progress, a background export thread, previews, checkpoints) is :mod:`cloth_warp.run`.
"""

from .authoring import vec3f_array
from .join import check_join, join_frames
from .paths import check_output_path, partial_path
from .prims import PLANE_DRAW_SIZE, PROTOTYPES, collider_paths, grid_uvs, prim_paths
from .reading import missing_companions, open_stage, read_usd_cloth_mesh, read_usd_mesh, read_usd_mesh_samples
from .writer import CHUNK_BYTES, FLAT_LIMIT_BYTES, MAX_WORKERS, WORKER_MIN_CHUNK_BYTES, UsdWriter

__all__ = [
    "CHUNK_BYTES",
    "FLAT_LIMIT_BYTES",
    "MAX_WORKERS",
    "PLANE_DRAW_SIZE",
    "PROTOTYPES",
    "WORKER_MIN_CHUNK_BYTES",
    "UsdWriter",
    "check_join",
    "check_output_path",
    "collider_paths",
    "grid_uvs",
    "join_frames",
    "missing_companions",
    "open_stage",
    "partial_path",
    "prim_paths",
    "read_usd_cloth_mesh",
    "read_usd_mesh",
    "read_usd_mesh_samples",
    "vec3f_array",
]

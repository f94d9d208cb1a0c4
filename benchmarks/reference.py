"""Warp's own mass-spring cloth benchmark, the reference that every performance claim is measured against.

warp-lang ships it in ``warp/examples/benchmarks``: ``benchmark_cloth.py`` builds the cloth (but runs the
whole benchmark at import, so only its ``Cloth`` class is taken, from its source) and
``benchmark_cloth_warp.py`` (and the PyTorch, JAX and CuPy variants) integrate it. Importing
``benchmark_cloth_warp`` clears Warp's kernel cache; :func:`load_integrators` keeps it from doing so.
"""

from __future__ import annotations

import ast
import importlib
import os
import sys
from types import SimpleNamespace

import numpy as np

# The reference cloth: spacing 0.1 m, ke 1000 for all three spring kinds, kd 10, 0.1 kg a particle, the
# two corners of the first row pinned, 16 substeps a 60 Hz frame, gravity -9.81, no collisions.
SPACING = 0.1
KE = 1000.0
KD = 10.0
PARTICLE_MASS = 0.1
SUBSTEPS = 16
FPS = 60.0
GRAVITY = (0.0, -9.81, 0.0)


def _examples_dir() -> str:
    import warp

    return os.path.join(os.path.dirname(warp.__file__), "examples", "benchmarks")


def reference_cloth_class():
    """The ``Cloth`` class of Warp's ``benchmark_cloth.py``, without running that script."""
    path = os.path.join(_examples_dir(), "benchmark_cloth.py")
    tree = ast.parse(open(path).read(), path)
    node = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Cloth")
    namespace = {"np": np}
    exec(compile(ast.Module([node], []), path, "exec"), namespace)
    return namespace["Cloth"]


def reference_cloth(dim: int):
    """The reference's own ``Cloth`` of ``dim`` x ``dim`` particles (its Python loops take ~36 s at 1024^2)."""
    Cloth = reference_cloth_class()
    return Cloth(
        lower=(0.0, 0.0, 0.0),
        dx=dim,
        dy=dim,
        radius=SPACING,
        stretch_stiffness=KE,
        bend_stiffness=KE,
        shear_stiffness=KE,
        mass=PARTICLE_MASS,
        fix_corners=True,
    )


def reference_cloth_fast(dim: int):
    """The same arrays as :func:`reference_cloth`, in the same order, built with numpy in well under a
    second at 1024^2 (``tests/test_benchmarks.py`` checks that every array is equal)."""
    n = dim * dim
    y, x = np.divmod(np.arange(n), dim)
    positions64 = SPACING * np.stack([x, np.zeros(n), y], 1).astype(np.float64)
    inv_masses = np.full(n, 1.0 / PARTICLE_MASS)
    inv_masses[[0, dim - 1]] = 0.0
    # Its "horizontal" loop (row-major), per particle in this order: stretch (x-1), bend (x-2), shear to
    # (x+1, y-1), shear to (x-1, y-1); then its "vertical" loop (column-major): stretch (y-1), bend (y-2).
    i = np.arange(n)
    h_other = np.stack([i - 1, i - 2, i - dim + 1, i - dim - 1], 1)
    h_valid = np.stack([x > 0, x > 1, (y > 0) & (x < dim - 1), (y > 0) & (x > 0)], 1)
    h_pairs = np.stack([np.repeat(i, 4)[h_valid.ravel()], h_other.ravel()[h_valid.ravel()]], 1)
    col = i.reshape(dim, dim).T.ravel()  # particles column by column
    cy = col // dim
    v_other = np.stack([col - dim, col - 2 * dim], 1)
    v_valid = np.stack([cy > 0, cy > 1], 1)
    v_pairs = np.stack([np.repeat(col, 2)[v_valid.ravel()], v_other.ravel()[v_valid.ravel()]], 1)
    pairs = np.concatenate([h_pairs, v_pairs])
    lengths = np.linalg.norm(positions64[pairs[:, 0]] - positions64[pairs[:, 1]], axis=1)
    return SimpleNamespace(
        positions=positions64.astype(np.float32),
        velocities=np.zeros((n, 3), np.float32),
        inv_masses=inv_masses.astype(np.float32),
        spring_indices=pairs.ravel().astype(np.int32),
        spring_lengths=lengths.astype(np.float32),
        spring_stiffness=np.full(len(pairs), KE, np.float32),
        spring_damping=np.full(len(pairs), KD, np.float32),
        num_particles=n,
        num_springs=len(pairs),
        num_tris=2 * (dim - 1) ** 2,
    )


def make_reference_cloth(dim: int, copies: int = 1):
    """The reference cloth of ``dim`` x ``dim`` particles; ``copies`` > 1 concatenates disjoint copies
    (the reference has no batches: this is how its kernels would run a batch, in the same launches)."""
    c = reference_cloth_fast(dim)
    if copies == 1:
        return c
    n = c.num_particles
    return SimpleNamespace(
        positions=np.tile(c.positions, (copies, 1)),
        velocities=np.tile(c.velocities, (copies, 1)),
        inv_masses=np.tile(c.inv_masses, copies),
        spring_indices=np.concatenate([c.spring_indices + k * n for k in range(copies)]).astype(np.int32),
        spring_lengths=np.tile(c.spring_lengths, copies),
        spring_stiffness=np.tile(c.spring_stiffness, copies),
        spring_damping=np.tile(c.spring_damping, copies),
        num_particles=n * copies,
        num_springs=c.num_springs * copies,
        num_tris=c.num_tris * copies,
    )


def load_integrators(device_is_cuda: bool) -> dict:
    """Integrator factories by name: ``warp`` always; ``pytorch``, ``jax``, ``cupy`` where importable."""
    sys.path.insert(0, _examples_dir())
    factories = {}
    import warp as wp

    # The script clears Warp's whole kernel cache when imported, which would make every later run (and the
    # tests after a benchmark) compile everything again; it changes nothing that is timed (compilation is
    # timed apart), so the import runs with that call disabled.
    clear = wp.clear_kernel_cache
    wp.clear_kernel_cache = lambda *args, **kwargs: None
    try:
        warp_ref = importlib.import_module("benchmark_cloth_warp")
    finally:
        wp.clear_kernel_cache = clear
    factories["warp"] = lambda cloth, device: warp_ref.WpIntegrator(cloth, device)
    if device_is_cuda:
        for name, module, cls in (
            ("pytorch", "benchmark_cloth_pytorch", "TrIntegrator"),
            ("jax", "benchmark_cloth_jax", "JxIntegrator"),
            ("cupy", "benchmark_cloth_cupy", "CpIntegrator"),
        ):
            try:
                if name == "jax":
                    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
                mod = importlib.import_module(module)
            except Exception:  # noqa: BLE001 - not installed here: that reference is skipped
                continue
            klass = getattr(mod, cls)
            if name == "pytorch":
                factories[name] = lambda cloth, device, klass=klass: klass(cloth, "cuda")
            else:
                factories[name] = lambda cloth, device, klass=klass: klass(cloth)
    return factories

"""Geometric multigrid for the implicit solver's grid cloths: a coarse-grid correction between vertex block descent
sweeps (host side in ``cloth_warp/solvers/multigrid.py``).

Why: a sweep of vertex block descent moves each vertex against its neighbours as they are, so it removes an error
that varies from vertex to vertex in a few sweeps and a smooth one only over as many sweeps as the cloth has
vertices across, squared: stiff fabric (cotton's 7,380 N/m against ``m / h^2`` of a few N/m) stretches wherever a
smooth error is left. The correction solves for the smooth part on coarser grids (Brandt's two-grid idea, as in
the multigrid cloth solvers of Tamstorf et al. 2015 and Wang et al. 2018): the substep's energy is linearised at
the current iterate into per-vertex 3x3 blocks on the grid's stencil (the springs' PSD blocks, the bending operator,
inertia, the contacts' penalty and friction blocks, the strain bounds' active blocks; pinned vertices eliminated),
restricted by bilinear interpolation ``P`` to grids of half the resolution, ``A_c = P^T A P`` (Galerkin), down to a few
nodes a side (a mesh cloth with a flat rest shape: a grid laid over it at twice its median edge, each vertex
interpolated bilinearly from it, ``A_1 = P^T A P`` gathered from the mesh's rows); one V-cycle (block Gauss-Seidel in 9
colours, forward then backward) solves ``A e = -grad`` for the correction, which is prolonged and added, each vertex's
share at most ``MAX_CORRECTION`` of its spacing (the linear model stops being one beyond that). The next sweep smooths
what the correction left. A world without a grid takes each cloth's best translation instead (the coarsest level of any
hierarchy), and the coarsest grid of a world with no pinned particle takes its best uniform shift before and after its
sweeps.

The parts: ``hierarchy`` (the constants, the ``Hierarchy`` struct, index and interpolation helpers), ``assemble``
(the fine, coarse and translation systems), ``vcycle`` (smoothing, restriction, prolongation), ``correction`` (the
line search over the correction and its update), ``stages`` (the stages in order: ``schedule``, and
``correction_serial``, the CPU device's form). This module holds the launched kernels (one
a stage, made from the stage's function): the Warp module the solver loads and the CUDA compile test builds.
"""

import warp as wp
from cloth_warp.kernels.implicit_types import ControlIn, Solve, Substep, Sweeps
from cloth_warp.kernels.params import Params

from .hierarchy import COARSEST_SWEEPS, SLOTS, STEPS, Hierarchy
from .stages import FINE, FINE_STAGES, LEVEL_STAGES, correction_serial, schedule

# Loops over constants stay loops (Warp unrolls those up to 16 by default): the line search and the multigrid
# line search unrolled, with the contact queries inside, made the modules too large for NVRTC to compile in minutes.
wp.set_module_options({"enable_backward": False, "max_unroll": 1})

__all__ = [
    "COARSEST_SWEEPS",
    "FINE",
    "KERNELS",
    "SLOTS",
    "STEPS",
    "Hierarchy",
    "correction_serial",
    "schedule",
]


def _level_kernel(stage, name: str):
    """The launch of a level stage: one thread an item of a world (``count``: a world's items)."""

    def launch(h: Hierarchy, params: Params, solve: Solve, level: int, start: int, count: int):
        tid = wp.tid()
        world = tid // count
        wp.static(stage)(h, params, solve, level, start, world, tid - world * count)

    return wp.kernel(launch, name=name)


def _fine_kernel(stage, name: str):
    """The launch of a fine stage: one thread an item of a world (``count``: a world's items)."""

    def launch(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, count: int):
        tid = wp.tid()
        world = tid // count
        wp.static(stage)(h, m, c, s, world, tid - world * count)

    return wp.kernel(launch, name=name)


_LEVEL_NAMES = ("coarsen_level", "restrict_level", "smooth_color", "prolong_level", "translate_level")
_FINE_NAMES = (
    "prepare_fine",
    "translate_fine",
    "translate_cloths",
    "propose_fine",
    "change_fine",
    "accept_first",
    "change_rest_fine",
    "accept_worlds",
    "apply_fine",
)
KERNELS = (
    *(_level_kernel(f, name) for f, name in zip(LEVEL_STAGES, _LEVEL_NAMES, strict=True)),
    *(_fine_kernel(f, name) for f, name in zip(FINE_STAGES, _FINE_NAMES, strict=True)),
)
"""The kernel of each stage, by its number in a schedule's row (``stages.COARSEN`` ... ``stages.APPLY``): those from
``stages.FINE`` on take ``(h, m, c, s, count)``, the others ``(h, params, solve, level, start, count)``."""
# Each kernel by its name too (``prepare_fine``, ``smooth_color``, ...): a module's kernels are its attributes, as
# tests/test_cuda_compile.py finds the modules to build.
globals().update({kernel.key: kernel for kernel in KERNELS})

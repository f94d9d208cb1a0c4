"""The correction as one list of stages, which both forms run: ``schedule`` writes the list (the stage, its level and
its items), ``cloth_warp.solvers.multigrid`` launches a kernel a row (the package's, one thread an item of a world),
and ``correction_serial`` loops over the same rows in one thread (the CPU device's one-launch frame), calling the
same functions in the same order: the same bits.

A stage is a ``@wp.func`` over one item of one world. Level stages (the V-cycle's, on a coarse level) take
``(h, params, solve, level, start, world, item)``; fine stages (on the cloth's vertices, or a world's cloths, or the
world) take ``(h, m, c, s, world, item)``, the implicit solver's ``Sweeps``, ``ControlIn`` and ``Substep`` (the
iterate is ``s.x``). Each skips a world that no longer sweeps (``solve.active``).
"""

import warp as wp
from cloth_warp.kernels.implicit_types import ControlIn, Solve, Substep, Sweeps
from cloth_warp.kernels.params import Params

from .assemble import coarsen_node, prepare_vertex, translation_cloth, translation_vertex
from .correction import accept_first, accept_world, apply_vertex, change_rest_vertex, change_vertex, propose_vertex
from .hierarchy import COARSEST_SWEEPS, Hierarchy
from .vcycle import prolong_node, restrict_node, smooth_node, translate_level

# Functions only (see hierarchy.py).
wp.set_module_options({"enable_backward": False, "max_unroll": 1})

LEVEL_STAGES = (coarsen_node, restrict_node, smooth_node, prolong_node, translate_level)
FINE_STAGES = (
    prepare_vertex,
    translation_vertex,
    translation_cloth,
    propose_vertex,
    change_vertex,
    accept_first,
    change_rest_vertex,
    accept_world,
    apply_vertex,
)
COARSEN, RESTRICT, SMOOTH, PROLONG, TRANSLATE_LEVEL = range(len(LEVEL_STAGES))
"""The level stages' numbers in a schedule's rows."""
FINE = len(LEVEL_STAGES)
"""The first fine stage's number (fine stage ``k`` is ``FINE + k``)."""
PREPARE, TRANSLATE, TRANSLATE_CLOTHS, PROPOSE, CHANGE, ACCEPT_FIRST, CHANGE_REST, ACCEPT, APPLY = range(
    FINE, FINE + len(FINE_STAGES)
)


def schedule(sizes, colors, translation: bool, particles_per_world: int, cloths: int, shift: bool = False) -> list:
    """The stages of one correction in order, ``(stage, level, start, count)`` a row: ``count`` items of each world
    (``start``: a colour's first entry in ``color_node``, for ``SMOOTH``).

    With a grid (``sizes``: each level's ``(n0, n1)``; ``colors``: each level's colours' ``(start, count)``): the fine
    system, every coarse level's (where its world assembles), the residual restricted down with a forward smoothing
    on each level, ``COARSEST_SWEEPS`` on the coarsest (with ``shift``, a world of unpinned cloths, between its best
    uniform shifts before and after them: ``vcycle.translate_level``), the correction prolonged up with a backward
    smoothing; with ``translation``, each cloth's translation. Then the line search: each vertex's share, the
    energy's change for the whole correction, whether it is taken, the smaller fractions' changes where it is not,
    the fraction accepted, added to the iterate."""
    rows = []

    def smooth(l: int, backward: bool):
        for c in range(8, -1, -1) if backward else range(9):
            start, count = colors[l][c]
            if count:
                rows.append((SMOOTH, l, start, count))

    if translation:
        rows += [(TRANSLATE, 0, 0, particles_per_world), (TRANSLATE_CLOTHS, 0, 0, cloths)]
    else:
        nodes = [n0 * n1 for n0, n1 in sizes]
        top = len(sizes) - 1
        rows.append((PREPARE, 0, 0, nodes[0]))
        rows += [(COARSEN, l, 0, nodes[l]) for l in range(1, top + 1)]
        for l in range(1, top + 1):
            rows.append((RESTRICT, l, 0, nodes[l]))
            if l < top:
                smooth(l, backward=False)
        shifts = [(TRANSLATE_LEVEL, top, 0, 1)] if shift else []
        rows += shifts
        for k in range(COARSEST_SWEEPS):
            smooth(top, backward=k % 2 == 1)
        rows += shifts
        for l in range(top - 1, 0, -1):
            rows.append((PROLONG, l, 0, nodes[l]))
            smooth(l, backward=True)
    rows += [(PROPOSE, 0, 0, particles_per_world), (CHANGE, 0, 0, particles_per_world), (ACCEPT_FIRST, 0, 0, 1)]
    rows += [(CHANGE_REST, 0, 0, particles_per_world), (ACCEPT, 0, 0, 1)]
    rows.append((APPLY, 0, 0, particles_per_world))
    return rows


def _level_rows(stage):
    """A level stage over every item of every world of a schedule row, in the launch's order (world by world)."""

    @wp.func
    def run(h: Hierarchy, params: Params, solve: Solve, row: wp.vec4i, worlds: int):
        for world in range(worlds):
            for item in range(row[3]):
                wp.static(stage)(h, params, solve, row[1], row[2], world, item)
        return 0

    return run


def _fine_rows(stage):
    """A fine stage over every item of every world of a schedule row, in the launch's order (world by world)."""

    @wp.func
    def run(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, row: wp.vec4i, worlds: int):
        for world in range(worlds):
            for item in range(row[3]):
                wp.static(stage)(h, m, c, s, world, item)
        return 0

    return run


def _level_chain(k: int):
    """The CPU device's form of a schedule row of level stage ``k`` or a later one: a chain of small functions, one a
    stage, each running its stage's row (``_level_rows``) or passing the row on. (The stages are closure constants,
    not indexed by a loop variable in ``wp.static``: Warp 1.20 leaves a function reached only through such a
    deferred expression out of the hash of a module in another file, so an edit to it would not rebuild
    ``implicit_serial``.)"""
    rows = _level_rows(LEVEL_STAGES[k])
    if k == len(LEVEL_STAGES) - 1:
        return rows
    later = _level_chain(k + 1)

    @wp.func
    def link(h: Hierarchy, params: Params, solve: Solve, row: wp.vec4i, worlds: int):
        if row[0] == k:
            wp.static(rows)(h, params, solve, row, worlds)
        else:
            wp.static(later)(h, params, solve, row, worlds)
        return 0

    return link


def _fine_chain(k: int):
    """``_level_chain`` of the fine stages: a row of fine stage ``k`` or a later one."""
    rows = _fine_rows(FINE_STAGES[k])
    if k == len(FINE_STAGES) - 1:
        return rows
    later = _fine_chain(k + 1)

    @wp.func
    def link(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep, row: wp.vec4i, worlds: int):
        if row[0] == FINE + k:
            wp.static(rows)(h, m, c, s, row, worlds)
        else:
            wp.static(later)(h, m, c, s, row, worlds)
        return 0

    return link


_level_row = _level_chain(0)
_fine_row = _fine_chain(0)


@wp.func
def correction_serial(h: Hierarchy, m: Sweeps, c: ControlIn, s: Substep):
    """One coarse-grid correction of the iterate ``s.x`` in every world still sweeping, in one thread:
    ``h.schedule``'s rows in order, each stage over every item of every world (the launches' threads, in order)."""
    worlds = s.x.shape[0] // c.params.particles_per_world
    for r in range(h.schedule.shape[0]):
        row = wp.vec4i(h.schedule[r, 0], h.schedule[r, 1], h.schedule[r, 2], h.schedule[r, 3])
        if row[0] < FINE:
            _level_row(h, c.params, m.solve, row, worlds)
        else:
            _fine_row(h, m, c, s, row, worlds)
    return 0

"""The implicit solver's substeps and frames in one thread, for Warp's CPU device: generated from the stage tables of
``kernels/implicit.py`` (``BEGIN``, ``ITERATION``, ``END``), each stage a loop over its items in the order of the
launched form's threads, so the two forms are one statement of the algorithm and give the same bits.

A module of its own: a kernel that inlines a whole frame (sweeps, the multigrid V-cycle, the multipliers, the
checks) is large, and a module is compiled whole for each device it is loaded on, so on CUDA these are never built.
"""

import functools

import warp as wp

from .implicit import BEGIN, CORRECTION, END, ITERATION
from .implicit_types import COLOR, ControlIn, Substep, Sweeps
from .multigrid import Hierarchy, correction_serial

# Only the CPU builds this module, so Warp's default unrolling stays (the CUDA modules keep their loops: see
# kernels/implicit.py); unrolled, the CPU frame ran about 20% faster at 32^2 (7.4 against 9.1 ms a sweep).
wp.set_module_options({"enable_backward": False})

CPU_ONLY = True
"""Built by the CPU device only (tests/test_cuda_compile.py leaves it out)."""


@wp.func
def correction_stage(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy):
    """The coarse correction in one thread (``correction_serial``), where the cloth has one."""
    if h.levels > 1 or h.translation != 0:
        correction_serial(h, m, c, s)
    return 0


@functools.cache
def _color_items(func):
    """A ``@wp.func (m, c, s, color)`` running colour ``color``'s items of a colour stage in order: out of line, so
    that each sweep of an iteration calls the same code (the stage's function is inlined into it), and its structs
    are copied once a colour, not once a vertex (Warp passes a struct by value; an out-of-line call copies it)."""

    def items(m: Sweeps, c: ControlIn, s: Substep, color: int):
        for item in range(m.colors.items[color]):
            wp.static(func)(m, c, s, color, item)
        return 0

    return wp.func(items, name=f"{func.key}_items", inline=False)


def serial_stages(stages: tuple, name: str, k: int = 0):
    """A ``@wp.func (m, c, s, h)`` that runs ``stages[k:]`` in turn, each over its items in one thread: the loop a
    launch of the stage would be, its threads in order (a sweep stage: each colour in turn)."""
    if k == len(stages):

        def none(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy):
            return 0

        return wp.func(none, name=f"{name}_end")
    stage, rest = stages[k], serial_stages(stages, name, k + 1)
    if stage is CORRECTION:

        def run(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy):
            correction_stage(m, c, s, h)
            return wp.static(rest)(m, c, s, h)

    elif stage.size == COLOR:
        items = _color_items(stage.func)

        def run(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy):
            for color in range(m.colors.offsets.shape[0] - 1):
                items(m, c, s, color)
            return wp.static(rest)(m, c, s, h)

    else:

        def run(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy):
            for item in range(s.sizes[wp.static(stage.size)]):
                wp.static(stage.func)(m, c, s, 0, item)
            return wp.static(rest)(m, c, s, h)

    return wp.func(run, name=f"{name}_{k}")


run_begin = serial_stages(BEGIN, "serial_begin")
run_iteration = serial_stages(ITERATION, "serial_iteration")
run_end = serial_stages(END, "serial_end")


@wp.func
def serial_substep(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy, begin: int, rounds: int, end: int):
    """A substep, or part of one, in one thread: ``BEGIN`` with ``begin``; ``ITERATION`` while a copy sweeps, at most
    ``rounds`` of them unless it is 0, none if it is negative; ``END`` with ``end``."""
    if begin != 0:
        run_begin(m, c, s, h)
    done = int(0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    while m.solve.remaining[0] > 0 and rounds >= 0 and (rounds == 0 or done < rounds):
        done += 1
        run_iteration(m, c, s, h)
    if end != 0:
        run_end(m, c, s, h)
    return 0


@wp.kernel
def implicit_substep_serial(m: Sweeps, c: ControlIn, s: Substep, h: Hierarchy, begin: int, rounds: int, end: int):
    """An implicit substep, or part of one (``serial_substep``'s ``begin``, ``rounds`` and ``end``), in one launch:
    the CPU device, where detection runs between substeps, or between rounds of sweeps with self-contact."""
    serial_substep(m, c, s, h, begin, rounds, end)


@wp.kernel
def implicit_frame_serial(m: Sweeps, c: ControlIn, h: Hierarchy, steps: wp.array[Substep], substeps: int):
    """A whole implicit frame in one launch: Warp's CPU device runs a kernel on one thread, where a frame of colour
    sweeps would be hundreds of launches. ``steps``: the substep from the frame's buffers into the others, and back
    (even substeps the first, odd ones the second), each at its own end ``alpha``."""
    dt = steps[0].frame_dt / float(substeps)
    for k in range(substeps):
        s = steps[k % 2]
        s.dt = dt
        s.alpha = float(k + 1) / float(substeps)
        serial_substep(m, c, s, h, 1, 0, 1)

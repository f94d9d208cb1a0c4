"""The implicit solver's structs, as its stages take them (``kernels/implicit.py``): what the stages read of the
model and keep across sweeps (``Sweeps``), the control's live values (``ControlIn``), the substep they work on
(``Substep``), and the item counts of the stages (``Sizes``). A module of its own so that the functions of a vertex's
energy (``kernels/vertex_energy.py``), the solver's stages and the multigrid's all take the same three structs.
"""

import warp as wp

from .collide import Colliders
from .collider_types import ContactClock
from .energy import Air, Limits, SelfContacts
from .forces import Forces
from .handles import Handles
from .params import Params
from .springs import Adjacency, Bending

# Structs, constants and their accessors only.
wp.set_module_options({"enable_backward": False, "max_unroll": 1})


@wp.struct
class Colors:
    """World 0's vertices by colour: colour ``c`` is ``vertex[offsets[c]:offsets[c + 1]]``."""

    offsets: wp.array[int]
    vertex: wp.array[int]
    items: wp.array[int]
    """Items of colour ``c``'s sweep stage: its vertices in every world, ``(offsets[c + 1] - offsets[c]) * worlds``."""


@wp.struct
class Solve:
    """The per-copy state of the iteration, the settings, and the counters the solver reports."""

    spacing: wp.array[float]
    """Rest spacing [m] of each vertex of world 0 (its shortest spring): the residual's length scale."""
    residual: wp.array[float]
    """Largest relative local correction of the current sweep, per world."""
    motion: wp.array[float]
    """Largest motion of a vertex in this step so far, ``|u|`` (``x - x_n``) over its spacing, per world."""
    violation: wp.array[float]
    """Largest stretch past a bound of the current sweep, relative to the bound, per world."""
    active: wp.array[int]
    """Whether each world still sweeps in this step."""
    sweeps: wp.array[int]
    """Sweeps of each world in this step."""
    remaining: wp.array[int]
    """``remaining[0]``: copies still sweeping (the device loop's condition); ``remaining[1]``: the next check's sum."""
    counters: wp.array2d[int]
    """Per world: steps, sweeps, steps that reached the cap, sweeps of the last step; shape (worlds, 4)."""
    reached: wp.array2d[float]
    """Per world: the residual its last step ended with, the largest a step ended with; shape (worlds, 2)."""
    load: wp.array[wp.vec3]
    """Each particle's gradient of its terms but the colliders' at its last sweep: its friction's normal force."""
    tolerance: float
    max_sweeps: int


SIZES = 5
Sizes = wp.types.vector(length=SIZES, dtype=int)
"""The item counts of a substep's stages (:class:`Substep` ``sizes``), by name:"""
SPAN = 0
"""A substep's start: every particle, world and multiplier (the largest of their counts)."""
PARTICLES = 1
WORLDS = 2
LIMIT_ITEMS = 3
"""The limited edges of every world, then every particle (its tethers); 0 without strain bounds."""
ONE = 4
COLOR = -1
"""A sweep stage: once a colour, over the colour's vertices in every world (``Colors.items``)."""


@wp.struct
class Sweeps:
    """What every stage of the solve reads of the model, and the state it keeps across sweeps: the springs, the
    bending operator, the strain bounds (their multipliers updated between sweeps), the colours, the self-contact
    pairs, the wind's terms of the substep (written at its start), the per-copy iteration."""

    adjacency: Adjacency
    bending: Bending
    limits: Limits
    colors: Colors
    sc: SelfContacts
    air: Air
    solve: Solve


@wp.struct
class ControlIn:
    """The control's live values as the stages read them (``cloth_warp.control.Control``)."""

    params: Params
    colliders: Colliders
    handles: Handles
    forces: Forces


@wp.struct
class Substep:
    """The substep the stages work on: its start ``x_n`` and last displacement ``dq_n`` (read), its inertial target
    ``y`` (written by its first stage, read by the sweeps), the iterate ``x`` (the first guess written by the first
    stage, swept, projected by the last) and its displacement ``u`` from the start, the displacement ``dq_out``
    (written by the last stage), its length ``dt`` and end ``alpha`` (a fraction of the frame of length
    ``frame_dt``), and the item counts of its stages.

    The target and the motion are displacements from ``x_n``, not positions: a short substep moves a vertex less
    than float32 resolves at its coordinates (gravity's ``g h^2`` at 600 substeps of a 60 fps frame is 7.6 nm, a
    sixteenth of the resolution at 1 m), so a target or a velocity taken as a difference of positions loses it, and
    the cloth stood still. ``x`` is kept beside ``u`` for the terms of positions, each step added to both: ``x`` can
    trail ``x_n + u`` by the steps float32 does not resolve at its coordinates (at 1000 substeps of a 60 fps frame,
    about a step's gravity, ``g h`` a second of fall), which ``u`` and the velocity it gives keep."""

    x_n: wp.array[wp.vec3]
    dq_n: wp.array[wp.vec3]
    dq_p: wp.array[wp.vec3]
    """The displacement over the substep before ``dq_n``'s, ``x_{n-1} - x_{n-2}`` (BDF2's second step of history)."""
    y: wp.array[wp.vec3]
    """The inertial target's displacement from ``x_n``."""
    x: wp.array[wp.vec3]
    u: wp.array[wp.vec3]
    """The iterate's displacement from ``x_n``."""
    dq_out: wp.array[wp.vec3]
    dq_p_out: wp.array[wp.vec3]
    """Where the last stage writes ``dq_n``: the next substep's ``dq_p``."""
    order: int
    """The scheme: 1 backward Euler, 2 BDF2 (:func:`inertia_weight`, :func:`damping_rate`)."""
    dt: float
    alpha: float
    frame_dt: float
    sizes: Sizes


@wp.func
def moved_to(x: wp.vec3, u: wp.vec3, p: wp.vec3, xp: wp.vec3):
    """The move ``u`` that took ``x`` to ``p`` (rounded), once a projection has moved ``p`` to ``xp``: ``u`` itself
    where it left ``p`` as it was (float32 positions round a small move; ``u`` keeps it), else ``xp - x``."""
    if xp[0] == p[0] and xp[1] == p[1] and xp[2] == p[2]:
        return u
    return xp - x


@wp.func(inline=True)
def inertia_weight(s: Substep):
    """The weight of the inertia term ``M (u - y) / h^2``: 1 for backward Euler, 2 for BDF2 (its acceleration
    ``(2 x_{n+1} - 5 x_n + 4 x_{n-1} - x_{n-2}) / h^2``)."""
    if s.order == 2:
        return 2.0
    return 1.0


@wp.func(inline=True)
def damping_rate(s: Substep):
    """What a damping term's velocity is of its motion from its reference: ``1 / h`` (backward Euler, ``v = u / h``)
    or ``3 / (2 h)`` (BDF2, ``v = (3 u - dq_n) / (2 h)``)."""
    if s.order == 2:
        return 1.5 / s.dt
    return 1.0 / s.dt


@wp.func(inline=True)
def damping_offset(s: Substep, i: int):
    """The displacement from ``x_n`` that particle ``i``'s damping velocity is measured from: none (backward Euler)
    or ``dq_n / 3`` (BDF2)."""
    if s.order == 2:
        return s.dq_n[i] * (1.0 / 3.0)
    return wp.vec3(0.0)


@wp.func(inline=True)
def reference_length(s: Substep, i: int, j: int):
    """The length of spring ``(i, j)`` its damping measures the change from: its length at the start, ``l_n``
    (backward Euler), or BDF2's ``(4 l_n - l_{n-1}) / 3``."""
    ln = wp.length(s.x_n[i] - s.x_n[j])
    if s.order == 2:
        lp = wp.length((s.x_n[i] - s.dq_n[i]) - (s.x_n[j] - s.dq_n[j]))
        return (4.0 * ln - lp) * (1.0 / 3.0)
    return ln


@wp.func(inline=True)
def contact_clock(s: Substep):
    """The substep's time as the collider terms take it (``kernels/collider_types.py``)."""
    return ContactClock(s.alpha, s.frame_dt, s.dt)

"""The terms of the backward Euler energy a substep minimises, seen from one vertex (``kernels/vertex_energy.py``
sums them into a vertex's block, which ``kernels/implicit.py`` sweeps and ``kernels/multigrid/`` assembles into a
linear system): for each term its gradient and positive semi-definite Hessian block, and the change of its value
when the vertex moves (a difference computed without cancellation, which a line search in float32 needs). The
contact terms are in ``kernels/contact_energy.py``.

The energy of a substep of length ``h`` from ``x_n``:

    G(x) = 1/(2 h^2) |x - y|_M^2 + sum_springs [ke/2 (l - L)^2 + kd/(2h) (l - l_n)^2] + 1/2 x^T B Q x
           + 1/(2h) (x - x_n)^T beta B Q (x - x_n) + sum_colliders [kappa b(d) + mu lambda f0(|u_T|)]
           + sum_pairs [kc/2 (t - d)^2 + friction] + sum_bounds max(0, lam + k C)^2 / (2 k)
           + sum_i [1/(2h) |x_i - x_n,i|_{C_i}^2 - b_i . (x_i - x_n,i)],

springs of length ``l`` (``l_n`` at the substep's start), the bending operator ``Q`` of flexural rigidity ``B`` and
Rayleigh damping ``beta``; for each collider (sphere, plane, box face, triangle mesh: ``query_collider``'s signed
distance ``d`` outside the vertex's thickness) IPC's log barrier ``b`` within a contact band (Li et al. 2020) with
IPC's friction on the slip ``u_T`` relative to the collider's surface, its normal force ``lambda`` lagged to the
position the vertex moves from; for self-contact pairs closer than their thickness ``t`` a penalty with friction;
augmented Lagrangian terms for the strain bounds ``C = l - L (1 + max_strain) <= 0`` of limited edges and tethers,
their multipliers ``lam`` updated between sweeps; and the wind's force ``b_i - C_i v_i`` (:class:`Air`).
Its stationary points are the backward Euler steps.
"""

import warp as wp

from .contact_energy import (
    SelfContacts,
    collider_change,
    contact_band,
    contact_depth,
    length_change,
    pair_change,
    slide_on_contacts,
)
from .params import Params
from .springs import MIN_SPRING_LENGTH

wp.set_module_options({"enable_backward": False})

# The contact terms (kernels/contact_energy.py) are part of this energy: its users import them from here.
__all__ = [
    "SelfContacts",
    "collider_change",
    "contact_band",
    "contact_depth",
    "pair_change",
    "slide_on_contacts",
]

LIMIT_STIFFNESS = wp.constant(10.0)
"""Augmented Lagrangian penalty of a limited edge per the stiffness of its spring (or ``m / h^2``)."""
LIMIT_SLACK = wp.constant(0.02)
"""A step has converged only with every limited edge within ``(1 + LIMIT_SLACK)`` times its bound."""
LINE_SEARCH_STEPS = 8
"""Halvings of a vertex's Newton step at most before it stays put (its energy's change is then below float32's
resolution of it)."""
ARMIJO = wp.constant(1.0e-4)
"""Sufficient decrease of a vertex's step: its energy falls by at least this fraction of the step's slope."""


@wp.struct
class Limits:
    """The strain bounds of world 0 as every world reads them (its own particle and multiplier offsets): the limited
    edges seen from each vertex (compressed rows), and each vertex's tethers to its pins."""

    offsets: wp.array[int]
    """Row starts of each vertex's limited edges, shape (particles_per_world + 1,)."""
    edge: wp.array[int]
    """The edge (index into the world's limited edges) of each row entry."""
    other: wp.array[int]
    """The other vertex of that edge (local)."""
    edge_a: wp.array[int]
    edge_b: wp.array[int]
    """The edges' vertices (local), shape (edges_per_world,)."""
    edge_rest: wp.array[float]
    """Rest length [m] of each edge."""
    edge_limit: wp.array[float]
    """Largest stretch ``|e| / rest - 1`` of each edge."""
    edge_material: wp.array[int]
    """The material (local to the world) of the spring along each edge, -1 where none: its ``ke`` scales the
    penalty."""
    edges_per_world: int
    tether_offsets: wp.array[int]
    """Row starts of each vertex's tethers, shape (particles_per_world + 1,) (one-element placeholders without)."""
    tether_pin: wp.array[int]
    tether_rest: wp.array[float]
    tether_limit: wp.array[float]
    tethers_per_world: int
    edge_lambda: wp.array[float]
    """Each edge's multiplier [N] (its tension past the bound), shape (worlds * edges_per_world,)."""
    tether_lambda: wp.array[float]
    """Each tether's multiplier [N], shape (worlds * tethers_per_world,)."""


@wp.func
def spring_block(xi: wp.vec3, xj: wp.vec3, rest: float, rest_n: float, ke: float, kd_h: float):
    """Gradient (wrt particle i) and PSD Hessian block of one spring's energy ``ke / 2 (l - rest)^2`` and damping
    potential ``kd / (2 h) (l - l_n)^2`` (``l_n``: its length at the substep's start, ``rest_n``): the damping
    force ``kd (l - l_n) / h`` along the spring resists the rate of change of its length."""
    xij = xi - xj
    length = wp.length(xij)
    inv = 1.0 / wp.max(length, MIN_SPRING_LENGTH)
    d = xij * inv
    g = (ke * (length - rest) + kd_h * (length - rest_n)) * d
    ddt = wp.outer(d, d)
    geometric = wp.max(0.0, ke * (1.0 - rest * inv) + kd_h * (1.0 - rest_n * inv))
    h = (ke + kd_h) * ddt + geometric * (wp.identity(n=3, dtype=float) - ddt)
    return g, h


@wp.func
def spring_change(xij: wp.vec3, step: wp.vec3, rest: float, rest_n: float, ke: float, kd_h: float):
    """The change of one spring's energy and damping potential when particle i moves by ``step``."""
    l0 = wp.length(xij)
    dl, l1 = length_change(xij, step, l0)
    return 0.5 * dl * (ke * ((l1 - rest) + (l0 - rest)) + kd_h * ((l1 - rest_n) + (l0 - rest_n)))


@wp.func
def limit_block(xi: wp.vec3, xj: wp.vec3, rest: float, limit: float, lam: float, k: float):
    """Gradient and Hessian (wrt ``xi``) of the augmented Lagrangian term of the bound ``|xi - xj| <= rest (1 +
    limit)``: force ``max(0, lam + k C)`` along the edge where the bound is active, none where it is slack."""
    e = xi - xj
    length = wp.length(e)
    c = length - rest * (1.0 + limit)
    f = lam + k * c
    g = wp.vec3(0.0)
    h = wp.mat33(0.0)
    if f > 0.0 and length > MIN_SPRING_LENGTH:
        d = e / length
        g = d * f
        ddt = wp.outer(d, d)
        h = ddt * k + (wp.identity(n=3, dtype=float) - ddt) * (f / length)
    return g, h


@wp.func
def limit_change(xij: wp.vec3, step: wp.vec3, rest: float, limit: float, lam: float, k: float):
    """The change of the augmented Lagrangian term ``max(0, lam + k C)^2 / (2 k)`` of :func:`limit_block` when
    particle i moves by ``step``."""
    l0 = wp.length(xij)
    dl, _l1 = length_change(xij, step, l0)
    f0 = wp.max(0.0, lam + k * (l0 - rest * (1.0 + limit)))
    f1 = wp.max(0.0, lam + k * (l0 + dl - rest * (1.0 + limit)))
    return (f1 - f0) * (f1 + f0) / (2.0 * k)


@wp.func
def edge_penalty(limits: Limits, params: Params, e: int, mb: int, m_h2: float):
    mat = limits.edge_material[e]
    k = m_h2
    if mat >= 0:
        k = wp.max(k, params.material_ke[mb + mat])
    return LIMIT_STIFFNESS * k


@wp.struct
class Air:
    """The wind's force on each particle over the substep as the energy sees it: ``f(v) = b - C v`` in the
    particle's own velocity ``v = (x - x_n) / h`` (``kernels/forces.py``, :func:`aero_vertex_drag`: the triangles'
    drag matrices, normals and the other vertices' velocities lagged at the substep's start), so the term
    ``1/(2h) (x - x_n)^T C (x - x_n) - b^T (x - x_n)``, gradient ``C (x - x_n) / h - b``, Hessian ``C / h`` (``C``
    symmetric positive semi-definite). ``enabled == 0``: no world has wind (no term)."""

    enabled: int
    c: wp.array[wp.mat33]
    """``C`` [N s/m] of each particle, shape (particle_count,) (one element while disabled)."""
    b: wp.array[wp.vec3]
    """``b`` [N] of each particle."""


@wp.func
def limit_blocks(limits: Limits, params: Params, x: wp.array[wp.vec3], world: int, local: int, m_h2: float):
    """Gradient and Hessian of vertex ``local``'s strain bounds (its limited edges and its tethers)."""
    base = world * params.particles_per_world
    xi = x[base + local]
    mb = world * params.materials_per_world
    g = wp.vec3(0.0)
    hess = wp.mat33(0.0)
    if limits.edges_per_world > 0:
        eb = world * limits.edges_per_world
        for k in range(limits.offsets[local], limits.offsets[local + 1]):
            e = limits.edge[k]
            gl, hl = limit_block(xi, x[base + limits.other[k]], limits.edge_rest[e], limits.edge_limit[e],
                                 limits.edge_lambda[eb + e], edge_penalty(limits, params, e, mb, m_h2))  # fmt: skip
            g += gl
            hess += hl
    if limits.tethers_per_world > 0:
        tb = world * limits.tethers_per_world
        for k in range(limits.tether_offsets[local], limits.tether_offsets[local + 1]):
            gl, hl = limit_block(xi, x[base + limits.tether_pin[k]], limits.tether_rest[k], limits.tether_limit[k],
                                 limits.tether_lambda[tb + k], LIMIT_STIFFNESS * m_h2)  # fmt: skip
            g += gl
            hess += hl
    return g, hess

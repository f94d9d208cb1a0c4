"""A mesh material cloth's membrane: an orthotropic triangle with the material's own tensile stiffness ``S`` and
shear stiffness ``G`` in its warp and weft directions, with Rayleigh damping.

Each triangle's rest shape in its material frame (``cloth_warp.membrane``) gives ``Dinv``, the inverse of its rest
edge matrix, so that its deformation gradient is ``F = [x1 - x0, x2 - x0] Dinv = sum_a x_a b_a^T`` (3x2, columns
``f1, f2``: the warp and weft directions as deformed; ``b_1, b_2`` the rows of ``Dinv``, ``b_0 = -b_1 - b_2``). The
strain is ``eps = (|f1| - 1, |f2| - 1, f1 . f2)``, the warp's and the weft's stretch and the shear (Baraff and
Witkin's 1998 stretch and shear conditions: to first order the small strain ``(e11, e22, gamma)``), and the energy
``W = A/2 eps^T D eps`` over the rest area ``A`` with ``D = [[S, G, 0], [G, S, 0], [0, 0, G]]`` (a grid cloth's
springs' continuum: ``cloth_warp.material``). The stretch of each direction is a spring's (``S/2 (|f| - 1)^2``):
as stiff compressed as stretched, so a large implicit step cannot soften a triangle into collapse, as Green's strain
(St. Venant-Kirchhoff) lets it (the energy's slope in ``|f|`` vanishes at ``|f| = 0``; measured: a 30 cm cotton
panel on a random triangulation settled 45 mm from the explicit drape at the implicit default step, 0.2 mm at four
times the substeps). Gradient at corner ``a``: ``A (b_a1 dW/df1 + b_a2 dW/df2)``. Hessian block of corners ``a, c``:
``A J_a^T D J_c`` plus each stretched direction's geometric stiffness across it (as a stretched spring's; none for a
compressed one, and the shear's indefinite second derivative left out): positive semi-definite, as the implicit
solver's sweeps and multigrid need; the stability estimate's operator is the same.

Damping: stiffness-proportional, ``D_kd`` from the material slots' ``kd`` (``beta S``, ``beta G``), on the strain
rate (explicit) or, in backward Euler's energy, the potential ``A/(2h) (eps - eps_n)^T D_kd (eps - eps_n)`` of the
strain's change over the substep (as the springs' ``kd / (2h) (l - l_n)^2``).
"""

import warp as wp

from .params import Params

MIN_LENGTH = wp.constant(1.0e-9)
"""Below this length of a deformed material direction (per rest length) it has no direction."""

wp.set_module_options({"enable_backward": False})


@wp.struct
class Membrane:
    """World 0's membrane triangles, read by every world with its own particle and material offsets, and each
    vertex's triangles as compressed rows (one-element placeholders, ``offsets`` of length 1, without any)."""

    offsets: wp.array[int]
    """Row starts of each vertex's triangles, shape (particles_per_world + 1,)."""
    tri: wp.array[int]
    """The triangle of each row entry."""
    corner: wp.array[int]
    """Which corner (0, 1, 2) of it the vertex is."""
    vertices: wp.array[wp.vec3i]
    """Each triangle's vertices (local to the world)."""
    dinv: wp.array[wp.mat22]
    """Each triangle's inverse rest edge matrix in its material frame [1/m]."""
    area: wp.array[float]
    """Each triangle's rest area [m^2]."""
    material: wp.array[int]
    """Each triangle's material slot of ``S`` (local to the world); ``G`` is the next one."""


@wp.func
def corner_weights(dinv: wp.mat22, corner: int):
    """``b_a``: how corner ``a``'s position enters ``F`` (``F = sum_a x_a b_a^T``)."""
    if corner == 1:
        return wp.vec2(dinv[0, 0], dinv[0, 1])
    if corner == 2:
        return wp.vec2(dinv[1, 0], dinv[1, 1])
    return wp.vec2(-dinv[0, 0] - dinv[1, 0], -dinv[0, 1] - dinv[1, 1])


@wp.func
def deformation(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, dinv: wp.mat22):
    """``F``'s columns ``(f1, f2)`` of a triangle at ``x0, x1, x2`` (also ``F``'s rate from the velocities)."""
    d1 = x1 - x0
    d2 = x2 - x0
    return d1 * dinv[0, 0] + d2 * dinv[1, 0], d1 * dinv[0, 1] + d2 * dinv[1, 1]


@wp.func
def membrane_strain(f1: wp.vec3, f2: wp.vec3):
    """``(|f1| - 1, |f2| - 1, f1 . f2)``: the warp's and the weft's stretch and the shear of ``F = [f1 f2]``."""
    return wp.vec3(wp.length(f1) - 1.0, wp.length(f2) - 1.0, wp.dot(f1, f2))


@wp.func
def unit(f: wp.vec3):
    """``f / |f|`` (0 for a collapsed direction: no force, no NaN)."""
    return f * (1.0 / wp.max(wp.length(f), MIN_LENGTH))


@wp.func
def stress(eps: wp.vec3, s: float, g: float):
    """``D eps`` for tensile stiffness ``s`` and shear stiffness ``g``: ``(sigma11, sigma22, sigma12)``."""
    return wp.vec3(s * eps[0] + g * eps[1], g * eps[0] + s * eps[1], g * eps[2])


@wp.func
def corner_gradient(f1: wp.vec3, f2: wp.vec3, b: wp.vec2, sigma: wp.vec3):
    """The energy's gradient per rest area at the corner of weights ``b``: ``b_1 dW/df1 + b_2 dW/df2`` with
    ``dW/df1 = sigma11 u1 + sigma12 f2``, ``dW/df2 = sigma22 u2 + sigma12 f1`` (``u = f / |f|``)."""
    return (unit(f1) * sigma[0] + f2 * sigma[2]) * b[0] + (unit(f2) * sigma[1] + f1 * sigma[2]) * b[1]


@wp.func
def tension(f1: wp.vec3, f2: wp.vec3, sigma: wp.vec3):
    """``(max(sigma11, 0) / |f1|, max(sigma22, 0) / |f2|)``: the geometric stiffness across each stretched
    direction (as a stretched spring's), none across a compressed one (it would be negative)."""
    return wp.vec2(
        wp.max(sigma[0], 0.0) / wp.max(wp.length(f1), MIN_LENGTH),
        wp.max(sigma[1], 0.0) / wp.max(wp.length(f2), MIN_LENGTH),
    )


@wp.func
def corner_block(f1: wp.vec3, f2: wp.vec3, ba: wp.vec2, bc: wp.vec2, s: float, g: float, geo: wp.vec2):
    """The Hessian block of corners ``a, c`` per rest area: ``J_a^T D J_c`` (``J_a``'s rows ``b_a1 u1``,
    ``b_a2 u2``, ``b_a1 f2 + b_a2 f1``; ``D`` of tensile ``s`` and shear ``g``, the stiffness and damping together
    in backward Euler) plus the stretched directions' geometric stiffness ``geo`` (:func:`tension`) across them; the
    shear's second derivative (indefinite) is left out."""
    u1 = unit(f1)
    u2 = unit(f2)
    a0 = u1 * ba[0]
    a1 = u2 * ba[1]
    a2 = f2 * ba[0] + f1 * ba[1]
    c0 = u1 * bc[0]
    c1 = u2 * bc[1]
    c2 = f2 * bc[0] + f1 * bc[1]
    h = (wp.outer(a0, c0) + wp.outer(a1, c1)) * s + (wp.outer(a0, c1) + wp.outer(a1, c0) + wp.outer(a2, c2)) * g
    eye = wp.identity(n=3, dtype=float)
    h += (eye - wp.outer(u1, u1)) * (geo[0] * ba[0] * bc[0]) + (eye - wp.outer(u2, u2)) * (geo[1] * ba[1] * bc[1])
    return h


@wp.func
def length_change(f: wp.vec3, d: wp.vec3):
    """``|f + d| - |f|`` without cancellation."""
    return (2.0 * wp.dot(f, d) + wp.dot(d, d)) / wp.max(wp.length(f + d) + wp.length(f), MIN_LENGTH)


@wp.func
def strain_change(f1: wp.vec3, f2: wp.vec3, d1: wp.vec3, d2: wp.vec3):
    """The exact change of ``eps`` when ``F``'s columns change by ``d1, d2`` (no cancellation)."""
    return wp.vec3(length_change(f1, d1), length_change(f2, d2), wp.dot(f1, d2) + wp.dot(d1, f2) + wp.dot(d1, d2))


@wp.func
def energy_change(f1: wp.vec3, f2: wp.vec3, d1: wp.vec3, d2: wp.vec3, sigma: wp.vec3, s: float, g: float):
    """A triangle's change of energy and damping potential per rest area when ``F``'s columns change by ``d1, d2``:
    ``sigma . d + d^T D d / 2``, ``d`` the strain's change (both terms are quadratic in the strain)."""
    d = strain_change(f1, f2, d1, d2)
    return wp.dot(sigma, d) + 0.5 * wp.dot(d, stress(d, s, g))


@wp.func
def moduli(params: Params, mat: int):
    """``(S, G, beta S, beta G)`` of the slot ``mat`` (and the next) of ``params``."""
    return params.material_ke[mat], params.material_ke[mat + 1], params.material_kd[mat], params.material_kd[mat + 1]


@wp.func
def membrane_force(
    mem: Membrane,
    params: Params,
    q_all: wp.array[wp.vec3],
    dq_all: wp.array[wp.vec3],
    p: int,
    world: int,
    q: wp.vec3,
    dq: wp.vec3,
    inv_dt: float,
):
    """The membrane force [N] on particle ``p`` of ``world`` (motion ``q, dq``; the others' from ``q_all, dq_all``,
    velocities ``dq * inv_dt``): elastic stress and its Rayleigh damping on the strain rate, triangle by triangle."""
    base = world * params.particles_per_world
    local = p - base
    mb = world * params.materials_per_world
    f = wp.vec3(0.0)
    for k in range(mem.offsets[local], mem.offsets[local + 1]):
        t = mem.tri[k]
        corner = mem.corner[k]
        tv = mem.vertices[t]
        x0 = q_all[base + tv[0]]
        x1 = q_all[base + tv[1]]
        x2 = q_all[base + tv[2]]
        v0 = dq_all[base + tv[0]]
        v1 = dq_all[base + tv[1]]
        v2 = dq_all[base + tv[2]]
        if corner == 0:
            x0 = q
            v0 = dq
        elif corner == 1:
            x1 = q
            v1 = dq
        else:
            x2 = q
            v2 = dq
        dinv = mem.dinv[t]
        f1, f2 = deformation(x0, x1, x2, dinv)
        r1, r2 = deformation(v0, v1, v2, dinv)
        rate = wp.vec3(wp.dot(unit(f1), r1), wp.dot(unit(f2), r2), wp.dot(f1, r2) + wp.dot(r1, f2)) * inv_dt
        s, g, sd, gd = moduli(params, mb + mem.material[t])
        sigma = stress(membrane_strain(f1, f2), s, g) + stress(rate, sd, gd)
        f -= corner_gradient(f1, f2, corner_weights(dinv, corner), sigma) * mem.area[t]
    return f


@wp.func
def triangle_state(
    mem: Membrane,
    params: Params,
    x: wp.array[wp.vec3],
    x_n: wp.array[wp.vec3],
    dq_n: wp.array[wp.vec3],
    order: int,
    base: int,
    mb: int,
    t: int,
    inv_h: float,
):
    """Triangle ``t`` in an implicit substep at the iterate ``x`` (start ``x_n``, last displacement ``dq_n``):
    ``(f1, f2, sigma, s, g)``, the stress of its energy and damping potential together, and the moduli of their
    Hessian (``S + beta S rate``, ``G + beta G rate``). The damping acts on the strain's rate ``(eps - eps_ref) rate``
    (``rate = inv_h``): backward Euler's (``order`` 1) from the start's strain, BDF2's (``order`` 2) from ``(4 eps_n -
    eps_{n-1}) / 3``, the strain one substep earlier at ``x_n - dq_n``."""
    tv = mem.vertices[t]
    dinv = mem.dinv[t]
    a = base + tv[0]
    b = base + tv[1]
    c = base + tv[2]
    f1, f2 = deformation(x[a], x[b], x[c], dinv)
    n1, n2 = deformation(x_n[a], x_n[b], x_n[c], dinv)
    eps = membrane_strain(f1, f2)
    eps_ref = membrane_strain(n1, n2)
    if order == 2:
        p1, p2 = deformation(x_n[a] - dq_n[a], x_n[b] - dq_n[b], x_n[c] - dq_n[c], dinv)
        eps_ref = (4.0 * eps_ref - membrane_strain(p1, p2)) * (1.0 / 3.0)
    s, g, sd, gd = moduli(params, mb + mem.material[t])
    sigma = stress(eps, s, g) + stress(eps - eps_ref, sd * inv_h, gd * inv_h)
    return f1, f2, sigma, s + sd * inv_h, g + gd * inv_h


@wp.func
def membrane_vertex(
    mem: Membrane,
    params: Params,
    x: wp.array[wp.vec3],
    x_n: wp.array[wp.vec3],
    dq_n: wp.array[wp.vec3],
    order: int,
    world: int,
    local: int,
    inv_h: float,
):
    """Gradient and (positive semi-definite) Hessian block of vertex ``local``'s membrane terms in a substep."""
    base = world * params.particles_per_world
    mb = world * params.materials_per_world
    g = wp.vec3(0.0)
    hess = wp.mat33(0.0)
    for k in range(mem.offsets[local], mem.offsets[local + 1]):
        t = mem.tri[k]
        f1, f2, sigma, s, gs = triangle_state(mem, params, x, x_n, dq_n, order, base, mb, t, inv_h)
        b = corner_weights(mem.dinv[t], mem.corner[k])
        area = mem.area[t]
        g += corner_gradient(f1, f2, b, sigma) * area
        hess += corner_block(f1, f2, b, b, s, gs, tension(f1, f2, sigma)) * area
    return g, hess


@wp.func
def membrane_change(
    mem: Membrane,
    params: Params,
    x: wp.array[wp.vec3],
    x_n: wp.array[wp.vec3],
    dq_n: wp.array[wp.vec3],
    order: int,
    world: int,
    local: int,
    inv_h: float,
    step: wp.vec3,
):
    """The change of vertex ``local``'s membrane terms when it moves by ``step``: per triangle
    ``A (sigma . d + d^T D d / 2)``, ``d`` the strain's exact change (energy and damping potential are quadratic in
    the strain)."""
    base = world * params.particles_per_world
    mb = world * params.materials_per_world
    change = float(0.0)  # noqa: UP018 - a Warp variable the loop changes, not a constant
    for k in range(mem.offsets[local], mem.offsets[local + 1]):
        t = mem.tri[k]
        f1, f2, sigma, s, gs = triangle_state(mem, params, x, x_n, dq_n, order, base, mb, t, inv_h)
        b = corner_weights(mem.dinv[t], mem.corner[k])
        change += energy_change(f1, f2, step * b[0], step * b[1], sigma, s, gs) * mem.area[t]
    return change


@wp.func
def membrane_coupling(
    mem: Membrane,
    params: Params,
    x: wp.array[wp.vec3],
    x_n: wp.array[wp.vec3],
    dq_n: wp.array[wp.vec3],
    order: int,
    world: int,
    k: int,
    inv_h: float,
):
    """Row entry ``k``'s triangle seen from its vertex ``a``: the Hessian blocks ``(H_ab, H_ac)`` coupling it to the
    triangle's next two corners ``b = a + 1``, ``c = a + 2`` (mod 3), and their vertices (local)."""
    base = world * params.particles_per_world
    mb = world * params.materials_per_world
    t = mem.tri[k]
    a = mem.corner[k]
    f1, f2, sigma, s, gs = triangle_state(mem, params, x, x_n, dq_n, order, base, mb, t, inv_h)
    dinv = mem.dinv[t]
    ba = corner_weights(dinv, a)
    pos = tension(f1, f2, sigma)
    area = mem.area[t]
    hb = corner_block(f1, f2, ba, corner_weights(dinv, (a + 1) % 3), s, gs, pos) * area
    hc = corner_block(f1, f2, ba, corner_weights(dinv, (a + 2) % 3), s, gs, pos) * area
    tv = mem.vertices[t]
    return hb, hc, tv[(a + 1) % 3], tv[(a + 2) % 3]


@wp.kernel
def apply_membrane_operator(
    # Model:
    mem: Membrane,
    triangles_per_world: int,
    particles_per_world: int,
    materials_per_world: int,
    ke: wp.array[float],
    kd: wp.array[float],
    particle_sqrt_inv_mass: wp.array[float],
    particle_q: wp.array[wp.vec3],
    # In:
    a: float,
    b: float,
    x: wp.array[wp.vec3],
    # Out:
    y: wp.array[wp.vec3],
):
    """y += W^1/2 (a K + b C) W^1/2 x for the membrane triangles linearised about ``particle_q`` (one thread a
    triangle of a world): ``K``'s blocks ``corner_block`` with the elastic stress' tension, ``C``'s the damping
    moduli's ``J^T D_kd J``."""
    tid = wp.tid()
    world = tid // triangles_per_world
    t = tid - world * triangles_per_world
    base = world * particles_per_world
    mat = world * materials_per_world + mem.material[t]
    tv = mem.vertices[t]
    dinv = mem.dinv[t]
    f1, f2 = deformation(particle_q[base + tv[0]], particle_q[base + tv[1]], particle_q[base + tv[2]], dinv)
    geo = tension(f1, f2, stress(membrane_strain(f1, f2), ke[mat], ke[mat + 1])) * a
    s = a * ke[mat] + b * kd[mat]
    g = a * ke[mat + 1] + b * kd[mat + 1]
    area = mem.area[t]
    for i in range(3):
        bi = corner_weights(dinv, i)
        acc = wp.vec3(0.0)
        for j in range(3):
            pj = base + tv[j]
            acc += corner_block(f1, f2, bi, corner_weights(dinv, j), s, g, geo) * (x[pj] * particle_sqrt_inv_mass[pj])
        pi = base + tv[i]
        wp.atomic_add(y, pi, acc * (area * particle_sqrt_inv_mass[pi]))

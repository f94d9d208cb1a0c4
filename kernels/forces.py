"""Force terms beside the springs and bending: each gives a vertex's force and its 3x3 Jacobian, and is compiled
into a solver's kernels with ``wp.static`` only when the scene has it (without it a kernel is the one it was).

**Aerodynamics** (the one term today): a cloth triangle of area ``A`` and unit normal ``n`` moving at ``v`` (the mean
of its vertices' velocities) through air of density ``rho`` blowing at ``w`` feels, on its velocity relative to the
air ``u = v - w``,

    F = -1/2 rho A (C_N |u.n| (u.n) n + C_T |u| u_t),    u_t = u - (u.n) n,

a pressure force across it on the normal part of the relative wind (C_N: a flat plate normal to the flow) and a
skin friction along it (C_T): the quasi-steady flat-plate model resolved into the plate's axes (the cross-flow or
independence principle). At an angle of attack ``a`` the normal force ``1/2 rho A C_N |u|^2 sin^2 a`` has a part
against the flow (drag, ``sin^3 a``) and a part across it (lift, ``sin^2 a cos a``), so a sheet turned in the wind is
pushed sideways as a sail is. Each vertex takes a third of each of its triangles' forces. ``F = -D u`` with
``D = 1/2 rho A (C_N |u.n| n n^T + C_T |u| (I - n n^T))`` symmetric positive semi-definite, which is what an
energy-based solver takes (:func:`aero_vertex_drag`). The wind may carry gusts: a deterministic noise field of a
seed, of ``turbulence`` times the wind's speed, frozen in the air and carried along by it (:func:`wind_at`).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.struct
class Forces:
    """The force terms' parameters and what they read of the topology (world 0's; every world the same)."""

    wind: wp.array[wp.vec3]
    """Wind velocity [m/s] per world, shape (world_count,) (the Control's ``wind``)."""
    time: wp.array[float]
    """The current frame's start time [s], shape (1,) (the Control's ``frame_time``)."""
    air_density: float
    """[kg/m^3]."""
    normal_drag: float
    """C_N: pressure drag coefficient of the relative wind across a triangle."""
    tangential_drag: float
    """C_T: skin-friction coefficient along it."""
    turbulence: float
    """Gusts' amplitude per wind speed (0: steady)."""
    turbulence_scale: float
    """Gusts' size [m]."""
    seed: int
    """The gusts' noise field."""
    tri: wp.array[wp.vec3i]
    """World 0's cloth triangles (local particle indices), shape (triangles_per_world,)."""
    vertex_offsets: wp.array[int]
    """Row starts of each particle's triangles, shape (particles_per_world + 1,)."""
    vertex_tri: wp.array[int]
    """The triangles of each particle (compressed rows)."""
    triangles_per_world: int


@wp.func
def wind_at(forces: Forces, world: int, x: wp.vec3, t: float):
    """The wind [m/s] of ``world`` at ``x`` at time ``t`` [s]: steady, or with gusts frozen in the moving air."""
    w = forces.wind[world]
    if forces.turbulence == 0.0:
        return w
    speed = wp.length(w)
    p = (x - w * t) / forces.turbulence_scale
    # The field also changes slowly as it goes (a gust lives about as long as it takes to pass its size).
    xyzt = wp.vec4(p[0], p[1], p[2], t * speed / forces.turbulence_scale * 0.5)
    gust = wp.vec3(
        wp.noise(wp.rand_init(forces.seed, 0), xyzt),
        wp.noise(wp.rand_init(forces.seed, 1), xyzt),
        wp.noise(wp.rand_init(forces.seed, 2), xyzt),
    )
    return w + gust * (forces.turbulence * speed)


@wp.func
def aero_drag_matrix(forces: Forces, x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, u: wp.vec3):
    """``D`` of a triangle at ``x0, x1, x2`` moving at ``u`` relative to the air (``F = -D u``) [N s/m]."""
    c = wp.cross(x1 - x0, x2 - x0)
    twice_area = wp.length(c)
    if twice_area == 0.0:
        return wp.mat33(0.0)
    n = c / twice_area
    un = wp.dot(u, n)
    nn = wp.outer(n, n)
    half_rho_a = 0.25 * forces.air_density * twice_area
    cn = forces.normal_drag * wp.abs(un)
    ct = forces.tangential_drag * wp.length(u)
    return (nn * cn + (wp.identity(n=3, dtype=float) - nn) * ct) * half_rho_a


@wp.func(inline=True)
def triangle_particles(forces: Forces, t: int, base: int):
    """The particles of triangle ``t`` of the world whose first particle is ``base``."""
    tri = forces.tri[t]
    return base + tri[0], base + tri[1], base + tri[2]


@wp.func(inline=True)
def triangle_in_wind(forces: Forces, world: int, t: int, base: int, x: wp.array[wp.vec3], time: float):
    """Triangle ``t`` of ``world`` (first particle ``base``) at positions ``x``: its particles, their positions and
    the wind at its centroid at ``time``."""
    a, b, c = triangle_particles(forces, t, base)
    xa = x[a]
    xb = x[b]
    xc = x[c]
    return a, b, c, xa, xb, xc, wind_at(forces, world, (xa + xb + xc) / 3.0, time)


@wp.func
def scatter_triangle_force(
    forces: Forces, world: int, base: int, tri: int, q: wp.array[wp.vec3], dq: wp.array[wp.vec3], inv_dt: float,
    t: float, f_acc: wp.array[wp.vec3],
):  # fmt: skip
    """The aerodynamic force [N] on triangle ``tri`` of ``world`` (first particle ``base``; velocities ``dq * inv_dt``)
    at time ``t``, a third of it added to each of its vertices' entries of ``f_acc``."""
    a, b, c, xa, xb, xc, w = triangle_in_wind(forces, world, tri, base, q, t)
    u = (dq[a] * inv_dt + dq[b] * inv_dt + dq[c] * inv_dt) / 3.0 - w
    third = -(aero_drag_matrix(forces, xa, xb, xc, u) * u) / 3.0
    wp.atomic_add(f_acc, a, third)
    wp.atomic_add(f_acc, b, third)
    wp.atomic_add(f_acc, c, third)
    return 0


@wp.func
def aero_vertex_force(
    forces: Forces,
    world: int,
    local: int,
    base: int,
    q: wp.array[wp.vec3],
    dq: wp.array[wp.vec3],
    inv_dt: float,
    t: float,
):
    """Particle ``local``'s aerodynamic force [N] (world ``world``, whose first particle is ``base``; velocities
    ``dq * inv_dt``) and its Jacobian with respect to the particle's own velocity [N s/m] (``-sum D / 9`` over its
    triangles, the drag matrices held: what a per-vertex Newton step uses; the normals' turning with the position is
    left out)."""
    f = wp.vec3(0.0)
    jv = wp.mat33(0.0)
    if wp.length_sq(forces.wind[world]) == 0.0:
        return f, jv
    for k in range(forces.vertex_offsets[local], forces.vertex_offsets[local + 1]):
        a, b, c, xa, xb, xc, w = triangle_in_wind(forces, world, forces.vertex_tri[k], base, q, t)
        u = (dq[a] + dq[b] + dq[c]) * (inv_dt / 3.0) - w
        d = aero_drag_matrix(forces, xa, xb, xc, u)
        f -= (d * u) / 3.0
        jv -= d / 9.0
    return f, jv


@wp.func
def aero_vertex_drag(
    forces: Forces,
    world: int,
    local: int,
    base: int,
    x_n: wp.array[wp.vec3],
    dq_n: wp.array[wp.vec3],
    inv_dt: float,
    t: float,
):
    """What a backward Euler solver needs of the wind at particle ``local``: ``(C, b)`` [N s/m, N] such that the
    vertex's aerodynamic force is ``f(v) = b - C v`` in its own velocity ``v``, the triangles' drag matrices and
    normals lagged at the substep's start (positions ``x_n``, velocities ``dq_n * inv_dt`` [m/s]) and the other
    vertices' velocities held there. ``C`` is symmetric positive semi-definite, so it is the energy

        E(x) = 1/(2h) (x - x_n)^T C (x - x_n) - b^T (x - x_n),   v = (x - x_n) / h,

    whose gradient ``C (x - x_n) / h - b`` is ``-f`` and whose Hessian is ``C / h``: a vertex block descent step adds
    these to its block (for a drag ``c`` across the board, ``C = c I``, ``b = c w``, this is ``c / (2h) |x - x_n -
    w h|^2`` up to a constant). ``(0, 0)`` where the world has no wind."""
    cmat = wp.mat33(0.0)
    b = wp.vec3(0.0)
    if wp.length_sq(forces.wind[world]) == 0.0:
        return cmat, b
    i = base + local
    for k in range(forces.vertex_offsets[local], forces.vertex_offsets[local + 1]):
        a, bb, c, xa, xb, xc, w = triangle_in_wind(forces, world, forces.vertex_tri[k], base, x_n, t)
        vsum = (dq_n[a] + dq_n[bb] + dq_n[c]) * inv_dt
        d = aero_drag_matrix(forces, xa, xb, xc, vsum / 3.0 - w)
        # f_i = -(D / 3) ((v_i + v_others) / 3 - w): linear in v_i with matrix D / 9.
        cmat += d / 9.0
        b -= (d * ((vsum - dq_n[i] * inv_dt) / 3.0 - w)) / 3.0
    return cmat, b

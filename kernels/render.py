"""Ray casting preview renderer: cloth triangles (a refitted ``wp.Mesh``), mesh colliders (another one), analytic
spheres, planes as a checkered floor; two-sided Lambert shading with a shadowing key light and a fill light.

One thread per sample: the image is rendered at ``supersample`` times its size in each direction and box
filtered on the host (anti-aliasing). The two sides of the cloth get different colours, so folds read.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

MISS = 1.0e30
KIND_NONE = 0
KIND_CLOTH = 1
KIND_SPHERE = 2
KIND_PLANE = 3
KIND_COLLIDER = 4


@wp.struct
class Camera:
    eye: wp.vec3
    forward: wp.vec3
    right: wp.vec3
    up: wp.vec3
    tan_half_fov: float
    """Perspective: tan of half the vertical field of view. Orthographic: half the view height [m]."""
    orthographic: int
    width: int
    height: int


@wp.struct
class Scene:
    """What a ray can hit: the cloth's and the mesh colliders' ``wp.Mesh`` (ids; ``has_*`` 0 where there is none),
    spheres and planes."""

    mesh: wp.uint64
    has_mesh: int
    collider: wp.uint64
    has_collider: int
    sphere_center: wp.array[wp.vec3]
    sphere_radius: wp.array[float]
    plane: wp.array[wp.vec4]
    """Planes ``(n, n . p)``, seen from the side ``n`` points to."""


@wp.struct
class Shading:
    """The lights (unit directions they shine along) and the albedos that are not the floor's checker."""

    key_dir: wp.vec3
    fill_dir: wp.vec3
    cloth_front: wp.vec3
    cloth_back: wp.vec3
    checker: float
    """Floor checker square [m]."""


@wp.func
def hit_sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float):
    oc = o - c
    b = wp.dot(oc, d)
    disc = b * b - (wp.dot(oc, oc) - r * r)
    t = float(MISS)
    if disc >= 0.0:
        s = wp.sqrt(disc)
        t0 = -b - s
        t1 = -b + s
        if t0 > 1.0e-5:
            t = t0
        elif t1 > 1.0e-5:
            t = t1
    return t


@wp.func
def hit_mesh(mesh: wp.uint64, o: wp.vec3, d: wp.vec3, t_max: float):
    """The nearest face of ``mesh`` along the ray before ``t_max``: (hit, t, face, its unit normal turned towards the
    ray's origin, whether that is the face's front side)."""
    q = wp.mesh_query_ray(mesh, o, d, t_max)
    n = wp.vec3(0.0, 1.0, 0.0)
    front = 1
    if q.result:
        n = wp.normalize(q.normal)
        if wp.dot(n, d) > 0.0:
            n = -n
            front = 0
    return q.result, q.t, q.face, n, front


@wp.func
def first_hit(scene: Scene, o: wp.vec3, d: wp.vec3, with_planes: int):
    """Nearest hit along the ray from ``o`` along ``d`` (planes only ``with_planes``): (t, kind, index, normal, front
    side)."""
    best = float(MISS)
    kind = int(KIND_NONE)
    index = -1
    normal = wp.vec3(0.0, 1.0, 0.0)
    front = 1
    if scene.has_mesh != 0:
        hit, t, face, n, side = hit_mesh(scene.mesh, o, d, best)
        if hit:
            best = t
            kind = KIND_CLOTH
            index = face
            normal = n
            front = side
    if scene.has_collider != 0:
        hit, t, face, n, _side = hit_mesh(scene.collider, o, d, best)
        if hit:  # one colour on both sides
            best = t
            kind = KIND_COLLIDER
            index = face
            normal = n
            front = 1
    for k in range(scene.sphere_center.shape[0]):
        c = scene.sphere_center[k]
        t = hit_sphere(o, d, c, scene.sphere_radius[k])
        if t < best:
            best = t
            kind = KIND_SPHERE
            index = k
            normal = wp.normalize(o + d * t - c)
            front = 1
    if with_planes != 0:
        for k in range(scene.plane.shape[0]):
            pl = scene.plane[k]
            n = wp.vec3(pl[0], pl[1], pl[2])
            denom = wp.dot(n, d)
            if denom < 0.0:  # seen from the free side only
                t = (pl[3] - wp.dot(n, o)) / denom
                if t > 1.0e-5 and t < best:
                    best = t
                    kind = KIND_PLANE
                    index = k
                    normal = n
                    front = 1
    return best, kind, index, normal, front


@wp.func
def filtered_square_wave(x: float, w: float):
    """The mean over [x - w/2, x + w/2] of +1 where floor(x) is even and -1 where it is odd: a checker
    axis box-filtered over a footprint ``w`` (checker squares), so far squares fade to their mean instead of
    aliasing. Its integral is 1 - |mod(x, 2) - 1|."""
    if w < 1.0e-4:
        if int(wp.floor(x)) % 2 == 0:
            return 1.0
        return -1.0
    a = x + 0.5 * w
    b = x - 0.5 * w
    fa = 1.0 - wp.abs(a - 2.0 * wp.floor(0.5 * a) - 1.0)
    fb = 1.0 - wp.abs(b - 2.0 * wp.floor(0.5 * b) - 1.0)
    return (fa - fb) / w


@wp.func
def floor_albedo(camera: Camera, checker: float, d: wp.vec3, n: wp.vec3, p: wp.vec3, t: float):
    """A plane's checkered albedo at ``p``, seen along ``d`` at distance ``t``, filtered over the sample's footprint."""
    # The sample's footprint on the plane, in checker squares: the spacing of samples at distance t,
    # stretched by the grazing angle (capped at 20x).
    spacing = 2.0 * camera.tan_half_fov / float(camera.height)
    if camera.orthographic == 0:
        spacing = spacing * t
    w = spacing / wp.max(wp.abs(wp.dot(d, n)), 0.05) / checker
    q = p / checker
    # Along each axis the footprint's extent within the plane (none along a floor's y).
    even = (
        filtered_square_wave(q[0], w * wp.sqrt(wp.max(1.0 - n[0] * n[0], 0.0)))
        * filtered_square_wave(q[1], w * wp.sqrt(wp.max(1.0 - n[1] * n[1], 0.0)))
        * filtered_square_wave(q[2], w * wp.sqrt(wp.max(1.0 - n[2] * n[2], 0.0)))
    )
    # even = +1 on squares whose index sum is even (0.82), -1 on odd ones (0.66).
    shade = 0.74 + 0.08 * even
    return wp.vec3(shade, shade, shade * 0.97)


@wp.kernel(grid_stride=False)
def render_samples(scene: Scene, camera: Camera, shading: Shading, image: wp.array2d[wp.vec3]):
    """Colours ``image`` (one sample a thread) from the rays of ``camera`` into ``scene``."""
    y, x = wp.tid()
    # Pixel centre in [-1, 1], y up.
    u = (2.0 * (float(x) + 0.5) / float(camera.width) - 1.0) * float(camera.width) / float(camera.height)
    v = 1.0 - 2.0 * (float(y) + 0.5) / float(camera.height)
    o = camera.eye
    d = camera.forward
    if camera.orthographic != 0:
        o = camera.eye + (camera.right * u + camera.up * v) * camera.tan_half_fov
    else:
        d = wp.normalize(camera.forward + (camera.right * u + camera.up * v) * camera.tan_half_fov)

    t, kind, index, n, front = first_hit(scene, o, d, 1)
    # Sky: a vertical gradient.
    color = wp.lerp(wp.vec3(0.93, 0.94, 0.96), wp.vec3(0.62, 0.72, 0.86), wp.clamp(d[1] * 1.5 + 0.3, 0.0, 1.0))
    if kind != KIND_NONE:
        p = o + d * t
        albedo = wp.vec3(0.7, 0.7, 0.72)
        if kind == KIND_CLOTH:
            albedo = shading.cloth_back
            if front != 0:
                albedo = shading.cloth_front
        elif kind == KIND_PLANE:
            albedo = floor_albedo(camera, shading.checker, d, n, p, t)
        # Key light with a shadow ray (towards the light) against cloth and spheres.
        to_key = -shading.key_dir
        lit = wp.max(wp.dot(n, to_key), 0.0)
        if lit > 0.0:
            _t, ks, _i, _n, _f = first_hit(scene, p + n * 1.0e-4, to_key, 0)
            if ks != KIND_NONE:
                lit = 0.0
        fill = wp.max(wp.dot(n, -shading.fill_dir), 0.0)
        light = 0.22 + 0.78 * lit + 0.3 * fill
        color = wp.cw_mul(albedo, wp.vec3(light, light, light))
    image[y, x] = color


@wp.kernel(grid_stride=False)
def resolve_pixels(samples: wp.array2d[wp.vec3], ss: int, image: wp.array3d[wp.uint8]):
    """Box-filters ``ss`` x ``ss`` samples into a pixel, then gamma 2.2 and 8 bits, on the render device
    (a host round trip of the samples took most of a GPU frame)."""
    y, x = wp.tid()
    c = wp.vec3(0.0)
    for sy in range(ss):
        for sx in range(ss):
            c += samples[y * ss + sy, x * ss + sx]
    c = c / float(ss * ss)
    for k in range(3):
        v = wp.pow(wp.clamp(c[k], 0.0, 1.0), 1.0 / 2.2) * 255.0 + 0.5
        image[y, x, k] = wp.uint8(int(v))

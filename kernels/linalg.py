"""Small vector kernels for the Lanczos iteration of the stability estimate (dot, axpy, scale)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel(grid_stride=False)
def dot_vec3(
    # In:
    a: wp.array[wp.vec3],
    b: wp.array[wp.vec3],
    # Out:
    result: wp.array[float],
):
    tid = wp.tid()
    wp.atomic_add(result, 0, wp.dot(a[tid], b[tid]))


@wp.kernel(grid_stride=False)
def lanczos_orthogonalize(
    # In:
    v: wp.array[wp.vec3],
    v_prev: wp.array[wp.vec3],
    alpha: float,
    beta: float,
    # In/out:
    w: wp.array[wp.vec3],
):
    tid = wp.tid()
    w[tid] = w[tid] - alpha * v[tid] - beta * v_prev[tid]


@wp.kernel(grid_stride=False)
def scale_vec3(
    # In:
    x: wp.array[wp.vec3],
    s: float,
    # Out:
    y: wp.array[wp.vec3],
):
    tid = wp.tid()
    y[tid] = s * x[tid]


def dot(a, b, scratch) -> float:
    """``a . b`` of two vec3 arrays, summed on their device (float32 atomics, then one read)."""
    scratch.zero_()
    wp.launch(dot_vec3, dim=a.shape[0], inputs=[a, b], outputs=[scratch], device=a.device)
    return float(scratch.numpy()[0])

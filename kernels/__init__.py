"""Warp kernels of cloth_warp, installed as ``cloth_warp.kernels``.

One module per pipeline stage, each kernel next to its thin launcher: ``springs`` (spring forces and the
linearised spring operator used by the stability estimate), ``integrate`` (position Verlet) and ``collide``
(spheres and planes). The launchers return early on zero counts and always pass ``device=`` explicitly.
"""

import warp as wp

# Gradients are never taken through these kernels; disabling the adjoints halves compile time.
wp.set_module_options({"enable_backward": False})

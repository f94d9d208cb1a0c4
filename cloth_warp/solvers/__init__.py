"""Solvers: how a substep (or a whole frame) advances a :class:`~cloth_warp.model.State`.

A solver implements :class:`Solver`; :func:`make_solver` is the one place that turns a method name into one.
The driver (:class:`cloth_warp.simulator.Simulator`) knows only this interface: a new solver is a new module
here (and its kernels), registered in ``SOLVERS``, and nothing else changes.
"""

from __future__ import annotations

from cloth_warp.errors import SceneError
from cloth_warp.solvers.base import Solver
from cloth_warp.solvers.implicit import ImplicitSolver
from cloth_warp.solvers.verlet import AtomicSolver, GatherSolver, SerialSolver

SOLVERS: dict[str, type[Solver]] = {cls.name: cls for cls in (GatherSolver, SerialSolver, AtomicSolver, ImplicitSolver)}
"""Method name -> solver class."""

METHODS = ("auto", *SOLVERS)


INTEGRATORS = ("verlet", "implicit")


def make_solver(
    method: str, model, control, *, integrator: str = "verlet", deterministic: bool = False, **options
) -> Solver:
    """The solver for ``method`` (``"auto"``: for ``integrator="verlet"`` the fastest deterministic explicit one
    for the model's device; for ``"implicit"``, the backward Euler solver).

    ``options`` go to the solver (``layout``; ``iterations`` and ``tolerance`` for the implicit one). Raises
    SceneError for an unknown method or integrator, one that does not run on the device, or a non-deterministic one
    when ``deterministic`` is asked.
    """
    if integrator not in INTEGRATORS:
        raise SceneError("integrator", f"must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    if method == "auto":
        method = "implicit" if integrator == "implicit" else "gather" if model.device.is_cuda else "serial"
    elif (method == "implicit") != (integrator == "implicit"):
        raise SceneError("method", f"{method!r} is not a solver of the {integrator!r} integrator")
    if method != "implicit":
        options.pop("iterations", None)
        options.pop("tolerance", None)
        options.pop("multigrid", None)
        options.pop("scheme", None)
    cls = SOLVERS.get(method)
    if cls is None:
        raise SceneError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    if ("cuda" if model.device.is_cuda else "cpu") not in cls.devices:
        raise SceneError("method", f"{method!r} runs on the {' and '.join(cls.devices).upper()} device only")
    if deterministic and not cls.deterministic:
        raise SceneError("method", f"{method!r} sums forces in thread order and is not deterministic; use another")
    return cls(model, control, **options)


__all__ = ["INTEGRATORS", "METHODS", "SOLVERS", "Solver", "make_solver"]

"""How a batch is cut into shards, and what each shard runs: the contiguous copy ranges, the sub-scene of one
range (its copies' varied values sliced from the batch's, never recomputed) and the settings every shard must
share with the single-process run for its bits to match (the substep count, chosen once for the whole batch by the
solver's analysis of the whole batch's model and parameters: no simulator is built for it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from cloth_warp.builder import ModelBuilder
from cloth_warp.errors import SceneError
from cloth_warp.model import set_per_world
from cloth_warp.scene import Batch, Scene
from cloth_warp.solvers.implicit import DEFAULT_ITERATIONS, DEFAULT_TOLERANCE, implicit_report
from cloth_warp.stability import analyze, choose_substeps, slow_substeps_message


@dataclass(frozen=True)
class Shard:
    """Copies ``[start, stop)`` of a batch, run by one worker."""

    index: int
    start: int
    stop: int

    @property
    def copies(self) -> int:
        return self.stop - self.start

    @property
    def name(self) -> str:
        return f"shard_{self.index:04d}"

    def describe(self) -> str:
        span = f"copy {self.start}" if self.copies == 1 else f"copies {self.start}-{self.stop - 1}"
        return f"shard {self.index} ({span})"


def split(copies: int, shards: int) -> list[Shard]:
    """``shards`` contiguous ranges of ``copies`` copies whose sizes differ by at most one (larger ones first).

    Raises:
        SceneError: naming ``--shards`` when ``shards`` is not in ``[1, copies]``.
    """
    if isinstance(shards, bool) or not isinstance(shards, int) or shards < 1:
        raise SceneError("--shards", f"must be an integer >= 1, got {shards!r}")
    if shards > copies:
        raise SceneError(
            "--shards", f"{shards} shards for {copies} {'copy' if copies == 1 else 'copies'}: at most one a copy"
        )
    size, extra = divmod(copies, shards)
    result, start = [], 0
    for k in range(shards):
        stop = start + size + (1 if k < extra else 0)
        result.append(Shard(k, start, stop))
        start = stop
    return result


def copy_alignment(shards: list[Shard]) -> int:
    """The largest number of copies that divides every shard's start: chunks of a multiple-writer store that are
    this many copies wide (or a divisor of it) never straddle two shards."""
    return math.gcd(*[s.start for s in shards[1:]]) if len(shards) > 1 else shards[0].stop


def sub_scene(scene: Scene, shard: Shard, substeps: int | str) -> Scene:
    """The scene of ``shard``'s copies alone, run at ``substeps`` (the whole batch's count): copy ``k`` of the shard
    is copy ``shard.start + k`` of the batch, with its varied values."""
    simulation = dataclasses.replace(scene.simulation, substeps=substeps)
    batch = scene.batch
    if batch is None:
        return dataclasses.replace(scene, simulation=simulation)
    vary = {path: list(values[shard.start : shard.stop]) for path, values in batch.vary.items()}
    part = Batch(count=shard.copies, spacing=batch.spacing, vary=vary)
    return dataclasses.replace(scene, simulation=simulation, batch=part)


def batch_substeps(scene: Scene, device) -> tuple[int, str, str | None]:
    """``(substeps, stability summary, slow-substeps warning or None)`` of the single-process run of the whole batch
    on ``device``:
    ``substeps = "auto"`` is the stability (or accuracy) analysis of every copy together, so it is made once here
    and every shard runs the number it gives; an explicit count is checked here against the whole batch's limit
    (a shard's own limit may be looser). Raises StabilityError or SceneError before anything is written.

    The numbers are those of ``Simulator.from_scene(scene, device=device)`` (its ``substeps``, ``stability_summary()``
    and ``slow_substeps_warning``), from what its analysis reads: the whole batch's model and the parameters of its
    control with the batch's varied values (``device``: a Warp device or its name, as ``check_devices`` gives)."""
    sim = scene.simulation
    model = ModelBuilder.from_scene(scene).finalize(device, worlds=scene.copies)
    # The analyses read gravity (implicit), drag and the host mirrors of stiffness, damping and masses (explicit).
    control = model.control(gravity=sim.gravity, drag=sim.drag)
    set_per_world(control, scene.batch.vary if scene.batch is not None else None)
    report = solver_report(model, control, 1.0 / sim.fps, sim)
    substeps = choose_substeps(report, sim.substeps, sim.allow_unstable)
    return substeps, report.describe(substeps), slow_substeps_message(report, sim.substeps, substeps)


def solver_report(model, control, frame_dt: float, simulation):
    """The report ``Solver.analyze`` gives for the solver a simulator of ``simulation``'s integrator makes (method
    ``"auto"``), linearised about the initial shape: the explicit solvers' stability limit
    (:func:`cloth_warp.stability.analyze`), the implicit one's accuracy bound, without building the solver."""
    if simulation.integrator != "implicit":
        return analyze(model, frame_dt, control=control)
    iterations = DEFAULT_ITERATIONS if simulation.iterations is None else int(simulation.iterations)
    tolerance = DEFAULT_TOLERANCE if simulation.tolerance is None else float(simulation.tolerance)
    return implicit_report(model, control, frame_dt, iterations, tolerance, scheme=simulation.scheme)

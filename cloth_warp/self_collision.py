"""Self-collision and cloth-cloth collision for the solvers that do not take it inside their iterations (the
explicit ones): a :class:`~cloth_warp.solvers.base.StepPass` after every substep, on the pairs that detection
(``contacts.py``) listed; kernels and the guarantee in ``kernels/self_collide.py``.

Within each batch copy every cloth collides with itself and with the copy's other cloths; copies never see
each other (the hash grid is grouped by copy), whatever their coordinates. Layers are kept at least the pair's
thickness apart: the larger ``Cloth.thickness`` of the primitives' vertices (the same distance a particle keeps
from a collider). Detection runs at the first substep of every frame and then every ``interval`` substeps, with
a range ``rd`` of 1.5 thicknesses (more for long substeps) that the bound on each vertex's motion makes safe:
no pair that detection did not list can come within reach before the next detection.

What is guaranteed: no vertex-triangle or edge-edge pair of one copy that shares no vertex, and was not within
``pi / 2`` thicknesses in the rest shape (closer, only a fold tighter than the thickness brings them together),
crosses during a substep (up to float32 rounding of the distances), because no member of a pair moves, relative
to the copy's common motion, by more than ``GAMMA`` (< 1/2) of the pair's distance. The cost of the guarantee:
near another layer a vertex moves at most ``GAMMA`` times the gap per substep (relative to the copy's common
motion, so a cloth falling or sliding as a whole is not held back), so with long substeps (the implicit
integrator at a few substeps a frame) fast folding is slowed down; with the explicit solver's substeps the bound
is far above the motion. What is not guaranteed: the separation, which the response restores over a few
substeps after an impact (a pair can be closer than its thickness, never crossed).
"""

from __future__ import annotations

import math

import warp as wp

from .contacts import GAMMA
from .kernels import self_collide, self_respond
from .solvers.base import StepPass

ITERATION_PERIOD = 1.0e-3
"""Response iterations: one per this much substep [s] (at least one, at most ``MAX_ITERATIONS``)."""
MAX_ITERATIONS = 8
FRICTION = 0.3
"""Coulomb friction between layers."""


class SelfCollision(StepPass):
    """Keeps every cloth of each batch copy from passing through itself and the copy's other cloths.

    Args:
        detection: the pairs (:class:`cloth_warp.contacts.SelfContactDetection`, the driver's
            ``Contacts.self_contact``).
        friction: Coulomb friction between layers.
        iterations: response passes per substep (Jacobi); default: one per millisecond of substep (the explicit
            solver's many small substeps need one; the implicit integrator's long ones more: one left the
            layers of a sheet draped over a sphere 1e-9 m apart at 4 substeps a frame, four kept 2 mm).
    """

    name = "self_collision"

    def __init__(self, detection, *, friction: float = FRICTION, iterations: int | None = None):
        self.detection = detection
        self.device = detection.device
        self.friction = float(friction)
        self.iterations = None if iterations is None else int(iterations)
        self._launches: dict = {}
        n = max(detection.particle_count, 1)
        acc = self.corrections = self_collide.Corrections()
        """What the response accumulates and ``finish_contacts`` applies (``kernels.self_collide.Corrections``)."""
        acc.q = wp.zeros((n, 3), dtype=wp.int64, device=self.device)
        acc.dq = wp.zeros((n, 3), dtype=wp.int64, device=self.device)
        acc.n = wp.zeros(n, dtype=int, device=self.device)
        acc.near = wp.full(n, self_collide.FAR, dtype=float, device=self.device)

    @property
    def contacts(self):
        """The pair lists and bounds (``kernels.self_collide.ContactLists``)."""
        return self.detection.lists

    def apply(self, state_in, state_out, control, contacts, dt, *, substep, substeps):
        if self.detection.particle_count == 0:
            return
        for launch in self._substep_launches(state_in, state_out, control, dt):
            launch.launch()

    def _reference_launches(self, state_in, state_out, control):
        """The copies' common motion this substep (per axis the part of the solver's proposal that every particle
        shares), that the bounds are relative to."""
        d, c, w = self.device, self.contacts, self.detection.model.world_count
        return [
            wp.launch(self_collide.bound_displacement, dim=self.detection.particle_count,
                      inputs=[control.params, state_in.particle_q, state_out.particle_q, c], device=d, record_cmd=True),
            wp.launch(self_collide.common_displacement, dim=w, inputs=[c], device=d, record_cmd=True),
        ]  # fmt: skip

    def _substep_launches(self, state_in, state_out, control, dt):
        """The response and clamp launches of a substep from ``state_in`` into ``state_out``, recorded once per
        pair of states: packing the two structs' arguments cost more than the kernels on the CPU device."""
        iterations = self.iterations or max(1, min(MAX_ITERATIONS, math.ceil(dt / ITERATION_PERIOD - 1e-9)))
        key = (id(state_in), id(state_out), id(control), iterations)
        launches = self._launches.get(key)
        if launches is None:
            det = self.detection
            d, n, e = self.device, det.particle_count, det.edge_count
            launches = self._reference_launches(state_in, state_out, control)
            for it in range(iterations):
                launches.append(
                    wp.launch(
                        self_respond.respond_contacts,
                        dim=n + e,
                        inputs=[
                            det.topology,
                            control.params,
                            self.contacts,
                            state_in.particle_q,
                            state_out.particle_q,
                            state_out.particle_dq,
                            self.friction,
                        ],
                        outputs=[self.corrections],
                        device=d,
                        record_cmd=True,
                    )
                )
                clamp = int(it == iterations - 1)
                launches.append(
                    wp.launch(
                        self_collide.finish_contacts,
                        dim=n,
                        inputs=[control.params, self.contacts, state_in.particle_q, 1.0, GAMMA, clamp],
                        outputs=[self.corrections, state_out.particle_q, state_out.particle_dq],
                        device=d,
                        record_cmd=True,
                    )
                )
            launches.append(
                wp.launch(
                    self_collide.advance_reference,
                    dim=det.model.world_count,
                    inputs=[self.contacts],
                    device=d,
                    record_cmd=True,
                )  # fmt: skip
            )
            self._launches[key] = launches
        return launches

    def kernels(self):
        return [self_collide, self_respond]

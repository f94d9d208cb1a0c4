"""Strain limiting (Provot 1995), for near-inextensible fabric in either integrator.

A cloth with ``max_strain`` (e.g. 0.01) has every structural edge (grid neighbours, mesh edges) held within that
fraction of its rest length: stretched no further (compressed, fabric buckles; limiting that too fought the folds
of a crumpling cloth and left the sweeps cycling). After every substep the pass runs ``sweeps`` Gauss-Seidel
sweeps over the edges, colour by colour, over-relaxed (``kernels/strain.py``); after the last substep of a frame
(or every substep, with ``sweeps`` < 0) it sweeps on until no edge that can move is past its bound, so the
guarantee holds at the end of every frame. That loop runs on the device (``wp.capture_while``: a conditional node
inside the frame's CUDA graph), capped at ``max_rounds`` rounds of ``ROUND_SWEEPS`` sweeps; frames that reach the
cap are counted (:attr:`StrainLimit.capped_frames`).

A correction moves positions and removes the edge's relative velocity past the bound: the stretch goes and its
velocity with it. Pinned particles never move; an edge between two pinned particles is left as it is.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from cloth_warp.kernels import strain
from cloth_warp.kernels.strain import (
    EDGES,
    PARTICLES,
    SWEEP,
    SWEEP_KERNELS,
    TETHERS,
    StrainEdges,
    StrainLimits,
    Tethers,
)
from cloth_warp.solvers.base import StepPass, substep_end

ROUND_SWEEPS = 4
"""Sweeps between two checks of the end-of-frame loop."""
MAX_ROUNDS = 2000
"""Rounds of the end-of-frame loop at most (8,000 sweeps)."""


class StrainLimit(StepPass):
    """Holds the model's strain-limited edges within their bounds."""

    name = "strain_limit"

    def __init__(self, model, *, sweeps: int = 1, max_rounds: int = MAX_ROUNDS):
        pairs, colour, rest, limit = model.strain_edges
        d = model.device
        self.worlds = model.world_count
        self.sweeps = int(sweeps)
        self.max_rounds = int(max_rounds)
        e = StrainEdges()
        e.a = wp.array(pairs[:, 0], dtype=int, device=d)
        e.b = wp.array(pairs[:, 1], dtype=int, device=d)
        e.rest = wp.array(rest, dtype=float, device=d)
        e.limit = wp.array(limit, dtype=float, device=d)
        e.particles = model.particles_per_world
        self.edges = e
        self.edge_count = len(pairs)
        bounds = np.concatenate([[0], np.cumsum(np.bincount(colour))])
        self.colors = [(int(a), int(b - a)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
        self.tethers = _tethers(model, d)
        """The long-range tethers (``particles == 0``: none)."""
        self.limits = StrainLimits()
        self.limits.edges = e
        self.limits.tethers = self.tethers
        self.has_colliders = model.colliders_per_world > 0
        self._ranges = {
            TETHERS: [(0, self.tethers.particles)] if self.tethers.particles > 0 else [],
            EDGES: self.colors,
            PARTICLES: [(0, e.particles)] if self.has_colliders else [],
        }
        """Per index space of :data:`~cloth_warp.kernels.strain.SWEEP`, the launches of a sweep: (first, count)."""
        self.serial = not d.is_cuda
        """On the CPU device (one thread) the sweeps and the loop are one launch each (``sweeps_serial``,
        ``converge_serial``: the same bits): a launch there costs about as much as a sweep of a 32^2 cloth."""
        self._launches: dict = {}
        self.violated = wp.zeros(1, dtype=int, device=d)
        self.world_violated = wp.zeros(self.worlds, dtype=int, device=d)
        self.all_worlds = wp.ones(self.worlds, dtype=int, device=d)
        self.active = wp.ones(self.worlds, dtype=int, device=d)
        """Worlds the end-of-frame loop's next round sweeps: those past a bound at its last check."""
        self.go = wp.zeros(1, dtype=int, device=d)
        self.rounds = wp.zeros(2, dtype=int, device=d)
        """Rounds of the last end-of-frame loop, and frames that ended at the cap so far."""

    def kernels(self):
        return [strain]

    def sweep(self, control, state, active=None, alpha: float = 1.0):
        """One sweep of the worlds flagged in ``active`` (default: all), ending out of the colliders (where they
        are at ``alpha`` of the frame): the stages of ``SWEEP``, a launch a colour of the edges."""
        active = self.all_worlds if active is None else active
        args = [self.limits, control.params, control.colliders, alpha, active]
        for stage, kernel in zip(SWEEP, SWEEP_KERNELS, strict=True):
            for first, count in self._ranges[stage.space]:
                wp.launch(
                    kernel,
                    dim=count * self.worlds,
                    inputs=[*args, first, count],
                    outputs=[state.particle_q, state.particle_dq],
                    device=state.particle_q.device,
                )

    def _check(self, control, state):
        d = state.particle_q.device
        wp.launch(
            strain.find_violation,
            dim=self.edge_count * self.worlds,
            inputs=[self.edges, self.edge_count, state.particle_q, control.params.inv_mass],
            outputs=[self.world_violated],
            device=d,
        )
        wp.launch(
            strain.update_active,
            dim=self.worlds,
            inputs=[self.world_violated],
            outputs=[self.active, self.violated],
            device=d,
        )
        counters = [self.violated, self.rounds, self.max_rounds]
        wp.launch(strain.continue_sweeps, dim=1, inputs=counters, outputs=[self.go], device=d)

    def _round(self, control, state):
        for _ in range(ROUND_SWEEPS):
            self.sweep(control, state, self.active)
        self._check(control, state)

    def _serial(self, kind, control, state, alpha):
        """The recorded one-thread launch ``kind`` ("sweeps" or "converge") on ``state``."""
        key = (kind, id(state), id(control))
        launch = self._launches.get(key)
        if launch is None:
            head = [self.limits, control.params, control.colliders, alpha]
            if kind == "sweeps":
                kernel, args = strain.sweeps_serial, [*head, self.sweeps]
            else:
                kernel, args = strain.converge_serial, [*head, ROUND_SWEEPS, self.max_rounds, self.rounds]
            launch = self._launches[key] = wp.launch(
                kernel, dim=1, inputs=args, outputs=[state.particle_q, state.particle_dq], device=self.rounds.device,
                record_cmd=True,
            )  # fmt: skip
        launch.set_param_by_name("alpha", float(alpha))
        launch.launch()

    def apply(self, state_in, state_out, control, contacts, dt, *, substep, substeps):
        alpha = substep_end(substep, substeps)
        converge = substep == substeps - 1 or self.sweeps < 0
        if self.serial:
            if converge or self.sweeps > 0:
                self._serial("converge" if converge else "sweeps", control, state_out, alpha)
            return
        if not converge:
            for _ in range(self.sweeps):
                self.sweep(control, state_out, alpha=alpha)
            return
        # The frame's last substep: sweep until every edge is within its bound (checked first: a frame that is
        # already within costs one check).
        wp.launch(strain.begin_rounds, dim=1, inputs=[self.rounds], device=self.rounds.device)
        self._check(control, state_out)
        wp.capture_while(self.go, self._round, control=control, state=state_out)

    @property
    def capped_frames(self) -> int:
        """Frames so far whose end-of-frame loop reached its cap with an edge still past its bound."""
        return int(self.rounds.numpy()[1])

    def warning(self) -> str | None:
        """A line for the run's summary when a frame ended at the cap, else None."""
        n = self.capped_frames
        if not n:
            return None
        return (
            f"strain limiting stopped at its cap ({self.max_rounds} checks, {ROUND_SWEEPS} sweeps apart) in {n} frame"
            f"{'s' if n != 1 else ''}: some edges were left past max_strain there"
        )

    @property
    def last_rounds(self) -> int:
        """Rounds (checks) the last frame's end-of-frame loop took."""
        return int(self.rounds.numpy()[0])

    def counters(self) -> dict:
        """What the pass has counted, kept in snapshots and checkpoints (``Simulator.counters``)."""
        return {"capped_frames": self.capped_frames}

    def restore_counters(self, counters: dict):
        """Sets what :meth:`counters` returned (missing: zero)."""
        self.rounds.assign(np.array([0, int(counters.get("capped_frames", 0))], np.int32))


def _tethers(model, device) -> Tethers:
    """The model's tethers on ``device``; without any, one-element placeholders and ``particles == 0`` (the sweeps
    skip them)."""
    t = Tethers()
    if model.tethers is None:
        offsets, pin, length, limit = np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros(1), np.zeros(1)
    else:
        offsets, pin, length, limit = model.tethers
    t.offsets = wp.array(offsets, dtype=int, device=device)
    t.pin = wp.array(pin, dtype=int, device=device)
    t.rest = wp.array(length, dtype=float, device=device)
    t.limit = wp.array(limit, dtype=float, device=device)
    t.particles = 0 if model.tethers is None else model.particles_per_world
    return t


def max_strain(q: np.ndarray, model) -> float:
    """The largest stretch ``|x_a - x_b| / rest - 1`` over every world's strain-limited edges at positions ``q``
    (numpy, shape (particle_count, 3)): what the guarantee is about, computed on the host."""
    pairs, _, rest, _ = model.strain_edges
    x = np.asarray(q, np.float64).reshape(model.world_count, model.particles_per_world, 3)
    length = np.linalg.norm(x[:, pairs[:, 1]] - x[:, pairs[:, 0]], axis=2)
    return float((length / rest - 1.0).max())

"""The explicit integrator's stability limit, and the substep count that respects it.

Derivation. Linearise the spring network about its current shape: ``M x'' = -K x - C x' + f_ext`` with
``K = sum ke (d d^T + max(0, 1 - L/l) (I - d d^T))`` and ``C = sum kd d d^T`` over the springs (each term on
its pair of particles), plus the bending operator ``B Q`` and its damping. The geometric term
``ke (1 - L/l) (I - d d^T)`` of a stretched spring raises the highest frequency by about its strain: near the
pins of a fine grid, where a single spring carries a cloth's weight, a tenth (measured: cotton at 33^2
swinging onto a sphere, corner springs 10% long, ``lambda_max`` 9% above the rest shape's). A compressed
spring's is negative and left out: that can only raise the estimate. A mesh material cloth's membrane triangles
(``kernels/membrane.py``) enter with the blocks of its implicit solve, a stretched direction's geometric term like a
spring's; the shear's second derivative ``sigma12`` (either sign) is left out, which can lower the estimate by about
``G gamma / S`` of it (well under 1% for fabric, inside ``AUTO_SAFETY``).
Position Verlet with the velocity taken as the last displacement over ``h``, and air drag as a factor
``e = exp(-drag h)`` on that displacement, is

    x[n+1] - x[n] = e (x[n] - x[n-1]) - h^2 M^-1 K x[n] - h M^-1 C (x[n] - x[n-1]).

For a mode with ``M^-1 K -> w^2`` and ``M^-1 C -> g`` (exact when ``C`` is proportional to ``K``, e.g. one
kd/ke ratio for all springs) the characteristic polynomial is
``z^2 - (1 + e - g h - w^2 h^2) z + (e - g h)``, and the Jury criterion for both roots inside the unit circle
reduces to ``w^2 h^2 + 2 g h < 2 (1 + e)`` (the other two conditions then hold). In matrix form the substep
``h`` is stable when

    rho(h) = lambda_max( W^1/2 (h^2 K + 2 h C) W^1/2 ) < 2 (1 + exp(-drag h)),      W = M^-1,

i.e. damping limits the step as much as stiffness does: ``2 h C`` is first order in ``h`` and dominates at
small steps. A Gershgorin bound on ``rho`` (the largest absolute row sum) is safe but loose: on Warp's
reference cloth it is 39% above ``lambda_max`` and would demand 13 substeps where 10 are stable. Here
``rho`` is estimated by Lanczos iteration on the actual operator, matrix-free on the model's device: on
that cloth within 0.02% of a dense eigen-solve after a few dozen matrix-vector products, approaching
from below. Pinned particles (``W = 0``) drop out.

The largest stable substep ``h_max`` solves ``rho(h) = 2 (1 + exp(-drag h))``; it is found from the bound
``rho(h) <= h^2 lambda_max(K~) + 2 h lambda_max(C~)`` and a few secant refinements on ``rho(h)`` itself.
``substeps="auto"`` takes ``h <= AUTO_SAFETY * h_max``; an explicit count with ``h > h_max`` is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import StabilityError
from .kernels import linalg
from .kernels.membrane import apply_membrane_operator
from .kernels.springs import ModelSprings, apply_bending_operator, apply_spring_operator
from .membrane import membrane_rows
from .model import tile_worlds

# auto substeps keep 10% below the estimated limit: room for the state moving away from the one the estimate
# linearises about (a stretched corner of a swinging sheet raises lambda_max by its strain), for Lanczos
# approaching rho from below, and for collisions. Where that is not enough, the driver redoes the frame with
# twice the substeps (Simulator.step).
AUTO_SAFETY = 0.9
# Lanczos steps: the largest Ritz value of a grid's operator settles to 1e-4 within about 40.
LANCZOS_STEPS = 60
LANCZOS_TOL = 1e-5
MAX_SUBSTEPS = 100_000
# Substeps a frame above which substeps = "auto" is warned about as slow.
SLOW_SUBSTEPS = 200


@dataclass
class StabilityReport:
    """Result of a stability analysis of one model."""

    h_max: float
    """Largest stable substep [s]."""
    lambda_stiffness: float
    """lambda_max of W^1/2 K W^1/2 [1/s^2] (the squared highest angular frequency)."""
    lambda_damping: float
    """lambda_max of W^1/2 C W^1/2 [1/s]."""
    frame_dt: float
    """Frame length [s] the substep counts refer to."""

    @property
    def min_substeps(self) -> int:
        """Fewest substeps per frame that are stable."""
        return _substeps_for(self.frame_dt, self.h_max)

    @property
    def auto_substeps(self) -> int:
        """Substeps chosen by ``substeps="auto"``: ``h <= AUTO_SAFETY * h_max``."""
        return _substeps_for(self.frame_dt, AUTO_SAFETY * self.h_max)

    def describe(self, substeps: int) -> str:
        h = self.frame_dt / substeps
        return (
            f"{substeps} substeps per frame (dt {h * 1e3:.4g} ms); stability limit dt <= {self.h_max * 1e3:.4g} ms, "
            f"i.e. >= {self.min_substeps} substeps at {1.0 / self.frame_dt:g} fps"
        )

    def check(self, substeps: int, allow_unstable: bool = False):
        """Raises :class:`StabilityError` if ``substeps`` per frame lie beyond the limit."""
        if self.frame_dt / substeps > self.h_max and not allow_unstable:
            raise StabilityError(
                f"substeps = {substeps} is beyond the explicit stability limit: dt = "
                f"{self.frame_dt / substeps * 1e3:.4g} ms > {self.h_max * 1e3:.4g} ms; at least {self.min_substeps} "
                f'substeps per frame are needed (use substeps = "auto", lower ke/kd, or pass allow_unstable)'
            )


def _substeps_for(frame_dt: float, h: float) -> int:
    if not math.isfinite(h) or h <= 0.0:
        return MAX_SUBSTEPS
    # A hair of slack so that a frame_dt / n exactly at the limit counts as n, not n + 1.
    return max(1, min(MAX_SUBSTEPS, math.ceil(frame_dt / h * (1.0 - 1e-9))))


@dataclass
class _SpringSystem:
    """The springs, materials and masses of some worlds, as the operator's kernel reads them."""

    device: object
    springs: ModelSprings
    """Pairs, rest lengths (the geometric stiffness of stretched springs needs them), materials and their ke, kd."""
    particle_sqrt_inv_mass: object
    inv_mass_host: np.ndarray
    q: object
    """Positions [m] to linearise about, shape (particles,), vec3."""
    bending: tuple | None = None
    """The model's bending rows (device arrays: offsets, neighbor, weight) and per particle its flexural
    rigidity B and bending damping beta B (host), or None."""
    particles_per_world: int = 1
    membrane: object = None
    """The model's membrane triangles (a ``kernels.membrane.Membrane``), or None."""
    triangles_per_world: int = 0
    materials_per_world: int = 1

    @property
    def particle_count(self) -> int:
        return len(self.inv_mass_host)

    @property
    def spring_count(self) -> int:
        return self.springs.indices.shape[0]


class _Operator:
    """Matrix-free ``x -> W^1/2 (a K + b C) W^1/2 x`` on the system's device, linearised about its ``q``."""

    def __init__(self, system: _SpringSystem):
        self.model = system
        d = system.device
        n = system.particle_count
        self.v = wp.zeros(n, dtype=wp.vec3, device=d)
        self.v_prev = wp.zeros(n, dtype=wp.vec3, device=d)
        self.w = wp.zeros(n, dtype=wp.vec3, device=d)
        self.scratch = wp.zeros(1, dtype=float, device=d)
        rng = np.random.default_rng(12345)
        start = rng.standard_normal((n, 3)).astype(np.float32)
        start *= (system.inv_mass_host > 0)[:, None]
        self.start = start
        self._coef = wp.zeros(n, dtype=float, device=d) if system.bending is not None else None
        self._coef_ab = None

    def apply(self, a: float, b: float, x, y):
        m = self.model
        y.zero_()
        if m.bending is not None:
            offsets, neighbor, weight, ke, kd = m.bending
            if self._coef_ab != (a, b):
                self._coef.assign((a * ke + b * kd).astype(np.float32))
                self._coef_ab = (a, b)
            wp.launch(
                apply_bending_operator,
                dim=m.particle_count,
                inputs=[offsets, neighbor, weight, self._coef, m.particle_sqrt_inv_mass, m.particles_per_world, x],
                outputs=[y],
                device=m.device,
            )
        if m.membrane is not None:
            wp.launch(
                apply_membrane_operator,
                dim=m.triangles_per_world * (m.particle_count // m.particles_per_world),
                inputs=[
                    m.membrane,
                    m.triangles_per_world,
                    m.particles_per_world,
                    m.materials_per_world,
                    m.springs.ke,
                    m.springs.kd,
                    m.particle_sqrt_inv_mass,
                    m.q,
                    a,
                    b,
                    x,
                ],  # fmt: skip
                outputs=[y],
                device=m.device,
            )
        if m.spring_count == 0:
            return
        wp.launch(
            apply_spring_operator,
            dim=m.spring_count,
            inputs=[m.springs, m.particle_sqrt_inv_mass, m.q, a, b, x],
            outputs=[y],
            device=m.device,
        )

    def lambda_max(self, a: float, b: float) -> float:
        """Largest eigenvalue of ``W^1/2 (a K + b C) W^1/2`` by Lanczos iteration (a lower estimate)."""
        if (self.model.spring_count == 0 and self.model.bending is None) or not np.any(self.start):
            return 0.0
        d = self.model.device
        norm = float(np.linalg.norm(self.start))
        self.v.assign(self.start / norm)
        self.v_prev.zero_()
        alphas, betas = [], []
        beta = 0.0
        estimate = 0.0
        for k in range(LANCZOS_STEPS):
            self.apply(a, b, self.v, self.w)
            alpha = linalg.dot(self.w, self.v, self.scratch)
            wp.launch(
                linalg.lanczos_orthogonalize,
                dim=self.w.shape[0],
                inputs=[self.v, self.v_prev, alpha, beta],
                outputs=[self.w],
                device=d,
            )
            alphas.append(alpha)
            beta = math.sqrt(max(linalg.dot(self.w, self.w, self.scratch), 0.0))
            if k % 5 == 4 or beta <= 1e-30:
                t = np.diag(alphas) + np.diag(betas, 1) + np.diag(betas, -1)
                new = float(np.linalg.eigvalsh(t)[-1])
                converged = abs(new - estimate) <= LANCZOS_TOL * abs(new)
                estimate = new
                if converged or beta <= 1e-30 * max(abs(new), 1.0):
                    break
            betas.append(beta)
            self.v_prev, self.v = self.v, self.v_prev
            wp.launch(linalg.scale_vec3, dim=self.w.shape[0], inputs=[self.w, 1.0 / beta], outputs=[self.v], device=d)
        if len(betas) >= len(alphas):
            betas = betas[: len(alphas) - 1]
        t = np.diag(alphas) + np.diag(betas, 1) + np.diag(betas, -1)
        return float(np.linalg.eigvalsh(t)[-1])


# At most this many particles are analysed at once: a batch of distinct copies is estimated in chunks,
# so the estimate's temporary arrays (28 bytes a spring) stay small however large the batch.
CHUNK_PARTICLES = 1 << 22


def representative_worlds(model, control, q_host: np.ndarray) -> list[int]:
    """One world of each group of identical worlds (same stiffness, damping, masses and positions).

    Identical copies have the same spectrum, so the limit of a batch is the limit of its distinct copies:
    4096 identical copies cost what one does."""
    n, m, worlds = model.particles_per_world, model.materials_per_world, model.world_count
    if worlds == 1:
        return [0]
    ke = control.material_ke_host.reshape(worlds, m)
    kd = control.material_kd_host.reshape(worlds, m)
    w = control.stability_inv_mass().reshape(worlds, n)
    q = np.ascontiguousarray(q_host, dtype=np.float32).reshape(worlds, n * 3)
    bend = np.concatenate([control.bend_ke_host, control.bend_kd_host]).reshape(2, worlds, -1)
    keys: dict = {}
    for k in range(worlds):
        keys.setdefault((ke[k].tobytes(), kd[k].tobytes(), w[k].tobytes(), q[k].tobytes(), bend[:, k].tobytes()), k)
    return list(keys.values())


def _sub_system(model, control, q_host: np.ndarray, worlds: list[int]) -> _SpringSystem:
    """The springs, materials, masses and positions of ``worlds`` as a system of their own (from the model's
    topology and the control's host mirrors)."""
    n, m = model.particles_per_world, model.materials_per_world
    r, d = len(worlds), model.device
    w = control.stability_inv_mass().reshape(model.world_count, n)[worlds].ravel()
    q = np.asarray(q_host, np.float32).reshape(model.world_count, n, 3)[worlds].reshape(-1, 3)
    springs = ModelSprings()
    springs.indices = wp.array(tile_worlds(model.springs_local, r, n), dtype=wp.vec2i, device=d)
    springs.rest = wp.array(np.tile(model.rest_length_local, r), dtype=float, device=d)
    springs.material = wp.array(tile_worlds(model.materials_local, r, m), dtype=int, device=d)
    springs.ke = wp.array(control.material_ke_host.reshape(-1, m)[worlds].ravel(), dtype=float, device=d)
    springs.kd = wp.array(control.material_kd_host.reshape(-1, m)[worlds].ravel(), dtype=float, device=d)
    return _SpringSystem(
        device=d,
        springs=springs,
        particle_sqrt_inv_mass=wp.array(np.sqrt(w), dtype=float, device=d),
        inv_mass_host=w,
        q=wp.array(q, dtype=wp.vec3, device=d),
        bending=_sub_bending(model, control, worlds),
        particles_per_world=n,
        membrane=None if model.membrane is None else membrane_rows(model),
        triangles_per_world=0 if model.membrane is None else len(model.membrane["area"]),
        materials_per_world=m,
    )


def _sub_bending(model, control, worlds: list[int]):
    """The bending rows and, per particle of ``worlds``, its cloth's B and beta B."""
    if model.bending is None:
        return None
    offsets, neighbor, weight, cloth = model.bending
    d, c = model.device, len(model.cloths)
    ke = control.bend_ke_host.reshape(-1, c)[worlds][:, cloth].ravel()
    kd = control.bend_kd_host.reshape(-1, c)[worlds][:, cloth].ravel()
    rows = [wp.array(a, dtype=t, device=d) for a, t in ((offsets, int), (neighbor, int), (weight, float))]
    return (*rows, ke.astype(np.float64), kd.astype(np.float64))


def analyze(model, frame_dt: float, *, control=None, q=None) -> StabilityReport:
    """Estimates the largest stable substep of ``model`` with ``control``'s parameters (default: the model's as
    built, without drag), linearised about ``q`` (a device array; default the initial shape).

    The largest air drag rate of any world counts: drag also bounds the explicit step. Identical worlds of a
    batch are analysed once (:func:`representative_worlds`), distinct ones in chunks of at most
    ``CHUNK_PARTICLES``; the batch's limit is the smallest.
    """
    control = model.control() if control is None else control
    q_host = model.initial_q if q is None else q.numpy()
    drag = float(control.drag_host.max())
    worlds = representative_worlds(model, control, q_host)
    per_chunk = max(1, CHUNK_PARTICLES // max(1, model.particles_per_world))
    reports = [
        _analyze(_Operator(_sub_system(model, control, q_host, worlds[k : k + per_chunk])), frame_dt, drag)
        for k in range(0, len(worlds), per_chunk)
    ]
    return min(reports, key=lambda r: r.h_max)


def _analyze(op: _Operator, frame_dt: float, drag: float) -> StabilityReport:
    lam_k = op.lambda_max(1.0, 0.0)
    lam_c = op.lambda_max(0.0, 1.0)

    def limit(h):
        return 2.0 * (1.0 + math.exp(-drag * h))

    def solve(scale):
        # Largest h with scale * (h^2 lam_k + 2 h lam_c) <= limit(h); the limit changes slowly with h.
        h = frame_dt
        for _ in range(4):
            lim = limit(h) / scale
            if lam_k > 0.0:
                h = (-lam_c + math.sqrt(lam_c * lam_c + lam_k * lim)) / lam_k
            elif lam_c > 0.0:
                h = lim / (2.0 * lam_c)
            else:
                return math.inf
        return h

    h = solve(1.0)  # safe: the bound is at least rho(h)
    if math.isfinite(h):
        # Refine on rho(h) itself: the bound is exact when C is proportional to K, loose when the stiffest
        # and the most damped modes differ.
        for _ in range(3):
            bound = h * h * lam_k + 2.0 * h * lam_c
            rho = op.lambda_max(h * h, 2.0 * h)
            scale = rho / bound if bound > 0.0 else 1.0
            if scale >= 1.0 - 1e-4:
                break
            h = solve(scale)
    return StabilityReport(h_max=h, lambda_stiffness=lam_k, lambda_damping=lam_c, frame_dt=frame_dt)


def choose_substeps(report, requested: int | str, allow_unstable: bool = False, factor: int = 1) -> int:
    """The substeps a frame that a run of ``requested`` substeps (``"auto"`` or a count) takes, given the solver's
    analysis ``report`` (``Solver.analyze``): ``"auto"`` is ``report.auto_substeps`` (at most ``MAX_SUBSTEPS``), a
    count is checked against the limit (:class:`StabilityError` beyond it unless ``allow_unstable``); either times
    ``factor``, the doubling of frames redone with more substeps. The simulator's choice, and a sharded batch's."""
    if requested == "auto":
        return min(MAX_SUBSTEPS, report.auto_substeps * factor)
    n = int(requested)
    report.check(n, allow_unstable)
    return n * factor


def slow_substeps_warning(sim) -> str | None:
    """:func:`slow_substeps_message` of a simulator's report, request and substeps."""
    return slow_substeps_message(sim.report, sim._requested_substeps, sim.substeps)  # noqa: SLF001 - the request


def slow_substeps_message(report, requested: int | str, substeps: int) -> str | None:
    """One line when ``substeps = "auto"`` chose more than ``SLOW_SUBSTEPS`` a frame: which term of the stability
    limit bounds the step (damping ``2 h lambda_C`` or stiffness ``h^2 lambda_K``, at the limit) and what to change;
    None otherwise (an explicit count, or few substeps, or a report without a stability limit)."""
    if requested != "auto" or substeps <= SLOW_SUBSTEPS:
        return None
    lam_k, lam_c, h = getattr(report, "lambda_stiffness", None), getattr(report, "lambda_damping", None), report.h_max
    if lam_k is None or lam_c is None:
        return None
    stiffness, damping = h * h * lam_k, 2.0 * h * lam_c
    if damping >= stiffness:
        term = f"damping (2 h lambda_C = {damping:.3g} against h^2 lambda_K = {stiffness:.3g} at the limit)"
        change = "lower the damping (kd, or a material's damping)"
    else:
        term = f"stiffness (h^2 lambda_K = {stiffness:.3g} against 2 h lambda_C = {damping:.3g} at the limit)"
        change = "lower the stiffness (ke, or a material's stiffness), raise the mass, or use fewer particles"
    return (
        f'substeps = "auto" chose {substeps} substeps a frame, which will be slow; the limit is set by {term}: {change}'
    )

"""Grain dynamics: velocity Verlet with Cundall local damping, and quasi-static relaxation.

One step (``fix nve/sphere`` of LAMMPS, half kicks; docs/model.md §R2.2)::

    v ← v + (Δt/2) F/m,  ω ← ω + (Δt/2) T/I            (F, T: damped forces of the last step)
    x ← x + Δt v,        θ ← θ + Δt ω
    neighbour list updated; contact history carried over a rebuild
    F, T ← contacts(x, v, ω) + walls + external            (v, ω at the half step)
    F_d = F − α |F| sign(v) per degree of freedom          (Cundall local damping)
    v ← v + (Δt/2) F_d/m, ω ← ω + (Δt/2) T_d/I

The forces of a step come from the fused kernels of :mod:`jwet.grains.kernel` (same law
as :func:`evaluate`, which returns the per-contact dicts for measures): the jitted loops
(:func:`run_scan`, :func:`relax_chunk`) compute each pair once on the half list of the
neighbour list (carried beside the state in the loop, rebuilt with the list); a single
:func:`step` (and :func:`finish`, which jwet.grains.batch vmaps) uses the full list.
Both give the same step to rounding (tests/grains/test_half_list.py).

Quasi-static relaxation runs steps until the unbalanced-force ratio (mean |F| over the
grains divided by the mean contact force) falls below a tolerance, or a step cap.

Pure functions of (system, state, grains, material, dt, loads); the host drivers
(:func:`relax`, :func:`run`) call jitted chunks and handle the neighbour-list overflow
between them (re-allocate, carry the history over, go on), never truncating a list.
A failure inside a chunk (non-finite state, unstable step, excessive overlap) sets its
bit of :class:`~jwet.grains.state.GrainError` and ends the chunk (under ``vmap``: freezes
that member); the drivers read the bits on the host and, with ``throw=True``, raise
:class:`GrainFailure` with one line naming the layer and the bits (:func:`failure_message`).
:func:`relax` reports by default (``throw=False``: the outcome is part of its result, and
the coupled run reads it), :func:`run` raises by default (it returns only the state).

Reference: Cundall, "Distinct element models of rock and soil structure" (1987) for the
local damping; LAMMPS ``fix nve/sphere`` and ``fix damping/cundall``.
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.grains import kernel
from jwet.grains import neighbors as nb
from jwet.grains.contact import pair_contacts, safe_norm
from jwet.grains.state import GrainError, Grains, GrainState, bead_inertia, bead_mass
from jwet.grains.walls import wall_contacts
from jwet.params import GrainMaterial, rayleigh_time

#: Fraction of the Rayleigh time of the smallest grain used as the default time step
#: (docs/model.md §R2.3: 0.2 T_R,min ≈ 3.4e-7 s is stable for the paper's grains).
DEFAULT_DT_FRACTION = 0.2


@dataclass(frozen=True)
class DEM:
    """Static description of a grain system: cell walls and neighbour-list settings.

    Hashable (it is a static argument of the jitted functions); the jax-md neighbour
    functions ride along but take no part in equality.
    """

    inner_radius: float
    outer_radius: float
    neighbor: nb.NeighborConfig
    neighbor_fn: Any = field(compare=False, repr=False)

    @property
    def n_grains(self) -> int:
        return self.neighbor.n_grains


def make_dem(inner_radius: float, outer_radius: float, n_grains: int, max_radius: float,
             skin: float | None = None, capacity_multiplier: float = 1.5, n_parked: int | None = None) -> DEM:
    """Build the static system for ``n_grains`` grains (active + parked) in the annulus.

    Args:
      max_radius: the largest grain radius that will ever be used (fixes the cut-off).
      skin: neighbour-list skin [m] (default 0.2 R_max, see :func:`neighbors.suggested_skin`).
      n_parked: how many padding grains need parking spots (default: all, the safe bound).
    """
    skin = nb.suggested_skin(2.0 * max_radius) if skin is None else float(skin)
    interaction = 2.0 * float(max_radius)
    cutoff = interaction + skin
    half = nb.box_half_width(outer_radius, cutoff, n_grains if n_parked is None else n_parked)
    config = nb.NeighborConfig(n_grains=int(n_grains), interaction_range=interaction, skin=skin,
                               half_box=half, capacity_multiplier=capacity_multiplier)
    return DEM(float(inner_radius), float(outer_radius), config, nb.make_neighbor_fn(config))


def dem_for_scene(scene, n_grains: int, **kwargs) -> DEM:
    """:func:`make_dem` for a :class:`jwet.scene.Scene` (cut-off from its largest grain)."""
    return make_dem(scene.inner_radius, scene.outer_radius, n_grains, 0.5 * scene.max_diameter, **kwargs)


def critical_time_step(grains: Grains, material: GrainMaterial) -> float:
    """The Rayleigh time T_R of the smallest active grain: no step may exceed it (host)."""
    r = np.asarray(grains.radius)[np.asarray(grains.active)]
    return rayleigh_time(float(r.min()), material)


def default_time_step(grains: Grains, material: GrainMaterial) -> float:
    """0.2 T_R,min (3.1e-7 s for the paper's grains)."""
    return DEFAULT_DT_FRACTION * critical_time_step(grains, material)


def check_time_step(dt: float, grains: Grains, material: GrainMaterial) -> None:
    """Refuse a time step past the critical one, with the numbers."""
    crit = critical_time_step(grains, material)
    if not (0.0 < float(dt) <= crit):
        raise ValueError(
            f"time step {float(dt):.3g} s is outside (0, T_R,min = {crit:.3g} s], the Rayleigh time of the "
            f"smallest grain; velocity Verlet with Hertz contacts is unstable there. "
            f"Use about {DEFAULT_DT_FRACTION * crit:.3g} s (0.2 T_R,min)."
        )


# --------------------------------------------------------------------------- forces
def evaluate(dem: DEM, position, velocity, spin, pair_history, wall_history, neighbors,
             grains: Grains, material: GrainMaterial, dt, external_force=None, external_torque=None):
    """All contact and wall forces at one configuration (pure).

    Returns ``(force, torque, pairs, walls)``: the undamped total force (N, 2) and torque
    (N,) on each grain including the external loads, and the per-contact dicts of
    :func:`jwet.grains.contact.pair_contacts` (shape (N, M)) and
    :func:`jwet.grains.walls.wall_contacts` (shape (N, 2)), whose ``history`` entries are
    the new tangential histories. ``dt = 0`` evaluates without advancing the history.
    """
    n = dem.n_grains
    idx = neighbors.idx
    valid = (idx < n) & grains.active[:, None] & grains.active[jnp.minimum(idx, n - 1)]
    j = jnp.minimum(idx, n - 1)
    radius = grains.radius
    e_star = material.effective_young_modulus
    g_star = material.effective_shear_modulus
    pairs = pair_contacts(
        position[:, None, :], position[j], velocity[:, None, :], velocity[j],
        spin[:, None], spin[j], radius[:, None], radius[j],
        pair_history, valid, e_star, g_star, material.friction, dt,
    )
    walls = wall_contacts(position, velocity, spin, radius, grains.active, wall_history,
                          dem.inner_radius, dem.outer_radius, e_star, g_star, material.friction, dt)
    force = pairs["force"].sum(axis=1) + walls["force"].sum(axis=1)
    torque = pairs["torque"].sum(axis=1) + walls["torque"].sum(axis=1)
    if external_force is not None:
        force = force + external_force
    if external_torque is not None:
        torque = torque + external_torque
    active = grains.active
    force = jnp.where(active[:, None], force, 0.0)
    torque = jnp.where(active, torque, 0.0)
    return force, torque, pairs, walls


def unbalanced_force_ratio(force, pairs, walls, active):
    """Mean |F| over the active grains divided by the mean |F_c| over the contacts.

    Zero when nothing pushes (no contact, no load); infinite for a loaded grain with no
    contact anywhere.
    """
    n_active = jnp.maximum(jnp.sum(active), 1)
    mean_unbalanced = jnp.sum(jnp.where(active, safe_norm(force), 0.0)) / n_active
    contact_sum = jnp.sum(jnp.where(pairs["in_contact"], safe_norm(pairs["force"]), 0.0)) + jnp.sum(
        jnp.where(walls["in_contact"], safe_norm(walls["force"]), 0.0))
    n_contacts = jnp.sum(pairs["in_contact"]) + jnp.sum(walls["in_contact"])
    mean_contact = contact_sum / jnp.maximum(n_contacts, 1)
    return jnp.where(mean_contact > 0, mean_unbalanced / jnp.where(mean_contact > 0, mean_contact, 1.0),
                     jnp.where(mean_unbalanced > 0, jnp.inf, 0.0))


def cundall_damping(force, velocity, alpha):
    """F_d = F − α |F| sign(v), component-wise (Cundall local damping)."""
    return force - alpha * jnp.abs(force) * jnp.sign(velocity)


def _stability_number(pairs, walls, grains: Grains, m, inertia, idx, dt):
    """max ω Δt over all contacts, normal and tangential (with rotation), ω² = k / m_eff."""
    n = grains.radius.shape[0]
    j = jnp.minimum(idx, n - 1)
    inv_m = 1.0 / m
    inv_rot = grains.radius**2 / inertia
    inv_n_pair = inv_m[:, None] + inv_m[j]
    inv_t_pair = inv_n_pair + inv_rot[:, None] + inv_rot[j]
    w2 = jnp.maximum(pairs["stiffness_n"] * inv_n_pair, pairs["stiffness_t"] * inv_t_pair)
    w2_wall = jnp.maximum(walls["stiffness_n"] * inv_m[:, None],
                          walls["stiffness_t"] * (inv_m + inv_rot)[:, None])
    # initial=0 keeps a list of zero capacity (no neighbours anywhere) legal
    w2max = jnp.maximum(jnp.max(jnp.where(pairs["in_contact"], w2, 0.0), initial=0.0),
                        jnp.max(jnp.where(walls["in_contact"], w2_wall, 0.0), initial=0.0))
    return jnp.sqrt(w2max) * dt


def _error_bits(position, velocity, force, pairs, walls, grains, m, inertia, idx, dt):
    finite = (jnp.all(jnp.isfinite(position)) & jnp.all(jnp.isfinite(velocity))
              & jnp.all(jnp.isfinite(force)))
    err = jnp.where(finite, 0, int(GrainError.NONFINITE))
    unstable = _stability_number(pairs, walls, grains, m, inertia, idx, dt) > 2.0
    err = err | jnp.where(unstable, int(GrainError.UNSTABLE_TIMESTEP), 0)
    n = grains.radius.shape[0]
    rmin_pair = jnp.minimum(grains.radius[:, None], grains.radius[jnp.minimum(idx, n - 1)])
    too_deep = jnp.any(pairs["overlap"] > 0.5 * rmin_pair) | jnp.any(walls["overlap"] > 0.5 * grains.radius[:, None])
    err = err | jnp.where(too_deep, int(GrainError.EXCESSIVE_OVERLAP), 0)
    return err.astype(jnp.int32)


# --------------------------------------------------------------------------- state
def init_state(dem: DEM, position, grains: Grains, material: GrainMaterial, velocity=None, spin=None,
               external_force=None, external_torque=None, neighbors=None) -> GrainState:
    """A state at rest (unless velocities are given), with a freshly allocated neighbour list.

    Host function (allocation fixes the list capacity). Pass ``neighbors`` to reuse a list
    of a given capacity (it is rebuilt at ``position``).
    """
    position = jnp.asarray(position)
    n = dem.n_grains
    if position.shape != (n, 2):
        raise ValueError(f"positions must have shape ({n}, 2) for this system, got {position.shape}")
    if neighbors is None:
        neighbors = nb.allocate(dem.neighbor_fn, position, dem.neighbor)
    else:
        neighbors = nb.force_rebuild(neighbors, position, dem.neighbor)
    if bool(neighbors.did_buffer_overflow):
        raise RuntimeError("neighbour list allocation overflowed; increase capacity_multiplier")
    dtype = position.dtype
    velocity = jnp.zeros((n, 2), dtype) if velocity is None else jnp.asarray(velocity, dtype)
    spin = jnp.zeros((n,), dtype) if spin is None else jnp.asarray(spin, dtype)
    pair_history = jnp.zeros(neighbors.idx.shape, dtype)
    wall_history = jnp.zeros((n, 2), dtype)
    force, torque, pairs, walls = evaluate(dem, position, velocity, spin, pair_history, wall_history,
                                           neighbors, grains, material, 0.0, external_force, external_torque)
    ratio = unbalanced_force_ratio(force, pairs, walls, grains.active)
    return GrainState(
        position=position, velocity=velocity, spin=spin, angle=jnp.zeros((n,), dtype),
        force=cundall_damping(force, velocity, material.local_damping),
        torque=cundall_damping(torque, spin, material.local_damping),
        pair_history=pair_history, wall_history=wall_history, neighbors=neighbors,
        unbalanced_ratio=ratio, error=jnp.zeros((), jnp.int32), step=jnp.zeros((), jnp.int32),
    )


def drift(state: GrainState, grains: Grains, material: GrainMaterial, dt):
    """First half of a step: half kick and drift. Returns (position, angle, v_half, ω_half)."""
    active = grains.active
    m = bead_mass(grains.radius, material.density)
    inertia = bead_inertia(grains.radius, material.density)
    half = 0.5 * dt
    v_half = jnp.where(active[:, None], state.velocity + half * state.force / m[:, None], 0.0)
    w_half = jnp.where(active, state.spin + half * state.torque / inertia, 0.0)
    return state.position + dt * v_half, state.angle + dt * w_half, v_half, w_half


def finish(dem: DEM, state: GrainState, drifted, neighbors, grains: Grains, material: GrainMaterial, dt,
           external_force=None, external_torque=None) -> GrainState:
    """Second half of a step, given the drifted configuration and its updated neighbour list.

    Carries the history over a rebuild, evaluates the forces, damps and kicks. A list that
    overflowed rejects the step: the input state is returned with ``NEIGHBOR_OVERFLOW`` set.
    """
    return _finish(dem, state, drifted, neighbors, None, grains, material, dt, external_force, external_torque)[0]


def _finish(dem: DEM, state: GrainState, drifted, neighbors, half, grains: Grains, material: GrainMaterial, dt,
            external_force=None, external_torque=None):
    """:func:`finish`, on the half list ``half`` of ``state.neighbors`` when one is given.

    Returns ``(state, half)``: with a half list, the half list of the new neighbour list
    (rebuilt with it, in the same branch as the history remap), else None.
    """
    position, angle, v_half, w_half = drifted
    active = grains.active
    m = bead_mass(grains.radius, material.density)
    inertia = bead_inertia(grains.radius, material.density)
    half_dt = 0.5 * dt
    overflow = neighbors.did_buffer_overflow.astype(bool)

    def carried(h):
        return nb.remap_history(state.neighbors.idx, h[0], neighbors.idx, dem.n_grains), (
            None if half is None else nb.half_list(neighbors.idx, dem.n_grains))

    pair_history, new_half = jax.lax.cond(nb.was_rebuilt(state.neighbors, neighbors), carried, lambda h: h,
                                          (state.pair_history, half))
    args = (position, v_half, w_half, pair_history, state.wall_history)
    rest = (grains.radius, active, 1.0 / m, grains.radius**2 / inertia, dem.inner_radius, dem.outer_radius,
            material.effective_young_modulus, material.effective_shear_modulus, material.friction, dt,
            external_force, external_torque)
    if half is None:
        forces = kernel.step_forces(*args, neighbors.idx, *rest)
    else:
        forces = kernel.half_step_forces(*args, new_half, *rest)
    alpha = material.local_damping
    force_d = cundall_damping(forces.force, v_half, alpha)
    torque_d = cundall_damping(forces.torque, w_half, alpha)
    velocity = jnp.where(active[:, None], v_half + half_dt * force_d / m[:, None], 0.0)
    spin = jnp.where(active, w_half + half_dt * torque_d / inertia, 0.0)

    ratio, err = kernel.ratio_and_error(position, velocity, forces, active, dt)
    new = GrainState(
        position=position, velocity=velocity, spin=spin, angle=angle, force=force_d, torque=torque_d,
        pair_history=forces.pair_history, wall_history=forces.wall_history, neighbors=neighbors,
        unbalanced_ratio=ratio, error=state.error | err, step=state.step + 1,
    )
    rejected = (state.replace(error=state.error | int(GrainError.NEIGHBOR_OVERFLOW)), half)
    # A select per leaf, not a branch: on CPU a lax.cond copies every leaf of the state
    # on its way out, a select fuses into the fusions that make the new leaves.
    return jax.tree.map(lambda old, fresh: jnp.where(overflow, old, fresh), rejected, (new, new_half))


class _Carry(NamedTuple):
    """Loop carry of the jitted step loops: the state and the half list of its neighbour list."""

    state: GrainState
    half: nb.HalfList


def _carry(dem: DEM, state: GrainState) -> _Carry:
    return _Carry(state, nb.half_list(state.neighbors.idx, dem.n_grains))


def _step_carry(dem: DEM, c: _Carry, grains: Grains, material: GrainMaterial, dt, external_force=None,
                external_torque=None) -> _Carry:
    """:func:`step` on the half list (each pair once, :func:`jwet.grains.kernel.half_step_forces`)."""
    drifted = drift(c.state, grains, material, dt)
    neighbors = nb.update(c.state.neighbors, drifted[0], dem.neighbor)
    return _Carry(*_finish(dem, c.state, drifted, neighbors, c.half, grains, material, dt,
                           external_force, external_torque))


def step(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial, dt,
         external_force=None, external_torque=None) -> GrainState:
    """One velocity-Verlet step with Cundall damping (pure; see the module docstring).

    A step whose neighbour-list rebuild overflows is rejected: the returned state is the
    input state with the ``NEIGHBOR_OVERFLOW`` bit set.
    """
    drifted = drift(state, grains, material, dt)
    neighbors = nb.update(state.neighbors, drifted[0], dem.neighbor)
    return finish(dem, state, drifted, neighbors, grains, material, dt, external_force, external_torque)


def _run_while(dem, state, grains, material, dt, max_steps, tolerance, external_force, external_torque):
    """Steps until converged (ratio < tolerance), an error, or ``max_steps`` in this call."""
    start = state.step

    def cond(c):
        s = c.state
        busy = (s.step - start) < max_steps
        ok = s.error == 0
        unconverged = ~(s.unbalanced_ratio < tolerance) | (s.step == start)
        return busy & ok & unconverged

    def body(c):
        return _step_carry(dem, c, grains, material, dt, external_force, external_torque)

    return jax.lax.while_loop(cond, body, _carry(dem, state)).state


@functools.partial(jax.jit, static_argnames=("dem",))
def relax_chunk(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial, dt, max_steps,
                tolerance, external_force=None, external_torque=None) -> GrainState:
    """Jitted: at most ``max_steps`` steps, stopping early at convergence or on an error.

    ``tolerance = -1`` never converges (a plain run of ``max_steps``). Under ``vmap``
    every member stops on its own condition (the batched loop freezes finished members).
    """
    return _run_while(dem, state, grains, material, dt, max_steps, tolerance, external_force, external_torque)


@functools.partial(jax.jit, static_argnames=("dem", "n_steps"))
def run_scan(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial, dt, n_steps: int,
             external_force=None, external_torque=None) -> GrainState:
    """Jitted: exactly ``n_steps`` steps with ``lax.scan`` (steps after an error are no-ops)."""

    def body(c, _):
        new = _step_carry(dem, c, grains, material, dt, external_force, external_torque)
        # a select rather than lax.cond, which copies every leaf of the state on CPU
        return jax.tree.map(lambda old, fresh: jnp.where(c.state.error != 0, old, fresh), c, new), None

    carry, _ = jax.lax.scan(body, _carry(dem, state), None, length=n_steps)
    return carry.state


# --------------------------------------------------------------------------- host drivers
class GrainFailure(FloatingPointError):
    """The grain dynamics failed (raised by the host drivers with ``throw=True``)."""


def failure_message(code: int, where: str, steps: int | None = None) -> str:
    """One line: the grain layer, the driver, the steps taken and the error bits by name.

    ``NEIGHBOR_OVERFLOW`` is left out: the drivers recover from it on the host."""
    from jwet.errors import failure_line
    from jwet.grains.state import _GRAIN_ERROR_NAMES

    fatal = int(code) & ~int(GrainError.NEIGHBOR_OVERFLOW)
    after = "" if steps is None else f" after {steps} steps"
    return failure_line(f"grain dynamics ({where})", fatal, GrainError, _GRAIN_ERROR_NAMES, after.strip())


def _fatal(code: int) -> int:
    return int(code) & ~int(GrainError.NEIGHBOR_OVERFLOW)


class RelaxOutcome(enum.IntEnum):
    CONVERGED = 0
    CAPPED = 1
    FAILED = 2


@dataclass(frozen=True)
class RelaxResult:
    """What a relaxation did: outcome, steps taken, final ratio, error code, re-allocations."""

    outcome: RelaxOutcome
    steps: int
    unbalanced_ratio: float
    error: int
    reallocations: int

    @property
    def message(self) -> str:
        if self.outcome == RelaxOutcome.CONVERGED:
            return f"converged in {self.steps} steps (unbalanced-force ratio {self.unbalanced_ratio:.3g})"
        if self.outcome == RelaxOutcome.CAPPED:
            return f"step cap reached after {self.steps} steps (unbalanced-force ratio {self.unbalanced_ratio:.3g})"
        return f"failed after {self.steps} steps: {GrainError.describe(self.error)}"


def recover_overflow(dem: DEM, state: GrainState) -> GrainState:
    """Host: re-allocate a larger neighbour list and carry the history over."""
    new_nbrs, history = nb.reallocate(dem.neighbor_fn, state.neighbors, state.pair_history,
                                      state.position, dem.neighbor)
    return state.replace(neighbors=new_nbrs, pair_history=history,
                         error=state.error & ~int(GrainError.NEIGHBOR_OVERFLOW))


def relax(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial, dt, *,
          tolerance: float = 1e-4, max_steps: int = 200_000, chunk: int = 5_000,
          external_force=None, external_torque=None, progress: Callable[[int, float], None] | None = None,
          throw: bool = False, check_dt: bool = True, raise_on_failure: bool | None = None):
    """Quasi-static relaxation to an unbalanced-force ratio below ``tolerance``.

    Runs jitted chunks of at most ``chunk`` steps; between chunks the host re-allocates
    an overflowed neighbour list (carrying the contact history) and checks the error code.
    ``progress(steps, ratio)`` is called after each chunk. Returns ``(state, RelaxResult)``.
    A time step past the critical one is refused unless ``check_dt=False``.

    A failure (an error bit of :class:`GrainError`): ``throw=False`` (default) returns the
    state at the failing step and a result with outcome ``FAILED``, the bits in ``error``;
    ``throw=True`` raises :class:`GrainFailure` (one line: layer, steps, bits).
    ``raise_on_failure``: the former name of ``throw`` (wins when given).
    """
    throw = throw if raise_on_failure is None else raise_on_failure
    if check_dt:
        check_time_step(dt, grains, material)

    def advance(s, budget):
        return relax_chunk(dem, s, grains, material, dt, budget, tolerance, external_force, external_torque)

    state, result = drive_chunks(dem, state, advance, tolerance=tolerance, max_steps=max_steps, chunk=chunk,
                                 progress=progress)
    if throw and result.outcome == RelaxOutcome.FAILED:
        raise GrainFailure(failure_message(result.error, "relax", result.steps))
    return state, result


def drive_chunks(dem: DEM, state: GrainState, advance: Callable[[GrainState, int], GrainState], *,
                 tolerance: float, max_steps: int, chunk: int, progress=None):
    """The host loop of every relaxation: jitted chunks, overflow recovery, outcome.

    ``advance(state, budget)`` runs at most ``budget`` steps (a jitted chunk that stops at
    convergence or an error). Between chunks an overflowed neighbour list is re-allocated
    (history carried) and the error code is read. Returns ``(state, RelaxResult)``.
    """
    steps_done = 0
    reallocations = 0
    while True:
        budget = min(chunk, max_steps - steps_done)
        before = int(state.step)
        state = advance(state, budget)
        steps_done += int(state.step) - before
        code = int(state.error)
        if code & GrainError.NEIGHBOR_OVERFLOW:
            state = recover_overflow(dem, state)
            reallocations += 1
            code = int(state.error)
        ratio = float(state.unbalanced_ratio)
        if progress is not None:
            progress(steps_done, ratio)
        if code:
            return state, RelaxResult(RelaxOutcome.FAILED, steps_done, ratio, code, reallocations)
        if ratio < tolerance and steps_done > 0:
            return state, RelaxResult(RelaxOutcome.CONVERGED, steps_done, ratio, 0, reallocations)
        if steps_done >= max_steps:
            return state, RelaxResult(RelaxOutcome.CAPPED, steps_done, ratio, 0, reallocations)


def run(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial, dt, n_steps: int, *,
        chunk: int = 5_000, external_force=None, external_torque=None, check_dt: bool = True,
        throw: bool = True) -> GrainState:
    """Exactly ``n_steps`` steps (no convergence test), recovering from overflow on the host.

    If the dynamics fail: ``throw=True`` (default) raises :class:`GrainFailure` (a
    ``FloatingPointError``) with one line naming the layer and the error bits;
    ``throw=False`` returns the state at the failing step, its ``error`` holding the bits
    (``state.step`` tells how far it got). ``ValueError`` for a time step past the
    critical one (unless ``check_dt=False``).
    """
    if check_dt:
        check_time_step(dt, grains, material)
    done = 0
    while done < n_steps:
        budget = min(chunk, n_steps - done)
        before = int(state.step)
        state = relax_chunk(dem, state, grains, material, dt, budget, -1.0, external_force, external_torque)
        done += int(state.step) - before
        if int(state.error) & GrainError.NEIGHBOR_OVERFLOW:
            state = recover_overflow(dem, state)
        if _fatal(state.error):
            if throw:
                raise GrainFailure(failure_message(state.error, "run", done))
            return state
    return state


@functools.partial(jax.jit, static_argnames=("dem",))
def contacts_now(dem: DEM, state: GrainState, grains: Grains, material: GrainMaterial,
                 external_force=None, external_torque=None):
    """The contact forces of a state without advancing anything (for measures)."""
    return evaluate(dem, state.position, state.velocity, state.spin, state.pair_history, state.wall_history,
                    state.neighbors, grains, material, 0.0, external_force, external_torque)

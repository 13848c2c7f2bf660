"""Fused force kernel of one DEM step: contacts, walls, and the per-step checks in one pass.

The contact law is that of :mod:`jwet.grains.contact` and :mod:`jwet.grains.walls`
(Hertz normal force, incremental Mindlin tangential force with Coulomb slip, torque lever
R − δ/2 between grains, R − δ/2 at a wall; docs/model.md §R2.1–R2.2)::

    δ = R_i + R_j − r,   a = √(R* δ),   F_n = (4/3) E* a δ,   k_n = 2 E* a,   k_t = 8 G* a
    F_t ← clip(F_t − k_t v_t Δt, ±μ F_n)

:func:`jwet.grains.dynamics.evaluate` returns every per-contact quantity (dicts over the
(N, M) slots of the Dense neighbour list) for measures; a time step needs far less: the
summed force and torque on each grain, the new tangential histories, and four numbers
for the error bits and the convergence test. This kernel computes only those: the lanes
are the M neighbour slots and the two walls, (M + 2, N) with the grain index last; one
gather of a (9, N) table brings each lane its partner's position, velocity, spin·R,
radius, 1/m, 1/m + R²/I and activity; the five per-grain sums are one reduction, the
four scalars two more. The step got 1.4-1.8x faster in CPU time than with ``evaluate``
at N = 1109 (one core, single-threaded XLA, the two versions side by side in one
process, 2026-12-21); against LAMMPS see benchmarks/dem_throughput.py. Two differences from
``evaluate``, in rounding only (tests/grains/test_kernel.py):

* F_n = (4/3) E* a δ in closed form (as LAMMPS ``hertz/material`` writes it) instead of
  the derivative of jax-md's ``soft_sphere`` energy (a ``pow`` per slot);
* the sums over the slots and walls are taken in one order.

The Dense list is a full list (each contact seen from both grains): the force on j of
the pair (i, j) is computed again in j's row, with exactly the opposite sign (the scalar
history is the same from both sides, docs/model.md §R2.2), so no scatter is needed. A
half list (each pair once, the reaction scattered with a segment sum) would halve the
contact arithmetic, at the price of a scatter and of a second pair layout in the state,
which every measure (``evaluate``'s (N, M) dicts, jwet.analysis, jwet.sensitivity) and
the checkpoints read; it was not tried here.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.grains.state import GrainError


class StepForces(NamedTuple):
    """What one step needs from the contacts (all SI).

    force (N, 2), torque (N,): undamped totals with the external loads, zero on inactive
    grains. pair_history (N, M), wall_history (N, 2): new tangential forces.
    w2_max: the largest ω² = k/m_eff over the contacts (stability check).
    too_deep: some overlap exceeds half the smaller radius.
    contact_force_sum, n_contacts: Σ|F_c| and the number of contacts (both halves of the
    list and the walls, as ``unbalanced_force_ratio`` counts them).
    """

    force: jax.Array
    torque: jax.Array
    pair_history: jax.Array
    wall_history: jax.Array
    w2_max: jax.Array
    too_deep: jax.Array
    contact_force_sum: jax.Array
    n_contacts: jax.Array


def _guarded_sqrt(x, ok):
    """√x where ``ok`` (finite gradient elsewhere), 0 elsewhere."""
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def step_forces(position, velocity, spin, pair_history, wall_history, idx, radius, active, inv_mass,
                inv_rot_mass, inner_radius, outer_radius, effective_young, effective_shear, friction, dt,
                external_force=None, external_torque=None) -> StepForces:
    """Contacts of all grains with their neighbours and the walls, reduced to what a step needs.

    Args:
      position, velocity: (N, 2); spin, radius, inv_mass (1/m), inv_rot_mass (R²/I): (N,);
      active: (N,) bool; pair_history: (N, M) and idx: (N, M) of the Dense list (idx = N
      marks an empty slot); wall_history: (N, 2), inner wall first.

    Layout: lanes are (M + 2, N), the M neighbour slots then the inner and the outer wall,
    grain index last; everything a lane needs from its partner comes from one gather of
    a (9, N) table, and the five per-grain sums come from one reduction.
    """
    n, m_slots = idx.shape
    dtype = position.dtype
    x, y = position[:, 0], position[:, 1]
    vx, vy = velocity[:, 0], velocity[:, 1]
    inv_t = inv_mass + inv_rot_mass

    # --- geometry of the pair lanes (M, N): one gather of the partners' properties
    table = jnp.stack([x, y, vx, vy, spin * radius, radius, inv_mass, inv_t, active.astype(dtype)])
    slot = idx.T
    partner = table[:, jnp.minimum(slot, n - 1)]                      # (9, M, N)
    dx = partner[0] - x
    dy = partner[1] - y
    r2 = dx * dx + dy * dy
    positive = r2 > 0
    r = jnp.sqrt(jnp.where(positive, r2, 1.0))
    rj = partner[5]
    sigma = radius + rj
    p_overlap = sigma - r
    p_contact = (slot < n) & active & (partner[8] > 0) & positive & (p_overlap > 0)
    p_reduced = radius * rj / jnp.where(sigma > 0, sigma, 1.0)

    # --- geometry of the wall lanes (2, N): inner (convex, s = −1) and outer (concave, s = +1)
    sign = jnp.asarray([[-1.0], [1.0]], dtype)
    wall_r = jnp.stack([jnp.full((1,), inner_radius, dtype), jnp.full((1,), outer_radius, dtype)])
    dist2 = x * x + y * y
    has_dist = dist2 > 0
    dist = jnp.sqrt(jnp.where(has_dist, dist2, 1.0))
    w_overlap = radius + sign * dist - sign * wall_r                  # R_in + R − |x|,  |x| + R − R_out
    w_contact = active & has_dist & (w_overlap > 0)
    w_reduced = radius * wall_r / (wall_r - sign * radius)

    # --- the contact law on all M + 2 lanes
    zeros = jnp.zeros((2, n), dtype)
    contact = jnp.concatenate([p_contact, w_contact])
    overlap = jnp.where(contact, jnp.concatenate([p_overlap, w_overlap]), 0.0)
    nx = jnp.where(contact, jnp.concatenate([dx / r, sign * x / dist]), 0.0)   # from the grain to the partner
    ny = jnp.where(contact, jnp.concatenate([dy / r, sign * y / dist]), 0.0)
    reduced = jnp.concatenate([p_reduced, w_reduced])
    a = _guarded_sqrt(reduced * overlap, contact)
    fn = (4.0 / 3.0) * effective_young * a * overlap
    kt = 8.0 * effective_shear * a
    # t = (−n_y, n_x); v_t = (v_i − v_j)·t + ω_i R_i + ω_j R_j (a wall does not move)
    vt = ((vx - jnp.concatenate([partner[2], zeros])) * (-ny) + (vy - jnp.concatenate([partner[3], zeros])) * nx
          + spin * radius + jnp.concatenate([partner[4], zeros]))
    limit = friction * fn
    history = jnp.concatenate([pair_history.T, wall_history.T])
    ft = jnp.where(contact, jnp.clip(history - kt * vt * dt, -limit, limit), 0.0)
    cfx = -fn * nx - ft * ny
    cfy = -fn * ny + ft * nx
    torque = (radius - 0.5 * overlap) * ft
    w2 = jnp.where(contact, jnp.maximum(2.0 * effective_young * a * (inv_mass + jnp.concatenate([partner[6], zeros])),
                                        kt * (inv_t + jnp.concatenate([partner[7], zeros]))), 0.0)
    half_partner = jnp.concatenate([0.5 * rj, jnp.full((2, n), jnp.inf, dtype)])
    deep = overlap > jnp.minimum(0.5 * radius, half_partner)
    fnorm = _guarded_sqrt(cfx * cfx + cfy * cfy, contact)
    sums = jnp.sum(jnp.stack([cfx, cfy, torque, fnorm, contact.astype(dtype)]), axis=1)   # (5, N)
    peaks = jnp.max(jnp.stack([w2, deep.astype(dtype)]), axis=1, initial=0.0)                # (2, N)

    force = sums[:2].T
    tq = sums[2]
    if external_force is not None:
        force = force + external_force
    if external_torque is not None:
        tq = tq + external_torque
    force = jnp.where(active[:, None], force, 0.0)
    tq = jnp.where(active, tq, 0.0)
    # the scalars in two reductions (each scalar reduction is a pass of its own on CPU)
    totals = jnp.sum(jnp.stack([sums[3], sums[4]]), axis=1)
    maxima = jnp.max(peaks, axis=1)
    return StepForces(force=force, torque=tq, pair_history=ft[:m_slots].T, wall_history=ft[m_slots:].T,
                      w2_max=maxima[0], too_deep=maxima[1] > 0,
                      contact_force_sum=totals[0], n_contacts=totals[1])


def ratio_and_error(position, velocity, forces: StepForces, active, dt):
    """(unbalanced-force ratio, :class:`GrainError` bits) of a step, from one reduction over the grains.

    The ratio is mean |F| over the active grains over the mean contact force, as
    ``dynamics.unbalanced_force_ratio`` (zero when nothing pushes, infinite for a loaded
    grain with no contact anywhere). The bits: non-finite position, velocity or force
    (x·0 is 0 for a finite x and NaN otherwise, so one sum tests them all), ω Δt > 2 for
    the stiffest contact, an overlap past half the smaller radius.
    """
    force = forces.force
    sq = jnp.sum(force * force, axis=-1)
    norm = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
    poison = jnp.sum((position + velocity + force) * 0.0, axis=-1)
    totals = jnp.sum(jnp.stack([jnp.where(active, norm, 0.0), active.astype(norm.dtype), poison]), axis=1)
    mean_unbalanced = totals[0] / jnp.maximum(totals[1], 1.0)
    mean_contact = forces.contact_force_sum / jnp.maximum(forces.n_contacts, 1.0)
    ratio = jnp.where(mean_contact > 0, mean_unbalanced / jnp.where(mean_contact > 0, mean_contact, 1.0),
                      jnp.where(mean_unbalanced > 0, jnp.inf, 0.0))
    err = jnp.where(totals[2] == 0, 0, int(GrainError.NONFINITE))
    err = err | jnp.where(jnp.sqrt(forces.w2_max) * dt > 2.0, int(GrainError.UNSTABLE_TIMESTEP), 0)
    err = err | jnp.where(forces.too_deep, int(GrainError.EXCESSIVE_OVERLAP), 0)
    return ratio, err.astype(jnp.int32)

"""Fused force kernel of one DEM step: contacts, walls, and the per-step checks in one pass.

The contact law is that of :mod:`jwet.grains.contact` and :mod:`jwet.grains.walls`
(Hertz normal force, incremental Mindlin tangential force with Coulomb slip, torque lever
R − δ/2 between grains, R − δ/2 at a wall; docs/model.md §R2.1–R2.2)::

    δ = R_i + R_j − r,   a = √(R* δ),   F_n = (4/3) E* a δ,   k_n = 2 E* a,   k_t = 8 G* a
    F_t ← clip(F_t − k_t v_t Δt, ±μ F_n)

:func:`jwet.grains.dynamics.evaluate` returns every per-contact quantity (dicts over the
(N, M) slots of the Dense neighbour list) for measures; a time step needs far less: the
summed force and torque on each grain, the new tangential histories, and four numbers
for the error bits and the convergence test. This kernel computes only those. The pair
lanes are the (N, M) slots of the list, the wall lanes (N, 2); one gather of an (N, 9)
table brings each pair lane its partner's position, velocity, spin·R, radius, 1/m,
1/m + R²/I and activity; the law (:func:`_law`) runs on both blocks; one variadic
reduction per block (:func:`_reduce_lanes`) gives the seven per-grain sums and maxima,
and two short reductions over the grains the four scalars.

Why this shape (XLA CPU, profiled with benchmarks/dem_step_profile.py, N = 1109): XLA
fuses the cheap elementwise law into every consumer that reads it and re-evaluates it
there. With the per-lane results stacked into one (5, M + 2, N) sum (the previous
layout), that one reduction took 46 % of the step (209 of 455 µs); separate reductions
are no better (each re-evaluates the law). A single variadic ``lax.reduce`` reads each
lane once for all seven results; what is left is the law evaluated twice (in the
reduction and in the history output, 110 + 55 µs), the gather (35 µs) and the square
roots (45 µs). ``jax.lax.optimization_barrier`` does not help: the CPU pipeline removes
it before fusion. Step CPU time 455 → 349 µs at N = 1109 (one core, loaded machine;
against LAMMPS see benchmarks/dem_throughput.py). Two differences from ``evaluate``, in
rounding only (tests/grains/test_kernel.py):

* F_n = (4/3) E* a δ in closed form (as LAMMPS ``hertz/material`` writes it) instead of
  the derivative of jax-md's soft-sphere energy (a ``pow`` per slot); n = d · (1/r);
* the sums over the slots and walls are taken in another order.

The distance r is the correctly rounded √(r²): δ = σ − r cancels, an error of one ulp in
r is ε σ/δ ≈ 1e-12 relative in δ (r² · rsqrt(r²), tried, failed test_kernel's 1e-12).

The Dense list is a full list (each contact seen from both grains): the force on j of
the pair (i, j) is computed again in j's row, with exactly the opposite sign (the scalar
history is the same from both sides, docs/model.md §R2.2), so no scatter is needed. A
half list (each pair once) would halve the lanes of the law, the gather and the roots
(about 60 % of the step above), at the price of a scatter or a gather back to the
grains and of a second pair layout: the state's (N, M) layout is what every measure
(``evaluate``'s dicts, jwet.analysis, jwet.sensitivity, jwet.grains.mobility) and the
checkpoints read, so the half layout would live in the step loops only (built from the
Dense list at each rebuild, carried beside the state). Not done yet.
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


class _Lanes(NamedTuple):
    """Per-lane results of the contact law, (L, N) with the grain index last."""

    fx: jax.Array
    fy: jax.Array
    torque: jax.Array
    history: jax.Array
    fnorm: jax.Array
    contact: jax.Array
    w2: jax.Array
    deep: jax.Array


def _law(contact, overlap, nx, ny, reduced, vt, history, lever_radius, inv_n, inv_t, deep_limit,
         effective_young, effective_shear, friction, dt) -> _Lanes:
    """Hertz-Mindlin with Coulomb slip on a block of lanes (docs/model.md §R2.1-R2.2).

    ``nx, ny``: unit normal from the grain to its partner; ``vt``: tangential relative
    velocity (with the spins); ``inv_n``, ``inv_t``: 1/m_eff of the normal and of the
    tangential (with rotation) motion, for ω² = k/m_eff; ``deep_limit``: the overlap past
    which the law is meaningless (half the smaller radius).
    """
    overlap = jnp.where(contact, overlap, 0.0)
    nx = jnp.where(contact, nx, 0.0)
    ny = jnp.where(contact, ny, 0.0)
    a = _guarded_sqrt(reduced * overlap, contact)
    fn = (4.0 / 3.0) * effective_young * a * overlap
    kt = 8.0 * effective_shear * a
    limit = friction * fn
    ft = jnp.where(contact, jnp.clip(history - kt * vt * dt, -limit, limit), 0.0)
    fx = -fn * nx - ft * ny
    fy = -fn * ny + ft * nx
    dtype = overlap.dtype
    return _Lanes(
        fx=fx, fy=fy, torque=(lever_radius - 0.5 * overlap) * ft, history=ft,
        fnorm=_guarded_sqrt(fx * fx + fy * fy, contact), contact=contact.astype(dtype),
        w2=jnp.where(contact, jnp.maximum(2.0 * effective_young * a * inv_n, kt * inv_t), 0.0),
        deep=(overlap > deep_limit).astype(dtype))


def _sum_sum_max(acc, new):
    return tuple(a + b for a, b in zip(acc[:5], new[:5])) + tuple(jnp.maximum(a, b) for a, b in zip(acc[5:], new[5:]))


def _reduce_lanes(lanes: _Lanes):
    """(Σ fx, Σ fy, Σ torque, Σ |F|, Σ contacts, max ω², max deep) over the lanes, per grain.

    One variadic reduction, so that the law is evaluated once per lane for all seven
    (separate reductions each re-evaluate the fused law on CPU). Max of ω² and of the
    0/1 depth flag start from 0 (both are non-negative).
    """
    ops = (lanes.fx, lanes.fy, lanes.torque, lanes.fnorm, lanes.contact, lanes.w2, lanes.deep)
    zero = jnp.zeros((), lanes.fx.dtype)
    return jax.lax.reduce(ops, (zero,) * 7, _sum_sum_max, (1,))


def step_forces(position, velocity, spin, pair_history, wall_history, idx, radius, active, inv_mass,
                inv_rot_mass, inner_radius, outer_radius, effective_young, effective_shear, friction, dt,
                external_force=None, external_torque=None) -> StepForces:
    """Contacts of all grains with their neighbours and the walls, reduced to what a step needs.

    Args:
      position, velocity: (N, 2); spin, radius, inv_mass (1/m), inv_rot_mass (R²/I): (N,);
      active: (N,) bool; pair_history: (N, M) and idx: (N, M) of the Dense list (idx = N
      marks an empty slot); wall_history: (N, 2), inner wall first.

    Layout: the pair lanes are (M, N) and the wall lanes (2, N), grain index last;
    everything a pair lane needs from its partner comes from one gather of a (9, N)
    table. The per-lane results are materialised once (an optimisation barrier: without
    it XLA re-evaluates the whole law inside each reduction that reads it) and reduced
    over the lanes to per-grain sums, then over the grains to the four scalars.
    """
    n, m_slots = idx.shape
    dtype = position.dtype
    x, y = position[:, 0], position[:, 1]
    vx, vy = velocity[:, 0], velocity[:, 1]
    inv_t = inv_mass + inv_rot_mass
    spin_r = spin * radius

    # --- pair lanes (M, N): one gather of the partners' properties
    table = jnp.stack([x, y, vx, vy, spin_r, radius, inv_mass, inv_t, active.astype(dtype)], axis=1)
    slot = idx
    partner = jnp.moveaxis(table[jnp.minimum(slot, n - 1)], -1, 0)   # (9, N, M)
    x, y, vx, vy, spin_r, radius, inv_mass, inv_t = (c[:, None] for c in (x, y, vx, vy, spin_r, radius, inv_mass, inv_t))
    act = active[:, None]
    dx = partner[0] - x
    dy = partner[1] - y
    r2 = dx * dx + dy * dy
    positive = r2 > 0
    r = jnp.sqrt(jnp.where(positive, r2, 1.0))
    rj = partner[5]
    sigma = radius + rj
    p_contact = (slot < n) & act & (partner[8] > 0) & positive & (sigma - r > 0)
    inv_r = 1.0 / r                                                   # one divide for both components
    nx, ny = dx * inv_r, dy * inv_r
    # t = (−n_y, n_x); v_t = (v_i − v_j)·t + ω_i R_i + ω_j R_j
    vt = (vx - partner[2]) * (-ny) + (vy - partner[3]) * nx + spin_r + partner[4]
    pairs = _law(p_contact, sigma - r, nx, ny, radius * rj / jnp.where(sigma > 0, sigma, 1.0), vt,
                 pair_history, radius, inv_mass + partner[6], inv_t + partner[7],
                 0.5 * jnp.minimum(radius, rj), effective_young, effective_shear, friction, dt)

    # --- wall lanes (2, N): inner (convex, s = −1) and outer (concave, s = +1); a wall does not move
    sign = jnp.asarray([-1.0, 1.0], dtype)
    wall_r = jnp.asarray([inner_radius, outer_radius], dtype)
    dist2 = x * x + y * y
    has_dist = dist2 > 0
    dist = jnp.sqrt(jnp.where(has_dist, dist2, 1.0))
    w_overlap = radius + sign * dist - sign * wall_r                  # R_in + R − |x|,  |x| + R − R_out
    w_contact = act & has_dist & (w_overlap > 0)
    inv_d = sign / dist
    wnx, wny = x * inv_d, y * inv_d
    wvt = vx * (-wny) + vy * wnx + spin_r
    walls = _law(w_contact, w_overlap, wnx, wny, radius * wall_r / (wall_r - sign * radius), wvt,
                 wall_history, radius, inv_mass, inv_t, 0.5 * radius,
                 effective_young, effective_shear, friction, dt)

    fx, fy, tq, fnorm, count, w2, deep = (p + w for p, w in zip(_reduce_lanes(pairs), _reduce_lanes(walls)))
    force = jnp.stack([fx, fy], axis=1)
    if external_force is not None:
        force = force + external_force
    if external_torque is not None:
        tq = tq + external_torque
    force = jnp.where(active[:, None], force, 0.0)
    tq = jnp.where(active, tq, 0.0)
    # the scalars in two reductions over the grains (each scalar reduction is a pass on CPU)
    totals = jnp.sum(jnp.stack([fnorm, count]), axis=1)
    maxima = jnp.max(jnp.stack([w2, deep]), axis=1, initial=0.0)
    return StepForces(force=force, torque=tq, pair_history=pairs.history, wall_history=walls.history,
                      w2_max=maxima[0], too_deep=maxima[1] > 0,
                      contact_force_sum=totals[0], n_contacts=totals[1])


def _sum_sum_sum_max(acc, new):
    return (acc[0] + new[0], acc[1] + new[1], jnp.maximum(acc[2], new[2]), jnp.maximum(acc[3], new[3]))


def half_step_forces(position, velocity, spin, pair_history, wall_history, half, radius, active, inv_mass,
                     inv_rot_mass, inner_radius, outer_radius, effective_young, effective_shear, friction, dt,
                     external_force=None, external_torque=None) -> StepForces:
    """:func:`step_forces` with each pair computed once, on the lanes of a half list.

    ``half`` is the :class:`jwet.grains.neighbors.HalfList` of the Dense list whose slots
    ``pair_history`` (N, M) follows. The law runs on the P = N M / 2 pair lanes from the
    first grain's side; the second grain gets the opposite force and the same scalar
    history (docs/model.md §R2.2) with its own lever R_j − δ/2. The per-lane results go
    back to the (N, M) slots by a gather (``half.lane``, ``half.sign``), where one
    variadic reduction sums them per grain, and the new history is written to both
    slots of each pair. Same law as :func:`step_forces`; the results differ in rounding
    only (the full list evaluates the pair twice, with sums in another order).
    """
    n, m_slots = half.lane.shape
    dtype = position.dtype
    x, y = position[:, 0], position[:, 1]
    vx, vy = velocity[:, 0], velocity[:, 1]
    inv_t = inv_mass + inv_rot_mass
    spin_r = spin * radius

    # --- pair lanes (P,): the properties of both grains, a padding row N for unused lanes
    columns = (x, y, vx, vy, spin_r, radius, inv_mass, inv_t, active.astype(dtype))
    # one 1-D gather per property (XLA fuses them into the law); index N (unused lane) reads 0
    gi = [c.at[half.first].get(mode="fill", fill_value=0) for c in columns]
    gj = [c.at[half.second].get(mode="fill", fill_value=0) for c in columns]
    dx = gj[0] - gi[0]
    dy = gj[1] - gi[1]
    r2 = dx * dx + dy * dy
    positive = r2 > 0
    r = jnp.sqrt(jnp.where(positive, r2, 1.0))
    ri, rj = gi[5], gj[5]
    sigma = ri + rj
    contact = (gi[8] > 0) & (gj[8] > 0) & positive & (sigma - r > 0)
    inv_r = 1.0 / r
    nx, ny = dx * inv_r, dy * inv_r
    vt = (gi[2] - gj[2]) * (-ny) + (gi[3] - gj[3]) * nx + gi[4] + gj[4]
    history = pair_history.ravel()[jnp.minimum(half.first_slot, n * m_slots - 1)]
    pairs = _law(contact, sigma - r, nx, ny, ri * rj / jnp.where(sigma > 0, sigma, 1.0), vt, history,
                 ri, gi[6] + gj[6], gi[7] + gj[7], 0.5 * jnp.minimum(ri, rj),
                 effective_young, effective_shear, friction, dt)
    torque_second = (rj - 0.5 * jnp.where(contact, sigma - r, 0.0)) * pairs.history
    p_totals = jax.lax.reduce((pairs.fnorm, pairs.contact, pairs.w2, pairs.deep), (jnp.zeros((), dtype),) * 4,
                              _sum_sum_sum_max, (0,))

    # --- materialise the per-pair results once: a variadic reduction over a padded axis of
    # two (the second entry zero) is one fusion that evaluates the law once per lane;
    # every other consumer (a gather, a scatter, a stack) would re-evaluate it per read.
    def pad(v):
        return jnp.stack([v, jnp.zeros_like(v)], axis=1)

    zero = jnp.zeros((), dtype)
    fx, fy, tq1, tq2, ft = jax.lax.reduce(
        tuple(pad(v) for v in (pairs.fx, pairs.fy, pairs.torque, torque_second, pairs.history)), (zero,) * 5,
        lambda a, b: tuple(u + v for u, v in zip(a, b)), (1,))
    # --- back to the slots (N, M) by a gather (lane P is an empty lane), summed per grain
    def back(v):
        return v.at[half.lane].get(mode="fill", fill_value=0)

    sign = half.sign.astype(dtype)
    slot_fx = sign * back(fx)
    slot_fy = sign * back(fy)
    slot_tq = jnp.where(half.sign > 0, back(tq1), back(tq2))
    new_history = back(ft)
    sfx, sfy, stq = jax.lax.reduce((slot_fx, slot_fy, slot_tq), (zero,) * 3,
                                   lambda a, b: tuple(u + v for u, v in zip(a, b)), (1,))

    # --- wall lanes (N, 2), as in step_forces
    xc, yc, vxc, vyc, src, radc, imc, itc = (c[:, None] for c in (x, y, vx, vy, spin_r, radius, inv_mass, inv_t))
    sign_w = jnp.asarray([-1.0, 1.0], dtype)
    wall_r = jnp.asarray([inner_radius, outer_radius], dtype)
    dist2 = xc * xc + yc * yc
    has_dist = dist2 > 0
    dist = jnp.sqrt(jnp.where(has_dist, dist2, 1.0))
    w_overlap = radc + sign_w * dist - sign_w * wall_r
    w_contact = active[:, None] & has_dist & (w_overlap > 0)
    inv_d = sign_w / dist
    wnx, wny = xc * inv_d, yc * inv_d
    wvt = vxc * (-wny) + vyc * wnx + src
    walls = _law(w_contact, w_overlap, wnx, wny, radc * wall_r / (wall_r - sign_w * radc), wvt,
                 wall_history, radc, imc, itc, 0.5 * radc, effective_young, effective_shear, friction, dt)
    wfx, wfy, wtq, wfnorm, wcount, ww2, wdeep = _reduce_lanes(walls)

    force = jnp.stack([sfx + wfx, sfy + wfy], axis=1)
    tq = stq + wtq
    if external_force is not None:
        force = force + external_force
    if external_torque is not None:
        tq = tq + external_torque
    force = jnp.where(active[:, None], force, 0.0)
    tq = jnp.where(active, tq, 0.0)
    w_totals = jnp.sum(jnp.stack([wfnorm, wcount]), axis=1)
    w_maxima = jnp.max(jnp.stack([ww2, wdeep]), axis=1, initial=0.0)
    return StepForces(force=force, torque=tq, pair_history=new_history, wall_history=walls.history,
                      w2_max=jnp.maximum(p_totals[2], w_maxima[0]), too_deep=jnp.maximum(p_totals[3], w_maxima[1]) > 0,
                      contact_force_sum=2.0 * p_totals[0] + w_totals[0], n_contacts=2.0 * p_totals[1] + w_totals[1])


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

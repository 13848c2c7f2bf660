"""Fused force kernels of one DEM step: contacts, walls, and the per-step checks.

The contact law is that of :mod:`jwet.grains.contact` and :mod:`jwet.grains.walls`
(Hertz normal force, incremental Mindlin tangential force with Coulomb slip, torque lever
R − δ/2 between grains, R − δ/2 at a wall; docs/model.md §R2.1–R2.2)::

    δ = R_i + R_j − r,   a = √(R* δ),   F_n = (4/3) E* a δ,   k_n = 2 E* a,   k_t = 8 G* a
    F_t ← clip(F_t − k_t v_t Δt, ±μ F_n)

:func:`jwet.grains.dynamics.evaluate` returns every per-contact quantity (dicts over the
(N, M) slots of the Dense neighbour list) for measures; a time step needs far less: the
summed force and torque on each grain, the new tangential histories, and four numbers
for the error bits and the convergence test. This module computes only those, two ways:

* :func:`half_step_forces` (the jitted loops ``run_scan`` and ``relax_chunk``): each pair
  once, on the P = N M / 2 lanes of the half list of the Dense list
  (:func:`jwet.grains.neighbors.half_list`, rebuilt with the list); the second grain
  gets the opposite force and the same scalar history (docs/model.md §R2.2). The
  per-pair results go back to the (N, M) slots by a gather, where they are summed per
  grain and the history is written to both slots, so the state keeps the Dense layout
  that every measure and checkpoint reads.
* :func:`step_forces` (``dynamics.step``, the batched steps of jwet.grains.batch): the
  full list, each pair from both sides, on the (N, M) slots.

Both run the law :func:`_law` on the pair lanes and on the wall lanes (N, 2) and gather
each lane's partner properties (position, velocity, spin·R, radius, 1/m, 1/m + R²/I,
activity) once.

Why these shapes (XLA CPU, one core, profiled with benchmarks/dem_step_profile.py at
N = 1109): XLA fuses the cheap elementwise law into every consumer that reads it and
re-evaluates it there. With the per-lane results stacked into one (5, M + 2, N) sum (the
first fused kernel), that one reduction took 46 % of the step (209 of 455 µs); separate
reductions, a gather or a scatter-add of the per-pair results each re-evaluate the law
per element read (a half list gathered back that way cost 180-240 µs in that one fusion,
slower than the full list). What XLA does evaluate once per lane is a reduction:
the full-list kernel sums its seven per-grain results in one variadic ``lax.reduce``;
the half-list kernel materialises its per-pair results as the outputs of a variadic
reduction over a padded axis of two (the second entry zero; a reduction over an axis
of one is simplified away), which the gathers then read. ``jax.lax.optimization_barrier``
does not help: the CPU pipeline removes it before fusion. For the step times against
LAMMPS see benchmarks/dem_throughput.py. Differences from ``evaluate``, in rounding only
(tests/grains/test_kernel.py, tests/grains/test_half_list.py):

* F_n = (4/3) E* a δ in closed form (as LAMMPS ``hertz/material`` writes it) instead of
  the derivative of jax-md's soft-sphere energy (a ``pow`` per slot); n = d · (1/r);
* the sums are taken in another order; on the half list a pair is evaluated once (the
  full list evaluates it from both sides, equal up to the order of two additions).

The distance r is the correctly rounded √(r²): δ = σ − r cancels, an error of one ulp in
r is ε σ/δ ≈ 1e-12 relative in δ (r² · rsqrt(r²) was tried and failed test_kernel's 1e-12).
"""

from __future__ import annotations

import functools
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


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _sums(values, axis):
    """Σ over ``axis`` of each array in ``values``, in one variadic reduction (one fusion).

    One fusion evaluates the fused law once per lane for all the sums; separate
    reductions would each re-evaluate it. Differentiable: the sum is linear, and its
    derivative is taken as separate sums (``lax.reduce`` with a custom computation has
    no derivative rule).
    """
    zero = jnp.zeros((), values[0].dtype)
    return jax.lax.reduce(tuple(values), (zero,) * len(values),
                          lambda acc, new: tuple(u + v for u, v in zip(acc, new)), (axis,))


@_sums.defjvp
def _sums_jvp(axis, primals, tangents):
    return _sums(primals[0], axis), tuple(jnp.sum(t, axis=axis) for t in tangents[0])


def _reduce_lanes(lanes: _Lanes, axis: int = 1):
    """(Σ fx, Σ fy, Σ torque, Σ |F|, Σ contacts, max ω², max deep) over the lanes, per grain.

    The five sums in one variadic reduction (:func:`_sums`); the two maxima (of
    non-negative quantities, so from 0) apart.
    """
    sums = _sums((lanes.fx, lanes.fy, lanes.torque, lanes.fnorm, lanes.contact), axis)
    return (*sums, jnp.max(lanes.w2, axis=axis, initial=0.0), jnp.max(lanes.deep, axis=axis, initial=0.0))


def _wall_lanes(x, y, vx, vy, spin_r, radius, active, inv_mass, inv_t, wall_history, inner_radius, outer_radius,
                effective_young, effective_shear, friction, dt) -> _Lanes:
    """The law on the wall lanes (N, 2): inner wall (convex, s = −1), outer wall (concave, s = +1).

    δ = R + s |x| − s R_w (R_in + R − |x|, |x| + R − R_out), normal s x/|x| from the grain
    to the wall, R* = R R_w / (R_w − s R); a wall does not move (walls.py, docs/model.md §R2.1).
    """
    dtype = x.dtype
    x, y, vx, vy, spin_r, radius, inv_mass, inv_t = (c[:, None] for c in (x, y, vx, vy, spin_r, radius, inv_mass,
                                                                          inv_t))
    sign = jnp.asarray([-1.0, 1.0], dtype)
    wall_r = jnp.asarray([inner_radius, outer_radius], dtype)
    dist2 = x * x + y * y
    has_dist = dist2 > 0
    dist = jnp.sqrt(jnp.where(has_dist, dist2, 1.0))
    overlap = radius + sign * dist - sign * wall_r
    contact = active[:, None] & has_dist & (overlap > 0)
    inv_d = sign / dist
    nx, ny = x * inv_d, y * inv_d
    vt = vx * (-ny) + vy * nx + spin_r
    return _law(contact, overlap, nx, ny, radius * wall_r / (wall_r - sign * radius), vt, wall_history, radius,
                inv_mass, inv_t, 0.5 * radius, effective_young, effective_shear, friction, dt)


def _loaded(force, torque, active, external_force, external_torque):
    """Contact force and torque plus the external loads, zero on padded grains (their lanes
    must not move)."""
    if external_force is not None:
        force = force + external_force
    if external_torque is not None:
        torque = torque + external_torque
    return jnp.where(active[:, None], force, 0.0), jnp.where(active, torque, 0.0)


def step_forces(position, velocity, spin, pair_history, wall_history, idx, radius, active, inv_mass,
                inv_rot_mass, inner_radius, outer_radius, effective_young, effective_shear, friction, dt,
                external_force=None, external_torque=None) -> StepForces:
    """Contacts of all grains with their neighbours and the walls, reduced to what a step needs.

    Args:
      position, velocity: (N, 2); spin, radius, inv_mass (1/m), inv_rot_mass (R²/I): (N,);
      active: (N,) bool; pair_history: (N, M) and idx: (N, M) of the Dense list (idx = N
      marks an empty slot); wall_history: (N, 2), inner wall first.

    Layout: the pair lanes are the (N, M) slots and the wall lanes (N, 2); everything a
    pair lane needs from its partner comes from one gather of an (N, 9) table; one
    variadic reduction per block sums the per-lane results per grain (the law evaluated
    once per lane for all seven results), two short reductions give the four scalars.
    """
    n, m_slots = idx.shape
    dtype = position.dtype
    x, y = position[:, 0], position[:, 1]
    vx, vy = velocity[:, 0], velocity[:, 1]
    inv_t = inv_mass + inv_rot_mass
    spin_r = spin * radius

    # --- pair lanes (N, M): one gather of the partners' properties
    table = jnp.stack([x, y, vx, vy, spin_r, radius, inv_mass, inv_t, active.astype(dtype)], axis=1)
    slot = idx
    partner = jnp.moveaxis(table[jnp.minimum(slot, n - 1)], -1, 0)   # (9, N, M)
    xc, yc, vxc, vyc, src, radc, imc, itc = (c[:, None] for c in (x, y, vx, vy, spin_r, radius, inv_mass, inv_t))
    dx = partner[0] - xc
    dy = partner[1] - yc
    r2 = dx * dx + dy * dy
    positive = r2 > 0
    r = jnp.sqrt(jnp.where(positive, r2, 1.0))
    rj = partner[5]
    sigma = radc + rj
    p_contact = (slot < n) & active[:, None] & (partner[8] > 0) & positive & (sigma - r > 0)
    inv_r = 1.0 / r                                                   # one divide for both components
    nx, ny = dx * inv_r, dy * inv_r
    # t = (−n_y, n_x); v_t = (v_i − v_j)·t + ω_i R_i + ω_j R_j
    vt = (vxc - partner[2]) * (-ny) + (vyc - partner[3]) * nx + src + partner[4]
    pairs = _law(p_contact, sigma - r, nx, ny, radc * rj / jnp.where(sigma > 0, sigma, 1.0), vt,
                 pair_history, radc, imc + partner[6], itc + partner[7],
                 0.5 * jnp.minimum(radc, rj), effective_young, effective_shear, friction, dt)

    walls = _wall_lanes(x, y, vx, vy, spin_r, radius, active, inv_mass, inv_t, wall_history, inner_radius,
                        outer_radius, effective_young, effective_shear, friction, dt)

    fx, fy, tq, fnorm, count, w2, deep = (p + w for p, w in zip(_reduce_lanes(pairs), _reduce_lanes(walls)))
    force, tq = _loaded(jnp.stack([fx, fy], axis=1), tq, active, external_force, external_torque)
    # the scalars in two reductions over the grains (each scalar reduction is a pass on CPU)
    totals = jnp.sum(jnp.stack([fnorm, count]), axis=1)
    maxima = jnp.max(jnp.stack([w2, deep]), axis=1, initial=0.0)
    return StepForces(force=force, torque=tq, pair_history=pairs.history, wall_history=walls.history,
                      w2_max=maxima[0], too_deep=maxima[1] > 0,
                      contact_force_sum=totals[0], n_contacts=totals[1])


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

    # --- materialise the per-pair results once: a variadic reduction over a padded axis of
    # two (the second entry zero) is one fusion that evaluates the law once per lane;
    # every other consumer (a gather, a scatter, a stack) would re-evaluate it per read.
    def pad(v):
        return jnp.stack([v, jnp.zeros_like(v)], axis=1)

    per_pair = (pairs.fx, pairs.fy, pairs.torque, torque_second, pairs.history, pairs.fnorm, pairs.contact,
                pairs.w2, pairs.deep)
    fx, fy, tq1, tq2, ft, fnorm, count, w2, deep = _sums(tuple(pad(v) for v in per_pair), 1)
    p_totals = (jnp.sum(fnorm), jnp.sum(count), jnp.max(w2, initial=0.0), jnp.max(deep, initial=0.0))
    # --- back to the slots (N, M) by a gather (lane P is an empty lane), summed per grain
    def back(v):
        return v.at[half.lane].get(mode="fill", fill_value=0)

    sign = half.sign.astype(dtype)
    slot_fx = sign * back(fx)
    slot_fy = sign * back(fy)
    slot_tq = jnp.where(half.sign > 0, back(tq1), back(tq2))
    new_history = back(ft)
    sfx, sfy, stq = _sums((slot_fx, slot_fy, slot_tq), 1)

    walls = _wall_lanes(x, y, vx, vy, spin_r, radius, active, inv_mass, inv_t, wall_history, inner_radius,
                        outer_radius, effective_young, effective_shear, friction, dt)
    wfx, wfy, wtq, wfnorm, wcount, ww2, wdeep = _reduce_lanes(walls)

    force, tq = _loaded(jnp.stack([sfx + wfx, sfy + wfy], axis=1), stq + wtq, active, external_force,
                        external_torque)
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

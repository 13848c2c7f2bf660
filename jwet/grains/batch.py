"""Batches of grain systems in one vmapped call: padding, one neighbour capacity, stepping.

A sweep over φ0 has members with different grain counts. They share one padded size N:
each member's extra grains are inactive and parked outside the rim (no contacts, no
motion, see :mod:`jwet.grains.neighbors`). All members share one neighbour-list capacity:
the list is allocated once on the host from the densest member and rebuilt for every
member at that capacity (``allocate`` is neither jittable nor vmappable).

Under ``vmap`` jax-md's rebuild test (a ``lax.cond``) becomes a ``select`` and every step
would rebuild every list (docs/model.md §R2.6: 103–124 ms instead of 0.2 ms per step for N =
6480, batch 8). :func:`batch_step` therefore decides "rebuild?" once for the whole batch,
outside the vmap, with a scalar predicate that keeps the ``cond`` a real branch; a member
rebuilt before it needed it only sees its rows reordered (its history follows).

One member failing (an error bit) freezes that member; the others go on, and the host
reports each member's outcome (:func:`batch_relax`, ``throw=False``, the default: inside
the vmapped loop no member can raise without stopping them all, so the failure is
reported per member; ``throw=True`` raises on the host after the chunk in which a member
fails, naming it).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.grains.state import GrainError, Grains, GrainState


def pad_packings(packings, capacity_multiplier: float = 1.5):
    """One DEM system for several packings of one scene, padded to the largest count.

    Returns ``(dem, positions, grains)``: positions (B, N, 2) and batched
    :class:`Grains` (radius and active of shape (B, N)). Parked grains get the mean
    radius (a finite mass) and ``active = False``.
    """
    scenes = {p.scene for p in packings}
    if len(scenes) != 1:
        raise ValueError("a batch of packings must share one scene (walls and cut-off are static)")
    scene = scenes.pop()
    n = max(p.n_grains for p in packings)
    n_parked = n - min(p.n_grains for p in packings)
    rmax = max(float(p.radii.max()) for p in packings)
    dem = dyn.make_dem(scene.inner_radius, scene.outer_radius, n, rmax,
                       capacity_multiplier=capacity_multiplier, n_parked=n_parked)
    spots = nb.parking_positions(n_parked, scene.outer_radius, dem.neighbor.cutoff, dem.neighbor.half_box)
    pos, rad, act = [], [], []
    for p in packings:
        extra = n - p.n_grains
        pos.append(np.concatenate([p.positions, spots[:extra]]))
        rad.append(np.concatenate([p.radii, np.full(extra, p.radii.mean())]))
        act.append(np.concatenate([np.ones(p.n_grains, bool), np.zeros(extra, bool)]))
    grains = Grains(radius=jnp.asarray(np.stack(rad)), active=jnp.asarray(np.stack(act)))
    return dem, jnp.asarray(np.stack(pos)), grains


def widest_template(dem: dyn.DEM, positions, min_capacity: int = 0):
    """A neighbour list whose capacity fits every member (at least ``min_capacity``).

    Allocated on the host from the member that needs the widest rows.
    """
    lists = [nb.allocate(dem.neighbor_fn, x, dem.neighbor) for x in positions]
    widest = max(lists, key=lambda lst: lst.idx.shape[1])
    if widest.idx.shape[1] < min_capacity:
        widest = nb.allocate(dem.neighbor_fn, positions[lists.index(widest)], dem.neighbor,
                             extra_capacity=min_capacity - widest.idx.shape[1])
    return widest


def shared_neighbors(dem: dyn.DEM, positions, min_capacity: int = 0):
    """:func:`widest_template` rebuilt for every member, stacked on axis 0."""
    template = widest_template(dem, positions, min_capacity)
    rebuild = jax.vmap(lambda x: nb.force_rebuild(template, x, dem.neighbor))
    return rebuild(jnp.asarray(positions))


def init_batch(dem: dyn.DEM, positions, grains: Grains, materials, external_force=None) -> GrainState:
    """Stacked states at rest for every member, sharing one neighbour capacity (host)."""
    template = widest_template(dem, positions)
    states = []
    for b in range(positions.shape[0]):
        g = jax.tree.map(lambda a: a[b], grains)
        m = jax.tree.map(lambda a: a[b], materials)
        ext = None if external_force is None else external_force[b]
        states.append(dyn.init_state(dem, positions[b], g, m, external_force=ext, neighbors=template))
    return jax.tree.map(lambda *a: jnp.stack(a), *states)


def needs_rebuild(dem: dyn.DEM, neighbors, positions, members=None) -> jax.Array:
    """One scalar for the batch: has any grain of any (running) member moved more than skin/2?"""
    d2 = jnp.sum((nb.to_box(positions, dem.neighbor) - neighbors.reference_position) ** 2, axis=-1)
    moved = jnp.any(d2 > (0.5 * dem.neighbor.skin) ** 2, axis=-1)
    if members is not None:
        moved = moved & members
    return jnp.any(moved)


def batch_step(dem: dyn.DEM, states: GrainState, grains: Grains, materials, dt, external_force=None,
               external_torque=None, members=None) -> GrainState:
    """One step of every member, with one rebuild decision for the whole batch.

    ``members`` (B,) bool: the members whose motion may trigger the rebuild (default all;
    the relaxation loop passes the running ones, so a frozen or failed member never does).
    """
    dt_b = jnp.broadcast_to(dt, states.step.shape)
    drifted = jax.vmap(dyn.drift)(states, grains, materials, dt_b)
    rebuild_all = jax.vmap(lambda lst, x: nb.force_rebuild(lst, x, dem.neighbor))
    neighbors = jax.lax.cond(needs_rebuild(dem, states.neighbors, drifted[0], members),
                             lambda: rebuild_all(states.neighbors, drifted[0]),
                             lambda: states.neighbors)
    ext_axes = (0 if external_force is not None else None, 0 if external_torque is not None else None)
    finish = jax.vmap(lambda s, d, n, g, m, t, f, q: dyn.finish(dem, s, d, n, g, m, t, f, q),
                      in_axes=(0, 0, 0, 0, 0, 0) + ext_axes)
    return finish(states, drifted, neighbors, grains, materials, dt_b, external_force, external_torque)


@functools.partial(jax.jit, static_argnames=("dem",))
def batch_relax_chunk(dem: dyn.DEM, states: GrainState, grains: Grains, materials, dt, max_steps, tolerance,
                      external_force=None, external_torque=None, members=None) -> GrainState:
    """Jitted: steps every member until it converges, fails or has taken ``max_steps``.

    A finished member is frozen while the others go on. ``members`` (B,) bool: the members
    still to relax (default all); each of them takes at least one step (its unbalanced
    ratio is that of the loads it was given), the others none.
    """
    start = states.step
    members = jnp.ones(start.shape, bool) if members is None else members

    def running(s):
        unconverged = ~(s.unbalanced_ratio < tolerance) | (s.step == start)
        return members & ((s.step - start) < max_steps) & (s.error == 0) & unconverged

    def body(s):
        go = running(s)
        new = batch_step(dem, s, grains, materials, dt, external_force, external_torque, members=go)

        def pick(a, b):
            return jnp.where(go.reshape(go.shape + (1,) * (a.ndim - 1)), b, a)

        return jax.tree.map(pick, s, new)

    return jax.lax.while_loop(lambda s: jnp.any(running(s)), body, states)


def batch_relax(dem: dyn.DEM, states: GrainState, grains: Grains, materials, dt, *, tolerance: float = 1e-4,
                max_steps: int = 200_000, chunk: int = 5_000, external_force=None, external_torque=None,
                throw: bool = False):
    """Host driver: relax every member, re-allocating the shared list on overflow.

    Returns ``(states, results)`` with one :class:`jwet.grains.dynamics.RelaxResult` per
    member: a failed member is reported (outcome ``FAILED``, its error bits and message),
    never hidden, and the others relax on to their own end (``throw=False``, default).
    ``throw=True`` raises :class:`jwet.grains.dynamics.GrainFailure` after the chunk in
    which a member first fails (``batch member b: grain dynamics (relax) failed …``).
    """
    n_members = int(states.step.shape[0])
    start = np.asarray(states.step).copy()
    reallocations = 0
    todo = np.ones(n_members, bool)     # a member that has finished is not stepped again
    while True:
        done_before = np.asarray(states.step) - start
        budget = int(max(1, min(chunk, max_steps - done_before[todo].min())))
        states = batch_relax_chunk(dem, states, grains, materials, dt, budget, tolerance, external_force,
                                   external_torque, jnp.asarray(todo))
        codes = np.asarray(states.error)
        if np.any(codes & GrainError.NEIGHBOR_OVERFLOW):
            old_idx = states.neighbors.idx
            lists = shared_neighbors(dem, np.asarray(states.position), min_capacity=int(old_idx.shape[-1]) + 1)
            hist = jax.vmap(lambda o, h, new: nb.remap_history(o, h, new, dem.n_grains))(
                old_idx, states.pair_history, lists.idx)
            states = states.replace(neighbors=lists, pair_history=hist,
                                    error=states.error & ~int(GrainError.NEIGHBOR_OVERFLOW))
            reallocations += 1
            continue
        steps = np.asarray(states.step) - start
        bad = np.flatnonzero(codes & ~int(GrainError.NEIGHBOR_OVERFLOW))
        if throw and bad.size:
            b = int(bad[0])
            raise dyn.GrainFailure(f"batch member {b}: {dyn.failure_message(codes[b], 'relax', int(steps[b]))}")
        ratio = np.asarray(states.unbalanced_ratio)
        finished = (codes != 0) | (ratio < tolerance) | (steps >= max_steps)
        todo = ~finished
        if finished.all():
            results = []
            for b in range(n_members):
                if codes[b]:
                    outcome = dyn.RelaxOutcome.FAILED
                elif ratio[b] < tolerance:
                    outcome = dyn.RelaxOutcome.CONVERGED
                else:
                    outcome = dyn.RelaxOutcome.CAPPED
                results.append(dyn.RelaxResult(outcome, int(steps[b]), float(ratio[b]), int(codes[b]),
                                               reallocations))
            return states, results

"""One coupling step of 1..B members: flow advance, grain loads, relaxation, network follow-up.

docs/coupling.md, "The staggered quasi-static scheme" (steps 1–5); docs/model.md §R6.

:func:`coupled_step` is a function of the members' states: it returns new states and
changes none (tested: the same input twice gives identical outputs). Between
re-triangulations the whole step of all running members is one jitted function
(:func:`jwet.coupling.device_step.device_step`: flow advance, loads, relaxation, geometry,
gather, ledger, trigger, table refresh; vmapped over the stacked states when B > 1, the
batch axis sharded over the devices JAX sees when B is a multiple of their count:
:mod:`.sharding`); the host reads its flags once and steps in only for a re-triangulation
(:func:`after_relax` → :func:`jwet.coupling.follow.follow_grains`, whose triangulation and
remap run on the host). :func:`host_step` is the same step with the host driving each
piece (the drag mobility, and the re-allocation of an overflowed neighbour list). A member
whose layer fails gets status FAILED, its error bit and a one-line reason; the others go on.
"""

from __future__ import annotations

import dataclasses
import functools
import time as _time
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.coupling.fluid_forces import pressure_forces
from jwet.coupling.follow import follow_grains
from jwet.coupling.options import CouplingOptions, SimulationError
from jwet.coupling.sharding import over_devices, shard_batch
from jwet.coupling.state import CoupledState, CouplingError, System
from jwet.flow import interface as fi
from jwet.flow import trapping as tr
from jwet.grains import dynamics as dyn
from jwet.grains import mobility as mob
from jwet.status import RunStatus


class MemberStep(NamedTuple):
    """One member's outcome of a coupling step."""

    state: CoupledState
    record: fi.FlowRecord          #: the flow advance's record (host arrays)
    relax: object                  #: :class:`jwet.grains.dynamics.RelaxResult`, or None (grains not moved)
    reason: str                    #: why the member failed in this step ("" if it did not)
    error: Exception | None        #: the exception behind ``reason``
    times: dict                    #: wall time per piece [s]


@jax.jit
def grain_facing_pressure(net, tables, st: fi.FlowState, previous) -> jax.Array:
    """(P,) the pressure each pore puts on its grains [Pa]: the solved node pressure; in a
    front pore p_def + s Δp (s = v/V its invaded fraction, Δp its meniscus jump); in a
    trapped pore the last pressure it had before it was trapped (``previous``)."""
    p = net.n_pores
    node = st.pressure[:p]
    s = jnp.where(net.pore_volume > 0, st.front_volume / jnp.where(net.pore_volume > 0, net.pore_volume, 1.0), 0.0)
    jump = fi.front_jump(net, tables, st)
    pressure = jnp.where(st.pore_state == tr.FRONT, node + jnp.clip(s, 0.0, 1.0) * jump, node)
    return jnp.where(st.pore_state == tr.TRAPPED, previous, pressure)


def _stack(trees):
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def _member(tree, k):
    return jax.tree.map(lambda a: a[k], tree)


@functools.lru_cache(maxsize=None)
def _batched_flow_chunk(n_steps: int, options: fi.FlowOptions, event_capacity: int | None = None):
    return jax.jit(jax.vmap(lambda net, tb, fl, st, cap: fi.flow_chunk(net, tb, fl, st, n_steps=n_steps,
                                                                         event_capacity=event_capacity,
                                                                         options=options, max_invaded=cap)))


def advance_flow(states: list[CoupledState], options: CouplingOptions, capacity=None, shard: bool = True):
    """The flow advance of every member to ``invasions_per_step`` more invaded pores.
    Returns (flow states, records, event capacity)."""
    if len(states) == 1:
        c = states[0]
        cap_inv = c.flow.n_invaded + options.invasions_per_step
        st, rec, capacity = fi.with_event_room(
            lambda cap: fi.flow_chunk(c.net, c.tables, c.fluid, c.flow, n_steps=options.max_flow_steps,
                                      event_capacity=cap, options=options.flow, max_invaded=cap_inv),
            options.max_flow_steps, capacity)
        return [st], [rec], capacity
    args = (_stack([c.net for c in states]), _stack([c.tables for c in states]),
            _stack([c.fluid for c in states]), _stack([c.flow for c in states]),
            jnp.stack([c.flow.n_invaded + options.invasions_per_step for c in states]))
    n = len(states) if shard else 0
    st, rec, capacity = fi.with_event_room(
        lambda cap: over_devices(_batched_flow_chunk(options.max_flow_steps, options.flow, cap), n,
                                 (True,) * 5)(*args),
        options.max_flow_steps, capacity)
    return [_member(st, k) for k in range(len(states))], [_member(rec, k) for k in range(len(states))], capacity


def after_flow(system: System, c: CoupledState, st: fi.FlowState, options: CouplingOptions):
    """Take the flow's new state and compute the grain loads. Returns (state, moves): moves
    is False when the grains stay put (frozen, or the flow stopped)."""
    pressure = grain_facing_pressure(c.net, c.tables, st, c.pore_pressure)
    c = dataclasses.replace(c, flow=st, pore_pressure=pressure, step=c.step + 1)
    if options.frozen or int(st.status) != fi.RUNNING:
        return c, False
    load = pressure_forces(c.topology, None, pressure, system.spec, positions=c.grain_state.position,
                           radii=c.grains.radius)
    return dataclasses.replace(c, load=load), True


def grain_mobility(system: System, c: CoupledState):
    """The drag coefficients of the grains in the defending fluid and gap (:mod:`jwet.grains.mobility`)."""
    return mob.bead_mobility(c.grains.radius, system.scene.gap, c.fluid.viscosity_defending)


def relax_grains(system: System, c: CoupledState, options: CouplingOptions, flow_time: float):
    """The grains' advance after a flow advance of ``flow_time`` [s] under the loads ``c.load``."""
    if options.mobility == "drag":
        return mob.advance(system.dem, c.grain_state, c.grains, c.material, grain_mobility(system, c), flow_time,
                           substeps=options.mobility_substeps, tolerance=options.relax_tolerance,
                           max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                           external_force=c.load)
    return dyn.relax(system.dem, c.grain_state, c.grains, c.material, system.dt, tolerance=options.relax_tolerance,
                     max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                     external_force=c.load, check_dt=False)


def relax_members(system: System, moving: list[CoupledState], flow_times, options: CouplingOptions,
                  shard: bool = True):
    """The relaxation of the moving members: one :func:`jwet.grains.batch.batch_relax` (B > 1,
    quasi-static) or :func:`relax_grains`. Returns [(grain state, RelaxResult)]."""
    if len(moving) == 1 or options.mobility == "drag":
        return [relax_grains(system, c, options, t) for c, t in zip(moving, flow_times)]
    from jwet.grains.batch import batch_relax

    gs, grains, mats, loads = shard_batch((_stack([c.grain_state for c in moving]), _stack([c.grains for c in moving]),
                                           _stack([c.material for c in moving]), jnp.stack([c.load for c in moving])),
                                          shard)
    gs, results = batch_relax(system.dem, gs, grains, mats, system.dt, tolerance=options.relax_tolerance,
                              max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                              external_force=loads)
    return [(_member(gs, k), res) for k, res in enumerate(results)]


def after_relax(system: System, c: CoupledState, gstate, res, options: CouplingOptions, times: dict) -> CoupledState:
    """Take the relaxed grains; the network follows them (:func:`jwet.coupling.follow.follow_grains`)."""
    if res.outcome == dyn.RelaxOutcome.FAILED:
        raise SimulationError(f"grain relaxation failed at coupling step {int(c.step)}: {res.message}")
    capped = res.outcome == dyn.RelaxOutcome.CAPPED and options.mobility == "drag"
    if capped and int(c.capped_relaxations) == 0:
        warnings.warn(f"coupling step {int(c.step)}: the grains' advance hit the guard of {options.max_relax_steps} "
                      f"iterations ({res.message}); raise max_relax_steps", RuntimeWarning, stacklevel=3)
    x0 = c.grain_state.position
    c = dataclasses.replace(c, grain_state=gstate, relax_steps=jnp.int32(res.steps),
                            capped_relaxations=c.capped_relaxations + int(capped))
    return follow_grains(system, c, x0, gstate.position, options, times)


def _settled(c: CoupledState, failed_bit: int = 0) -> CoupledState:
    """The member's status after its step: FAILED (with ``failed_bit``) or from its flow state."""
    if int(c.status) != RunStatus.RUNNING:
        return c
    if failed_bit:
        return dataclasses.replace(c, status=jnp.int32(RunStatus.FAILED), error=c.error | failed_bit)
    flow = int(c.flow.status)
    if flow == fi.BREAKTHROUGH:
        return dataclasses.replace(c, status=jnp.int32(RunStatus.BREAKTHROUGH))
    if flow == fi.FAILED:
        return dataclasses.replace(c, status=jnp.int32(RunStatus.FAILED), error=c.error | int(CouplingError.FLOW))
    return c


def _failure_bit(err: Exception) -> int:
    text = str(err)
    if "relaxation" in text:
        return int(CouplingError.GRAINS)
    if "network" in text or "re-triangulat" in text:
        return int(CouplingError.NETWORK)
    return int(CouplingError.OTHER)


def coupled_step(system: System, states: list[CoupledState], options: CouplingOptions, room=None, *,
                 shard: bool = True, fused: bool = True, active=None):
    """One coupling step of the members ``states`` (all RUNNING; module docstring).

    ``fused`` (default): the step is :func:`jwet.coupling.device_step.device_step`, one
    jitted function of the stacked states; the host steps in only where its flags say so
    (a re-triangulation or an inverted pore: :func:`after_relax` follows the grains there;
    more reachable table rows than compiled: the refresh again). The drag mobility and an
    overflowed neighbour list take the host path, :func:`host_step` (also ``fused=False``).
    ``room``: the :class:`~jwet.coupling.device_step.StepRoom` the previous step returned.
    ``shard``: the batch axis over the devices where it applies (:mod:`.sharding`).
    ``active``: (B,) bool, the members that step; the others are finished lanes, kept as
    they are in the one program of the batch (their entries in the returned list are None).
    Returns ([MemberStep] in the order of ``states``, StepRoom for the next step)."""
    from jwet.coupling.device_step import StepRoom, run_device_step

    room = StepRoom() if room is None else room
    live = list(range(len(states))) if active is None else [k for k, a in enumerate(active) if a]
    if fused and options.mobility == "quasistatic":
        t = _time.perf_counter()
        ran = run_device_step(system, states, options, room, shard, active)
        if ran is not None:
            return _from_device(system, states, options, *ran, share=(_time.perf_counter() - t) / len(live),
                                live=live)
    steps, capacity = host_step(system, [states[k] for k in live], options, room.capacity, shard=shard)
    full = [None] * len(states)
    for k, s in zip(live, steps):
        full[k] = s
    return full, room._replace(capacity=capacity)


def _from_device(system, states, options, out, flags, room, share: float, live):
    """The members' steps from :func:`~jwet.coupling.device_step.run_device_step`'s output."""
    from jwet.coupling.device_step import _member, relax_result
    from jwet.coupling.follow import reachable_pores, table_rows

    batched = len(states) > 1
    p = states[0].net.n_pores
    need = int(flags.reachable.max(initial=0))
    steps = [None] * len(states)
    for k in live:
        times = {"step": share}
        after, rec = _member(out.after_flow, k, batched), _member(out.record, k, batched)
        res, reason, error = None, "", None
        c = after
        if flags.moves[k]:
            res = relax_result(flags, k, options)
            gstate = _member(out.final.grain_state, k, batched)
            try:
                if res.outcome == dyn.RelaxOutcome.FAILED or flags.inverted[k] or flags.retriangulate[k]:
                    c = after_relax(system, after, gstate, res, options, times)     # the host follows
                else:
                    c = _member(out.final, k, batched)
                    if flags.reachable[k] > room.rows and room.rows < p:         # rows past the compiled ones
                        c = dataclasses.replace(c, tables=fi.refresh_tables(
                            c.net, c.fluid, c.tables, reachable_pores(c.net, c.flow, options), options.flow))
            except (SimulationError, ValueError) as err:      # this member stops and reports
                reason, error = (str(err) if isinstance(err, SimulationError) else f"{type(err).__name__}: {err}"), err
        c = _settled(c, _failure_bit(error) if error is not None else 0)
        steps[k] = MemberStep(c, rec, res, reason, error, times)
    return steps, room._replace(rows=max(room.rows, table_rows(p, need)))


def host_step(system: System, states: list[CoupledState], options: CouplingOptions, capacity=None, *,
              shard: bool = True):
    """One coupling step of the members ``states`` with the host driving each piece (the
    flow, the relaxation, the network follow-up as separate jitted calls; the drag mobility
    and the recovery of an overflowed neighbour list). Returns ([MemberStep], event capacity)."""
    times = [dict() for _ in states]
    t = _time.perf_counter()
    flows, records, capacity = advance_flow(states, options, capacity, shard)
    jax.block_until_ready(flows)
    share = (_time.perf_counter() - t) / len(states)
    out, moving = [], []
    for k, (c, st) in enumerate(zip(states, flows)):
        times[k]["flow"] = share
        t = _time.perf_counter()
        c2, moves = after_flow(system, c, st, options)
        if moves:
            times[k]["forces"] = _time.perf_counter() - t
            moving.append(k)
        out.append(c2)
    relaxed = {}
    if moving:
        t = _time.perf_counter()
        flow_times = [float(flows[k].time) - float(states[k].flow.time) for k in moving]
        relaxed = dict(zip(moving, relax_members(system, [out[k] for k in moving], flow_times, options, shard)))
        share = (_time.perf_counter() - t) / len(moving)
        for k in moving:
            times[k]["relax"] = share
    steps = []
    for k, c in enumerate(out):
        res, reason, error = None, "", None
        if k in relaxed:
            gstate, res = relaxed[k]
            try:
                c = after_relax(system, c, gstate, res, options, times[k])
            except (SimulationError, ValueError) as err:      # this member stops and reports
                reason, error = (str(err) if isinstance(err, SimulationError) else f"{type(err).__name__}: {err}"), err
        c = _settled(c, _failure_bit(error) if error is not None else 0)
        steps.append(MemberStep(c, records[k], res, reason, error, times[k]))
    return steps, capacity

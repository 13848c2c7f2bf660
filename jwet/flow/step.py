"""Stepping the moving-capacitor dynamics: one step to the next breakpoint, a chunk of steps.

A step (:func:`flow_step`) starts the fillings that are due, finds the next breakpoint
(:func:`jwet.flow.search._find_step`), fires the events within ``event_tol`` of it (a
charging pore reaches v_c: the Haines jump; a filling pore reaches V: it is invaded; a
receding pore reaches 0: it is pinned), traps the defending clusters cut off from the rim
and writes the records. The run stops at breakthrough or with an error bit (docs/interface.md,
docs/model.md §R5). :func:`flow_chunk` runs steps in a ``lax.while_loop``;
:func:`advance_fixed` is one fixed-Δt step without events (the stability comparison).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.flow import trapping as tr
from jwet.flow.circuit import _evaluate, _throat_roles, pore_laws
from jwet.flow.fluids import FluidProperties
from jwet.flow.network import FlowNetwork, FlowOptions
from jwet.flow.record import FILLED, PINNED, FlowRecord, _empty_record, _log, _write_step
from jwet.flow.search import _find_step, _targets
from jwet.flow.state import FlowState, invade
from jwet.flow.status import (BREAKTHROUGH, ERR_EVENT_LOG, ERR_EVENT_SEARCH, ERR_TRAPPED_FRONT, FAILED,
                              RUNNING)
from jwet.flow.tables import PoreTables


class _Chunk(NamedTuple):
    """Loop carry of :func:`flow_chunk`."""

    state: FlowState
    record: FlowRecord


def _start_filling(net, tables, st, rec, options):
    """Front pores past their (possibly new) v_c, or with no charging phase, start filling."""
    laws = pore_laws(tables, st, net)
    is_front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    tol_v = options.event_tol * net.pore_volume
    start = is_front & ~st.filling & (~laws.chargeable | (st.front_volume >= laws.vc - tol_v))
    rec, over = _log(rec, start, laws.kind, st.time, st.inlet_pressure)
    return dataclasses.replace(st, filling=st.filling | start), rec, over


def flow_step(net: FlowNetwork, tables: PoreTables, fluid: FluidProperties, st: FlowState,
              rec: FlowRecord, options: FlowOptions = FlowOptions()):
    """One step to the next breakpoint, its events, trapping, and the records (pure).

    Returns (state, record). A state that is not RUNNING is returned unchanged (with its
    record): a stopped status never goes back to RUNNING, also where a batch steps members
    that have stopped (``vmap`` of a while loop runs every member until all stop).
    """
    new_st, new_rec = _advance(net, tables, fluid, st, rec, options)
    stopped = st.status != RUNNING
    keep = lambda old, new: jnp.where(stopped, old, new)  # noqa: E731
    return jax.tree.map(keep, st, new_st), jax.tree.map(keep, rec, new_rec)


def _advance(net, tables, fluid, st, rec, options):
    """:func:`flow_step` of a RUNNING state."""
    inv = net.invasion
    p = net.n_pores
    st, rec, over1 = _start_filling(net, tables, st, rec, options)
    laws = pore_laws(tables, st, net)
    roles = _throat_roles(net, st)
    dt, ev, r, ok, solves = _find_step(net, laws, fluid, st, options, roles)
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    tol = options.event_tol
    _, target_true, _ = _targets(net, laws, st, options)
    v_new = jnp.where(is_front, ev.v_new, st.front_volume)
    time = st.time + dt
    p_inj = ev.p[2 * p]
    fire = is_front & ~ev.pinned & (r >= -tol) & ok & (dt > 0)
    reached = v_new >= target_true - tol * net.pore_volume
    filled = fire & st.filling & reached
    charged = fire & ~st.filling & laws.chargeable & reached
    receded = fire & (v_new <= tol * net.pore_volume) & ~filled & ~charged
    newly_pinned = (ev.pinned & ~st.pinned) | receded
    grown = jnp.sum(jnp.where(st.pore_state == tr.INVADED, net.pore_volume_rate, 0.0)) * dt
    st = dataclasses.replace(st, front_volume=v_new, pinned=ev.pinned | receded,
                             invaded_volume=st.invaded_volume + grown,
                             time=time, injected_volume=st.injected_volume + fluid.injection_rate * dt,
                             pressure=ev.p, front_flux=ev.q_front, inlet_pressure=p_inj,
                             n_solves=st.n_solves + solves, n_steps=st.n_steps + 1)
    rec, over2 = _log(rec, charged, laws.kind, time, p_inj)
    st = dataclasses.replace(st, filling=st.filling | charged)
    rec, over3 = _log(rec, newly_pinned, jnp.full(p, PINNED, jnp.int32), time, p_inj)
    rec, over4 = _log(rec, filled, jnp.full(p, FILLED, jnp.int32), time, p_inj)
    st = invade(net, st, filled)

    # stop rules
    breakthrough = jnp.any(filled & inv.pore_outlet)
    live_front = jnp.any((st.pore_state == tr.FRONT) & inv.pore_mask)
    err = (ev.err | jnp.where(ok, 0, ERR_EVENT_SEARCH) | jnp.where(live_front | breakthrough, 0, ERR_TRAPPED_FRONT)
           | jnp.where(over1 | over2 | over3 | over4, ERR_EVENT_LOG, 0))
    status = jnp.where(breakthrough, BREAKTHROUGH, jnp.where(err != 0, FAILED, RUNNING))
    st = dataclasses.replace(st, error=st.error | err.astype(jnp.int32), status=status.astype(jnp.int32))

    n_front = jnp.sum((st.pore_state == tr.FRONT) & inv.pore_mask).astype(jnp.int32)
    rec = _write_step(rec, st, p_inj, n_front, solves)
    return st, rec


@functools.partial(jax.jit, static_argnames=("n_steps", "event_capacity", "options"))
def flow_chunk(net: FlowNetwork, tables: PoreTables, fluid: FluidProperties, st: FlowState,
               n_steps: int = 256, event_capacity: int | None = None, options: FlowOptions = FlowOptions(),
               max_invaded=None):
    """Up to ``n_steps`` steps in a ``lax.while_loop`` (stops early when the run stops, the
    event log is nearly full, or — when given — ``n_invaded`` reaches ``max_invaded``, the
    coupling's rule). Returns (state, :class:`FlowRecord` of the chunk)."""
    e = 4 * n_steps if event_capacity is None else int(event_capacity)
    margin = e // 4          # room for the events of one more step (many at once after grains move)
    rec0 = _empty_record(n_steps, e, st.front_volume.dtype)
    cap_inv = jnp.iinfo(jnp.int32).max if max_invaded is None else max_invaded

    def cond(c: _Chunk):
        s, r = c.state, c.record
        return ((s.status == RUNNING) & (r.n_records < n_steps) & (r.n_events < e - margin)
                & (s.n_invaded < cap_inv))

    def body(c: _Chunk):
        return _Chunk(*flow_step(net, tables, fluid, c.state, c.record, options))

    out = jax.lax.while_loop(cond, body, _Chunk(st, rec0))
    return out.state, out.record


def with_event_room(run_chunk, n_steps: int, capacity: int | None = None, limit: int = 1 << 18):
    """Host: ``run_chunk(event_capacity)`` (a pure flow chunk from one state, e.g. a
    ``functools.partial`` of :func:`flow_chunk`), run again from the same state with 4× the
    event capacity while its event log overflowed (:data:`ERR_EVENT_LOG`, in any member of a
    batch): events are records, not a reason to stop a run; the repeat is the same
    computation with larger buffers. Returns (state, record, capacity used), the capacity to
    pass next time. Past ``limit`` the overflow is left in the state (reported)."""
    cap = 4 * n_steps if capacity is None else int(capacity)
    while True:
        st, rec = run_chunk(cap)
        if cap >= limit or not np.any(np.asarray(st.error) & ERR_EVENT_LOG):
            return st, rec, cap
        cap *= 4


@functools.partial(jax.jit, static_argnames=("options",))
def advance_fixed(net: FlowNetwork, tables: PoreTables, fluid: FluidProperties, st: FlowState, dt,
                  options: FlowOptions = FlowOptions()):
    """One step of fixed length Δt without events (front volumes not clipped): the capacitor
    update of ``options.scheme``. For the stability comparison of implicit and explicit
    capacitors; the dynamics itself uses :func:`flow_step`."""
    laws = pore_laws(tables, st, net)
    roles = _throat_roles(net, st)
    ev = _evaluate(net, laws, fluid, st, jnp.asarray(dt, st.front_volume.dtype), options, roles)
    is_front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    return dataclasses.replace(st, front_volume=jnp.where(is_front, ev.v_new, st.front_volume),
                               pinned=ev.pinned, pressure=ev.p, front_flux=ev.q_front,
                               inlet_pressure=ev.p[2 * net.n_pores], time=st.time + dt,
                               injected_volume=st.injected_volume + fluid.injection_rate * dt,
                               error=st.error | ev.err)

"""Per-step and per-event records of a flow chunk (:class:`FlowRecord`) and the event log.

Fixed capacities (a jitted chunk has static shapes): a step writes one row of the step
records, an event one row of the event log; rows past the counts hold −1 / NaN. The event
kinds are the threshold kinds of :mod:`jwet.flow.capillary` (burst, touch, overlap) and of
the port (``INLET``), plus the end of a filling (:data:`FILLED`) and a pinning (:data:`PINNED`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jwet.flow import capillary as cap
from jwet.flow.quasistatic import INLET

#: Event kinds of the log: the threshold kinds (charging pore reaches v_c, or a pore starts
#: filling at once), plus the end of a filling (the pore is invaded) and a pinning.
FILLED, PINNED = 4, 5
EVENT_NAMES = {cap.BURST: "burst", cap.TOUCH: "touch", cap.OVERLAP: "overlap", INLET: "inlet",
               FILLED: "filled", PINNED: "pinned", cap.NONE: "none"}


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FlowRecord:
    """Per-step and per-event records of one chunk (fixed capacities, −1/NaN past the counts).

    Steps (K,): time [s], inlet_pressure [Pa], injected_volume, front_volume (Σ v),
    invaded_volume [m³], n_invaded, n_front (untrapped front pores), solves (pressure
    solves of the step). Events (E,): event_time [s], event_pore, event_kind
    (:data:`EVENT_NAMES`), event_pressure (P_inj at the event) [Pa].
    n_records, n_events: () int32 counts.
    """

    time: jax.Array
    inlet_pressure: jax.Array
    injected_volume: jax.Array
    front_volume: jax.Array
    invaded_volume: jax.Array
    n_invaded: jax.Array
    n_front: jax.Array
    solves: jax.Array
    event_time: jax.Array
    event_pore: jax.Array
    event_kind: jax.Array
    event_pressure: jax.Array
    n_records: jax.Array
    n_events: jax.Array


def _empty_record(k, e, dtype):
    """A record with room for ``k`` steps and ``e`` events, nothing written."""
    nan = jnp.full(k, jnp.nan, dtype)
    return FlowRecord(time=nan, inlet_pressure=nan, injected_volume=nan, front_volume=nan, invaded_volume=nan,
                      n_invaded=jnp.full(k, -1, jnp.int32), n_front=jnp.full(k, -1, jnp.int32),
                      solves=jnp.full(k, -1, jnp.int32), event_time=jnp.full(e, jnp.nan, dtype),
                      event_pore=jnp.full(e, -1, jnp.int32), event_kind=jnp.full(e, cap.NONE, jnp.int32),
                      event_pressure=jnp.full(e, jnp.nan, dtype), n_records=jnp.int32(0), n_events=jnp.int32(0))


def _log(rec: FlowRecord, flags, kinds, time, pressure):
    """Append one event per set flag (pore order) to the log. Returns (record, overflowed)."""
    e = rec.event_pore.shape[0]
    pos = rec.n_events + jnp.cumsum(flags) - 1
    ok = flags & (pos < e)
    idx = jnp.where(ok, pos, e)            # out of range: dropped by mode="drop"
    pores = jnp.arange(flags.shape[0], dtype=jnp.int32)
    n = jnp.sum(flags).astype(jnp.int32)
    rec = dataclasses.replace(rec,
                              event_time=rec.event_time.at[idx].set(time, mode="drop"),
                              event_pore=rec.event_pore.at[idx].set(pores, mode="drop"),
                              event_kind=rec.event_kind.at[idx].set(kinds, mode="drop"),
                              event_pressure=rec.event_pressure.at[idx].set(pressure, mode="drop"),
                              n_events=rec.n_events + n)
    return rec, rec.n_events > e


def _write_step(rec: FlowRecord, st, p_inj, n_front, solves) -> FlowRecord:
    """Append the step row of state ``st`` (after its events) to the step records."""
    k = rec.n_records
    put = lambda arr, value: arr.at[k].set(value, mode="drop")  # noqa: E731
    return dataclasses.replace(rec, time=put(rec.time, st.time), inlet_pressure=put(rec.inlet_pressure, p_inj),
                               injected_volume=put(rec.injected_volume, st.injected_volume),
                               front_volume=put(rec.front_volume, jnp.sum(st.front_volume)),
                               invaded_volume=put(rec.invaded_volume, st.invaded_volume),
                               n_invaded=put(rec.n_invaded, st.n_invaded), n_front=put(rec.n_front, n_front),
                               solves=put(rec.solves, solves), n_records=k + 1)

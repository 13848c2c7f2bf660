"""The state of the interface (:class:`FlowState`): pore states, front volumes, counters.

Pores are DEFENDING, FRONT, INVADED or TRAPPED (:mod:`jwet.flow.trapping`); a front pore
holds invading volume v behind its menisci (docs/interface.md, docs/model.md §R5).
:func:`init_flow` starts a run, :func:`invade` applies the invasion of pores (new fronts,
trapping of the defending clusters cut off from the rim).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jwet.flow import trapping as tr
from jwet.flow.network import FlowNetwork
from jwet.flow.status import RUNNING


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FlowState:
    """State of the interface (P pores; SI units).

    Attributes:
      pore_state: (P,) int8 DEFENDING/FRONT/INVADED/TRAPPED.
      meniscus_set: (P,) int32, bit m set when throat m holds a meniscus.
      front_volume: (P,) v [m³] in front (and frozen trapped) pores.
      filling: (P,) bool, the pore passed v_c (Eq. 2 applies).
      pinned: (P,) bool, the pore sits at v = 0 with no flux through its menisci.
      invasion_time: (P,) time the pore was invaded [s] (inf: not invaded).
      time, injected_volume: () [s], [m³] (Q t).
      invaded_volume: () invading fluid in the invaded pores [m³]: Σ of v of each when it was
        invaded, plus ∫ dV/dt dt of the invaded pores since (moving grains).
      pressure: (2P+2,) last node pressures of the circuit (warm start) [Pa].
      front_flux: (P,) last flux into each front pore [m³/s].
      inlet_pressure: () P_inj of the last step [Pa].
      n_steps, n_invaded, n_solves: () int32 counters.
      status: () int32 (:data:`RUNNING`, :data:`BREAKTHROUGH`, :data:`FAILED`, :data:`MAX_STEPS`).
      error: () int32 error bits (:data:`ERR_SINGULAR`, ...).
    """

    pore_state: jax.Array
    meniscus_set: jax.Array
    front_volume: jax.Array
    filling: jax.Array
    pinned: jax.Array
    invasion_time: jax.Array
    time: jax.Array
    injected_volume: jax.Array
    invaded_volume: jax.Array
    pressure: jax.Array
    front_flux: jax.Array
    inlet_pressure: jax.Array
    n_steps: jax.Array
    n_invaded: jax.Array
    n_solves: jax.Array
    status: jax.Array
    error: jax.Array

    def volume_error(self) -> jax.Array:
        """(Σ v + invaded volume − Q t) / (Q t): the relative fluid-volume error."""
        held = jnp.sum(self.front_volume) + self.invaded_volume
        return (held - self.injected_volume) / jnp.maximum(self.injected_volume, 1e-300)


def init_flow(net: FlowNetwork) -> FlowState:
    """All pores defending except the front pores at the port (v = 0); trapping applied."""
    inv = net.invasion
    p = net.n_pores
    f = jnp.result_type(float)
    state = jnp.where(inv.pore_mask & inv.pore_inlet, tr.FRONT, tr.DEFENDING).astype(jnp.int8)
    state = tr.mark_trapped(state, inv.throat_conns, p, throat_mask=inv.throat_mask, pore_mask=inv.pore_mask)
    zero = jnp.zeros((), f)
    return FlowState(pore_state=state, meniscus_set=jnp.zeros(p, jnp.int32),
                     front_volume=jnp.zeros(p, f), filling=jnp.zeros(p, bool), pinned=jnp.zeros(p, bool),
                     invasion_time=jnp.full(p, jnp.inf, f), time=zero, injected_volume=zero,
                     invaded_volume=zero, pressure=jnp.zeros(2 * p + 2, f), front_flux=jnp.zeros(p, f),
                     inlet_pressure=zero, n_steps=jnp.int32(0), n_invaded=jnp.int32(0),
                     n_solves=jnp.int32(0), status=jnp.int32(RUNNING), error=jnp.int32(0))


def invade(net, st: FlowState, newly) -> FlowState:
    """Mark ``newly`` (P,) bool invaded; their defending neighbours become front pores (a
    meniscus in each throat to a newly invaded pore); trap. The fluid the newly invaded
    pores hold (their ``front_volume``) moves to ``invaded_volume``."""
    inv = net.invasion
    p = net.n_pores
    nb = inv.neighbors
    weights = jnp.array([1, 2, 4], jnp.int32)
    hit = (nb >= 0) & newly[jnp.clip(nb, 0, p - 1)]
    mask = st.meniscus_set + jnp.sum(jnp.where(hit, weights, 0), axis=1).astype(jnp.int32)
    state = jnp.where(newly, jnp.int8(tr.INVADED), st.pore_state)
    touched = jnp.any(hit, axis=1) & (state == tr.DEFENDING) & inv.pore_mask
    state = jnp.where(touched, jnp.int8(tr.FRONT), state)
    state = tr.mark_trapped(state, inv.throat_conns, p, throat_mask=inv.throat_mask, pore_mask=inv.pore_mask)
    invaded_volume = st.invaded_volume + jnp.sum(jnp.where(newly, st.front_volume, 0.0))
    clear = newly | touched
    return dataclasses.replace(st, pore_state=state, meniscus_set=mask,
                               front_volume=jnp.where(clear, 0.0, st.front_volume),
                               filling=jnp.where(clear, False, st.filling),
                               pinned=jnp.where(clear, False, st.pinned),
                               invasion_time=jnp.where(newly, st.time, st.invasion_time),
                               invaded_volume=invaded_volume,
                               n_invaded=st.n_invaded + jnp.sum(newly).astype(jnp.int32))

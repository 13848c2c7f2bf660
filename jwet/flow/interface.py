"""The moving-capacitor dynamics of the fluid–fluid interface on a pore network.

Primkulov, Pahlavan, Fu, Zhao, MacMinn & Juanes, J. Fluid Mech. 875 R4 (2019); docs/model.md
§R5; the choices are tabulated in docs/model.md §7 and explained in docs/interface.md.

Pores are DEFENDING, FRONT, INVADED or TRAPPED (:mod:`jwet.flow.trapping`). A front pore f
holds invading volume v_f, 0 ≤ v_f ≤ V_f, behind the menisci in its throats to invaded
neighbours (or the port). Its menisci share one pressure jump, the capacitor law

    charging (0 ≤ v < v_c):   Δp_f(v) = P_0 + v / C_f,   C_f = v_c,f / (P_e,f − P_0)      (1)
    filling  (v_c ≤ v < V):   Δp_f    = P_fill,f = min(P_b,f, P_e,f)                       (2)

with P_0 = −2γ cos θ / h (a flat in-plane arc), P_e,f = γ(κ_f − 2 cos θ / h) the entry
pressure of the pore's lowest event (burst, touch, overlap, :mod:`jwet.flow.capillary`),
v_c,f = h × the area between the threshold arcs and their chords, clipped to
[``min_capacitor_fraction``, ``max_capacitor_fraction``] × V_f, and
P_b = −γ cos θ (1/r_ins + 2/h) the body pressure of the pore (r_ins its inscribed radius).
Reaching v_c is the event (the Haines jump: Δp falls from P_e to P_fill); reaching V_f
invades the pore, whose defending neighbours become front pores with v = 0. A pore with
P_e ≤ P_0 (no positive critical curvature, strong imbibition) fills at P_fill from v = 0.
A pore that recedes to v = 0 is pinned (no flux through its menisci) until its drive turns
positive: v ≥ 0 as a complementarity condition.

Circuit (:mod:`jwet.flow.pressure`). Throats are resistors g = k/η with k the throat's
transmissivity (:func:`jwet.network.throat_conductance` at η = 1) and η the viscosity of
the fluid it holds: η_inv between invading nodes (invaded pores and the port), η_def
between defending-side nodes (front, defending, the rim), and (η_inv + η_def)/2 in a
throat holding a meniscus (the two fluids in series, half the length each). Each charging
pore gets a meniscus node m_f: its meniscus throats end at m_f, and m_f joins f through
the backward-Euler capacitor, a conductance C_f/Δt with the jump P_0 + v_f^n/C_f, so that

    v_f^{n+1} = v_f^n + Δt q_f,   p_m − p_f = P_0 + v_f^{n+1}/C_f                          (3)

exactly, and one SPD solve per step gives every pressure (stable at any Δt; an explicit
capacitor, the jump P_0 + v^n/C on the meniscus throats, needs Δt < C/G). A filling pore's
meniscus throats carry the jump P_fill and end at f. Trapped pores leave the solve.

Time stepping. Each step goes to the next breakpoint: the earliest unpinned front pore to
reach its target (v_c while charging, V_f while filling, 0 while receding), found as the
root in Δt of f(Δt) = max_f r_f(Δt), r_f = (v_f(Δt) − target_f)/V_f, by extrapolation
from the current fluxes until bracketed, then the Illinois variant of regula falsi; the
step is accepted when −``event_tol`` ≤ f ≤ 0 and every pore with r_f ≥ −``event_tol``
fires (events within that tolerance fire together). After the events the defending
clusters cut off from the rim are trapped (:func:`jwet.flow.trapping.mark_trapped`). The
run stops at breakthrough (an outlet pore invaded), or with an error bit when the method
cannot go on: a fully trapped front, a singular system, a failed event search.

Volume. The increment of v_f is Δt × the flux through f's meniscus throats, the flux that
leaves the invading cluster, so Σ_f v_f + (volume of the invaded pores, as they were
filled) − Q t is the solve's residual only (checked in the tests to 1e-9 relative).

Everything here is pure and jittable on padded arrays (static :class:`FlowOptions`);
``jax.vmap`` over :class:`FluidProperties` (e.g. θ) runs a sweep in one call.

Layout: this module is the public facade; each concept lives in its own module and is
re-exported here (``from jwet.flow import interface as fi``; ``fi.X``):

* :mod:`jwet.flow.fluids`   FluidProperties, paper_fluids, the capillary number;
* :mod:`jwet.flow.network`  FlowNetwork (the arrays of a network), FlowOptions;
* :mod:`jwet.flow.tables`   PoreTables, pore_tables, refresh_tables (Eqs. 1–2);
* :mod:`jwet.flow.state`    FlowState, init_flow, invade;
* :mod:`jwet.flow.circuit`  the circuit of one step and its backward-Euler evaluation (Eq. 3);
* :mod:`jwet.flow.search`   the breakpoint search;
* :mod:`jwet.flow.record`   FlowRecord, the event log, the event kinds;
* :mod:`jwet.flow.step`     flow_step, flow_chunk, with_event_room, advance_fixed;
* :mod:`jwet.flow.status`   the status and error vocabulary.
"""

from __future__ import annotations

from jwet.flow.circuit import Laws, Roles, _throat_roles, coarse_grid_for, front_jump, pore_laws
from jwet.flow.fluids import FluidProperties, capillary_number, paper_fluids, rate_for_capillary_number
from jwet.flow.network import FlowNetwork, FlowOptions
from jwet.flow.record import EVENT_NAMES, FILLED, PINNED, FlowRecord, _empty_record
from jwet.flow.state import FlowState, init_flow, invade
from jwet.flow.status import (BREAKTHROUGH, ERR_EVENT_LOG, ERR_EVENT_SEARCH, ERR_SINGULAR, ERR_SOLVE,
                              ERR_TRAPPED_FRONT, ERROR_NAMES, FAILED, MAX_STEPS, RUNNING, describe_error)
from jwet.flow.status import STATUS_NAMES as _STATUS_NAMES
from jwet.flow.step import advance_fixed, flow_chunk, flow_step, with_event_room
from jwet.flow.tables import PoreTables, pore_tables, refresh_tables

#: Why a run stopped, int keys (:class:`jwet.flow.status.FlowStatus`, the flow layer's one vocabulary).
STATUS_NAMES = {int(k): v for k, v in _STATUS_NAMES.items()}

__all__ = ["BREAKTHROUGH", "ERROR_NAMES", "ERR_EVENT_LOG", "ERR_EVENT_SEARCH", "ERR_SINGULAR", "ERR_SOLVE",
           "ERR_TRAPPED_FRONT", "EVENT_NAMES", "FAILED", "FILLED", "FlowNetwork", "FlowOptions", "FlowRecord",
           "FlowState", "FluidProperties", "Laws", "MAX_STEPS", "PINNED", "PoreTables", "RUNNING", "Roles",
           "STATUS_NAMES", "advance_fixed", "capillary_number", "coarse_grid_for", "describe_error",
           "flow_chunk", "flow_step", "front_jump", "init_flow", "invade", "paper_fluids", "pore_laws",
           "pore_tables", "rate_for_capillary_number", "refresh_tables", "with_event_room", "_empty_record",
           "_throat_roles"]

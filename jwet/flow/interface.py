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
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.errors import describe_bits
from jwet.flow import capillary as cap
from jwet.flow import pressure as ps
from jwet.flow import trapping as tr
from jwet.flow.quasistatic import INLET, InvasionNetwork, threshold_table
from jwet.flow.status import STATUS_NAMES as _STATUS_NAMES
from jwet.flow.status import FlowError, FlowStatus

#: Event kinds of the log: the threshold kinds (charging pore reaches v_c, or a pore starts
#: filling at once), plus the end of a filling (the pore is invaded) and a pinning.
FILLED, PINNED = 4, 5
EVENT_NAMES = {cap.BURST: "burst", cap.TOUCH: "touch", cap.OVERLAP: "overlap", INLET: "inlet",
               FILLED: "filled", PINNED: "pinned", cap.NONE: "none"}

#: Why a run stopped (:class:`jwet.flow.status.FlowStatus`, the flow layer's one vocabulary).
RUNNING, BREAKTHROUGH, FAILED, MAX_STEPS = (int(FlowStatus.RUNNING), int(FlowStatus.BREAKTHROUGH),
                                            int(FlowStatus.FAILED), int(FlowStatus.MAX_STEPS))
STATUS_NAMES = {int(k): v for k, v in _STATUS_NAMES.items()}

# Error bits (int32) of FlowState.error (:class:`jwet.flow.status.FlowError`).
ERR_SINGULAR = int(FlowError.SINGULAR)
ERR_TRAPPED_FRONT = int(FlowError.TRAPPED_FRONT)
ERR_SOLVE = int(FlowError.SOLVE)
ERR_EVENT_SEARCH = int(FlowError.EVENT_SEARCH)
ERR_EVENT_LOG = int(FlowError.EVENT_LOG)

ERROR_NAMES = {
    ERR_SINGULAR: "singular pressure system: the inlet is not connected to the rim",
    ERR_TRAPPED_FRONT: "every front pore is trapped: no path for the invading fluid",
    ERR_SOLVE: "a pressure solve failed (not converged or non-finite)",
    ERR_EVENT_SEARCH: "no next event found (no front pore advances)",
    ERR_EVENT_LOG: "event log overflow",
}


def describe_error(code: int) -> str:
    """Human-readable list of the bits set in a flow error code ('ok' for 0)."""
    return describe_bits(code, ERROR_NAMES)


# --------------------------------------------------------------------------------------
# inputs


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FluidProperties:
    """Array parameters of the two fluids and the injection (SI; vmappable).

    Attributes:
      contact_angle: θ through the invading fluid [degrees] (> 90 drainage, < 90 imbibition).
      surface_tension: γ [N/m].
      viscosity_invading, viscosity_defending: η_inv, η_def [Pa·s].
      injection_rate: Q [m³/s] at the port.
    """

    contact_angle: jax.Array
    surface_tension: jax.Array
    viscosity_invading: jax.Array
    viscosity_defending: jax.Array
    injection_rate: jax.Array


def paper_fluids(contact_angle, injection_rate=4.3e-11) -> FluidProperties:
    """The paper's water (invading) and oil (defending), γ = 13 mN/m (docs/model.md §R1)."""
    f = jnp.result_type(float)
    return FluidProperties(contact_angle=jnp.asarray(contact_angle, f),
                           surface_tension=jnp.asarray(13e-3, f),
                           viscosity_invading=jnp.asarray(8.9e-4, f),
                           viscosity_defending=jnp.asarray(0.34, f),
                           injection_rate=jnp.asarray(injection_rate, f))


def capillary_number(fluid: FluidProperties, scene) -> jax.Array:
    """Ca* = η_def Q R_out / (γ h d²) of the paper (0.50 with its values)."""
    return (fluid.viscosity_defending * fluid.injection_rate * scene.outer_radius
            / (fluid.surface_tension * scene.gap * scene.mean_diameter ** 2))


def rate_for_capillary_number(ca, scene, surface_tension=13e-3, viscosity_defending=0.34) -> float:
    """The injection rate Q [m³/s] that gives Ca* = ``ca`` in ``scene``."""
    return float(ca) * surface_tension * scene.gap * scene.mean_diameter ** 2 / (
        viscosity_defending * scene.outer_radius)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FlowNetwork:
    """What the dynamics needs of a network (padded arrays; P pores, T throats).

    Attributes:
      invasion: the :class:`~jwet.flow.quasistatic.InvasionNetwork` (pore triangles,
        neighbours, throats, inlet/outlet flags).
      transmissivity: (T,) k = g η [m³], the throat conductance per unit fluidity.
      pore_volume: (P,) V [m³] (> 0 on real pores).
      pore_coords: (P, 2) pore centres [m] (for pictures and measures).
      inscribed_radius: (P,) r_ins [m] of each pore.
      pore_volume_rate: (P,) dV/dt [m³/s] where grains move the pore walls (0 on a rigid
        pack): a source −dV/dt at the pore's node; the invaded pores' share is drawn from
        the injected fluid (the growing cavity consumes it).
    """

    invasion: InvasionNetwork
    transmissivity: jax.Array
    pore_volume: jax.Array
    pore_coords: jax.Array
    inscribed_radius: jax.Array
    pore_volume_rate: jax.Array

    @property
    def n_pores(self) -> int:
        return self.invasion.n_pores

    @property
    def n_throats(self) -> int:
        return self.invasion.throat_conns.shape[0]


@dataclass(frozen=True)
class FlowOptions:
    """Static options of the dynamics (hashable; a static argument of jit).

    Attributes:
      events: "all" (burst, touch, overlap) or "burst".
      min_capacitor_fraction, max_capacitor_fraction: the clip of v_c as fractions of V.
      event_tol: breakpoints within this fraction of a pore volume fire together.
      max_step_fraction: a step advances no front pore by more than this fraction of its
        volume (1: pure event stepping; smaller values resolve the charging in time).
      max_root_iter: evaluations (pressure solves) allowed in one breakpoint search.
      max_pin_iter: active-set passes of the pinning rule per evaluation.
      solver: the CG options of :mod:`jwet.flow.pressure`.
      coarse_grid: n, the cells per side of the two-level preconditioner's aggregates (an
        n × n grid over the network, each meniscus node in its pore's cell); 0: Jacobi
        only; −1 (default): :func:`coarse_grid_for` the network's pore capacity.
      scheme: "implicit" (backward-Euler capacitors, the default) or "explicit" (the
        capacitor jump frozen at v^n: for the stability comparison only).
    """

    events: str = "all"
    min_capacitor_fraction: float = 0.05
    max_capacitor_fraction: float = 0.5
    event_tol: float = 1e-7
    max_step_fraction: float = 1.0
    max_root_iter: int = 60
    max_pin_iter: int = 4
    # max_degree 5: a pore has 3 neighbour throats, at most one port throat and its
    # capacitor link; a meniscus node at most 4 meniscus throats and the link
    solver: ps.SolverOptions = field(default_factory=lambda: ps.SolverOptions(rtol=1e-13, max_degree=5))
    scheme: str = "implicit"
    coarse_grid: int = -1

    def __post_init__(self):
        if self.events not in ("all", "burst"):
            raise ValueError("events must be 'all' or 'burst'")
        if self.scheme not in ("implicit", "explicit"):
            raise ValueError("scheme must be 'implicit' or 'explicit'")
        if not 0 < self.min_capacitor_fraction <= self.max_capacitor_fraction < 1:
            raise ValueError("need 0 < min_capacitor_fraction <= max_capacitor_fraction < 1")
        if not 0 < self.max_step_fraction <= 1:
            raise ValueError("max_step_fraction must lie in (0, 1]")
        if self.coarse_grid < -1:
            raise ValueError("coarse_grid must be >= 0, or -1 (automatic)")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PoreTables:
    """Per-pore capillary laws for each of the 8 meniscus sets s (bit m: throat m holds a
    meniscus), (P, 8) arrays [SI]: κ_t, event kind, P_e, P_fill, v_c (0: no charging)."""

    kappa: jax.Array
    kind: jax.Array
    entry_pressure: jax.Array
    fill_pressure: jax.Array
    capacitor_volume: jax.Array
    battery: jax.Array   #: () P_0 = −2γ cos θ / h [Pa]


@functools.partial(jax.jit, static_argnames=("options",))
def pore_tables(net: FlowNetwork, fluid: FluidProperties, options: FlowOptions = FlowOptions()) -> PoreTables:
    """Eqs. (1)–(2) for every pore and meniscus set (module docstring)."""
    inv = net.invasion
    theta, gamma, h = fluid.contact_angle, fluid.surface_tension, inv.gap
    table = threshold_table(inv, theta, options.events)
    kappa = table.kappa
    finite = jnp.isfinite(kappa)
    p0 = cap.battery_pressure(gamma, theta, h)
    pe = jnp.where(finite, cap.entry_pressure(jnp.where(finite, kappa, 0.0), gamma, theta, h), jnp.inf)
    bits = jnp.asarray(np.array([[(s >> m) & 1 for m in range(3)] for s in range(8)], bool))
    men_open = bits[None] & ~inv.closed[:, None, :]
    chargeable = finite & (kappa > 0)
    p = inv.centres.shape[0]
    # one arc per (pore, set, throat): the capacitor volume depends on the set
    vc = cap.capacitor_volume(jnp.broadcast_to(inv.centres[:, None], (p, 8, 3, 2)),
                              jnp.broadcast_to(inv.radii[:, None], (p, 8, 3)), theta, men_open,
                              jnp.where(chargeable, kappa, 0.0), h)
    vol = net.pore_volume[:, None]
    vc = jnp.where(jnp.isfinite(vc), vc, 0.0)
    vc = jnp.clip(vc, options.min_capacitor_fraction * vol, options.max_capacitor_fraction * vol)
    vc = jnp.where(chargeable, vc, 0.0)
    r_ins = net.inscribed_radius
    r_eq = jnp.sqrt(jnp.maximum(net.pore_volume / h, 0.0) / jnp.pi)
    r_ins = jnp.where(r_ins > 0, r_ins, jnp.where(r_eq > 0, r_eq, 1.0))
    pb = cap.body_pressure(r_ins, gamma, theta, h)[:, None]
    pfill = jnp.where(finite, jnp.minimum(pb, pe), pb)
    return PoreTables(kappa=kappa, kind=table.kind, entry_pressure=pe, fill_pressure=pfill,
                      capacitor_volume=vc, battery=p0)


def _pore_rows(net: FlowNetwork, pores) -> FlowNetwork:
    """The sub-network of the pores ``pores`` (per-pore fields gathered; throats untouched),
    enough for :func:`pore_tables`."""
    inv = net.invasion
    take = lambda a: a[pores]  # noqa: E731
    sub_inv = InvasionNetwork(centres=take(inv.centres), radii=take(inv.radii), neighbors=take(inv.neighbors),
                              closed=take(inv.closed), floor_width=take(inv.floor_width),
                              pore_mask=take(inv.pore_mask), pore_inlet=take(inv.pore_inlet),
                              pore_outlet=take(inv.pore_outlet), throat_conns=inv.throat_conns,
                              throat_mask=inv.throat_mask, inner_radius=inv.inner_radius, gap=inv.gap)
    return FlowNetwork(invasion=sub_inv, transmissivity=net.transmissivity, pore_volume=take(net.pore_volume),
                       pore_coords=take(net.pore_coords), inscribed_radius=take(net.inscribed_radius),
                       pore_volume_rate=take(net.pore_volume_rate))


@functools.partial(jax.jit, static_argnames=("options",))
def refresh_tables(net: FlowNetwork, fluid: FluidProperties, tables: PoreTables, pores,
                   options: FlowOptions = FlowOptions()) -> PoreTables:
    """:func:`pore_tables` recomputed for the pores ``pores`` only ((K,) int ids, repeats
    allowed), the other rows kept: after the grains move, only the pores the front can
    reach before the next update need new thresholds (the coupling picks them)."""
    sub = pore_tables(_pore_rows(net, pores), fluid, options)
    put = lambda full, part: full.at[pores].set(part)  # noqa: E731
    return PoreTables(kappa=put(tables.kappa, sub.kappa), kind=put(tables.kind, sub.kind),
                      entry_pressure=put(tables.entry_pressure, sub.entry_pressure),
                      fill_pressure=put(tables.fill_pressure, sub.fill_pressure),
                      capacitor_volume=put(tables.capacitor_volume, sub.capacitor_volume), battery=sub.battery)


# --------------------------------------------------------------------------------------
# state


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


# --------------------------------------------------------------------------------------
# the circuit of one step


class _Laws:
    """Per-pore values of the current meniscus sets (plain container, built in a trace)."""

    def __init__(self, tables: PoreTables, st: FlowState, net: FlowNetwork):
        ids = jnp.arange(net.n_pores)
        s = st.meniscus_set
        self.kind = tables.kind[ids, s]
        self.pe = tables.entry_pressure[ids, s]
        self.pfill = tables.fill_pressure[ids, s]
        self.vc = tables.capacitor_volume[ids, s]
        self.p0 = tables.battery
        self.chargeable = self.vc > 0
        self.cap = jnp.where(self.chargeable, self.vc / jnp.where(self.chargeable, self.pe - self.p0, 1.0), 0.0)


def _throat_roles(net: FlowNetwork, st: FlowState):
    """Classify the T throats by the fluids at their ends (module docstring)."""
    inv = net.invasion
    p = net.n_pores
    conns = inv.throat_conns
    a, b = conns[:, 0], conns[:, 1]
    state_n = jnp.concatenate([st.pore_state.astype(jnp.int32), jnp.array([tr.INVADED, tr.DEFENDING])])
    alive = jnp.concatenate([inv.pore_mask, jnp.array([True, True])])
    sa, sb = state_n[a], state_n[b]
    ok = inv.throat_mask & (a != b) & alive[a] & alive[b]
    invaded_a, invaded_b = sa == tr.INVADED, sb == tr.INVADED
    front_a = (a < p) & (sa == tr.FRONT)
    front_b = (b < p) & (sb == tr.FRONT)
    def_side = lambda s: (s == tr.DEFENDING) | (s == tr.FRONT)  # noqa: E731
    both_inv = ok & invaded_a & invaded_b
    both_def = ok & def_side(sa) & def_side(sb)
    men_b = ok & invaded_a & front_b          # meniscus into b
    men_a = ok & invaded_b & front_a          # meniscus into a
    menisc = men_a | men_b
    front = jnp.where(men_b, b, jnp.where(men_a, a, 0))          # the front pore of a meniscus throat
    source = jnp.where(men_b, a, jnp.where(men_a, b, 0))         # its invading end
    return both_inv, both_def, menisc, front, source


def _aug(ids, p):
    """Original node ids (pores, inlet P, outlet P+1) → circuit ids (inlet 2P, outlet 2P+1)."""
    return jnp.where(ids == p, 2 * p, jnp.where(ids == p + 1, 2 * p + 1, ids))


class _Eval(NamedTuple):
    """One backward-Euler evaluation at Δt (with the pinning active set settled)."""

    v_new: jax.Array
    p: jax.Array
    q_front: jax.Array
    pinned: jax.Array
    err: jax.Array
    solves: jax.Array


def coarse_grid_for(n_pores: int) -> int:
    """The automatic coarse grid for a network of pore capacity P (2N + M, padded): about
    50 pores per cell, n = √(P/50) clipped to [4, 24]; none (Jacobi) below P = 400.

    Scenes: tiny 4, small 5, medium 6–7, paper 15–16. Measured (docs/flow_solve.md,
    benchmarks/flow_coarse_grid.py): the paper scene's circuit advances 1.83 times faster
    at n = 16 than with the scatter-Jacobi CG; on the small scene the choice is within the
    noise of the measurement (0.82–1.19)."""
    if n_pores < 400:
        return 0
    return int(min(24, max(4, round((n_pores / 50) ** 0.5))))


def _circuit_aggregates(net, n_side: int):
    """(2P + 2,) coarse-cell ids of the circuit's nodes: pores by their centres on an
    n_side² grid over the real pores, each meniscus node m_f with its pore f (the stiff
    capacitor link C/Δt joins them), the inlet in the cell at the centre."""
    inv = net.invasion
    xy = jnp.where(inv.pore_mask[:, None], net.pore_coords, 0.0)
    extent = 1.000001 * jnp.max(jnp.abs(xy)) + 1e-300
    pore_agg = ps.grid_aggregates(xy, n_side, extent)
    centre = ps.grid_aggregates(jnp.zeros((1, 2), xy.dtype), n_side, extent)
    return jnp.concatenate([pore_agg, pore_agg, centre, centre])


def _solve_circuit(net, laws, fluid, st, dt, pinned, options, roles):
    """Pressures and front fluxes for a step Δt with the given pinned set."""
    inv = net.invasion
    p = net.n_pores
    both_inv, both_def, menisc, front, source = roles
    f_state = st.pore_state
    is_front = (f_state == tr.FRONT) & inv.pore_mask
    filling = st.filling
    charging = is_front & ~filling & laws.chargeable
    active_front = is_front & ~pinned
    implicit = options.scheme == "implicit"

    k = net.transmissivity
    eta_men = 0.5 * (fluid.viscosity_invading + fluid.viscosity_defending)
    men_on = menisc & active_front[front]
    g_t = jnp.where(both_inv, k / fluid.viscosity_invading,
                    jnp.where(both_def, k / fluid.viscosity_defending, jnp.where(men_on, k / eta_men, 0.0)))
    mask_t = both_inv | both_def | men_on
    conns = inv.throat_conns
    a_aug = _aug(conns[:, 0], p)
    b_aug = _aug(conns[:, 1], p)
    to_node = jnp.where(charging[front] & implicit, p + front, front)       # meniscus node or the pore
    a_aug = jnp.where(menisc, _aug(source, p), a_aug)
    b_aug = jnp.where(menisc, to_node, b_aug)
    cap_jump = laws.p0 + st.front_volume / jnp.where(laws.chargeable, laws.cap, 1.0)
    jump_f = jnp.where(charging, cap_jump, laws.pfill)              # explicit: frozen capacitor jump
    j_t = jnp.where(menisc, jnp.where(charging[front] & implicit, 0.0, jump_f[front]), 0.0)

    # capacitor throats m_f → f (implicit scheme)
    cap_on = charging & ~pinned & implicit
    g_c = jnp.where(cap_on, laws.cap / dt, 0.0)
    j_c = jnp.where(cap_on, cap_jump, 0.0)
    ids = jnp.arange(p)
    conns_all = jnp.concatenate([jnp.stack([a_aug, b_aug], 1), jnp.stack([p + ids, ids], 1)])
    g_all = jnp.concatenate([g_t, g_c])
    j_all = jnp.concatenate([j_t, j_c])
    m_all = jnp.concatenate([mask_t, cap_on])
    node_mask = jnp.concatenate([inv.pore_mask & (f_state != tr.TRAPPED), cap_on, jnp.array([True, True])])
    src = jnp.where(node_mask[:p], -net.pore_volume_rate, 0.0)
    sources = jnp.concatenate([src, jnp.zeros(p + 2, src.dtype)])
    solver = options.solver
    if solver.max_iter is None:
        # short steps make the capacitor conductances C/Δt stiff: CG then needs a little more
        # than n iterations (measured 866 for n = 828 at Δt = 5e-8 s in a compacting pack)
        solver = dataclasses.replace(solver, max_iter=4 * (2 * p + 2))
    aggregates = None
    n_side = coarse_grid_for(p) if options.coarse_grid < 0 else options.coarse_grid
    if n_side > 0 and solver.resolved_method() == "cg":
        aggregates = _circuit_aggregates(net, n_side)
        solver = dataclasses.replace(solver, n_coarse=n_side ** 2)
    sol = ps.solve_pressure(conns_all, g_all, ps.CircuitSpec(2 * p), throat_mask=m_all, node_mask=node_mask,
                            sources=sources, inlet_rate=fluid.injection_rate, jumps=j_all,
                            initial_guess=st.pressure, aggregates=aggregates, options=solver)
    q_t = sol.throat_flux[: conns.shape[0]]
    q_front = jax.ops.segment_sum(jnp.where(men_on, q_t, 0.0), front, num_segments=p)
    q_front = jnp.where(active_front, q_front, 0.0)
    # drive of the pinned pores: the flux their menisci would take at the current pressures
    pres = sol.pressure
    pf = jnp.concatenate([pres[:p], pres[2 * p:]])            # original node ids
    drive_t = jnp.where(menisc & pinned[front],
                        k / eta_men * (pf[source] - pf[front] - jump_f[front]), 0.0)
    drive = jax.ops.segment_sum(drive_t, front, num_segments=p)
    return sol, q_front, drive


def _evaluate(net, laws, fluid, st, dt, options, roles) -> _Eval:
    """Backward-Euler step of length Δt with the complementarity v ≥ 0 settled.

    Active set: pin the pores at v = 0 whose flux would be negative, release pinned pores
    whose drive is positive, re-solve; at most ``max_pin_iter`` passes. A solve that finds
    the inlet cut off releases every pin: at constant Q the pressure rises until some
    meniscus moves.

    The passes can cycle: the drive of a pinned pore is measured with its menisci closed,
    and once released its meniscus throats join its invaded neighbours through the meniscus
    node, which can reverse the flux (seen in the small 46° coupled run: drive +3e-10 m³/s
    pinned, −2.8e-11 m³/s released, alternating). So the last allowed pass pins what the
    pass before would pin and releases nothing ("the pin wins"; not after a solve with the
    inlet cut off, whose release of every pin stands): a front pore at v = 0
    never ends a step below it (it once ended at −1.5 % of its volume, fluid the
    coupling's remap then clipped), at the price of a meniscus held at v = 0 for that step
    although its closed-meniscus drive is positive; the next step tries to release it again.
    """
    inv = net.invasion
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    tol_v = options.event_tol * net.pore_volume
    at_zero = st.front_volume <= tol_v

    def once(pinned):
        sol, q, drive = _solve_circuit(net, laws, fluid, st, dt, pinned, options, roles)
        v_new = st.front_volume + dt * q
        pin = is_front & ~pinned & at_zero & (v_new < 0)
        release = pinned & (drive > 0)
        disconnected = (sol.error & ps.ERR_INLET_DISCONNECTED) != 0
        cand = jnp.where(disconnected, jnp.zeros_like(pinned), (pinned | pin) & ~release)
        # CG at its iteration cap is accepted when the true mass-balance residual is below
        # 1e-9 Q (ill-conditioned circuits: pores squeezed by grains, huge conductance ratios)
        stalled = ((sol.error & ps.ERR_NOT_CONVERGED) != 0) & (sol.residual <= 1e-9 * fluid.injection_rate)
        code = jnp.where(stalled, sol.error & ~ps.ERR_NOT_CONVERGED, sol.error)
        return (pinned, cand, sol.pressure, q, v_new, code)

    def cond(c):
        it, (pinned, cand, *_) = c
        return jnp.any(cand != pinned) & (it < options.max_pin_iter)

    def body(c):
        it, (pinned, cand, *_, code) = c
        # the pin wins on the last pass (docstring), unless the inlet was cut off: then the
        # release of every pin stands, as on the other passes
        cut_off = (code & ps.ERR_INLET_DISCONNECTED) != 0
        last_pass = (it >= options.max_pin_iter - 1) & ~cut_off
        return it + 1, once(jnp.where(last_pass, pinned | cand, cand))

    it, (pinned, _, pres, q, v_new, serr) = jax.lax.while_loop(cond, body, (jnp.int32(1), once(st.pinned)))
    v_new = jnp.where(is_front, v_new, st.front_volume)
    err = (jnp.where((serr & ps.ERR_INLET_DISCONNECTED) != 0, ERR_SINGULAR, 0)
           | jnp.where((serr & (ps.ERR_NOT_CONVERGED | ps.ERR_NONFINITE | ps.ERR_DEGREE | ps.ERR_FACTOR)) != 0,
                       ERR_SOLVE, 0))
    return _Eval(v_new, pres, q, pinned, err.astype(jnp.int32), it)


def _targets(net, laws, st, options):
    """Per-pore breakpoint target volume and which pores advance (unpinned, untrapped fronts)."""
    inv = net.invasion
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    target = jnp.where(st.filling | ~laws.chargeable, net.pore_volume, laws.vc)
    cap_step = st.front_volume + options.max_step_fraction * net.pore_volume
    return jnp.minimum(target, cap_step), target, is_front


def _residual(v_new, v_old, target, moving, vol, tol):
    """r_f = (v − target)/V for advancing pores; −v/V for a receding pore that started above 0."""
    up = (v_new - target) / vol
    down = jnp.where(v_old > tol * vol, -v_new / vol, -jnp.inf)
    r = jnp.maximum(up, down)
    return jnp.where(moving, r, -jnp.inf)


def _safe_vol(net):
    return jnp.where(net.pore_volume > 0, net.pore_volume, 1.0)


def _estimate(v, q, target, moving, vol, tol):
    """Time for the first pore to reach its target (or 0) at fluxes q; inf if none moves."""
    t_up = jnp.where(moving & (q > 0), (target - v) / jnp.where(q > 0, q, 1.0), jnp.inf)
    t_dn = jnp.where(moving & (q < 0) & (v > tol * vol), v / jnp.where(q < 0, -q, 1.0), jnp.inf)
    return jnp.min(jnp.minimum(t_up, t_dn))


class _Search(NamedTuple):
    """Loop carry of the breakpoint search (:func:`_find_step`)."""

    lo: jax.Array        # longest Δt known to fall short (f < −tol), 0 at first
    flo: jax.Array
    hi: jax.Array        # shortest Δt known to overshoot (f > 0); valid when ``bracket``
    fhi: jax.Array
    ev: _Eval            # the last evaluation
    ev_lo: _Eval         # the evaluation at ``lo``
    r: jax.Array         # per-pore residuals of ``ev``
    r_lo: jax.Array
    r_hi: jax.Array      # per-pore residuals at ``hi``
    x: jax.Array         # Δt of ``ev``
    x_prev: jax.Array    # Δt of the evaluation before ``ev``
    v_prev: jax.Array    # ... and its volumes
    have_prev: jax.Array
    side: jax.Array      # +1 / −1: the side of the last Illinois point (for the halving)
    it: jax.Array
    bracket: jax.Array
    done: jax.Array
    solves: jax.Array


def _predict(v0, v, x, v_prev, x_prev, have_prev, aim_up, aim_dn, moving):
    """Δt at which the first moving pore reaches its aim, from the last two evaluations.

    Between events each pore's volume after a backward-Euler step of length Δt is, for a
    capacitor C_f charged through a linear resistive network (Thévenin resistance R_f,
    drive E_f), v(Δt) = (v0 + αΔt)/(1 + βΔt) with α = E_f/R_f, β = 1/(R_f C_f): its secant
    slope s = (v − v0)/Δt = α − βv is linear in v. Two evaluations give α, β per pore and
    the step to v = aim exactly, Δt = (aim − v0)/s(aim); one gives s constant (the flux
    extrapolation). The coupling between capacitors makes this a prediction, not the
    root: the search checks it with a solve. A pore's prediction must lie on the side of
    ``x`` that its volume at ``x`` says (beyond x while short of its aim); where the
    two-point model says otherwise, the chord through the last two points is used.
    Returns +inf when no pore moves towards its aim.
    """
    s = (v - v0) / jnp.where(x > 0, x, 1.0)
    s_prev = (v_prev - v0) / jnp.where(x_prev > 0, x_prev, 1.0)
    dv = v - v_prev
    use2 = have_prev & (jnp.abs(dv) > 0) & (x_prev > 0)
    slope_sv = jnp.where(use2, (s - s_prev) / jnp.where(use2, dv, 1.0), 0.0)
    dx = x - jnp.where(have_prev, x_prev, 0.0)
    chord = (v - jnp.where(have_prev, v_prev, v0)) / jnp.where(dx > 0, dx, 1.0)

    def t_at(aim, up):
        finite = jnp.isfinite(aim)
        aim = jnp.where(finite, aim, 0.0)
        s_aim = s + slope_sv * (aim - v)
        gap = aim - v0
        ok = finite & moving & jnp.where(up, (s_aim > 0) & (gap > 0), (s_aim < 0) & (gap < 0))
        t2 = jnp.where(ok, gap / jnp.where(ok, s_aim, 1.0), jnp.inf)
        short = jnp.where(up, v < aim, v > aim)
        consistent = jnp.where(short, t2 > x, t2 < x)
        ok1 = finite & moving & jnp.where(up, chord > 0, chord < 0) & (dx > 0)
        t1 = jnp.where(ok1, x + (aim - v) / jnp.where(ok1, chord, 1.0), jnp.inf)
        t = jnp.where(consistent, t2, t1)
        return jnp.where(t > 0, t, jnp.inf)

    return jnp.min(jnp.minimum(t_at(aim_up, True), t_at(aim_dn, False)))


def _find_step(net, laws, fluid, st, options, roles):
    """The breakpoint search: returns (dt, _Eval, residuals, ok, solves).

    f(Δt) = max_f r_f(Δt) must land in [−tol, 0]. Each evaluation is one backward-Euler
    solve (with its pinning passes). The next Δt aims every pore at the middle of its
    window (v = target − tol V/2, or tol V/2 for a receding pore) by :func:`_predict`
    from the last two evaluations (exact for one capacitor: 2–3 solves a breakpoint);
    once the root is bracketed a prediction outside the bracket is replaced by the Illinois
    step (regula falsi with halving), a guaranteed fallback.
    """
    tol = options.event_tol
    vol = _safe_vol(net)
    target, _, is_front = _targets(net, laws, st, options)
    moving = is_front & ~st.pinned
    v0 = st.front_volume
    aim_up = target - 0.5 * tol * vol
    aim_dn = jnp.where(v0 > tol * vol, 0.5 * tol * vol, -jnp.inf)
    # first guess from the last fluxes (or from Q into the nearest target)
    guess = _estimate(v0, st.front_flux, aim_up, moving, vol, tol)
    gap_min = jnp.min(jnp.where(moving, target - v0, jnp.inf))
    fallback = gap_min / fluid.injection_rate
    guess = jnp.where(jnp.isfinite(guess) & (guess > 0), guess, fallback)
    guess = jnp.where(jnp.isfinite(guess) & (guess > 0), guess, 1.0)

    def resid(ev):
        r = _residual(ev.v_new, v0, target, is_front & ~ev.pinned, vol, tol)
        fmax = jnp.max(r)
        return jnp.where(jnp.isfinite(fmax), fmax, -2.0), r

    def run(dt):
        ev = _evaluate(net, laws, fluid, st, dt, options, roles)
        fmax, r = resid(ev)
        return ev, fmax, r

    ev0, f0, r0 = run(guess)
    short0 = f0 < -tol
    # f at Δt = 0 needs no solve (v = v0): the lower end of the bracket
    f_zero = jnp.max(_residual(v0, v0, target, moving, vol, tol))
    f_zero = jnp.minimum(jnp.where(jnp.isfinite(f_zero), f_zero, -1.0), -2.0 * tol)
    init = _Search(lo=jnp.where(short0, guess, 0.0), flo=jnp.where(short0, f0, f_zero), hi=guess, fhi=f0,
                   ev=ev0, ev_lo=ev0, r=r0, r_lo=r0, r_hi=r0, x=guess, x_prev=jnp.zeros_like(guess), v_prev=v0,
                   have_prev=jnp.bool_(False), side=jnp.int32(0), it=jnp.int32(1), bracket=f0 > 0,
                   done=(f0 <= 0) & ~short0, solves=ev0.solves)

    def cond(c):
        return ~c.done & (c.it < options.max_root_iter)

    def body(c):
        lo, flo, hi, fhi = c.lo, c.flo, c.hi, c.fhi
        pred = _predict(v0, c.ev.v_new, c.x, c.v_prev, c.x_prev, c.have_prev, aim_up, aim_dn,
                        is_front & ~c.ev.pinned)
        # not bracketed: the prediction, kept within [lo, 1e3 x]; after a prediction that
        # fell short (a pore slower than its model), at least 1.5 x (no creeping up)
        grow = jnp.where(c.have_prev, 1.5, 1.0) * c.x
        x_expand = jnp.where(jnp.isfinite(pred), jnp.clip(pred, grow, 1e3 * c.x), 2.0 * c.x)
        # bracketed: the prediction if it lies inside, else regula falsi (Illinois) on the
        # residual of the pore that overshoots at hi (smooth in Δt, unlike the max f)
        k = jnp.argmax(c.r_hi)
        rl, rh = c.r_lo[k], c.r_hi[k]
        rl = jnp.where(jnp.isfinite(rl), rl, flo)
        x_ill = (lo * rh - hi * rl) / jnp.where(rh != rl, rh - rl, 1.0)
        x_ill = jnp.where((x_ill > lo) & (x_ill < hi), x_ill, 0.5 * (lo + hi))
        inside = jnp.isfinite(pred) & (pred > lo) & (pred < hi)
        # a long search bisects every fourth evaluation (guaranteed progress)
        bisect = (c.it >= 10) & (c.it % 4 == 1)
        x_br = jnp.where(bisect, 0.5 * (lo + hi), jnp.where(inside, pred, x_ill))
        x = jnp.where(c.bracket, x_br, x_expand)
        ev, fx, r = run(x)
        short, long_ = fx < -tol, fx > 0
        side = jnp.where(long_, 1, -1).astype(jnp.int32)
        lo2, flo2 = jnp.where(short, x, lo), jnp.where(short, fx, flo)
        hi2, fhi2 = jnp.where(long_, x, hi), jnp.where(long_, fx, fhi)
        flo2 = jnp.where(c.bracket & long_ & (c.side == 1), 0.5 * flo2, flo2)
        fhi2 = jnp.where(c.bracket & short & (c.side == -1), 0.5 * fhi2, fhi2)
        pick = lambda n, o: jax.tree.map(lambda a, b: jnp.where(short, a, b), n, o)  # noqa: E731
        return _Search(lo=lo2, flo=flo2, hi=hi2, fhi=fhi2, ev=ev, ev_lo=pick(ev, c.ev_lo), r=r,
                       r_lo=jnp.where(short, r, c.r_lo), r_hi=jnp.where(long_, r, c.r_hi), x=x, x_prev=c.x, v_prev=c.ev.v_new,
                       have_prev=jnp.bool_(True), side=side, it=c.it + 1, bracket=c.bracket | long_,
                       done=~short & ~long_, solves=c.solves + ev.solves)

    out = jax.lax.while_loop(cond, body, init)
    # not converged: fall back on the longest step known to fall short (no event fires)
    use_lo = ~out.done & (out.lo > 0)
    ev = jax.tree.map(lambda a, b: jnp.where(use_lo, b, a), out.ev, out.ev_lo)
    r = jnp.where(use_lo, out.r_lo, out.r)
    dt = jnp.where(out.done, out.x, jnp.where(use_lo, out.lo, 0.0))
    ok = out.done | use_lo
    return dt, ev, r, ok, out.solves


# --------------------------------------------------------------------------------------
# events and the step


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
    nan = jnp.full(k, jnp.nan, dtype)
    return FlowRecord(time=nan, inlet_pressure=nan, injected_volume=nan, front_volume=nan, invaded_volume=nan,
                      n_invaded=jnp.full(k, -1, jnp.int32), n_front=jnp.full(k, -1, jnp.int32),
                      solves=jnp.full(k, -1, jnp.int32), event_time=jnp.full(e, jnp.nan, dtype),
                      event_pore=jnp.full(e, -1, jnp.int32), event_kind=jnp.full(e, cap.NONE, jnp.int32),
                      event_pressure=jnp.full(e, jnp.nan, dtype), n_records=jnp.int32(0), n_events=jnp.int32(0))


def _log(rec: FlowRecord, flags, kinds, time, pressure):
    """Append one event per set flag (pore order) to the log."""
    e = rec.event_pore.shape[0]
    pos = rec.n_events + jnp.cumsum(flags) - 1
    ok = flags & (pos < e)
    idx = jnp.where(ok, pos, e)            # out of range: dropped by mode="drop"
    pores = jnp.arange(flags.shape[0], dtype=jnp.int32)
    n = jnp.sum(flags).astype(jnp.int32)
    rec = FlowRecord(**{**rec.__dict__,
                        "event_time": rec.event_time.at[idx].set(time, mode="drop"),
                        "event_pore": rec.event_pore.at[idx].set(pores, mode="drop"),
                        "event_kind": rec.event_kind.at[idx].set(kinds, mode="drop"),
                        "event_pressure": rec.event_pressure.at[idx].set(pressure, mode="drop"),
                        "n_events": rec.n_events + n})
    return rec, rec.n_events > e


def _start_filling(net, tables, st, rec, options):
    """Front pores past their (possibly new) v_c, or with no charging phase, start filling."""
    laws = _Laws(tables, st, net)
    is_front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    tol_v = options.event_tol * net.pore_volume
    start = is_front & ~st.filling & (~laws.chargeable | (st.front_volume >= laws.vc - tol_v))
    rec, over = _log(rec, start, laws.kind, st.time, st.inlet_pressure)
    return FlowState(**{**st.__dict__, "filling": st.filling | start}), rec, over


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
    return FlowState(**{**st.__dict__,
                        "pore_state": state, "meniscus_set": mask,
                        "front_volume": jnp.where(clear, 0.0, st.front_volume),
                        "filling": jnp.where(clear, False, st.filling),
                        "pinned": jnp.where(clear, False, st.pinned),
                        "invasion_time": jnp.where(newly, st.time, st.invasion_time),
                        "invaded_volume": invaded_volume,
                        "n_invaded": st.n_invaded + jnp.sum(newly).astype(jnp.int32)})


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
    laws = _Laws(tables, st, net)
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
    st = FlowState(**{**st.__dict__,
                      "front_volume": v_new, "pinned": ev.pinned | receded,
                      "invaded_volume": st.invaded_volume + grown,
                      "time": time, "injected_volume": st.injected_volume + fluid.injection_rate * dt,
                      "pressure": ev.p, "front_flux": ev.q_front, "inlet_pressure": p_inj,
                      "n_solves": st.n_solves + solves, "n_steps": st.n_steps + 1})
    rec, over2 = _log(rec, charged, laws.kind, time, p_inj)
    st = FlowState(**{**st.__dict__, "filling": st.filling | charged})
    rec, over3 = _log(rec, newly_pinned, jnp.full(p, PINNED, jnp.int32), time, p_inj)
    rec, over4 = _log(rec, filled, jnp.full(p, FILLED, jnp.int32), time, p_inj)
    st = invade(net, st, filled)

    # stop rules
    breakthrough = jnp.any(filled & inv.pore_outlet)
    live_front = jnp.any((st.pore_state == tr.FRONT) & inv.pore_mask)
    err = (ev.err | jnp.where(ok, 0, ERR_EVENT_SEARCH) | jnp.where(live_front | breakthrough, 0, ERR_TRAPPED_FRONT)
           | jnp.where(over1 | over2 | over3 | over4, ERR_EVENT_LOG, 0))
    status = jnp.where(breakthrough, BREAKTHROUGH, jnp.where(err != 0, FAILED, RUNNING))
    st = FlowState(**{**st.__dict__, "error": st.error | err.astype(jnp.int32), "status": status.astype(jnp.int32)})

    k = rec.n_records
    n_front = jnp.sum((st.pore_state == tr.FRONT) & inv.pore_mask).astype(jnp.int32)
    rec = FlowRecord(**{**rec.__dict__,
                        "time": rec.time.at[k].set(st.time, mode="drop"),
                        "inlet_pressure": rec.inlet_pressure.at[k].set(p_inj, mode="drop"),
                        "injected_volume": rec.injected_volume.at[k].set(st.injected_volume, mode="drop"),
                        "front_volume": rec.front_volume.at[k].set(jnp.sum(st.front_volume), mode="drop"),
                        "invaded_volume": rec.invaded_volume.at[k].set(st.invaded_volume, mode="drop"),
                        "n_invaded": rec.n_invaded.at[k].set(st.n_invaded, mode="drop"),
                        "n_front": rec.n_front.at[k].set(n_front, mode="drop"),
                        "solves": rec.solves.at[k].set(solves, mode="drop"),
                        "n_records": k + 1})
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

    def cond(c):
        s, r = c
        return ((s.status == RUNNING) & (r.n_records < n_steps) & (r.n_events < e - margin)
                & (s.n_invaded < cap_inv))

    def body(c):
        s, r = c
        return flow_step(net, tables, fluid, s, r, options)

    return jax.lax.while_loop(cond, body, (st, rec0))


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


def front_jump(net: FlowNetwork, tables: PoreTables, st: FlowState) -> jax.Array:
    """(P,) the pressure jump Δp across the menisci of each front pore [Pa] (Eq. 1 while
    charging, Eq. 2 while filling); 0 elsewhere."""
    laws = _Laws(tables, st, net)
    cap_jump = laws.p0 + st.front_volume / jnp.where(laws.chargeable, laws.cap, 1.0)
    jump = jnp.where(st.filling | ~laws.chargeable, laws.pfill, cap_jump)
    return jnp.where((st.pore_state == tr.FRONT) & net.invasion.pore_mask, jump, 0.0)


# --------------------------------------------------------------------------------------
# fixed-Δt evaluation (stability comparison)


@functools.partial(jax.jit, static_argnames=("options",))
def advance_fixed(net: FlowNetwork, tables: PoreTables, fluid: FluidProperties, st: FlowState, dt,
                  options: FlowOptions = FlowOptions()):
    """One step of fixed length Δt without events (front volumes not clipped): the capacitor
    update of ``options.scheme``. For the stability comparison of implicit and explicit
    capacitors; the dynamics itself uses :func:`flow_step`."""
    laws = _Laws(tables, st, net)
    roles = _throat_roles(net, st)
    ev = _evaluate(net, laws, fluid, st, jnp.asarray(dt, st.front_volume.dtype), options, roles)
    is_front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    return FlowState(**{**st.__dict__, "front_volume": jnp.where(is_front, ev.v_new, st.front_volume),
                        "pinned": ev.pinned, "pressure": ev.p, "front_flux": ev.q_front,
                        "inlet_pressure": ev.p[2 * net.n_pores], "time": st.time + dt,
                        "injected_volume": st.injected_volume + fluid.injection_rate * dt,
                        "error": st.error | ev.err})

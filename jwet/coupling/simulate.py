"""The hydromechanical coupling: fluid injection into a packing of moving grains.

Meng, Primkulov, Yang, Kwok & Juanes, Phys. Rev. Research 2, 022012 (2020); docs/model.md §R6;
choices in docs/model.md §9 and docs/coupling.md.

Quasi-static staggered scheme. One *coupling step* k:

1. **Flow** (:func:`jwet.flow.interface.flow_chunk`): the moving-capacitor dynamics runs on
   the current network until ``invasions_per_step`` more pores are invaded (or breakthrough,
   or ``max_flow_steps`` breakpoints). This is the rule for how far the flow advances between
   relaxations: one pore invasion, the smallest change of the pressure field that moves the
   interface, so the grains see every new pore pressure (tested: the count per step).
2. **Forces** (:func:`jwet.coupling.fluid_forces.pressure_forces`): each pore's pressure on
   the arcs of its grains, p h 2R sin(α/2) along the bisector. The pressure of a pore is the
   solved node pressure: the invading pressure in invaded pores, the defending pressure in
   defending ones, in a front pore p_def + s Δp (s = v/V its invaded fraction, Δp its
   meniscus jump), and in a trapped pore the last pressure it had before it was trapped.
3. **Relaxation** (:func:`jwet.grains.dynamics.relax`): Cundall-damped DEM under those
   constant loads to an unbalanced-force ratio ``relax_tolerance`` or ``max_relax_steps``
   steps (a loose pack with no contact cannot balance a load; the cap turns the relaxation
   into a damped advance, documented). Opt-in, ``CouplingOptions(mobility="drag")``: the
   grains overdamped in the oil, advanced over the flow time of the advance
   (:mod:`jwet.grains.mobility`; :func:`relax_grains`).
4. **Geometry** on the fixed topology (:func:`jwet.network.network_geometry`); the new pore
   volumes change the fluid balance instantly: the invaded pores' change ΔV_inv (the
   growing cavity consumes invading fluid) is taken from the front pores in proportion to
   their invaded volume; what they cannot give is filled by the next injected fluid (the
   clock advances by ΔV/Q), so Σ v + Σ_invaded V = Q t holds exactly; invading fluid
   pushed out by grains dragged into it fills the fronts' room and, past it, invades the
   fronts it fills (``pushed_invasions``; only fluid with no untrapped front to go to is
   lost, ``excess_volume``, and shows in the volume check). Re-triangulation when
   :func:`jwet.network.needs_retriangulation` fires, with the volume-conserving remap
   (:mod:`jwet.network.remap`) of the invaded fractions onto the new pores.
5. The capillary tables are recomputed on the moved grains (thresholds move with them):
   the pores the front can reach in the next advance (:func:`reachable_pores`; the others,
   stale or, after a re-triangulation, belonging to old pores, are refreshed before the
   front gets there: a pore becomes a front only next to an invaded one).

Frozen grains (``CouplingOptions(frozen=True)``) skip 2–5 and reproduce the rigid flow
model exactly. Everything per step is pure JAX except the triangulation (host, Qhull) and
the loop itself, which checks the error codes between the jitted pieces.
"""

from __future__ import annotations

import dataclasses
import functools
import time as _time
import warnings
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jwet.analysis import contacts as an_contacts
from jwet.analysis import stress as an_stress
from jwet.analysis.density import packing_fraction_window
from jwet.config import require_x64
from jwet.coupling.fluid_forces import pressure_forces
from jwet.coupling.rigid_network import flow_network
from jwet.flow import interface as fi
from jwet.flow.driver import member_tables, stack_fluids
from jwet.flow import trapping as tr
from jwet.grains import dynamics as dyn
from jwet.grains import mobility as mob
from jwet.network import needs_retriangulation, network_geometry, network_spec, triangulate
from jwet.network.remap import remap_invaded_fraction, transfer_plan
from jwet.network.spec import ERR_INVERTED
from jwet.params import GrainMaterial
from jwet.status import RunStatus, settle


class SimulationError(RuntimeError):
    """The coupled run cannot go on (the message says which layer failed and why)."""


@dataclass(frozen=True)
class CouplingOptions:
    """Static options of the staggered scheme.

    Attributes:
      invasions_per_step: pores invaded per flow advance before the grains relax.
      max_flow_steps: breakpoints allowed in one flow advance.
      mobility: how the grains advance between flow advances. ``"quasistatic"`` (default):
        Cundall-damped relaxation to ``relax_tolerance`` or ``max_relax_steps`` (no time).
        ``"drag"`` (opt-in, :func:`simulate` only, not yet validated on coupled runs):
        overdamped beads with the two-plate lubrication drag of the defending fluid,
        integrated over the flow time of the advance (:mod:`jwet.grains.mobility`);
        ``max_relax_steps`` then counts Newton iterations.
      mobility_substeps: backward-Euler sub-steps per flow advance (``"drag"``).
      relax_tolerance: residual (``"drag"``) or unbalanced-force (``"quasistatic"``) ratio
        that ends a relaxation.
      max_relax_steps: iterations (DEM steps) allowed per relaxation: with ``"drag"`` a guard,
        whose hits are counted (``Coupled.capped_relaxations``) and warned about.
      relax_chunk: DEM steps per jitted chunk.
      frozen: grains held fixed (the rigid flow model).
      time_step: DEM time step [s]; None: 0.2 T_R of the smallest grain (of all members
        in a padded batch, which share one step).
      measure_every: coupling steps between measures (τ_max, P, Z, φ) and snapshots.
      max_coupling_steps: cap on coupling steps.
      flow: :class:`~jwet.flow.interface.FlowOptions`.
    """

    invasions_per_step: int = 1
    max_flow_steps: int = 128
    mobility: str = "quasistatic"
    mobility_substeps: int = 1
    relax_tolerance: float = 1e-3
    max_relax_steps: int = 4000
    relax_chunk: int = 1000
    frozen: bool = False
    time_step: float | None = None
    measure_every: int = 5
    max_coupling_steps: int = 20_000
    flow: fi.FlowOptions = field(default_factory=fi.FlowOptions)

    def __post_init__(self):
        if self.invasions_per_step < 1:
            raise ValueError("invasions_per_step must be >= 1")
        if self.max_relax_steps < 0 or self.relax_chunk < 1:
            raise ValueError("max_relax_steps must be >= 0 and relax_chunk >= 1")
        if self.max_coupling_steps < 1:
            from jwet.validate import InputError

            raise InputError(f"max_coupling_steps = {self.max_coupling_steps} must be >= 1 (a run of no step "
                             "has nothing to record)")
        if self.mobility not in ("drag", "quasistatic"):
            raise ValueError(f"mobility must be 'drag' or 'quasistatic', got {self.mobility!r}")
        if self.mobility_substeps < 1:
            raise ValueError("mobility_substeps must be >= 1")


@dataclass
class Coupled:
    """Host-side state of a coupled run (arrays are JAX arrays or numpy)."""

    scene: object
    material: GrainMaterial
    fluid: fi.FluidProperties
    dem: object
    grains: object
    dt: float
    spec: object
    topology: object
    geometry: object
    net: fi.FlowNetwork
    tables: fi.PoreTables
    grain_state: object
    flow: fi.FlowState
    pore_pressure: jax.Array
    initial_positions: np.ndarray
    step: int = 0
    cavity_fill_volume: float = 0.0
    excess_volume: float = 0.0
    timings: dict = field(default_factory=dict)
    load: object = None

    def _tick(self, name, t0):
        t1 = _time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + t1 - t0
        return t1
    retriangulations: int = 0
    relax_steps: int = 0
    capped_relaxations: int = 0
    pushed_invasions: int = 0
    event_capacity: int | None = None


@dataclass
class SimulationResult:
    """Records of a coupled run (host numpy; SI units).

    Per coupling step (K,): ``time``, ``inlet_pressure``, ``n_invaded``, ``relax_steps``,
    ``unbalanced_ratio``, ``max_displacement`` [m], ``volume_error``.
    Per measure (M,): ``measure_step``, ``measure_time``, ``phi_outside`` (φ in the annulus
    from one diameter beyond the grain-free cavity to one diameter inside the rim),
    ``phi_invaded`` (1 − void/cell area over the invaded pores: φ inside the interface),
    ``cavity_radius`` [m], ``cavity_area`` [m²] (:func:`measures`), ``tau_max``,
    ``pressure_grains`` (means over the grains of τ_max and P = tr σ) [Pa], ``contact_number`` Z, ``positions`` (M, N, 2),
    ``pore_states`` (M, P) and ``pore_triangles`` (M, P, 3, 2) occupancy snapshots (the
    topology may change between them; the capacities do not).
    Flow series of all steps: ``flow_time``, ``flow_inlet_pressure``; events ``event_time``,
    ``event_kind``, ``event_pore`` (pore index in the network of that step), ``event_pressure``
    (P_inj at the event) [Pa]. ``status``: a :class:`jwet.status.RunStatus`; ``reason``: one
    line on why the run ended (which layer failed, and how, for FAILED).
    """

    time: np.ndarray
    inlet_pressure: np.ndarray
    n_invaded: np.ndarray
    relax_steps: np.ndarray
    unbalanced_ratio: np.ndarray
    max_displacement: np.ndarray
    volume_error: np.ndarray
    measure_step: np.ndarray
    measure_time: np.ndarray
    phi_outside: np.ndarray
    phi_invaded: np.ndarray
    cavity_radius: np.ndarray
    cavity_area: np.ndarray
    tau_max: np.ndarray
    pressure_grains: np.ndarray
    contact_number: np.ndarray
    positions: np.ndarray
    pore_states: np.ndarray
    pore_triangles: np.ndarray
    flow_time: np.ndarray
    flow_inlet_pressure: np.ndarray
    event_time: np.ndarray
    event_kind: np.ndarray
    status: RunStatus
    wall_time: float
    final: Coupled
    event_pore: np.ndarray = None
    event_pressure: np.ndarray = None
    reason: str = ""


# --------------------------------------------------------------------------------------
# pieces


def grain_facing_pressure(net, tables, st: fi.FlowState, previous) -> jax.Array:
    """(P,) the pressure each pore puts on its grains (module docstring, step 2) [Pa]."""
    p = net.n_pores
    node = st.pressure[:p]
    s = jnp.where(net.pore_volume > 0, st.front_volume / jnp.where(net.pore_volume > 0, net.pore_volume, 1.0), 0.0)
    jump = fi.front_jump(net, tables, st)
    pressure = jnp.where(st.pore_state == tr.FRONT, node + jnp.clip(s, 0.0, 1.0) * jump, node)
    return jnp.where(st.pore_state == tr.TRAPPED, previous, pressure)


def _neighbour_flags(neighbors, flags) -> np.ndarray:
    """(P, 3) bool: throat slot m of pore i leads to a pore with ``flags`` set (−1 slots: False)."""
    nb = np.asarray(neighbors)
    return (nb >= 0) & flags[np.clip(nb, 0, flags.size - 1)]


def reachable_pores(net, st: fi.FlowState, options: CouplingOptions) -> np.ndarray:
    """Pores within ``invasions_per_step + 1`` throats of the invaded cluster (the front and
    the pores it can reach in one flow advance): the rows whose thresholds must follow the
    grains before the next advance. Padded by repeating the first id to a power of two, at
    least min(2^⌈log2 P/4⌉, 512) (one compilation for small networks; on the paper's 13 238
    pores 512 rows instead of 4096, the table refresh being ~4.6 ms per row there), and
    doubled as the front grows; all pores when that reaches P."""
    inv = net.invasion
    p = net.n_pores
    nb = np.asarray(inv.neighbors)
    state = np.asarray(st.pore_state)
    mask = np.asarray(inv.pore_mask)
    reach = (state == tr.INVADED) | (state == tr.FRONT) | (np.asarray(inv.pore_inlet) & mask)
    for _ in range(options.invasions_per_step + 1):
        grow = _neighbour_flags(nb, reach).any(1)
        reach = reach | (grow & mask)
    ids = np.flatnonzero(reach & mask & (state != tr.INVADED) & (state != tr.TRAPPED))
    if ids.size == 0:
        ids = np.array([0])
    pow2 = lambda n: 1 << int(np.ceil(np.log2(max(n, 1))))  # noqa: E731
    k = max(min(pow2(max(p // 4, 64)), 512), pow2(ids.size))
    if k >= p:
        return np.arange(p, dtype=np.int32)
    return np.concatenate([ids, np.full(k - ids.size, ids[0])]).astype(np.int32)


def cavity_radius(positions, radii) -> float:
    """Radius of the largest grain-free disk round the port centre, min_i(|x_i| − R_i) [m]."""
    r = np.linalg.norm(np.asarray(positions), axis=1) - np.asarray(radii)
    return float(max(r.min(), 0.0))


def measures(c: Coupled) -> dict:
    """Measures of the current state: τ_max, P (means over all grains of the per-grain
    Love–Weber stress) [Pa], Z (mean contacts per grain, walls included), φ outside the
    cavity, φ inside the interface, and the cavity: its inscribed radius min_i(|x_i| − R_i)
    and its area, the port plus the void of the invaded pores that have the port's ghost
    vertex as a corner (the fan of pores round the port, which grows as grains are pushed
    away) [m²]."""
    _, _, pairs, walls = dyn.contacts_now(c.dem, c.grain_state, c.grains, c.material)
    sigma = an_stress.grain_stress(pairs, walls, c.grains.radius, c.grains.active)
    active = c.grains.active
    tau = an_stress.region_mean(an_stress.max_shear_stress(sigma), active)
    prs = an_stress.region_mean(an_stress.pressure(sigma), active)
    idx = c.grain_state.neighbors.idx
    z = an_contacts.mean_contact_number(pairs, walls, idx, active)
    pos = np.asarray(c.grain_state.position)
    rad = np.asarray(c.grains.radius)
    r_c = cavity_radius(pos, rad)
    d = c.scene.mean_diameter
    lo, hi = max(r_c, c.scene.inner_radius) + d, c.scene.outer_radius - d
    phi = float(packing_fraction_window(jnp.asarray(pos), jnp.asarray(rad), lo, hi)) if hi > lo else float("nan")
    state = np.asarray(c.flow.pore_state)
    inv = (state == tr.INVADED) & np.asarray(c.net.invasion.pore_mask)
    cell = np.abs(np.asarray(c.geometry.pore_cell_area))
    void = np.asarray(c.geometry.pore_area)
    phi_in = float(1.0 - void[inv].sum() / cell[inv].sum()) if inv.any() else float("nan")
    fan = np.any(np.asarray(c.topology.pore_vertices) == c.spec.n_grains, axis=1)
    cav_area = float(void[inv & fan].sum() + np.pi * c.scene.inner_radius ** 2)
    return dict(tau_max=float(tau), pressure=float(prs), contact_number=float(z), phi_outside=phi,
                phi_invaded=phi_in, cavity_radius=r_c, cavity_area=cav_area)


def _rebuild_network(c: Coupled, positions):
    """Re-triangulate at ``positions`` and remap the invaded fractions (volume-conserving).

    ``c.net``/``c.flow`` must already hold the old topology's geometry at these positions
    (the volume change paid). Returns (topology, geometry, net, flow state)."""
    radii = np.asarray(c.grains.radius)
    pos = np.asarray(positions)
    st = c.flow
    topo = triangulate(pos, radii, c.spec, active=_active_or_none(c.grains))
    _check_topology(topo, f"re-triangulated at coupling step {c.step}")
    geom = network_geometry(topo, pos, radii, c.spec)
    net = flow_network(topo, geom, pos, radii, c.spec)
    vol_old = np.asarray(c.net.pore_volume)
    state = np.asarray(st.pore_state)
    frac, counted = _invaded_fractions(c)
    plan = transfer_plan(c.topology, topo, pos, radii, c.spec)
    frac_new, _ = remap_invaded_fraction(plan, frac, vol_old, np.asarray(geom.pore_volume),
                                         receivers=_provisional_fronts(net, plan, frac))
    # the offset over the same pores as the fractions: a pore without volume (V ≤ 0) must
    # not leave its V in the offset (an invaded sliver with V = −4.4e-13 m³ once gained the
    # ledger 3.8e-4 of the injected volume); fluid the fractions cannot carry (v outside
    # [0, V]) is lost and counted by the caller
    offset = float(st.invaded_volume) - float(np.sum(np.where((state == tr.INVADED) & counted, vol_old, 0.0)))
    st_new = _state_from_fractions(net, np.asarray(frac_new), st, offset)
    return topo, geom, net, st_new


def _invaded_fractions(c: Coupled):
    """The invaded fraction s of each pore of the current network (1 invaded, v/V in a front
    or trapped pore, 0 otherwise) for the remap, and the pores it counts (masked, V > 0).
    Trapped pores keep the invading fluid they held when they were cut off (a frozen v)."""
    vol = np.asarray(c.net.pore_volume)
    state = np.asarray(c.flow.pore_state)
    holds = (state == tr.FRONT) | (state == tr.TRAPPED)
    frac = np.where(state == tr.INVADED, 1.0,
                    np.where(holds, np.asarray(c.flow.front_volume) / np.maximum(vol, 1e-300), 0.0))
    counted = np.asarray(c.topology.pore_mask) & (vol > 0)
    return np.clip(np.where(counted, frac, 0.0), 0.0, 1.0), counted


def _unremappable_volume(c: Coupled) -> float:
    """Invading fluid that the fractions of :func:`_invaded_fractions` cannot carry through
    a re-triangulation (v of a pore with V ≤ 0, v < 0 or v > V): lost there [m³]; zero, not
    round-off, when every front volume fits its pore."""
    vol = np.asarray(c.net.pore_volume)
    state = np.asarray(c.flow.pore_state)
    holds = (state == tr.FRONT) | (state == tr.TRAPPED)
    _, counted = _invaded_fractions(c)
    v = np.asarray(c.flow.front_volume)
    lost = np.where(~counted, v, np.where(v < 0, v, np.maximum(v - vol, 0.0)))
    return float(np.sum(np.where(holds, lost, 0.0)))


def _provisional_fronts(net, plan, frac_old) -> np.ndarray:
    """The new network's front pores, from the area-weighted fractions of the remap's step 3
    (before the per-cluster correction): not invaded, and next to an invaded pore or the
    port. Volume that leaves its cluster goes to them (after the partly filled pores), so
    invading fluid stays at the invaded cluster instead of being spread over the pack."""
    from jwet.network.remap import remap_intensive

    inv = net.invasion
    mask = np.asarray(inv.pore_mask)
    p = mask.size
    s_mean = np.asarray(remap_intensive(plan, frac_old, p))
    invaded = mask & (s_mean >= 1.0 - 1e-9)
    next_to = _neighbour_flags(inv.neighbors, invaded).any(1)
    return mask & ~invaded & (next_to | np.asarray(inv.pore_inlet))


def _remap_pressure(c: Coupled, topo, positions):
    """Pore pressures carried to a new topology: each new pore takes the pressure of the old
    pore whose triangle holds its centre (nearest old centre: a host lookup)."""
    from scipy.spatial import cKDTree

    old_xy = np.asarray(c.net.pore_coords)
    old_mask = np.asarray(c.net.invasion.pore_mask)
    geom_new = network_geometry(topo, positions, np.asarray(c.grains.radius), c.spec)
    tree = cKDTree(old_xy[old_mask])
    _, j = tree.query(np.asarray(geom_new.pore_coords))
    return jnp.asarray(np.asarray(c.pore_pressure)[np.flatnonzero(old_mask)[j]])


def _state_from_fractions(net, frac, st: fi.FlowState, offset: float = 0.0) -> fi.FlowState:
    """Pore states from remapped invaded fractions: s ≥ 1 − 1e-9 invaded, 0 < s front (v = sV),
    defending neighbours of invaded pores front; meniscus sets from the invaded neighbours;
    trapping re-applied. Σ v + Σ_invaded V equals Σ s V (the remap's conserved volume);
    ``offset`` (a volume the fronts could not pay, kept in the ledger) is carried over."""
    inv = net.invasion
    p = net.n_pores
    vol = np.asarray(net.pore_volume)
    mask = np.asarray(inv.pore_mask)
    invaded = mask & (frac >= 1.0 - 1e-9)
    partial = mask & ~invaded & (frac > 0.0)
    nb_inv = _neighbour_flags(inv.neighbors, invaded)
    menisc = (nb_inv * np.array([1, 2, 4])).sum(1).astype(np.int32)
    front = mask & ~invaded & (partial | nb_inv.any(1) | np.asarray(inv.pore_inlet))
    state = np.where(invaded, tr.INVADED, np.where(front, tr.FRONT, tr.DEFENDING)).astype(np.int8)
    v = np.where(front, frac * vol, 0.0)
    state = tr.mark_trapped(jnp.asarray(state), inv.throat_conns, p, throat_mask=inv.throat_mask,
                            pore_mask=inv.pore_mask)
    inv_time = np.where(invaded, float(st.time), np.inf)
    return fi.FlowState(**{**st.__dict__, "pore_state": state, "meniscus_set": jnp.asarray(menisc),
                           "front_volume": jnp.asarray(v), "filling": jnp.zeros(p, bool),
                           "pinned": jnp.zeros(p, bool), "invasion_time": jnp.asarray(inv_time),
                           "invaded_volume": jnp.asarray(float(np.sum(np.where(invaded, vol, 0.0))) + offset),
                           "front_flux": jnp.zeros(p)})


def _pay_volume_change(st: fi.FlowState, old_vol, new_vol, rate, net=None):
    """Keep Σ v + Σ_invaded V = Q t after the pore volumes change (module docstring, step 4).

    Growth of the invaded pores is taken from the front pores in proportion to their
    invaded volume; what they cannot give is filled by the next injected fluid (the clock
    advances by the remainder/Q with nothing else moving). Invading fluid pushed out — the
    invaded pores shrink, or a front pore shrinks below the volume it holds (grains dragged
    into the invading fluid, capillary compaction), or a trapped pore squeezed below the
    invading fluid it holds (that fluid is joined to the invaded cluster) — goes into the
    free room of the front pores in proportion to it; when it is more than that room, it
    fills the fronts, which are then invaded (:func:`jwet.flow.interface.invade`: their
    neighbours become fronts, with room of their own), and so on until it fits (``net``
    given). What has nowhere to go (no untrapped front left) is returned as ``excess``
    (kept in the ledger and reported: the volume check then shows it). Returns (state,
    paid by injection, excess, pores invaded by pushed-out fluid).
    """
    state = np.asarray(st.pore_state)
    invaded = state == tr.INVADED
    front = state == tr.FRONT
    holds = front | (state == tr.TRAPPED)
    d_inv = float(np.sum(np.where(invaded, new_vol - old_vol, 0.0)))
    v = np.asarray(st.front_volume).copy()
    # fronts, and trapped pores (their invading fluid touches the invaded cluster; only the
    # defending fluid is cut off), now holding more invading fluid than they can
    over = np.where(holds, np.maximum(v - new_vol, 0.0), 0.0)
    v = v - over
    surplus = float(over.sum()) + max(-d_inv, 0.0)
    from_injection = 0.0
    if d_inv > 0:
        avail = float(np.sum(np.where(front, np.maximum(v, 0.0), 0.0)))
        take = min(d_inv, avail)
        if avail > 0:
            v = np.where(front, v - np.maximum(v, 0.0) * (take / avail), v)
        from_injection = d_inv - take
    # the ledger's invaded volume changes by the invaded pores' change; it is not reset to
    # Σ_invaded V: a pore is filled within the event tolerance (v ≥ (1 − 1e-7) V), and
    # resetting the ledger once gained that shortfall (jumps of 2–3e-10 Q t in the small
    # 46° run). The re-triangulation carries the same offset.
    invaded_volume = float(st.invaded_volume) + d_inv
    st = fi.FlowState(**{**st.__dict__, "front_volume": jnp.asarray(v),
                         "invaded_volume": jnp.asarray(invaded_volume),
                         "time": st.time + from_injection / float(rate),
                         "injected_volume": st.injected_volume + from_injection})
    st, excess, pushed = _push_into_fronts(st, new_vol, surplus, net)
    return st, from_injection, excess, pushed


def _push_into_fronts(st: fi.FlowState, vol, surplus: float, net=None, max_rounds: int = 10_000):
    """Put ``surplus`` invading fluid into the front pores' free room (in proportion to it);
    fronts it fills are invaded and the rest goes on into the new fronts (with ``net``).
    Returns (state, excess that found no room, pores invaded)."""
    pushed = 0
    for _ in range(max_rounds):
        if surplus <= 0.0:
            break
        state = np.asarray(st.pore_state)
        v = np.asarray(st.front_volume)
        room = np.where(state == tr.FRONT, np.maximum(vol - v, 0.0), 0.0)
        total = float(room.sum())
        if total <= 0.0:
            break
        if surplus < total or net is None:
            give = min(surplus, total)
            st = dataclasses.replace(st, front_volume=jnp.asarray(v + room * (give / total)))
            surplus -= give
            break
        full = room > 0.0                          # every front is filled, and invaded
        st = dataclasses.replace(st, front_volume=jnp.asarray(np.where(full, vol, v)))
        surplus -= total
        st = fi.invade(net, st, jnp.asarray(full))
        pushed += int(full.sum())
        if bool(np.any(full & np.asarray(net.invasion.pore_outlet))):
            st = dataclasses.replace(st, status=jnp.int32(fi.BREAKTHROUGH))
            break
    return st, max(surplus, 0.0), pushed


# --------------------------------------------------------------------------------------
# init and the step


def init_coupled(packing, fluid: fi.FluidProperties, material: GrainMaterial | None = None,
                 options: CouplingOptions = CouplingOptions(), *, share_grains_with: Coupled | None = None) -> Coupled:
    """A coupled run at rest on ``packing``: DEM state, network, tables, flow state.

    ``share_grains_with``: another run on the same packing whose DEM system and neighbour
    list (static functions, capacity) this one reuses, so that their states stack (batches).
    """
    require_x64()
    material = (GrainMaterial() if material is None else material).as_arrays()
    grains = packing.grains()
    if share_grains_with is None:
        dem = dyn.dem_for_scene(packing.scene, packing.n_grains, n_parked=0)
        gstate = dyn.init_state(dem, packing.positions, grains, material)
    else:
        dem = share_grains_with.dem
        gstate = dyn.init_state(dem, packing.positions, grains, material,
                                neighbors=share_grains_with.grain_state.neighbors)
    if options.time_step is None:
        dt = dyn.default_time_step(grains, material)
    else:
        dt = float(options.time_step)
        dyn.check_time_step(dt, grains, material)
    return _coupled_at_rest(packing.scene, fluid, material, dem, grains, gstate, dt, options)


def _active_or_none(grains):
    active = np.asarray(grains.active)
    return None if active.all() else active


def _check_topology(topo, where: str) -> None:
    code = int(topo.error)
    if code:
        from jwet.network.spec import describe_error

        raise SimulationError(f"pore network {where}: {describe_error(code)}")


def _coupled_at_rest(scene, fluid, material, dem, grains, gstate, dt, options) -> Coupled:
    """The network, tables and flow state of grains at rest (padding grains, inactive, are
    left out of the triangulation: :func:`jwet.network.triangulate`)."""
    spec = network_spec(scene, dem.n_grains)
    pos = np.asarray(gstate.position)
    radii = np.asarray(grains.radius)
    topo = triangulate(pos, radii, spec, active=_active_or_none(grains))
    _check_topology(topo, "at the start")
    geom = network_geometry(topo, pos, radii, spec)
    net = flow_network(topo, geom, pos, radii, spec)
    # the driver's compiled table body, so that frozen runs equal the rigid driver's runs
    tables = jax.tree.map(lambda a: a[0], member_tables(net, stack_fluids([fluid]), options.flow))
    st = fi.init_flow(net)
    return Coupled(scene=scene, material=material, fluid=fluid, dem=dem, grains=grains, dt=dt, spec=spec,
                   topology=topo, geometry=geom, net=net, tables=tables, grain_state=gstate, flow=st,
                   pore_pressure=jnp.zeros(net.n_pores), initial_positions=pos.copy())


def init_padded(packings, fluids: fi.FluidProperties, material: GrainMaterial | None = None,
                options: CouplingOptions = CouplingOptions()) -> list[Coupled]:
    """Runs at rest for members with different packings of one scene (e.g. a φ0 sweep), padded
    to one size so that their states stack: the largest grain count N (the others' extra
    grains inactive, parked outside the rim: :func:`jwet.grains.batch.pad_packings`), one
    neighbour capacity (the widest member's), one network layout (``network_spec`` of N:
    the padded pores and throats masked) and one time step (the smallest member's default,
    unless ``options.time_step``). Member i has ``packings[i]`` and fluid i of ``fluids``.
    """
    from jwet.grains.batch import pad_packings, widest_template

    require_x64()
    n = int(np.shape(fluids.contact_angle)[0])
    if len(packings) != n:
        raise ValueError(f"{len(packings)} packings for {n} fluids: give one packing per member")
    material = (GrainMaterial() if material is None else material).as_arrays()
    dem, positions, grains = pad_packings(packings)
    template = widest_template(dem, positions)
    if options.time_step is None:
        dt = min(dyn.default_time_step(pk.grains(), material) for pk in packings)
    else:
        dt = float(options.time_step)
        for pk in packings:
            dyn.check_time_step(dt, pk.grains(), material)
    members = []
    for i in range(n):
        g = jax.tree.map(lambda a, i=i: a[i], grains)
        gstate = dyn.init_state(dem, positions[i], g, material, neighbors=template)
        members.append(_coupled_at_rest(packings[i].scene, jax.tree.map(lambda a, i=i: a[i], fluids), material,
                                        dem, g, gstate, dt, options))
    return members


def coupled_step(c: Coupled, options: CouplingOptions):
    """One coupling step (module docstring). Returns (c, flow record, relax result or None).

    Wall time per piece accumulates in ``c.timings`` (flow, forces, relax, geometry,
    retriangulation, tables) [s]."""
    t = _time.perf_counter()
    cap_inv = c.flow.n_invaded + options.invasions_per_step
    st, rec, c.event_capacity = fi.with_event_room(
        lambda cap: fi.flow_chunk(c.net, c.tables, c.fluid, c.flow, n_steps=options.max_flow_steps,
                                  event_capacity=cap, options=options.flow, max_invaded=cap_inv),
        options.max_flow_steps, c.event_capacity)
    jax.block_until_ready(st)
    c._tick("flow", t)
    flow_time = float(st.time) - float(c.flow.time)
    if not _after_flow(c, st, options):
        return c, rec, None
    t = _time.perf_counter()
    gstate, res = relax_grains(c, options, flow_time)
    c._tick("relax", t)
    _after_relax(c, gstate, res, options)
    return c, rec, res


def grain_mobility(c: Coupled):
    """The drag coefficients of ``c``'s grains in its defending fluid and gap (:mod:`jwet.grains.mobility`)."""
    return mob.bead_mobility(c.grains.radius, c.scene.gap, c.fluid.viscosity_defending)


def relax_grains(c: Coupled, options: CouplingOptions, flow_time: float):
    """The grains' advance after a flow advance of ``flow_time`` [s] under the loads ``c.load``."""
    if options.mobility == "drag":
        return mob.advance(c.dem, c.grain_state, c.grains, c.material, grain_mobility(c), flow_time,
                           substeps=options.mobility_substeps, tolerance=options.relax_tolerance,
                           max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                           external_force=c.load)
    return dyn.relax(c.dem, c.grain_state, c.grains, c.material, c.dt, tolerance=options.relax_tolerance,
                     max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                     external_force=c.load, check_dt=False)


def _after_flow(c: Coupled, st: fi.FlowState, options: CouplingOptions) -> bool:
    """Take the flow's new state; compute the grain loads. False when the grains stay put."""
    t = _time.perf_counter()
    c.flow = st
    c.pore_pressure = grain_facing_pressure(c.net, c.tables, st, c.pore_pressure)
    c.step += 1
    if options.frozen or int(st.status) != fi.RUNNING:
        return False
    c.load = pressure_forces(c.topology, None, c.pore_pressure, c.spec, positions=c.grain_state.position,
                             radii=c.grains.radius)
    c._tick("forces", t)
    return True


#: Re-triangulations allowed within one coupling step (grains that travel far in one relaxation).
MAX_REBUILDS_PER_STEP = 32


def _after_relax(c: Coupled, gstate, res, options: CouplingOptions) -> None:
    """Take the relaxed grains; geometry, volume balance, re-triangulation, tables.

    The network follows the grains from the old positions x0 to the relaxed ones x1. When
    the current topology would invert a pore at x1 (a loose pack can move a grain across a
    pore in one capped relaxation), the fluid cannot be remapped there: the network goes
    along the straight path x0 + s (x1 − x0) instead, to the last s where the topology is
    valid (bisection), pays the volume change and re-triangulates there, and goes on from
    that s with the new topology, until it reaches x1."""
    if res.outcome == dyn.RelaxOutcome.FAILED:
        raise SimulationError(f"grain relaxation failed at coupling step {c.step}: {res.message}")
    x0 = np.asarray(c.grain_state.position)
    x1 = np.asarray(gstate.position)
    c.grain_state = gstate
    c.relax_steps = res.steps
    if res.outcome == dyn.RelaxOutcome.CAPPED and options.mobility == "drag":
        if c.capped_relaxations == 0:
            warnings.warn(f"coupling step {c.step}: the grains' advance hit the guard of {options.max_relax_steps} "
                          f"iterations ({res.message}); raise max_relax_steps", RuntimeWarning, stacklevel=3)
        c.capped_relaxations += 1
    radii = np.asarray(c.grains.radius)
    s_done = 0.0
    for _ in range(MAX_REBUILDS_PER_STEP + 1):
        geom_end = network_geometry(c.topology, x1, radii, c.spec)
        if not int(geom_end.error) & ERR_INVERTED:
            _move_network(c, x1, geom_end, force=False)
            break
        lo, hi = s_done, 1.0
        for _ in range(12):            # the last valid s to 2.4e-4 of the remaining path
            mid = 0.5 * (lo + hi)
            g = network_geometry(c.topology, x0 + mid * (x1 - x0), radii, c.spec)
            lo, hi = (mid, hi) if not int(g.error) & ERR_INVERTED else (lo, mid)
        if lo <= s_done:
            raise SimulationError(f"coupling step {c.step}: the pore network inverts at once on the way to the "
                                  "relaxed positions (no valid intermediate position to re-triangulate at)")
        xs = x0 + lo * (x1 - x0)
        _move_network(c, xs, network_geometry(c.topology, xs, radii, c.spec), force=True)
        s_done = lo
    else:
        raise SimulationError(f"coupling step {c.step}: more than {MAX_REBUILDS_PER_STEP} re-triangulations "
                              "needed to follow one relaxation (lower max_relax_steps)")
    t = _time.perf_counter()
    # after a re-triangulation the old rows belong to other pores; only the reachable rows
    # are read before they are refreshed again, so the same partial refresh serves
    c.tables = fi.refresh_tables(c.net, c.fluid, c.tables, reachable_pores(c.net, c.flow, options), options.flow)
    jax.block_until_ready(c.tables)
    c._tick("tables", t)


def _typed_like(ref: fi.FlowState, st: fi.FlowState) -> fi.FlowState:
    """``st`` with every field in the dtype of ``ref``'s, and strongly typed: host edits
    (Python floats, numpy arrays) must not change the jitted flow's input types, or each
    changed field recompiles the flow chunk (a weak-typed ``invaded_volume`` once did)."""
    return jax.tree.map(lambda a, b: jnp.asarray(b, dtype=jnp.asarray(a).dtype), ref, st)


def _move_network(c: Coupled, pos, geom_here, force: bool) -> None:
    """The network at grain positions ``pos`` (its geometry on the current topology given):
    pay the volume change, then re-triangulate when the trigger fires (or ``force``)."""
    t = _time.perf_counter()
    radii = np.asarray(c.grains.radius)
    old_vol = np.asarray(c.net.pore_volume)
    net_here = flow_network(c.topology, geom_here, pos, radii, c.spec)
    st, paid, excess, pushed = _pay_volume_change(c.flow, old_vol, np.asarray(net_here.pore_volume),
                                                  c.fluid.injection_rate, net_here)
    c.geometry, c.net, c.flow = geom_here, net_here, _typed_like(c.flow, st)
    c.cavity_fill_volume += paid
    c.excess_volume += excess
    c.pushed_invasions += pushed
    t = c._tick("geometry", t)
    if force or bool(needs_retriangulation(c.topology, geom_here, pos, c.grains.radius, c.spec)):
        c.excess_volume += _unremappable_volume(c)
        topo, geom, net, st = _rebuild_network(c, pos)
        c.retriangulations += 1
        c.pore_pressure = _remap_pressure(c, topo, pos)
        c.topology, c.geometry, c.net, c.flow = topo, geom, net, _typed_like(c.flow, st)
        c._tick("retriangulation", t)


def simulate(packing, fluid: fi.FluidProperties, material: GrainMaterial | None = None,
             options: CouplingOptions = CouplingOptions(), *, progress=None, state: Coupled | None = None,
             checkpoint=None, stop=None, throw: bool = True) -> SimulationResult:
    """Run the coupled model to breakthrough (host loop; module docstring).

    ``progress(c)`` is called after every coupling step; ``checkpoint(c)`` too (the caller
    decides when to write one, :func:`jwet.io.save_checkpoint`). ``state`` continues a run.
    ``stop()``, checked between coupling steps, ends the run early when it returns True: the
    result then holds every completed step and its ``status`` is ``RunStatus.STOPPED``
    (``jwet run`` asks for it on SIGINT or SIGTERM, so that a long run stopped by hand still
    writes its record, figures and checkpoint).
    When the flow or the grains fail: ``throw=True`` raises :class:`SimulationError`;
    ``throw=False`` returns the record of the steps done with ``status`` FAILED and the
    ``reason`` (what ``jwet run`` does, so that a failed run still writes its record).
    """
    c = init_coupled(packing, fluid, material, options) if state is None else state
    rec = _Recorder(c, options.measure_every)
    t0 = _time.perf_counter()
    while c.step < options.max_coupling_steps:
        if stop is not None and stop():
            rec.finish(RunStatus.STOPPED, f"stopped from outside after {c.step} coupling steps")
            break
        try:
            c, flow_record, _ = coupled_step(c, options)
        except (SimulationError, ValueError) as err:     # as simulate_batch: a failing layer reports
            if throw:
                raise
            rec.finish(RunStatus.FAILED, f"{type(err).__name__}: {err}" if not isinstance(err, SimulationError)
                       else str(err))
            break
        rec.recorded_flow(flow_record)
        rec.recorded_step()
        if progress is not None:
            progress(c)
        if checkpoint is not None:
            checkpoint(c)
        if rec.status is RunStatus.BREAKTHROUGH:
            break
        if rec.status is not RunStatus.RUNNING:
            if throw:
                raise SimulationError(f"two-phase flow failed at coupling step {c.step}: {rec.reason}")
            break
    return rec.result(_time.perf_counter() - t0)


#: The cavity counts as expanded (regime I) once its area has grown by this factor.
CAVITY_GROWTH = 2.0


def regime_thresholds():
    """The classifier's thresholds for a coupled run: the cavity criterion is ``CAVITY_GROWTH``
    × the cavity before any invasion, which is the port alone (:func:`measures` counts the
    port plus the invaded port-fan pores), so 2 port areas; invading the port-fan pores
    without moving a grain gives ~1.14. It means "the cavity keeps expanding" (the paper's
    regime I) in any cell size; the 5 port areas of the default thresholds were paper-scale
    and more than the small cells allow before breakthrough (the tiny drainage run reached
    3.74). Chosen after the first regime runs; see docs/analysis.md. A constant, not the
    record's first measure: a leg restarted from a checkpoint starts with the cavity it has
    grown (16.7 port areas at step 243 of the paper-scene 0.77 run), and twice that judged
    the leg, not the run."""
    from jwet.analysis.regimes import RegimeThresholds

    return RegimeThresholds(cavity_area_ratio=CAVITY_GROWTH)


def regime_evidence(result: SimulationResult, packing, gamma: float | None = None):
    """The measured quantities of :class:`jwet.analysis.regimes.RegimeEvidence` of a run.

    Displacements over all grains in units of d (maximum, median and 99th percentile);
    P* = P_inj/(γ/d) over the coupling steps
    (mean weighted by duration); cavity area (port + invaded port-fan pores) over the
    port area at the end (see :func:`measures`); Δφ the change
    of φ outside the cavity (φ inside the interface minus φ0 when the mean P* < 0, as the
    paper measures capillary compaction); box-counting dimension and finger width
    (:func:`jwet.analysis.patterns.finger_width`, in d) of the invaded pores.
    ``gamma`` (the γ of P*) defaults to the run's own surface tension.
    """
    from jwet.analysis.patterns import box_counting_dimension, finger_width
    from jwet.analysis.regimes import RegimeEvidence

    scene = packing.scene
    d = scene.mean_diameter
    c = result.final
    gamma = float(c.fluid.surface_tension) if gamma is None else float(gamma)
    disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1) / d
    disp = disp[np.asarray(c.grains.active)]      # padding grains of a batch never move
    t = np.concatenate([[0.0], result.time])
    w = np.diff(t)
    p_star = result.inlet_pressure / (gamma / d)
    mean_p = float(np.sum(p_star * w) / max(np.sum(w), 1e-300)) if p_star.size else float("nan")
    if mean_p < 0 and np.isfinite(result.phi_invaded[-1]):
        dphi = float(result.phi_invaded[-1] - packing.phi0)
    else:
        dphi = float(result.phi_outside[-1] - result.phi_outside[0])
    state = np.asarray(c.flow.pore_state)
    inv = (state == tr.INVADED) & np.asarray(c.net.invasion.pore_mask)
    try:
        dim = float(box_counting_dimension(np.asarray(c.net.pore_coords),
                                           np.abs(np.asarray(c.geometry.pore_cell_area)), inv)[0])
    except ValueError:
        dim = float("nan")
    width = finger_width(np.asarray(c.net.pore_coords), np.abs(np.asarray(c.geometry.pore_cell_area)), inv,
                         scene.inner_radius) / d
    return RegimeEvidence(
        max_grain_displacement=float(disp.max()), median_grain_displacement=float(np.median(disp)),
        moving_grain_displacement=float(np.quantile(disp, 0.99)),
        min_injection_pressure_star=float(p_star.min()), final_injection_pressure_star=float(p_star[-1]),
        mean_injection_pressure_star=mean_p,
        cavity_area_ratio=float(result.cavity_area[-1] / (np.pi * scene.inner_radius ** 2)),
        packing_density_change=dphi, finger_width=width, fractal_dimension=dim,
        contact_angle_deg=float(c.fluid.contact_angle))


# --------------------------------------------------------------------------------------
# batches: several fluids (e.g. θ) on one packing, the jitted pieces batched


def _stack(trees):
    return jax.tree.map(lambda *a: jnp.stack(a), *trees)


def _unstack(tree, n):
    return [jax.tree.map(lambda a, i=i: a[i], tree) for i in range(n)]


@functools.lru_cache(maxsize=None)
def _batched_flow_chunk(n_steps: int, options: fi.FlowOptions, event_capacity: int | None = None):
    return jax.jit(jax.vmap(lambda net, tb, fl, st, cap: fi.flow_chunk(net, tb, fl, st, n_steps=n_steps,
                                                                         event_capacity=event_capacity,
                                                                         options=options, max_invaded=cap)))


def simulate_batch(packing, fluids: fi.FluidProperties, material: GrainMaterial | None = None,
                   options: CouplingOptions = CouplingOptions(), *, progress=None,
                   throw: bool = False) -> list[SimulationResult]:
    """Several members in one batched run: a stacked :class:`FluidProperties` (e.g. a θ sweep)
    on one ``packing``, or one packing per member (a sequence: e.g. a θ × φ0 sweep, padded
    to one size by :func:`init_padded`).

    The flow advance of all running members is one vmapped ``flow_chunk``, their relaxation
    one :func:`jwet.grains.batch.batch_relax` (per-member stopping, one shared neighbour
    capacity); the per-member host parts (geometry gather, volume balance, triangulation)
    and the capillary tables (``lax.map``, see :mod:`jwet.flow.driver`) run member by
    member. A member that stops (breakthrough, or a failure of its flow, its grains or its
    network: its ``status`` says which) keeps its state and reports; the others go on.
    Returns one :class:`SimulationResult` per member. ``throw=True`` raises
    :class:`SimulationError` at the first member that fails instead (default: report).
    """
    from jwet.grains.batch import batch_relax

    if options.mobility != "quasistatic":
        raise ValueError("simulate_batch relaxes with mobility='quasistatic' only (the batched drag advance is "
                         "not written yet); run the members apart with simulate")
    n = int(np.shape(fluids.contact_angle)[0])
    if isinstance(packing, (list, tuple)):
        members = init_padded(list(packing), fluids, material, options)
    else:
        fluid_i = lambda i: jax.tree.map(lambda a: a[i], fluids)  # noqa: E731
        first = init_coupled(packing, fluid_i(0), material, options)
        members = [first] + [init_coupled(packing, fluid_i(i), material, options, share_grains_with=first)
                             for i in range(1, n)]
    runs = [_Recorder(m, options.measure_every) for m in members]
    capacity = None
    t0 = _time.perf_counter()
    while True:
        live = [i for i, r in enumerate(runs)
                if r.status is RunStatus.RUNNING and r.c.step < options.max_coupling_steps]
        if not live:
            break
        cs = [runs[i].c for i in live]
        t = _time.perf_counter()
        args = (_stack([c.net for c in cs]), _stack([c.tables for c in cs]), _stack([c.fluid for c in cs]),
                _stack([c.flow for c in cs]), jnp.asarray([int(c.flow.n_invaded) + options.invasions_per_step
                                                           for c in cs]))
        st, rec, capacity = fi.with_event_room(
            lambda cap: _batched_flow_chunk(options.max_flow_steps, options.flow, cap)(*args),
            options.max_flow_steps, capacity)
        jax.block_until_ready(st)
        dt_flow = (_time.perf_counter() - t) / len(cs)
        moving = []
        for k, (i, c) in enumerate(zip(live, cs)):
            c.timings["flow"] = c.timings.get("flow", 0.0) + dt_flow
            if _after_flow(c, jax.tree.map(lambda a, k=k: a[k], st), options):
                moving.append((i, c))
            runs[i].recorded_flow(jax.tree.map(lambda a, k=k: a[k], rec))
        if moving:
            t = _time.perf_counter()
            gs = _stack([c.grain_state for _, c in moving])
            mats = _stack([c.material for _, c in moving])
            grains = _stack([c.grains for _, c in moving])
            loads = jnp.stack([c.load for _, c in moving])
            gs, results = batch_relax(moving[0][1].dem, gs, grains, mats, moving[0][1].dt,
                                      tolerance=options.relax_tolerance, max_steps=max(options.max_relax_steps, 1),
                                      chunk=options.relax_chunk, external_force=loads)
            dt_relax = (_time.perf_counter() - t) / len(moving)
            for (i, c), g, res in zip(moving, _unstack(gs, len(moving)), results):
                c.timings["relax"] = c.timings.get("relax", 0.0) + dt_relax
                try:
                    _after_relax(c, g, res, options)
                except (SimulationError, ValueError) as err:   # this member stops and reports
                    if throw:
                        raise SimulationError(f"batch member {i}: {err}") from err
                    runs[i].finish(RunStatus.FAILED, str(err))
        for i in live:
            runs[i].recorded_step()
            if throw and runs[i].status is RunStatus.FAILED:
                raise SimulationError(f"batch member {i}: {runs[i].reason}")
            if progress is not None:
                progress(runs[i].c)
    wall = _time.perf_counter() - t0
    return [r.result(wall) for r in runs]


class _Recorder:
    """The records of one run (:func:`simulate`, and each member of :func:`simulate_batch`)."""

    def __init__(self, c: Coupled, measure_every: int = 5):
        self.c = c
        self.measure_every = measure_every
        self.status = RunStatus.RUNNING
        self.reason = ""
        self.rows = {k: [] for k in ("time", "inlet_pressure", "n_invaded", "relax_steps", "unbalanced_ratio",
                                     "max_displacement", "volume_error")}
        self.flow_t, self.flow_p, self.ev_t, self.ev_k, self.ev_p, self.ev_pr = [], [], [], [], [], []
        self.meas = {k: [] for k in ("measure_step", "measure_time", "phi_outside", "phi_invaded", "cavity_radius",
                                     "cavity_area", "tau_max", "pressure_grains", "contact_number", "positions")}
        self.pore_states, self.pore_triangles = [], []
        self.measure()

    def measure(self):
        c = self.c
        m = measures(c)
        for k, v in (("measure_step", c.step), ("measure_time", float(c.flow.time)),
                     ("phi_outside", m["phi_outside"]), ("phi_invaded", m["phi_invaded"]),
                     ("cavity_radius", m["cavity_radius"]), ("cavity_area", m["cavity_area"]),
                     ("tau_max", m["tau_max"]), ("pressure_grains", m["pressure"]),
                     ("contact_number", m["contact_number"]), ("positions", np.asarray(c.grain_state.position))):
            self.meas[k].append(v)
        self.pore_states.append(np.asarray(c.flow.pore_state))
        self.pore_triangles.append(np.asarray(c.net.invasion.centres))

    def recorded_flow(self, rec):
        n, e = int(rec.n_records), int(rec.n_events)
        self.flow_t.append(np.asarray(rec.time)[:n])
        self.flow_p.append(np.asarray(rec.inlet_pressure)[:n])
        self.ev_t.append(np.asarray(rec.event_time)[:e])
        self.ev_k.append(np.asarray(rec.event_kind)[:e])
        self.ev_p.append(np.asarray(rec.event_pore)[:e])
        self.ev_pr.append(np.asarray(rec.event_pressure)[:e])

    def recorded_step(self):
        c = self.c
        disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1).max()
        self.rows["time"].append(float(c.flow.time))
        self.rows["inlet_pressure"].append(float(c.flow.inlet_pressure))
        self.rows["n_invaded"].append(int(c.flow.n_invaded))
        self.rows["relax_steps"].append(c.relax_steps)
        self.rows["unbalanced_ratio"].append(float(c.grain_state.unbalanced_ratio))
        self.rows["max_displacement"].append(float(disp))
        self.rows["volume_error"].append(float(c.flow.volume_error()))
        fstat = int(c.flow.status)
        if fstat == fi.BREAKTHROUGH:
            self.finish(RunStatus.BREAKTHROUGH, f"breakthrough at coupling step {c.step}")
        elif fstat == fi.FAILED:
            self.finish(RunStatus.FAILED, f"two-phase flow failed at coupling step {c.step}: "
                                          f"{fi.describe_error(int(c.flow.error))}")
        elif c.step % self.measure_every == 0:
            self.measure()

    def finish(self, status: RunStatus, reason: str) -> None:
        """End the run with ``status`` (a finished status never goes back: the first wins)."""
        if self.status is RunStatus.RUNNING:
            self.status, self.reason = settle(self.status, status), reason

    def result(self, wall) -> SimulationResult:
        if not self.meas["measure_step"] or self.meas["measure_step"][-1] != self.c.step:
            self.measure()           # the final state, once (it may have been measured as step k)
        if self.status is RunStatus.RUNNING:
            self.finish(RunStatus.STEP_CAP, f"the cap of {self.c.step} coupling steps was reached")
        cat = lambda v: np.concatenate(v) if v else np.zeros(0)  # noqa: E731
        return SimulationResult(**{k: np.asarray(v) for k, v in self.rows.items()},
                                **{k: np.asarray(v) for k, v in self.meas.items()},
                                pore_states=np.asarray(self.pore_states), pore_triangles=np.asarray(self.pore_triangles),
                                flow_time=cat(self.flow_t), flow_inlet_pressure=cat(self.flow_p),
                                event_time=cat(self.ev_t), event_kind=cat(self.ev_k), status=self.status,
                                event_pore=cat(self.ev_p), event_pressure=cat(self.ev_pr), reason=self.reason,
                                wall_time=wall, final=self.c)

"""Re-triangulation: a new pore network at moved grains, the invaded fractions and pore
pressures carried onto it (host side: Qhull and the overlap remap).

docs/coupling.md, "The staggered quasi-static scheme", step 4 (re-triangulation);
:mod:`jwet.network.remap` (the volume-conserving remap of the invaded fractions).
Functions of a :class:`~jwet.coupling.state.CoupledState` ``c`` and its
:class:`~jwet.coupling.state.System`; they return new arrays and change nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jwet.coupling.rigid_network import flow_network
from jwet.coupling.state import _active_or_none, check_topology
from jwet.flow import interface as fi
from jwet.flow import trapping as tr
from jwet.network import network_geometry, triangulate
from jwet.network.remap import remap_invaded_fraction, transfer_plan


def neighbour_flags(neighbors, flags) -> np.ndarray:
    """(P, 3) bool: throat slot m of pore i leads to a pore with ``flags`` set (−1 slots: False)."""
    nb = np.asarray(neighbors)
    return (nb >= 0) & flags[np.clip(nb, 0, flags.size - 1)]


def rebuild_network(system, c, positions):
    """Re-triangulate at ``positions`` and remap the invaded fractions (volume-conserving).

    ``c.net``/``c.flow`` must already hold the old topology's geometry at these positions
    (the volume change paid). Returns (topology, geometry, net, flow state)."""
    radii = np.asarray(c.grains.radius)
    pos = np.asarray(positions)
    st = c.flow
    topo = triangulate(pos, radii, system.spec, active=_active_or_none(c.grains))
    check_topology(topo, f"re-triangulated at coupling step {int(c.step)}")
    geom = network_geometry(topo, pos, radii, system.spec)
    net = flow_network(topo, geom, pos, radii, system.spec)
    vol_old = np.asarray(c.net.pore_volume)
    state = np.asarray(st.pore_state)
    frac, counted = _invaded_fractions(c)
    plan = transfer_plan(c.topology, topo, pos, radii, system.spec)
    frac_new, _ = remap_invaded_fraction(plan, frac, vol_old, np.asarray(geom.pore_volume),
                                         receivers=_provisional_fronts(net, plan, frac))
    # the offset over the same pores as the fractions: a pore without volume (V ≤ 0) must
    # not leave its V in the offset (an invaded sliver with V = −4.4e-13 m³ once gained the
    # ledger 3.8e-4 of the injected volume); fluid the fractions cannot carry (v outside
    # [0, V]) is lost and counted by the caller
    offset = float(st.invaded_volume) - float(np.sum(np.where((state == tr.INVADED) & counted, vol_old, 0.0)))
    st_new = _state_from_fractions(net, np.asarray(frac_new), st, offset)
    return topo, geom, net, st_new


def _invaded_fractions(c):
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


def unremappable_volume(c) -> float:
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
    next_to = neighbour_flags(inv.neighbors, invaded).any(1)
    return mask & ~invaded & (next_to | np.asarray(inv.pore_inlet))


def remap_pressure(system, c, topo, positions):
    """Pore pressures carried to a new topology: each new pore takes the pressure of the old
    pore whose triangle holds its centre (nearest old centre: a host lookup)."""
    from scipy.spatial import cKDTree

    old_xy = np.asarray(c.net.pore_coords)
    old_mask = np.asarray(c.net.invasion.pore_mask)
    geom_new = network_geometry(topo, positions, np.asarray(c.grains.radius), system.spec)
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
    nb_inv = neighbour_flags(inv.neighbors, invaded)
    menisc = (nb_inv * np.array([1, 2, 4])).sum(1).astype(np.int32)
    front = mask & ~invaded & (partial | nb_inv.any(1) | np.asarray(inv.pore_inlet))
    state = np.where(invaded, tr.INVADED, np.where(front, tr.FRONT, tr.DEFENDING)).astype(np.int8)
    v = np.where(front, frac * vol, 0.0)
    state = tr.mark_trapped(jnp.asarray(state), inv.throat_conns, p, throat_mask=inv.throat_mask,
                            pore_mask=inv.pore_mask)
    inv_time = np.where(invaded, float(st.time), np.inf)
    new = fi.FlowState(**{**st.__dict__, "pore_state": state, "meniscus_set": jnp.asarray(menisc),
                           "front_volume": jnp.asarray(v), "filling": jnp.zeros(p, bool),
                           "pinned": jnp.zeros(p, bool), "invasion_time": jnp.asarray(inv_time),
                           "invaded_volume": jnp.asarray(float(np.sum(np.where(invaded, vol, 0.0))) + offset),
                           "front_flux": jnp.zeros(p)})
    # strongly typed in the dtypes of ``st``: host edits must not change the jitted flow's
    # input types (a weak-typed invaded_volume once recompiled the flow chunk)
    return jax.tree.map(lambda ref, a: jnp.asarray(a, dtype=jnp.asarray(ref).dtype), st, new)

"""Where the pore network meets the flow on a rigid pack: per-pore invasion arrays.

``jwet.network`` and ``jwet.flow`` do not import each other (docs/model.md); this module
gathers what the quasi-static invasion of :mod:`jwet.flow.quasistatic` needs from a
triangulated network (each pore's three grains and neighbours, touching throats, floor
apertures) and offers the one-call run on a packing.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jwet.flow.capillary import inscribed_radius
from jwet.flow.interface import FlowNetwork
from jwet.flow.quasistatic import GAMMA, Invasion, InvasionNetwork, invade
from jwet.flow.throats import throat_entry_pressure as throat_entry_pressure_law
from jwet.network import (
    bead_floor_aperture,
    grain_ids,
    network_geometry,
    network_spec,
    throat_conductance,
    triangulate,
)
from jwet.network.triangulate import vertex_arrays


def invasion_network(topology, geometry, positions, radii, spec, *, floor_width=None) -> InvasionNetwork:
    """Gather an :class:`InvasionNetwork` from jwet.network's topology and geometry (host side).

    ``closed`` comes from ``geometry.throat_width`` ≤ 0 on pore–pore throats between two
    grains. ``floor_width``: None (default) for the bead floor aperture of each pair,
    :func:`jwet.network.bead_floor_aperture` at the mean radius of its two grains (Eq. (2),
    and (2b) for pairs larger than the gap: no clipping); a float for one width everywhere;
    0 seals touching throats.
    """

    pos, rad = vertex_arrays(np.asarray(positions), np.asarray(radii), spec)
    pv = np.asarray(topology.pore_vertices)
    nb = np.asarray(topology.pore_neighbors)
    conns = np.asarray(topology.throat_conns)
    tv = np.asarray(topology.throat_vertices)
    tmask = np.asarray(topology.throat_mask)
    width = np.asarray(geometry.throat_width)
    p = spec.max_pores
    closed = np.zeros((p, 3), bool)
    pp = tmask & (conns[:, 0] < p) & (conns[:, 1] < p) & (tv[:, 0] >= 0)
    grains = pp & (tv[:, 0] < spec.n_grains) & (tv[:, 1] < spec.n_grains)
    for t in np.flatnonzero(grains & (width <= 0.0)):
        for a in conns[t]:
            m = np.flatnonzero((pv[a] != tv[t, 0]) & (pv[a] != tv[t, 1]))
            closed[a, m[0]] = True
    rp = rad[pv]
    r_mean = 0.5 * (rp[:, [1, 2, 0]] + rp[:, [2, 0, 1]])            # the two grains of throat m
    vg = grain_ids(pv, spec) >= 0
    wf = _floor_width(r_mean, vg[:, [1, 2, 0]] & vg[:, [2, 0, 1]] & (nb >= 0), spec, floor_width)
    return InvasionNetwork(
        centres=jnp.asarray(pos[pv]), radii=jnp.asarray(rp), neighbors=jnp.asarray(nb),
        closed=jnp.asarray(closed), floor_width=jnp.asarray(wf),
        pore_mask=jnp.asarray(topology.pore_mask),
        pore_inlet=jnp.asarray(topology.pore_inlet), pore_outlet=jnp.asarray(topology.pore_outlet),
        throat_conns=jnp.asarray(conns), throat_mask=jnp.asarray(tmask),
        inner_radius=jnp.asarray(float(spec.inner_radius)), gap=jnp.asarray(float(spec.gap)))


def _floor_width(r_mean, grain_pair, spec, floor_width):
    """w_floor of grain–grain throats (0 elsewhere): Eqs. (2)/(2b) of
    :mod:`jwet.network.conductance` at the pair's mean radius, or one given width."""
    if floor_width is None:
        wf = np.asarray(bead_floor_aperture(r_mean, float(spec.gap)))
    else:
        wf = np.full(np.shape(r_mean), float(floor_width))
    return np.where(grain_pair, wf, 0.0)


def throat_entry_pressure(topology, geometry, positions, radii, spec, theta_deg, *, gamma=GAMMA,
                          floor_width=None) -> np.ndarray:
    """(T,) entry pressure of every throat [Pa], OpenPNM's ``throat.entry_pressure`` (host side).

    P_e = γ(κ_t − 2 cos θ / h) with κ_t of the throat alone (:func:`jwet.flow.throats.throat_curvature`:
    the burst of its two vertices, or the floor law −2 cos θ / w_floor between touching or
    nearly touching grains; docs/model.md §R4.4). The inlet curvature 1/R_in is not folded
    in. NaN on the throats to the inlet and outlet nodes (the port and the rim are open
    boundaries, not throats between two vertices) and on padded lanes; +inf on sealed throats
    (``floor_width=0``). ``floor_width`` as in :func:`invasion_network`.
    """
    pos, rad = vertex_arrays(np.asarray(positions), np.asarray(radii), spec)
    conns = np.asarray(topology.throat_conns)
    tv = np.asarray(topology.throat_vertices)
    p = spec.max_pores
    pp = np.asarray(topology.throat_mask) & (conns[:, 0] < p) & (conns[:, 1] < p) & (tv[:, 0] >= 0) & (tv[:, 1] >= 0)
    u, v = np.where(pp, tv[:, 0], 0), np.where(pp, tv[:, 1], 0)
    grains = pp & (u < spec.n_grains) & (v < spec.n_grains)
    closed = grains & (np.asarray(geometry.throat_width) <= 0.0)
    wf = _floor_width(0.5 * (rad[u] + rad[v]), grains, spec, floor_width)
    d = np.linalg.norm(pos[u] - pos[v], axis=1)
    pe = np.asarray(throat_entry_pressure_law(d, rad[u], rad[v], wf, theta_deg, gamma, float(spec.gap), closed))
    return np.where(pp, pe, np.nan)


def quasistatic_invasion(positions, radii, scene, theta_deg, *, events="all", gamma=GAMMA,
                         floor_width=None) -> tuple[Invasion, InvasionNetwork]:
    """Triangulate a rigid packing and run :func:`invade` (convenience, host side)."""

    spec = network_spec(scene, len(radii))
    topo = triangulate(positions, radii, spec)
    geom = network_geometry(topo, positions, radii, spec)
    net = invasion_network(topo, geom, positions, radii, spec, floor_width=floor_width)
    return invade(net, theta_deg, events=events, gamma=gamma), net


def flow_network(topology, geometry, positions, radii, spec, *, floor_width=None) -> FlowNetwork:
    """Gather the :class:`~jwet.flow.interface.FlowNetwork` of the moving-capacitor dynamics
    (host side): the invasion arrays, throat transmissivities k = g η (the conductance law
    of :mod:`jwet.network.conductance` at η = 1), pore volumes, centres and inscribed radii."""
    inv = invasion_network(topology, geometry, positions, radii, spec, floor_width=floor_width)
    k = throat_conductance(topology, geometry, spec, 1.0)
    r_ins = inscribed_radius(inv.centres, inv.radii)
    return FlowNetwork(invasion=inv, transmissivity=jnp.asarray(k), pore_volume=jnp.asarray(geometry.pore_volume),
                       pore_coords=jnp.asarray(geometry.pore_coords),
                       inscribed_radius=jnp.where(inv.pore_mask, r_ins, 0.0),
                       pore_volume_rate=jnp.zeros_like(jnp.asarray(geometry.pore_volume)))


def rigid_flow_network(positions, radii, scene, *, floor_width=None):
    """Triangulate a rigid packing and gather its :class:`FlowNetwork` (host side)."""
    spec = network_spec(scene, len(radii))
    topo = triangulate(positions, radii, spec)
    geom = network_geometry(topo, positions, radii, spec)
    return flow_network(topo, geom, positions, radii, spec, floor_width=floor_width), (spec, topo, geom)

"""The network-to-flow gather on the device: the :class:`~jwet.flow.interface.FlowNetwork`
of a topology and its geometry at the current grain positions, jitted.

The same arrays as the host gather :func:`jwet.coupling.rigid_network.flow_network` (tested
equal): each pore's three vertices (positions, radii; ghosts of radius 0), neighbours,
touching throats (``closed``: a pore–pore throat between two grains with w ≤ 0, flagged
on both its pores at the slot opposite the vertex not on the shared edge), the bead floor
aperture of each grain–grain throat, Eq. (2) of :mod:`jwet.network.conductance` at the
mean radius of its two grains (clipped to h/2, where Eq. (2) holds), the throat
transmissivities k = g η (Eq. (1) at η = 1), pore volumes, centres and inscribed radii
(:func:`jwet.flow.capillary.inscribed_radius`). docs/model.md §R3; docs/coupling.md.

Between re-triangulations the topology is fixed, so the coupled step gathers on the
device with no host round trip.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jwet.flow.capillary import inscribed_radius
from jwet.flow.interface import FlowNetwork
from jwet.flow.quasistatic import InvasionNetwork
from jwet.network import bead_floor_aperture, grain_ids, throat_conductance
from jwet.network.triangulate import vertex_arrays


def _closed_slots(topology, width, p: int, n_grains: int) -> jax.Array:
    """(P, 3) bool: slot m of pore a is a throat between two touching grains (w ≤ 0)."""
    pv, conns, tv = topology.pore_vertices, topology.throat_conns, topology.throat_vertices
    pp = topology.throat_mask & (conns[:, 0] < p) & (conns[:, 1] < p) & (tv[:, 0] >= 0)
    touching = pp & (tv[:, 0] < n_grains) & (tv[:, 1] < n_grains) & (width <= 0.0)
    closed = jnp.zeros((p, 3), bool)
    for side in (0, 1):
        a = jnp.clip(conns[:, side], 0, p - 1)
        off_edge = (pv[a] != tv[:, :1]) & (pv[a] != tv[:, 1:2])       # the vertex opposite the throat
        slot = jnp.argmax(off_edge, axis=1)
        closed = closed.at[jnp.where(touching, a, p), slot].set(True, mode="drop")
    return closed


@functools.partial(jax.jit, static_argnames=("spec",))
def gather_network(topology, geometry, positions, radii, spec) -> FlowNetwork:
    """The :class:`FlowNetwork` of ``topology``/``geometry`` at ``positions``, ``radii`` (module docstring)."""
    pos, rad = vertex_arrays(jnp.asarray(positions), jnp.asarray(radii), spec)
    pv = topology.pore_vertices
    nb = topology.pore_neighbors
    p = spec.max_pores
    closed = _closed_slots(topology, geometry.throat_width, p, spec.n_grains)
    rp = rad[pv]
    r_mean = 0.5 * (rp[:, jnp.array([1, 2, 0])] + rp[:, jnp.array([2, 0, 1])])   # the two grains of throat m
    gap = float(spec.gap)
    wf = bead_floor_aperture(r_mean, gap)       # Eq. (2), or (2b) for pairs larger than the gap (docs/model.md R4.4)
    vg = grain_ids(pv, spec) >= 0
    wf = jnp.where(vg[:, jnp.array([1, 2, 0])] & vg[:, jnp.array([2, 0, 1])] & (nb >= 0), wf, 0.0)
    inv = InvasionNetwork(centres=pos[pv], radii=rp, neighbors=nb, closed=closed, floor_width=wf,
                          pore_mask=topology.pore_mask, pore_inlet=topology.pore_inlet,
                          pore_outlet=topology.pore_outlet, throat_conns=topology.throat_conns,
                          throat_mask=topology.throat_mask, inner_radius=jnp.asarray(float(spec.inner_radius)),
                          gap=jnp.asarray(gap))
    k = throat_conductance(topology, geometry, spec, 1.0)
    r_ins = inscribed_radius(inv.centres, inv.radii)
    vol = jnp.asarray(geometry.pore_volume)
    return FlowNetwork(invasion=inv, transmissivity=k, pore_volume=vol, pore_coords=jnp.asarray(geometry.pore_coords),
                       inscribed_radius=jnp.where(inv.pore_mask, r_ins, 0.0), pore_volume_rate=jnp.zeros_like(vol))

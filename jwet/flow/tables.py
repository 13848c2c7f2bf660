"""The pore tables of the moving-capacitor dynamics: each pore's capillary laws, per meniscus set.

For every pore f and each of the 8 meniscus sets s (bit m: throat m of the pore holds a
meniscus) the capacitor law of docs/interface.md (Primkulov et al., J. Fluid Mech. 875 R4,
2019; docs/model.md §R5):

    charging (0 ≤ v < v_c):   Δp(v) = P_0 + v / C,   C = v_c / (P_e − P_0)              (1)
    filling  (v_c ≤ v < V):   Δp    = P_fill = min(P_b, P_e)                            (2)

with P_0 = −2γ cos θ / h, P_e = γ(κ − 2 cos θ / h) the entry pressure of the lowest
threshold event (:func:`jwet.flow.quasistatic.threshold_table`), v_c = h × the area between
the threshold arcs and their chords (clipped to a fraction of V) and P_b the body pressure
(:mod:`jwet.flow.capillary`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jwet.flow import capillary as cap
from jwet.flow.fluids import FluidProperties
from jwet.flow.network import FlowNetwork, FlowOptions
from jwet.flow.quasistatic import InvasionNetwork, threshold_table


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


#: Rows per block of :func:`refresh_tables`: every row count shares one compilation.
REFRESH_BLOCK = 128


def refresh_tables(net: FlowNetwork, fluid: FluidProperties, tables: PoreTables, pores,
                   options: FlowOptions = FlowOptions()) -> PoreTables:
    """:func:`pore_tables` recomputed for the pores ``pores`` only ((K,) int ids, repeats
    allowed), the other rows kept: after the grains move, only the pores the front can
    reach before the next update need new thresholds (the coupling picks them).

    The rows go in blocks of ``REFRESH_BLOCK`` (the last padded by repeating its last id), so
    that every K shares one compiled program: called from the host, one jitted block after
    the other (the coupling asks for 128, then 256, ... rows as the front grows, and each K
    was a compile of the whole table program, 67–99 s at load 10 on the default scene);
    under a trace (inside a jitted step), a ``fori_loop`` over the blocks, one copy of the
    program. Each row is computed as before (same values, bit for bit:
    tests/flow/test_table_speed_equivalence.py).
    """
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((net, fluid, tables, pores)))
    xp = jnp if traced else np     # host: the padding in numpy (no eager XLA operations)
    pores = xp.asarray(pores).astype(np.int32)
    k = pores.shape[0]
    if k == 0:
        return tables
    nb = -(-k // REFRESH_BLOCK)
    pad = nb * REFRESH_BLOCK - k
    ids = xp.concatenate([pores, xp.broadcast_to(pores[-1:], (pad,))]) if pad else pores
    blocks = ids.reshape(nb, REFRESH_BLOCK)
    if traced:
        return jax.lax.fori_loop(0, nb, lambda b, t: _refresh_block(net, fluid, t, blocks[b], options), tables)
    for b in range(nb):
        tables = _refresh_block_jit(net, fluid, tables, blocks[b], options)
    return tables


def _refresh_block(net: FlowNetwork, fluid: FluidProperties, tables: PoreTables, pores,
                   options: FlowOptions) -> PoreTables:
    sub = pore_tables(_pore_rows(net, pores), fluid, options)
    put = lambda full, part: full.at[pores].set(part)  # noqa: E731
    return PoreTables(kappa=put(tables.kappa, sub.kappa), kind=put(tables.kind, sub.kind),
                      entry_pressure=put(tables.entry_pressure, sub.entry_pressure),
                      fill_pressure=put(tables.fill_pressure, sub.fill_pressure),
                      capacitor_volume=put(tables.capacitor_volume, sub.capacitor_volume), battery=sub.battery)


_refresh_block_jit = jax.jit(_refresh_block, static_argnames=("options",))


def initial_tables(net: FlowNetwork, fluid: FluidProperties, options: FlowOptions = FlowOptions()) -> PoreTables:
    """:func:`pore_tables` of one member, computed as :func:`refresh_tables` of every row.

    The same values as :func:`pore_tables`, bit for bit (each row is the same computation:
    tests/flow/test_table_speed_equivalence.py), through the block program that every later
    refresh of the run uses, so that a run compiles the table program once for its start
    and its refreshes (docs/capillary.md, "Cost and start-up").
    """
    p = net.invasion.centres.shape[0]
    dtype = jnp.result_type(net.pore_volume)
    zeros = lambda dt=dtype: jnp.zeros((p, 8), dt)  # noqa: E731
    empty = PoreTables(kappa=zeros(), kind=zeros(jnp.int32), entry_pressure=zeros(), fill_pressure=zeros(),
                       capacitor_volume=zeros(), battery=jnp.zeros((), dtype))
    return refresh_tables(net, fluid, empty, np.arange(p, dtype=np.int32), options)

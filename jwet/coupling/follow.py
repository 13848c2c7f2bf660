"""The pore network follows the relaxed grains: geometry, volume ledger, re-triangulation, tables.

docs/coupling.md, "The staggered quasi-static scheme", steps 4–5. Between
re-triangulations this runs on the device: the geometry on the fixed topology
(:func:`jwet.network.network_geometry`), the gather (:func:`jwet.coupling.gather.gather_network`),
the ledger (:func:`jwet.coupling.ledger.pay_volume_change`) and the trigger
(:func:`jwet.network.needs_retriangulation`) are jitted; the host reads back two flags
(a pore inverted, the trigger fired). The re-triangulation and the remap run on the host
(:mod:`.remesh`); so does the choice of the table rows to refresh (:func:`reachable_pores`,
a host set whose size fixes the compiled shape). Every function returns a new state.
"""

from __future__ import annotations

import dataclasses
import time as _time

import jax
import jax.numpy as jnp
import numpy as np

from jwet.coupling import remesh
from jwet.coupling.gather import gather_network
from jwet.coupling.ledger import pay_volume_change
from jwet.coupling.options import MAX_REBUILDS_PER_STEP, CouplingOptions, SimulationError
from jwet.coupling.state import CoupledState, System
from jwet.flow import interface as fi
from jwet.flow import trapping as tr
from jwet.network import needs_retriangulation, network_geometry
from jwet.network.spec import ERR_INVERTED


def reachable_pores(net, st: fi.FlowState, options: CouplingOptions) -> np.ndarray:
    """Pores within ``invasions_per_step + 1`` throats of the invaded cluster (the front and
    the pores it can reach in one flow advance): the rows whose thresholds must follow the
    grains before the next advance. Padded by repeating the first id to a power of two, at
    least 512 (:func:`table_rows`: one compilation for networks of up to 512 pores; on the
    paper's 13 238 pores 512 rows, not all), and doubled as the front grows; all pores when
    that reaches P."""
    inv = net.invasion
    p = net.n_pores
    nb = np.asarray(inv.neighbors)
    state = np.asarray(st.pore_state)
    mask = np.asarray(inv.pore_mask)
    reach = (state == tr.INVADED) | (state == tr.FRONT) | (np.asarray(inv.pore_inlet) & mask)
    for _ in range(options.invasions_per_step + 1):
        grow = remesh.neighbour_flags(nb, reach).any(1)
        reach = reach | (grow & mask)
    ids = np.flatnonzero(reach & mask & (state != tr.INVADED) & (state != tr.TRAPPED))
    if ids.size == 0:
        ids = np.array([0])
    k = table_rows(p, ids.size)
    if k >= p:
        return np.arange(p, dtype=np.int32)
    return np.concatenate([ids, np.full(k - ids.size, ids[0])]).astype(np.int32)


def table_rows(n_pores: int, n_reachable: int) -> int:
    """The padded row count of :func:`reachable_pores` for ``n_reachable`` rows: a power of
    two, at least 512; ``n_pores`` (all rows) when that reaches P.

    The row count is static in the fused step (:func:`jwet.coupling.device_step.device_step`),
    so every growth compiles the step again; networks of up to 512 pores refresh every row
    from the start and compile it once (docs/capillary.md "Cost and start-up"). The rows
    left stale are never read (the flow advance and the grain pressures equal those with
    every row fresh, bit for bit: tests/coupling/test_simulate.py)."""
    pow2 = lambda n: 1 << int(np.ceil(np.log2(max(n, 1))))  # noqa: E731
    k = max(512, pow2(n_reachable))
    return n_pores if k >= n_pores else k


def _tick(times: dict, name: str, t0: float) -> float:
    t1 = _time.perf_counter()
    times[name] = times.get(name, 0.0) + t1 - t0
    return t1


def move_network(system: System, c: CoupledState, pos, geom_here, force: bool, times: dict) -> CoupledState:
    """The network at grain positions ``pos`` (its geometry on the current topology given):
    pay the volume change (jitted ledger), then re-triangulate when the trigger fires (or ``force``)."""
    t = _time.perf_counter()
    pos = jnp.asarray(pos)
    radii = c.grains.radius
    net_here = gather_network(c.topology, geom_here, pos, radii, system.spec)
    pay = pay_volume_change(net_here, c.flow, c.net.pore_volume, net_here.pore_volume, c.fluid.injection_rate)
    c = dataclasses.replace(c, geometry=geom_here, net=net_here, flow=pay.flow,
                            cavity_fill_volume=c.cavity_fill_volume + pay.paid,
                            excess_volume=c.excess_volume + pay.excess,
                            pushed_invasions=c.pushed_invasions + pay.pushed)
    t = _tick(times, "geometry", t)
    if force or bool(needs_retriangulation(c.topology, geom_here, pos, radii, system.spec)):
        lost = remesh.unremappable_volume(c)
        topo, geom, net, st = remesh.rebuild_network(system, c, pos)
        pressure = remesh.remap_pressure(system, c, topo, pos)
        c = dataclasses.replace(c, topology=topo, geometry=geom, net=net, flow=st, pore_pressure=pressure,
                                excess_volume=c.excess_volume + lost, retriangulations=c.retriangulations + 1)
        _tick(times, "retriangulation", t)
    return c


def follow_grains(system: System, c: CoupledState, x0, x1, options: CouplingOptions, times: dict) -> CoupledState:
    """The network from the grains' old positions ``x0`` to the relaxed ones ``x1`` (``c``
    holds the relaxed grain state and the network at x0).

    When the current topology would invert a pore at x1 (a loose pack can move a grain
    across a pore in one capped relaxation), the fluid cannot be remapped there: the
    network goes along the straight path x0 + s (x1 − x0) instead, to the last s where the
    topology is valid (bisection), pays the volume change and re-triangulates there, and
    goes on from that s with the new topology, until it reaches x1. Then the tables of the
    reachable pores are refreshed. Raises :class:`SimulationError` when it cannot."""
    x0, x1 = jnp.asarray(x0), jnp.asarray(x1)
    radii = c.grains.radius
    step = int(c.step)
    s_done = 0.0
    for _ in range(MAX_REBUILDS_PER_STEP + 1):
        geom_end = network_geometry(c.topology, x1, radii, system.spec)
        if not int(geom_end.error) & ERR_INVERTED:
            c = move_network(system, c, x1, geom_end, False, times)
            break
        lo, hi = s_done, 1.0
        for _ in range(12):            # the last valid s to 2.4e-4 of the remaining path
            mid = 0.5 * (lo + hi)
            g = network_geometry(c.topology, x0 + mid * (x1 - x0), radii, system.spec)
            lo, hi = (mid, hi) if not int(g.error) & ERR_INVERTED else (lo, mid)
        if lo <= s_done:
            raise SimulationError(f"coupling step {step}: the pore network inverts at once on the way to the "
                                  "relaxed positions (no valid intermediate position to re-triangulate at)")
        xs = x0 + lo * (x1 - x0)
        c = move_network(system, c, xs, network_geometry(c.topology, xs, radii, system.spec), True, times)
        s_done = lo
    else:
        raise SimulationError(f"coupling step {step}: more than {MAX_REBUILDS_PER_STEP} re-triangulations "
                              "needed to follow one relaxation (lower max_relax_steps)")
    t = _time.perf_counter()
    # after a re-triangulation the old rows belong to other pores; only the reachable rows
    # are read before they are refreshed again, so the same partial refresh serves
    tables = fi.refresh_tables(c.net, c.fluid, c.tables, reachable_pores(c.net, c.flow, options), options.flow)
    jax.block_until_ready(tables)
    _tick(times, "tables", t)
    return dataclasses.replace(c, tables=tables)

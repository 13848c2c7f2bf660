"""The coupled step between re-triangulations as one jitted function of the state.

docs/coupling.md, "The staggered quasi-static scheme" (steps 1–5) and "The coupled run as
a pure state". :func:`device_step` takes the stacked states of B running members (B ≥ 1;
one member is a batch of one) and does, in one compiled program with no host round trip:

1. the flow advance to ``invasions_per_step`` more invaded pores
   (:func:`jwet.flow.interface.flow_chunk`, vmapped over the members);
2. the pore pressures on the grains (:func:`jwet.coupling.step.grain_facing_pressure`) and
   the loads (:func:`jwet.coupling.fluid_forces.pressure_forces`);
3. the quasi-static relaxation of the members whose flow runs on
   (:func:`jwet.grains.batch.batch_relax_chunk`: one ``lax.while_loop`` of at most
   ``max_relax_steps`` DEM steps, per-member stopping);
4. the geometry on the fixed topology (:func:`jwet.network.network_geometry`), the
   network-to-flow gather (:func:`jwet.coupling.gather.gather_network`), the volume ledger
   (:func:`jwet.coupling.ledger.pay_volume_change`) and the re-triangulation trigger
   (:func:`jwet.network.needs_retriangulation`);
5. the capillary tables of the pores the front can reach (:func:`reachable_mask`, the
   device form of :func:`jwet.coupling.follow.reachable_pores`: the same rows, padded to a
   static ``rows``) refreshed (:func:`jwet.flow.interface.refresh_tables`).

It returns the state after the flow advance, the final state and the flags the host reads
once (:class:`DeviceFlags`): only where a flag says so does the host step in — a full
event log (the same step again with 4× the room), an overflowed neighbour list (the step
again through the host drivers, which re-allocate it), an inverted pore or a fired trigger
(the re-triangulation and the remap, :mod:`.remesh`, host), more reachable rows than
``rows`` (the refresh again with more rows). The function reads no host state and changes
none of its inputs (tested: same input, same output).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.coupling.fluid_forces import pressure_forces
from jwet.coupling.gather import gather_network
from jwet.coupling.ledger import pay_volume_change
from jwet.coupling.options import CouplingOptions
from jwet.coupling.state import CoupledState, System
from jwet.flow import interface as fi
from jwet.flow import trapping as tr
from jwet.grains import dynamics as dyn
from jwet.grains.batch import batch_relax_chunk
from jwet.network import needs_retriangulation, network_geometry
from jwet.network.spec import ERR_INVERTED


class DeviceFlags(NamedTuple):
    """(B,) per member: what the host reads after :func:`device_step`."""

    moves: jax.Array            #: bool, the grains were relaxed (not frozen, the flow runs on)
    relax_steps: jax.Array      #: int32, DEM steps taken
    relax_ratio: jax.Array      #: float, final unbalanced-force ratio
    relax_error: jax.Array      #: int32, the grains' error bits after the relaxation
    inverted: jax.Array         #: bool, the topology inverts a pore at the relaxed positions
    retriangulate: jax.Array    #: bool, the trigger fired at the relaxed positions
    reachable: jax.Array        #: int32, the reachable rows the table refresh needed


class DeviceStep(NamedTuple):
    """What :func:`device_step` returns (every leaf with the batch axis first)."""

    after_flow: CoupledState    #: the flow advanced, pressures and loads set, grains not moved
    final: CoupledState         #: the grains relaxed, the network followed, tables refreshed
    record: fi.FlowRecord       #: the flow advance's record
    flags: DeviceFlags


def reachable_mask(net, st: fi.FlowState, n_rounds: int) -> jax.Array:
    """(P,) bool: the pores within ``n_rounds`` throats of the invaded cluster (and the inlet
    pores) that are neither invaded nor trapped — :func:`jwet.coupling.follow.reachable_pores`
    before its padding."""
    inv = net.invasion
    nb = inv.neighbors
    mask = inv.pore_mask
    state = st.pore_state
    reach = (state == tr.INVADED) | (state == tr.FRONT) | (inv.pore_inlet & mask)
    for _ in range(n_rounds):
        grow = ((nb >= 0) & reach[jnp.clip(nb, 0, reach.shape[0] - 1)]).any(1)
        reach = reach | (grow & mask)
    return reach & mask & (state != tr.INVADED) & (state != tr.TRAPPED)


def reachable_rows(mask: jax.Array, rows: int) -> jax.Array:
    """(rows,) int32: the ids of ``mask`` in increasing order, padded with the first id (pore
    0 when there is none); all pores when ``rows`` equals P (the host's padding)."""
    p = mask.shape[0]
    if rows >= p:
        return jnp.arange(p, dtype=jnp.int32)
    ids = jnp.nonzero(mask, size=rows, fill_value=0)[0].astype(jnp.int32)
    return jnp.where(jnp.arange(rows) < jnp.sum(mask), ids, ids[0])


def _stepped_flow(c: CoupledState, options: CouplingOptions, capacity: int, active=True):
    """The flow advance of ``c``; none (``max_invaded`` = the invaded count: the chunk's loop
    does not start) in a finished member's lane (``active`` False)."""
    more = jnp.where(active, options.invasions_per_step, 0)
    return fi.flow_chunk(c.net, c.tables, c.fluid, c.flow, n_steps=options.max_flow_steps, event_capacity=capacity,
                         options=options.flow, max_invaded=c.flow.n_invaded + more)


def lanes_kept(active: jax.Array, new, old):
    """``new`` in the lanes where ``active`` (B,) is True, ``old`` (the finished members'
    state, as it is) elsewhere: the where-masked update of a batch with finished lanes."""
    def pick(a, b):
        return jnp.where(active.reshape(active.shape + (1,) * (jnp.ndim(a) - 1)), a, b)

    return jax.tree.map(pick, new, old)


def _loaded(system: System, c: CoupledState, st: fi.FlowState) -> CoupledState:
    from jwet.coupling.step import grain_facing_pressure

    pressure = grain_facing_pressure(c.net, c.tables, st, c.pore_pressure)
    load = pressure_forces(c.topology, None, pressure, system.spec, positions=c.grain_state.position,
                           radii=c.grains.radius)
    return dataclasses.replace(c, flow=st, pore_pressure=pressure, step=c.step + 1, load=load)


def _followed(system: System, c: CoupledState, gstate, start_step, options: CouplingOptions, rows: int):
    """The network of ``c`` (at the old positions) moved to the relaxed ``gstate``."""
    pos, radii = gstate.position, c.grains.radius
    geom = network_geometry(c.topology, pos, radii, system.spec)
    net = gather_network(c.topology, geom, pos, radii, system.spec)
    pay = pay_volume_change(net, c.flow, c.net.pore_volume, net.pore_volume, c.fluid.injection_rate)
    reach = reachable_mask(net, pay.flow, options.invasions_per_step + 1)
    tables = fi.refresh_tables(net, c.fluid, c.tables, reachable_rows(reach, rows), options.flow)
    out = dataclasses.replace(c, grain_state=gstate, geometry=geom, net=net, flow=pay.flow, tables=tables,
                              relax_steps=(gstate.step - start_step).astype(jnp.int32),
                              cavity_fill_volume=c.cavity_fill_volume + pay.paid,
                              excess_volume=c.excess_volume + pay.excess,
                              pushed_invasions=c.pushed_invasions + pay.pushed)
    inverted = (geom.error & ERR_INVERTED) != 0
    trigger = needs_retriangulation(c.topology, geom, pos, radii, system.spec)
    return out, inverted, trigger, jnp.sum(reach).astype(jnp.int32)


def _one(fn):
    """``fn`` of one member, as it is (the single-member path of :func:`device_step`)."""
    return fn


def step_key(system: System, options: CouplingOptions):
    """(system, options) as :func:`device_step` compiles them: the DEM step left out of the
    system (it is an argument) and the options it does not read set to their defaults, so
    that runs differing only there (a step cap, a measure interval, a sweep batch's DEM
    step) share one compiled program."""
    keep = {f: getattr(options, f) for f in ("invasions_per_step", "max_flow_steps", "relax_tolerance",
                                                "max_relax_steps", "frozen", "flow")}
    return dataclasses.replace(system, dt=0.0), CouplingOptions(**keep)


@functools.partial(jax.jit, static_argnames=("system", "options", "capacity", "rows", "batched"))
def device_step(system: System, states: CoupledState, options: CouplingOptions, capacity: int, rows: int,
                batched: bool = True, dt=None, active=None) -> DeviceStep:
    """:func:`step_body` compiled (the arguments are static but for ``states``, ``dt`` and ``active``)."""
    return step_body(system, states, options, capacity, rows, batched, dt, active)


def step_body(system: System, states: CoupledState, options: CouplingOptions, capacity: int, rows: int,
              batched: bool = True, dt=None, active=None) -> DeviceStep:
    """One coupling step of ``states`` between re-triangulations (module docstring): stacked
    states with a leading axis B (``batched``) or one member's state (no batch axis: the
    flow chunk and the relaxation are then the unbatched functions, so that a frozen run
    repeats the rigid driver's flow bit for bit). ``capacity``: the flow's event capacity;
    ``rows``: the table rows refreshed (a power of two, or P for all). Quasi-static
    mobility only (``options.mobility == "quasistatic"``). ``dt``: the DEM step [s]
    (default ``system.dt``; :func:`step_key` passes it apart). ``active``: (B,) bool, the
    members that step (default all); the others are finished lanes kept as they are (their
    state, counters and status unchanged: :func:`lanes_kept`; no flow advance, no
    relaxation, flags all False/0), so that a batch keeps its shape, and its one compiled
    program, while its members finish."""
    dt = system.dt if dt is None else dt
    vm = jax.vmap if batched else _one
    shape = states.step.shape
    active = jnp.ones(shape, bool) if active is None else jnp.asarray(active, bool).reshape(shape)
    flows, records = vm(lambda c, a: _stepped_flow(c, options, capacity, a))(states, active)
    loaded = lanes_kept(active, vm(lambda c, st: _loaded(system, c, st))(states, flows), states)
    moves = jnp.zeros(shape, bool) if options.frozen else (flows.status == fi.RUNNING) & active
    # the loads are kept only where the grains move (a member whose flow stopped keeps its last)
    keep = moves.reshape(shape + (1, 1))
    loaded = dataclasses.replace(loaded, load=jnp.where(keep, loaded.load, states.load))
    if options.frozen:
        zero = jnp.zeros(shape, jnp.int32)
        flags = DeviceFlags(moves, zero, jnp.zeros(shape, flows.pressure.dtype), zero, moves, moves, zero)
        return DeviceStep(loaded, loaded, records, flags)
    max_steps = max(options.max_relax_steps, 1)
    if batched:
        gs = batch_relax_chunk(system.dem, loaded.grain_state, loaded.grains, loaded.material, dt,
                               max_steps, options.relax_tolerance, loaded.load, None, moves)
    else:
        gs = dyn.relax_chunk(system.dem, loaded.grain_state, loaded.grains, loaded.material, dt,
                             jnp.where(moves, max_steps, 0), options.relax_tolerance, loaded.load)
    final, inverted, trigger, reach = vm(
        lambda c, g, s0: _followed(system, c, g, s0, options, rows))(loaded, gs, states.grain_state.step)
    final = lanes_kept(active, final, states)
    zero = jnp.zeros(shape, jnp.int32)
    flags = DeviceFlags(moves, jnp.where(active, (gs.step - states.grain_state.step).astype(jnp.int32), zero),
                        gs.unbalanced_ratio, jnp.where(active, gs.error.astype(jnp.int32), zero),
                        inverted & active, trigger & active, jnp.where(active, reach, zero))
    return DeviceStep(loaded, final, records, flags)


# --------------------------------------------------------------------------- the host's part
@dataclasses.dataclass(frozen=True)
class StepProgram:
    """:func:`device_step` with its static arguments bound, as a hashable function of
    (states, dt, active): the key under which :func:`jwet.coupling.sharding.over_devices`
    keeps its device-mapped program."""

    system: System
    options: CouplingOptions
    capacity: int
    rows: int
    batched: bool

    def __call__(self, states, dt, active):
        return device_step(self.system, states, self.options, self.capacity, self.rows, self.batched, dt, active)


class StepRoom(NamedTuple):
    """The static sizes one step hands the next: the flow's event capacity and the table
    rows of :func:`device_step` (None: the defaults); they only grow."""

    capacity: int | None = None
    rows: int | None = None


#: Event capacity past which a full log is left in the state (:func:`jwet.flow.interface.with_event_room`).
EVENT_LIMIT = 1 << 18


def _member(tree, k: int, batched: bool):
    return jax.tree.map(lambda a: a[k], tree) if batched else tree


def relax_result(flags, k: int, options: CouplingOptions) -> dyn.RelaxResult:
    """The :class:`jwet.grains.dynamics.RelaxResult` of member ``k`` from the host copy of the flags."""
    code, ratio, steps = int(flags.relax_error[k]), float(flags.relax_ratio[k]), int(flags.relax_steps[k])
    if code:
        outcome = dyn.RelaxOutcome.FAILED
    elif ratio < options.relax_tolerance:
        outcome = dyn.RelaxOutcome.CONVERGED
    else:
        outcome = dyn.RelaxOutcome.CAPPED
    return dyn.RelaxResult(outcome, steps, ratio, code, 0)


def run_device_step(system: System, states: list[CoupledState], options: CouplingOptions, room: StepRoom,
                    shard: bool = True, active=None):
    """:func:`device_step` of the members ``states``, again with 4× the event room while a
    log overflowed. ``active``: which of them step (default all; a batch keeps its finished
    members as masked lanes, :func:`device_step`). The batch axis goes over the devices
    where it applies (:func:`jwet.coupling.sharding.over_devices`). Returns (DeviceStep,
    host copy of the flags as numpy, room used), or None when a stepping member's
    neighbour list overflowed (the host drivers re-allocate it)."""
    import numpy as np

    from jwet.coupling.follow import table_rows
    from jwet.coupling.sharding import over_devices
    from jwet.grains.state import GrainError

    batched = len(states) > 1
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *states) if batched else states[0]
    lanes = np.ones(len(states), bool) if active is None else np.asarray(active, bool)
    cap = 4 * options.max_flow_steps if room.capacity is None else int(room.capacity)
    rows = table_rows(states[0].net.n_pores, 0) if room.rows is None else int(room.rows)
    key_system, key_options = step_key(system, options)
    dt = jnp.asarray(system.dt, states[0].grain_state.position.dtype)
    mask = jnp.asarray(lanes if batched else lanes[0])
    while True:
        run = over_devices(StepProgram(key_system, key_options, cap, rows, batched),
                           len(states) if batched and shard else 0, (True, False, True))
        out = run(stacked, dt, mask)
        flow_err, flags = jax.device_get((out.after_flow.flow.error, out.flags))
        overflow = (np.atleast_1d(np.asarray(flow_err)) & fi.ERR_EVENT_LOG) != 0
        if cap >= EVENT_LIMIT or not np.any(overflow & lanes):
            break
        cap *= 4
    flags = DeviceFlags(*(np.atleast_1d(np.asarray(f)) for f in flags))
    if np.any(flags.relax_error & int(GrainError.NEIGHBOR_OVERFLOW)):
        return None
    return out, flags, StepRoom(cap, rows)

"""The state of a coupled run: one pytree of arrays, and the static system it runs in.

:class:`CoupledState` holds everything that changes during a run (grain state, flow state,
topology, geometry, flow-network arrays, capillary tables, pore pressures, loads, counters,
status and error bits), each an array, so that the states of B members stack into one
pytree with a leading batch axis (``jax.tree.map(jnp.stack, ...)``) and can be sharded
over devices. :class:`System` holds what a run never changes and what the jitted functions
take as static arguments (scene, DEM functions, network spec, time step). A state is
never edited in place: every update is ``dataclasses.replace`` (docs/coupling.md,
"The coupled run as a pure state").

:class:`Coupled` is the host-side view of one member (system + state + wall times), the
object :func:`jwet.coupling.simulate.simulate` takes and returns; its attributes read
through to the state, then the system (``c.flow``, ``c.grains``, ``c.dem``, ...).
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jwet.config import require_x64
from jwet.coupling.options import CouplingOptions, SimulationError
from jwet.coupling.rigid_network import flow_network
from jwet.flow import interface as fi
from jwet.flow.tables import initial_tables
from jwet.grains import dynamics as dyn
from jwet.network import network_geometry, network_spec, triangulate
from jwet.params import GrainMaterial
from jwet.status import RunStatus


class CouplingError(enum.IntFlag):
    """Which layer stopped a member (``CoupledState.error``; the reason text is host-side)."""

    FLOW = 1          #: the two-phase flow failed (its own bits: ``flow.error``)
    GRAINS = 2        #: the grain relaxation failed (its own bits: ``grain_state.error``)
    NETWORK = 4       #: the pore network could not follow the grains (inverted, too many rebuilds)
    OTHER = 8         #: any other error of the host parts (a ValueError of a layer)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CoupledState:
    """Everything of a coupled run that changes (SI units; all arrays, stackable).

    Attributes:
      grain_state: :class:`jwet.grains.dynamics.GrainState`.
      flow: :class:`jwet.flow.interface.FlowState`.
      topology, geometry: the pore network (:mod:`jwet.network`) on the current positions.
      net: :class:`jwet.flow.interface.FlowNetwork` gathered from them (:mod:`.gather`).
      tables: :class:`jwet.flow.interface.PoreTables` (capillary thresholds).
      pore_pressure: (P,) the pressure each pore puts on its grains [Pa].
      load: (N, 2) the fluid force on each grain of the last flow advance [N].
      initial_positions: (N, 2) grain centres at the start of the run [m].
      grains, material, fluid: this member's grains (radii, active), material and fluid.
      step, relax_steps, retriangulations, capped_relaxations, pushed_invasions: () int32.
      cavity_fill_volume, excess_volume: () [m³] paid by injection / lost (the ledger, :mod:`.ledger`).
      status: () int32 :class:`jwet.status.RunStatus` code.
      error: () int32 :class:`CouplingError` bits.
    """

    grain_state: object
    flow: fi.FlowState
    topology: object
    geometry: object
    net: fi.FlowNetwork
    tables: fi.PoreTables
    pore_pressure: jax.Array
    load: jax.Array
    initial_positions: jax.Array
    grains: object
    material: GrainMaterial
    fluid: fi.FluidProperties
    step: jax.Array
    relax_steps: jax.Array
    retriangulations: jax.Array
    capped_relaxations: jax.Array
    pushed_invasions: jax.Array
    cavity_fill_volume: jax.Array
    excess_volume: jax.Array
    status: jax.Array
    error: jax.Array


@dataclass(frozen=True)
class System:
    """What a coupled run never changes: the scene, the DEM system (static functions,
    neighbour settings), the network layout and the DEM time step [s]."""

    scene: object
    dem: object
    spec: object
    dt: float


#: Counters read as Python numbers through :class:`Coupled`.
_INTS = ("step", "relax_steps", "retriangulations", "capped_relaxations", "pushed_invasions")
_FLOATS = ("cavity_fill_volume", "excess_volume")


@dataclass(frozen=True)
class Coupled:
    """One member of a coupled run on the host: its system, its state and the wall time
    spent per piece (``timings`` [s]: flow, forces, relax, geometry, retriangulation,
    tables; accounting of the loop, not state). Attributes read through to the state,
    then the system; the counters as Python numbers."""

    system: System
    state: CoupledState
    timings: dict = field(default_factory=dict, compare=False)

    def __getattr__(self, name):
        if name in ("system", "state", "timings") or name.startswith("__"):
            raise AttributeError(name)
        state = object.__getattribute__(self, "state")
        if name in _INTS:
            return int(getattr(state, name))
        if name in _FLOATS:
            return float(getattr(state, name))
        if name in ("status",):
            return RunStatus(int(state.status))
        if hasattr(state, name):
            return getattr(state, name)
        return getattr(object.__getattribute__(self, "system"), name)

    def with_state(self, state: CoupledState) -> "Coupled":
        """The same member at another state (the wall times carried on)."""
        return dataclasses.replace(self, state=state)


def _active_or_none(grains):
    active = np.asarray(grains.active)
    return None if active.all() else active


def check_topology(topo, where: str) -> None:
    """Raise :class:`SimulationError` when a triangulation reports an error."""
    code = int(topo.error)
    if code:
        from jwet.network.spec import describe_error

        raise SimulationError(f"pore network {where}: {describe_error(code)}")


def state_at_rest(system: System, fluid, material, grains, gstate, options: CouplingOptions) -> CoupledState:
    """The network, tables and flow state of grains at rest (padding grains, inactive, are
    left out of the triangulation: :func:`jwet.network.triangulate`)."""
    spec = system.spec
    pos = np.asarray(gstate.position)
    radii = np.asarray(grains.radius)
    topo = triangulate(pos, radii, spec, active=_active_or_none(grains))
    check_topology(topo, "at the start")
    geom = network_geometry(topo, pos, radii, spec)
    net = flow_network(topo, geom, pos, radii, spec)
    # the driver's table program (the block refresh every later refresh uses), so that
    # frozen runs equal the rigid driver's runs and a run compiles the tables once
    tables = initial_tables(net, fluid, options.flow)
    i32 = lambda v=0: jnp.asarray(v, jnp.int32)  # noqa: E731
    f64 = lambda: jnp.zeros((), jnp.result_type(float))  # noqa: E731
    return CoupledState(grain_state=gstate, flow=fi.init_flow(net), topology=topo, geometry=geom, net=net,
                        tables=tables, pore_pressure=jnp.zeros(net.n_pores), load=jnp.zeros_like(gstate.position),
                        initial_positions=jnp.asarray(pos), grains=grains, material=material,
                        fluid=jax.tree.map(jnp.asarray, fluid), step=i32(), relax_steps=i32(), retriangulations=i32(),
                        capped_relaxations=i32(), pushed_invasions=i32(), cavity_fill_volume=f64(),
                        excess_volume=f64(), status=i32(int(RunStatus.RUNNING)), error=i32())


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
    system = System(scene=packing.scene, dem=dem, spec=network_spec(packing.scene, dem.n_grains), dt=dt)
    return Coupled(system, state_at_rest(system, fluid, material, grains, gstate, options))


def _materials(material, n: int) -> list:
    """One :class:`GrainMaterial` (as arrays) per member from None, one material or a sequence."""
    if material is None or isinstance(material, GrainMaterial):
        one = (GrainMaterial() if material is None else material).as_arrays()
        return [one] * n
    mats = list(material)
    if len(mats) != n:
        raise ValueError(f"{len(mats)} materials for {n} members: give one material, or one per member")
    return [m.as_arrays() for m in mats]


def init_padded(packings, fluids: fi.FluidProperties, material=None,
                options: CouplingOptions = CouplingOptions()) -> list[Coupled]:
    """Runs at rest for members with different packings of one scene (e.g. a φ0 sweep), padded
    to one size so that their states stack: the largest grain count N (the others' extra
    grains inactive, parked outside the rim: :func:`jwet.grains.batch.pad_packings`), one
    neighbour capacity (the widest member's), one network layout (``network_spec`` of N:
    the padded pores and throats masked) and one time step (the smallest member's default,
    unless ``options.time_step``). Member i has ``packings[i]``, fluid i of ``fluids`` and
    ``material`` (one for all, or a sequence: one per member).
    """
    from jwet.grains.batch import pad_packings, widest_template

    require_x64()
    n = int(np.shape(fluids.contact_angle)[0])
    if len(packings) != n:
        raise ValueError(f"{len(packings)} packings for {n} fluids: give one packing per member")
    mats = _materials(material, n)
    dem, positions, grains = pad_packings(packings)
    template = widest_template(dem, positions)
    if options.time_step is None:
        dt = min(dyn.default_time_step(pk.grains(), m) for pk, m in zip(packings, mats))
    else:
        dt = float(options.time_step)
        for pk, m in zip(packings, mats):
            dyn.check_time_step(dt, pk.grains(), m)
    system = System(scene=packings[0].scene, dem=dem, spec=network_spec(packings[0].scene, dem.n_grains), dt=dt)
    members = []
    for i in range(n):
        g = jax.tree.map(lambda a, i=i: a[i], grains)
        gstate = dyn.init_state(dem, positions[i], g, mats[i], neighbors=template)
        members.append(Coupled(system, state_at_rest(system, jax.tree.map(lambda a, i=i: a[i], fluids), mats[i],
                                                     g, gstate, options)))
    return members


def init_shared(packing, fluids: fi.FluidProperties, material=None,
                options: CouplingOptions = CouplingOptions()) -> list[Coupled]:
    """Runs at rest for members on one ``packing`` (fluid i of the stacked ``fluids``,
    ``material`` one for all or one per member), sharing one DEM system, neighbour list
    and time step (the smallest member's default, unless ``options.time_step``)."""
    require_x64()
    n = int(np.shape(fluids.contact_angle)[0])
    mats = _materials(material, n)
    grains = packing.grains()
    dem = dyn.dem_for_scene(packing.scene, packing.n_grains, n_parked=0)
    first = dyn.init_state(dem, packing.positions, grains, mats[0])
    if options.time_step is None:
        dt = min(dyn.default_time_step(grains, m) for m in mats)
    else:
        dt = float(options.time_step)
        for m in mats:
            dyn.check_time_step(dt, grains, m)
    system = System(scene=packing.scene, dem=dem, spec=network_spec(packing.scene, dem.n_grains), dt=dt)
    members = []
    for i in range(n):
        gstate = first if i == 0 else dyn.init_state(dem, packing.positions, grains, mats[i],
                                                     neighbors=first.neighbors)
        members.append(Coupled(system, state_at_rest(system, jax.tree.map(lambda a, i=i: a[i], fluids), mats[i],
                                                     grains, gstate, options)))
    return members

"""The hydromechanical coupling: fluid injection into a packing of moving grains.

Meng, Primkulov, Yang, Kwok & Juanes, Phys. Rev. Research 2, 022012 (2020); MODEL_NOTES §6;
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
   into a damped advance, documented).
4. **Geometry** on the fixed topology (:func:`jwet.network.network_geometry`); the new pore
   volumes change the fluid balance instantly: the invaded pores' change ΔV_inv (the
   growing cavity consumes invading fluid) is taken from the front pores in proportion to
   their invaded volume; what they cannot give is filled by the next injected fluid (the
   clock advances by ΔV/Q), so Σ v + Σ_invaded V = Q t holds exactly (a shrinkage the
   fronts cannot take is kept as ``excess_volume`` and reported). Re-triangulation when
   :func:`jwet.network.needs_retriangulation` fires, with the volume-conserving remap
   (:mod:`jwet.network.remap`) of the invaded fractions onto the new pores.
5. The capillary tables are recomputed on the moved grains (thresholds move with them).

Frozen grains (``CouplingOptions(frozen=True)``) skip 2–5 and reproduce the rigid flow
model exactly. Everything per step is pure JAX except the triangulation (host, Qhull) and
the loop itself, which checks the error codes between the jitted pieces.
"""

from __future__ import annotations

import dataclasses
import time as _time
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
from jwet.flow import trapping as tr
from jwet.grains import dynamics as dyn
from jwet.network import needs_retriangulation, network_geometry, network_spec, triangulate
from jwet.network.remap import remap_invaded_fraction, transfer_plan
from jwet.params import GrainMaterial


class SimulationError(RuntimeError):
    """The coupled run cannot go on (the message says which layer failed and why)."""


@dataclass(frozen=True)
class CouplingOptions:
    """Static options of the staggered scheme.

    Attributes:
      invasions_per_step: pores invaded per flow advance before the grains relax.
      max_flow_steps: breakpoints allowed in one flow advance.
      relax_tolerance: unbalanced-force ratio that ends a relaxation.
      max_relax_steps: DEM steps allowed per relaxation.
      relax_chunk: DEM steps per jitted chunk.
      frozen: grains held fixed (the rigid flow model).
      measure_every: coupling steps between measures (τ_max, P, Z, φ) and snapshots.
      max_coupling_steps: cap on coupling steps.
      flow: :class:`~jwet.flow.interface.FlowOptions`.
    """

    invasions_per_step: int = 1
    max_flow_steps: int = 128
    relax_tolerance: float = 1e-3
    max_relax_steps: int = 4000
    relax_chunk: int = 1000
    frozen: bool = False
    measure_every: int = 5
    max_coupling_steps: int = 20_000
    flow: fi.FlowOptions = field(default_factory=fi.FlowOptions)

    def __post_init__(self):
        if self.invasions_per_step < 1:
            raise ValueError("invasions_per_step must be >= 1")
        if self.max_relax_steps < 0 or self.relax_chunk < 1:
            raise ValueError("max_relax_steps must be >= 0 and relax_chunk >= 1")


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

    def _tick(self, name, t0):
        t1 = _time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + t1 - t0
        return t1
    retriangulations: int = 0
    relax_steps: int = 0


@dataclass
class SimulationResult:
    """Records of a coupled run (host numpy; SI units).

    Per coupling step (K,): ``time``, ``inlet_pressure``, ``n_invaded``, ``relax_steps``,
    ``unbalanced_ratio``, ``max_displacement`` [m], ``volume_error``.
    Per measure (M,): ``measure_step``, ``measure_time``, ``phi_outside`` (φ outside the
    cavity), ``cavity_radius`` [m], ``tau_max``, ``pressure_grains`` (mean of P = tr σ over
    the non-rattler grains) [Pa], ``contact_number``, ``positions`` (M, N, 2),
    ``pore_state`` snapshots (list, the network changes size never but topology may).
    Flow series of all steps: ``flow_time``, ``flow_inlet_pressure``; events ``event_*``.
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
    cavity_radius: np.ndarray
    tau_max: np.ndarray
    pressure_grains: np.ndarray
    contact_number: np.ndarray
    positions: np.ndarray
    pore_states: list
    flow_time: np.ndarray
    flow_inlet_pressure: np.ndarray
    event_time: np.ndarray
    event_kind: np.ndarray
    status: str
    wall_time: float
    final: Coupled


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


def cavity_radius(positions, radii) -> float:
    """Radius of the largest grain-free disk round the port centre, min_i(|x_i| − R_i) [m]."""
    r = np.linalg.norm(np.asarray(positions), axis=1) - np.asarray(radii)
    return float(max(r.min(), 0.0))


def measures(c: Coupled) -> dict:
    """τ_max, P, Z (non-rattlers) and φ outside the cavity of the current grain state."""
    _, _, pairs, walls = dyn.contacts_now(c.dem, c.grain_state, c.grains, c.material)
    sigma = an_stress.grain_stress(pairs, walls, c.grains.radius, c.grains.active)
    idx = c.grain_state.neighbors.idx
    ratt = an_contacts.rattlers(pairs, walls, idx, c.grains.active)
    keep = c.grains.active & ~ratt
    tau = an_stress.region_mean(an_stress.max_shear_stress(sigma), keep)
    prs = an_stress.region_mean(an_stress.pressure(sigma), keep)
    z = an_contacts.mean_contact_number(pairs, walls, idx, c.grains.active, exclude_rattlers=True)
    pos = np.asarray(c.grain_state.position)
    rad = np.asarray(c.grains.radius)
    r_c = cavity_radius(pos, rad)
    d = c.scene.mean_diameter
    lo, hi = max(r_c, c.scene.inner_radius) + d, c.scene.outer_radius - d
    phi = float(packing_fraction_window(jnp.asarray(pos), jnp.asarray(rad), lo, hi)) if hi > lo else float("nan")
    return dict(tau_max=float(tau), pressure=float(prs), contact_number=float(z), phi_outside=phi, cavity_radius=r_c)


def _rebuild_network(c: Coupled, positions):
    """Re-triangulate at ``positions`` and remap the invaded fractions (volume-conserving).

    ``c.net``/``c.flow`` must already hold the old topology's geometry at these positions
    (the volume change paid). Returns (topology, geometry, net, flow state)."""
    radii = np.asarray(c.grains.radius)
    pos = np.asarray(positions)
    st = c.flow
    topo = triangulate(pos, radii, c.spec)
    geom = network_geometry(topo, pos, radii, c.spec)
    net = flow_network(topo, geom, pos, radii, c.spec)
    vol_old = np.asarray(c.net.pore_volume)
    state = np.asarray(st.pore_state)
    frac = np.where(state == tr.INVADED, 1.0,
                    np.where(state == tr.FRONT, np.asarray(st.front_volume) / np.maximum(vol_old, 1e-300), 0.0))
    frac = np.clip(np.where(np.asarray(c.topology.pore_mask) & (vol_old > 0), frac, 0.0), 0.0, 1.0)
    plan = transfer_plan(c.topology, topo, pos, radii, c.spec)
    frac_new, _ = remap_invaded_fraction(plan, frac, vol_old, np.asarray(geom.pore_volume))
    offset = float(st.invaded_volume) - float(np.sum(np.where(state == tr.INVADED, vol_old, 0.0)))
    st_new = _state_from_fractions(net, np.asarray(frac_new), st, offset)
    return topo, geom, net, st_new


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
    nb = np.asarray(inv.neighbors)
    nb_inv = (nb >= 0) & invaded[np.clip(nb, 0, p - 1)]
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


def _pay_volume_change(st: fi.FlowState, old_vol, new_vol, rate):
    """Keep Σ v + Σ_invaded V = Q t after the pore volumes change (module docstring, step 4).

    Growth ΔV_inv > 0 of the invaded pores is taken from the front pores in proportion to
    their invaded volume; what they cannot give is filled by the next injected fluid: the
    clock advances by (remainder)/Q with nothing else moving. A shrinkage is pushed into
    the fronts' free room; what does not fit is returned as ``excess`` (kept in the ledger
    and reported: the volume check then shows it). Returns (state, paid by injection, excess).
    """
    state = np.asarray(st.pore_state)
    invaded = state == tr.INVADED
    d_inv = float(np.sum(np.where(invaded, new_vol - old_vol, 0.0)))
    v = np.asarray(st.front_volume).copy()
    front = state == tr.FRONT
    from_injection, excess = 0.0, 0.0
    if d_inv > 0:
        avail = float(np.sum(np.where(front, np.maximum(v, 0.0), 0.0)))
        take = min(d_inv, avail)
        if avail > 0:
            v = np.where(front, v - np.maximum(v, 0.0) * (take / avail), v)
        from_injection = d_inv - take
    elif d_inv < 0:
        room = np.where(front, np.maximum(new_vol - v, 0.0), 0.0)
        give = min(-d_inv, float(room.sum()))
        if room.sum() > 0:
            v = v + room * (give / room.sum())
        excess = -d_inv - give
    invaded_volume = float(np.sum(np.where(invaded, new_vol, 0.0))) + excess
    dt = from_injection / float(rate)
    st = fi.FlowState(**{**st.__dict__, "front_volume": jnp.asarray(v),
                         "invaded_volume": jnp.asarray(invaded_volume),
                         "time": st.time + dt, "injected_volume": st.injected_volume + from_injection})
    return st, from_injection, excess


# --------------------------------------------------------------------------------------
# init and the step


def init_coupled(packing, fluid: fi.FluidProperties, material: GrainMaterial | None = None,
                 options: CouplingOptions = CouplingOptions()) -> Coupled:
    """A coupled run at rest on ``packing``: DEM state, network, tables, flow state."""
    require_x64()
    scene = packing.scene
    material = (GrainMaterial() if material is None else material).as_arrays()
    grains = packing.grains()
    dem = dyn.dem_for_scene(scene, packing.n_grains, n_parked=0)
    dt = dyn.default_time_step(grains, material)
    gstate = dyn.init_state(dem, packing.positions, grains, material)
    spec = network_spec(scene, packing.n_grains)
    pos = np.asarray(packing.positions)
    topo = triangulate(pos, packing.radii, spec)
    geom = network_geometry(topo, pos, packing.radii, spec)
    net = flow_network(topo, geom, pos, packing.radii, spec)
    tables = fi.pore_tables(net, fluid, options.flow)
    st = fi.init_flow(net)
    return Coupled(scene=scene, material=material, fluid=fluid, dem=dem, grains=grains, dt=dt, spec=spec,
                   topology=topo, geometry=geom, net=net, tables=tables, grain_state=gstate, flow=st,
                   pore_pressure=jnp.zeros(net.n_pores), initial_positions=pos.copy())


def coupled_step(c: Coupled, options: CouplingOptions):
    """One coupling step (module docstring). Returns (c, flow record, relax result or None).

    Wall time per piece accumulates in ``c.timings`` (flow, forces, relax, geometry,
    retriangulation, tables) [s]."""
    t = _time.perf_counter()
    st, rec = fi.flow_chunk(c.net, c.tables, c.fluid, c.flow, n_steps=options.max_flow_steps,
                            options=options.flow, max_invaded=c.flow.n_invaded + options.invasions_per_step)
    jax.block_until_ready(st)
    t = c._tick("flow", t)
    c.flow = st
    c.pore_pressure = grain_facing_pressure(c.net, c.tables, st, c.pore_pressure)
    c.step += 1
    if options.frozen or int(st.status) != fi.RUNNING:
        return c, rec, None
    pos = c.grain_state.position
    force = pressure_forces(c.topology, None, c.pore_pressure, c.spec, positions=pos, radii=c.grains.radius)
    t = c._tick("forces", t)
    gstate, res = dyn.relax(c.dem, c.grain_state, c.grains, c.material, c.dt, tolerance=options.relax_tolerance,
                            max_steps=max(options.max_relax_steps, 1), chunk=options.relax_chunk,
                            external_force=force, check_dt=False)
    if res.outcome == dyn.RelaxOutcome.FAILED:
        raise SimulationError(f"grain relaxation failed at coupling step {c.step}: {res.message}")
    c.grain_state = gstate
    c.relax_steps = res.steps
    t = c._tick("relax", t)
    new_pos = np.asarray(gstate.position)
    radii = np.asarray(c.grains.radius)
    old_vol = np.asarray(c.net.pore_volume)
    geom_here = network_geometry(c.topology, new_pos, radii, c.spec)
    net_here = flow_network(c.topology, geom_here, new_pos, radii, c.spec)
    st, paid, excess = _pay_volume_change(c.flow, old_vol, np.asarray(net_here.pore_volume),
                                          c.fluid.injection_rate)
    c.topology, c.geometry, c.net, c.flow = c.topology, geom_here, net_here, st
    c.cavity_fill_volume += paid
    c.excess_volume += excess
    t = c._tick("geometry", t)
    if bool(needs_retriangulation(c.topology, geom_here, new_pos, c.grains.radius, c.spec)):
        topo, geom, net, st = _rebuild_network(c, new_pos)
        c.retriangulations += 1
        c.pore_pressure = _remap_pressure(c, topo, new_pos)
        c.topology, c.geometry, c.net, c.flow = topo, geom, net, st
        t = c._tick("retriangulation", t)
    c.tables = fi.pore_tables(c.net, c.fluid, options.flow)
    jax.block_until_ready(c.tables)
    c._tick("tables", t)
    return c, rec, res


def simulate(packing, fluid: fi.FluidProperties, material: GrainMaterial | None = None,
             options: CouplingOptions = CouplingOptions(), *, progress=None, state: Coupled | None = None,
             checkpoint=None) -> SimulationResult:
    """Run the coupled model to breakthrough (host loop; module docstring).

    ``progress(c)`` is called after every coupling step; ``checkpoint(c)`` too (the caller
    decides when to write one, :func:`jwet.io.save_checkpoint`). ``state`` continues a run.
    """
    c = init_coupled(packing, fluid, material, options) if state is None else state
    rows = {k: [] for k in ("time", "inlet_pressure", "n_invaded", "relax_steps", "unbalanced_ratio",
                            "max_displacement", "volume_error")}
    meas = {k: [] for k in ("measure_step", "measure_time", "phi_outside", "cavity_radius", "tau_max",
                            "pressure_grains", "contact_number", "positions")}
    pore_states, flow_t, flow_p, ev_t, ev_k = [], [], [], [], []
    t0 = _time.perf_counter()

    def measure():
        m = measures(c)
        meas["measure_step"].append(c.step)
        meas["measure_time"].append(float(c.flow.time))
        meas["phi_outside"].append(m["phi_outside"])
        meas["cavity_radius"].append(m["cavity_radius"])
        meas["tau_max"].append(m["tau_max"])
        meas["pressure_grains"].append(m["pressure"])
        meas["contact_number"].append(m["contact_number"])
        meas["positions"].append(np.asarray(c.grain_state.position))
        pore_states.append(np.asarray(c.flow.pore_state))

    measure()
    status = "running"
    while c.step < options.max_coupling_steps:
        c, rec, res = coupled_step(c, options)
        n, e = int(rec.n_records), int(rec.n_events)
        flow_t.append(np.asarray(rec.time)[:n])
        flow_p.append(np.asarray(rec.inlet_pressure)[:n])
        ev_t.append(np.asarray(rec.event_time)[:e])
        ev_k.append(np.asarray(rec.event_kind)[:e])
        disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1).max()
        rows["time"].append(float(c.flow.time))
        rows["inlet_pressure"].append(float(c.flow.inlet_pressure))
        rows["n_invaded"].append(int(c.flow.n_invaded))
        rows["relax_steps"].append(0 if res is None else res.steps)
        rows["unbalanced_ratio"].append(np.nan if res is None else res.unbalanced_ratio)
        rows["max_displacement"].append(float(disp))
        rows["volume_error"].append(float(c.flow.volume_error()))
        if progress is not None:
            progress(c)
        if checkpoint is not None:
            checkpoint(c)
        fstat = int(c.flow.status)
        if fstat == fi.BREAKTHROUGH:
            status = "breakthrough"
            break
        if fstat == fi.FAILED:
            measure()
            raise SimulationError(f"two-phase flow failed at coupling step {c.step}: "
                                  f"{fi.describe_error(int(c.flow.error))}")
        if c.step % options.measure_every == 0:
            measure()
    else:
        status = "coupling-step cap reached"
    measure()
    cat = lambda v: np.concatenate(v) if v else np.zeros(0)  # noqa: E731
    return SimulationResult(**{k: np.asarray(v) for k, v in rows.items()},
                            **{k: np.asarray(v) for k, v in meas.items()}, pore_states=pore_states,
                            flow_time=cat(flow_t), flow_inlet_pressure=cat(flow_p), event_time=cat(ev_t),
                            event_kind=cat(ev_k), status=status, wall_time=_time.perf_counter() - t0, final=c)


def with_options(options: CouplingOptions, **changes) -> CouplingOptions:
    return dataclasses.replace(options, **changes)

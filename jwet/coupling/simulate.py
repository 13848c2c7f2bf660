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
model exactly.

The modules, one concept each: :mod:`.options` (options, error), :mod:`.state` (the
:class:`CoupledState` pytree, the static :class:`System`, initial states), :mod:`.step`
(one coupling step of 1..B members), :mod:`.follow` (the network follows the grains),
:mod:`.gather` (network-to-flow arrays, jitted), :mod:`.ledger` (the volume ledger,
jitted), :mod:`.remesh` (re-triangulation and remap, host), :mod:`.record` (what a run
records; :class:`SaveAt`), :mod:`.measures` (the default save function), :mod:`.regimes`
(classifier inputs), :mod:`.sharding` (the batch axis over devices), :mod:`.checkpoint`.
This module is the run loop, one for 1..B members (:func:`simulate` is the loop with
B = 1), and the public names of the coupling.
"""

from __future__ import annotations

import dataclasses
import time as _time

import jax.numpy as jnp

from jwet.coupling.measures import cavity_radius, measures
from jwet.coupling.options import MAX_REBUILDS_PER_STEP, CouplingOptions, SimulationError
from jwet.coupling.record import Recorder, SaveAt, SimulationResult
from jwet.coupling.regimes import CAVITY_GROWTH, regime_evidence, regime_thresholds
from jwet.coupling.state import (Coupled, CoupledState, CouplingError, System, init_coupled, init_padded,
                                 init_shared)
from jwet.coupling.step import coupled_step, grain_facing_pressure
from jwet.coupling.follow import reachable_pores
from jwet.flow import interface as fi
from jwet.params import GrainMaterial
from jwet.status import RunStatus

__all__ = ["CAVITY_GROWTH", "MAX_REBUILDS_PER_STEP", "Coupled", "CoupledState", "CouplingError", "CouplingOptions",
           "SaveAt", "SimulationError", "SimulationResult", "System", "cavity_radius", "coupled_step",
           "grain_facing_pressure", "init_coupled", "init_padded", "init_shared", "measures", "reachable_pores",
           "regime_evidence", "regime_thresholds", "run_members", "simulate", "simulate_batch"]


def default_save(options: CouplingOptions) -> SaveAt:
    """Measures (:func:`measures`) every ``options.measure_every`` coupling steps, with snapshots."""
    return SaveAt(every=options.measure_every, fn=measures)


def _added(a: dict, b: dict) -> dict:
    return {k: a.get(k, 0.0) + b.get(k, 0.0) for k in {**a, **b}}


def _continued(c: Coupled) -> Coupled:
    """A member at a state that ended by the step cap or a stop (a checkpoint of a finished
    leg) runs on: its status goes back to RUNNING (a breakthrough or a failure stays)."""
    if c.status in (RunStatus.STEP_CAP, RunStatus.STOPPED):
        return c.with_state(dataclasses.replace(c.state, status=jnp.int32(int(RunStatus.RUNNING))))
    return c


def run_members(members: list[Coupled], options: CouplingOptions, *, save: SaveAt | None = None, progress=None,
                checkpoint=None, stop=None, throw: bool = False, shard: bool = True) -> list[SimulationResult]:
    """The run loop of 1..B members of one :class:`System` (module docstring of :mod:`.step`).

    Every step takes the running members (status RUNNING, under ``max_coupling_steps``)
    through :func:`coupled_step`; a member that stops (breakthrough, or a failure of its
    flow, its grains or its network: its status and reason say which) keeps its state and
    reports; the others go on. A batch (B > 1) keeps every member as a lane of one stacked
    program: the finished ones are masked (``coupled_step(..., active=)``: their state is
    carried unchanged, a stopped status never goes back), so that the batch's shape, and
    its compiled program, stay the same while its members finish. ``stop()``, checked between steps, ends every running
    member (STOPPED); ``progress(c)`` and ``checkpoint(c)`` are called for each member
    after each of its steps. An exception of the step as a whole ends every running member
    (FAILED). ``throw=True`` raises at the first failure instead (a single member: the
    layer's own exception; in a batch :class:`SimulationError` naming the member).
    ``shard``: the batch axis over the devices JAX sees where B is a multiple of their count.
    """
    save = default_save(options) if save is None else save
    system = members[0].system
    members = [_continued(m) for m in members]
    recs = [Recorder(m, save) for m in members]
    capacity = None
    t0 = _time.perf_counter()
    while True:
        live = [i for i, r in enumerate(recs) if r.status is RunStatus.RUNNING and r.c.step < options.max_coupling_steps]
        if not live:
            break
        if stop is not None and stop():
            for i in live:
                recs[i].finish(RunStatus.STOPPED, f"stopped from outside after {recs[i].c.step} coupling steps")
            break
        try:
            if len(recs) == 1:
                steps, capacity = coupled_step(system, [recs[0].c.state], options, capacity, shard=shard)
            else:       # every member a lane of the one batched program; the finished ones masked
                lanes = [i in live for i in range(len(recs))]
                steps, capacity = coupled_step(system, [r.c.state for r in recs], options, capacity, shard=shard,
                                               active=lanes)
                steps = [steps[i] for i in live]
        except (SimulationError, ValueError) as err:
            if throw:
                raise
            reason = str(err) if isinstance(err, SimulationError) else f"{type(err).__name__}: {err}"
            for i in live:
                recs[i].finish(RunStatus.FAILED, reason)
            break
        for i, s in zip(live, steps):
            r = recs[i]
            r.c = Coupled(system, s.state, _added(r.c.timings, s.times))
            r.recorded_flow(s.record)
            r.recorded_step(s.reason)
            if throw and r.status is RunStatus.FAILED:
                if len(members) == 1:
                    raise s.error if s.error is not None else SimulationError(r.reason)
                raise SimulationError(f"batch member {i}: {r.reason}") from s.error
            if progress is not None:
                progress(r.c)
            if checkpoint is not None:
                checkpoint(r.c)
    wall = _time.perf_counter() - t0
    return [r.result(wall) for r in recs]


def simulate(packing, fluid: fi.FluidProperties, material: GrainMaterial | None = None,
             options: CouplingOptions = CouplingOptions(), *, progress=None, state: Coupled | None = None,
             checkpoint=None, stop=None, throw: bool = True, save: SaveAt | None = None) -> SimulationResult:
    """Run the coupled model to breakthrough: :func:`run_members` with one member.

    ``progress(c)`` is called after every coupling step; ``checkpoint(c)`` too (the caller
    decides when to write one, :func:`jwet.io.save_checkpoint`). ``state`` continues a run.
    ``stop()``, checked between coupling steps, ends the run early when it returns True: the
    result then holds every completed step and its ``status`` is ``RunStatus.STOPPED``
    (``jwet run`` asks for it on SIGINT or SIGTERM, so that a long run stopped by hand still
    writes its record, figures and checkpoint).
    When the flow or the grains fail: ``throw=True`` raises :class:`SimulationError`;
    ``throw=False`` returns the record of the steps done with ``status`` FAILED and the
    ``reason`` (what ``jwet run`` does, so that a failed run still writes its record).
    ``save``: what is measured and when (:class:`SaveAt`; default :func:`default_save`).
    """
    c = init_coupled(packing, fluid, material, options) if state is None else state
    return run_members([c], options, save=save, progress=progress, checkpoint=checkpoint, stop=stop,
                       throw=throw)[0]


def simulate_batch(packing, fluids: fi.FluidProperties, material: "GrainMaterial | Sequence[GrainMaterial] | None" = None,
                   options: CouplingOptions = CouplingOptions(), *, progress=None,
                   throw: bool = False, save: SaveAt | None = None, stop=None,
                   shard: bool = True) -> list[SimulationResult]:
    """Several members in one batched run: a stacked :class:`FluidProperties` (e.g. a θ sweep)
    on one ``packing``, or one packing per member (a sequence: e.g. a θ × φ0 sweep, padded
    to one size by :func:`init_padded`); ``material`` one :class:`GrainMaterial` for all or
    a sequence, one per member (e.g. a μ or G sweep; the relaxation stacks them).

    The flow advance of all running members is one vmapped ``flow_chunk``, their relaxation
    one :func:`jwet.grains.batch.batch_relax` (per-member stopping, one shared neighbour
    capacity and time step), the batch axis sharded over the devices when B is a multiple
    of their count (:mod:`.sharding`); the network follow-up runs member by member. A
    member that stops (breakthrough, or a failure of its flow, its grains or its network:
    its ``status`` says which) keeps its state and reports; the others go on. Returns one
    :class:`SimulationResult` per member. ``throw=True`` raises :class:`SimulationError`
    at the first member that fails instead (default: report).
    """
    if isinstance(packing, (list, tuple)):
        members = init_padded(list(packing), fluids, material, options)
    else:
        members = init_shared(packing, fluids, material, options)
    return run_members(members, options, save=save, progress=progress, stop=stop, throw=throw, shard=shard)

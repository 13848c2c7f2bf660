"""What a coupled run records: the per-step rows, the flow series and events, and the
measures taken by a save function every few steps (in the spirit of diffrax's ``SaveAt``).

:class:`SaveAt` says when to measure (every ``every`` coupling steps, and the final state)
and with what: ``fn(c) -> dict`` of a :class:`jwet.coupling.state.Coupled` (default
:func:`jwet.coupling.measures.measures`; ``fn=None`` records no measures, so that the
measure arrays of the result are empty). The recorder reads the state and never changes it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp
import numpy as np

from jwet.flow import interface as fi
from jwet.status import RunStatus, settle


@dataclass(frozen=True)
class SaveAt:
    """When and what a run measures: ``fn(c)`` every ``every`` coupling steps and at the end.

    ``fn`` returns {tau_max, pressure, contact_number, phi_outside, phi_invaded,
    cavity_radius, cavity_area} (:func:`jwet.coupling.measures.measures`); None: no measures."""

    every: int = 5
    fn: Callable | None = None
    snapshots: bool = True      #: positions, pore states and pore triangles with each measure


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
    final: object
    event_pore: np.ndarray = None
    event_pressure: np.ndarray = None
    reason: str = ""


class Recorder:
    """The records of one member of a run (``c``: its :class:`~jwet.coupling.state.Coupled`,
    replaced by the loop after every step; ``status``/``reason``: how it ended)."""

    def __init__(self, c, save: SaveAt):
        self.c = c
        self.save = save
        self.measure_every = save.every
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
        if self.save.fn is None:
            return
        m = self.save.fn(c)
        for k, v in (("measure_step", c.step), ("measure_time", float(c.flow.time)),
                     ("phi_outside", m["phi_outside"]), ("phi_invaded", m["phi_invaded"]),
                     ("cavity_radius", m["cavity_radius"]), ("cavity_area", m["cavity_area"]),
                     ("tau_max", m["tau_max"]), ("pressure_grains", m["pressure"]),
                     ("contact_number", m["contact_number"]), ("positions", np.asarray(c.grain_state.position))):
            self.meas[k].append(v)
        if self.save.snapshots:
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

    def recorded_step(self, reason: str = ""):
        """The row of the step just taken (``self.c``); ``reason``: why the member failed in it."""
        c = self.c
        disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1).max()
        self.rows["time"].append(float(c.flow.time))
        self.rows["inlet_pressure"].append(float(c.flow.inlet_pressure))
        self.rows["n_invaded"].append(int(c.flow.n_invaded))
        self.rows["relax_steps"].append(c.relax_steps)
        self.rows["unbalanced_ratio"].append(float(c.grain_state.unbalanced_ratio))
        self.rows["max_displacement"].append(float(disp))
        self.rows["volume_error"].append(float(c.flow.volume_error()))
        status = RunStatus(int(c.state.status))
        if status is RunStatus.BREAKTHROUGH:
            self.finish(RunStatus.BREAKTHROUGH, f"breakthrough at coupling step {c.step}")
        elif status is RunStatus.FAILED:
            self.finish(RunStatus.FAILED, reason or f"two-phase flow failed at coupling step {c.step}: "
                                                    f"{fi.describe_error(int(c.flow.error))}")
        elif c.step % self.measure_every == 0:
            self.measure()

    def finish(self, status: RunStatus, reason: str) -> None:
        """End the run with ``status`` (a finished status never goes back: the first wins)."""
        if self.status is RunStatus.RUNNING:
            self.status, self.reason = settle(self.status, status), reason
            self.c = self.c.with_state(dataclasses.replace(self.c.state, status=jnp.int32(int(self.status))))

    def result(self, wall) -> SimulationResult:
        if self.save.fn is not None and (not self.meas["measure_step"] or self.meas["measure_step"][-1] != self.c.step):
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

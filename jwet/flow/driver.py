"""Host driver of the moving-capacitor dynamics: jitted chunks, checks between them.

:func:`run_interface` runs :func:`jwet.flow.interface.flow_chunk` until breakthrough, a
failure or a step cap, appends each chunk's records on the host, reports progress through
a callback, and raises :class:`FlowError` with a readable message when the method cannot
go on (a fully trapped front, a singular pressure system, no next event). With
``throw=False`` the failed :class:`FlowResult` is returned instead, its
``status``/``error`` telling what happened. :func:`run_interface_batch` runs a stack of
:class:`~jwet.flow.interface.FluidProperties` (e.g. several θ) with one vmapped chunk per
call; a failing member stops alone and reports, the others go on (``throw=False``, the
default of a batch), or the driver raises naming the member (``throw=True``).

Where ``throw`` acts: on the host, between jitted chunks. Inside a chunk (``flow_chunk``
under ``jit`` or ``vmap``) nothing raises: a failure sets its bit
(:class:`jwet.flow.status.FlowError`) and freezes that member's state, and the host reads
it after the chunk. This is the vmap caveat of equinox's ``error_if``: under ``vmap`` one
member's error cannot stop only that member by raising, hence the batch default.
"""

from __future__ import annotations

import functools
import time as _time
from dataclasses import dataclass, field

import jax
import numpy as np

from jwet.config import require_x64
from jwet.flow import interface as fi
from jwet.flow.tables import initial_tables


class FlowError(RuntimeError):
    """The two-phase dynamics cannot go on (message from the error bits)."""


@dataclass
class FlowResult:
    """Records of a run (host numpy arrays, SI units).

    Step series (n_steps,): ``time``, ``inlet_pressure``, ``injected_volume``,
    ``front_volume``, ``invaded_volume``, ``n_invaded``, ``n_front``, ``solves``.
    Events (n_events,): ``event_time``, ``event_pore``, ``event_kind``
    (:data:`jwet.flow.interface.EVENT_NAMES`), ``event_pressure``.
    ``invasion_time`` (P,) [s] (inf: not invaded) gives the pattern at any time;
    ``final`` is the last :class:`~jwet.flow.interface.FlowState` (numpy leaves);
    ``status``/``error`` as in :mod:`jwet.flow.interface`; ``wall_time`` and
    ``compile_time`` [s] (the first chunk's time minus the second's per step, estimated).
    """

    time: np.ndarray
    inlet_pressure: np.ndarray
    injected_volume: np.ndarray
    front_volume: np.ndarray
    invaded_volume: np.ndarray
    n_invaded: np.ndarray
    n_front: np.ndarray
    solves: np.ndarray
    event_time: np.ndarray
    event_pore: np.ndarray
    event_kind: np.ndarray
    event_pressure: np.ndarray
    invasion_time: np.ndarray
    final: fi.FlowState
    status: int
    error: int
    wall_time: float = 0.0
    chunk_times: list = field(default_factory=list)

    @property
    def status_name(self) -> str:
        return fi.STATUS_NAMES[self.status]

    @property
    def message(self) -> str:
        return f"{self.status_name}: {fi.describe_error(self.error)}"

    def volume_error(self) -> float:
        """Relative fluid-volume error at the end: (Σ v + invaded − Q t)/(Q t)."""
        return float(self.final.volume_error())

    def invaded_at(self, t: float) -> np.ndarray:
        """(P,) bool, the pores invaded by time t."""
        return self.invasion_time <= t

    def events_of(self, kind: int) -> np.ndarray:
        return np.flatnonzero(self.event_kind == kind)


_STEP_FIELDS = ("time", "inlet_pressure", "injected_volume", "front_volume", "invaded_volume", "n_invaded",
                "n_front", "solves")
_EVENT_FIELDS = ("event_time", "event_pore", "event_kind", "event_pressure")


def _append(store, rec):
    n, e = int(rec.n_records), min(int(rec.n_events), rec.event_pore.shape[0])
    for f in _STEP_FIELDS:
        store[f].append(np.asarray(getattr(rec, f))[:n])
    for f in _EVENT_FIELDS:
        store[f].append(np.asarray(getattr(rec, f))[:e])


def _result(store, st, wall, chunk_times) -> FlowResult:
    cat = {f: np.concatenate(v) if v else np.zeros(0) for f, v in store.items()}
    final = jax.tree.map(np.asarray, st)
    return FlowResult(**cat, invasion_time=np.asarray(st.invasion_time), final=final, status=int(st.status),
                      error=int(st.error), wall_time=wall, chunk_times=chunk_times)


def _failure(res: FlowResult) -> str:
    """The one-line message of a FAILED result: the layer, where it stopped, its error bits."""
    from jwet.errors import failure_line
    from jwet.flow.status import FlowError as Bits

    return failure_line("two-phase flow", res.error, Bits, fi.ERROR_NAMES,
                        f"at t = {float(res.final.time):.4g} s after {int(res.final.n_steps)} steps "
                        f"({int(res.final.n_invaded)} pores invaded)")


def run_interface(net: fi.FlowNetwork, fluid: fi.FluidProperties, options: fi.FlowOptions = fi.FlowOptions(), *,
                  state: fi.FlowState | None = None, max_steps: int = 100_000, chunk_steps: int = 128,
                  progress=None, throw: bool = True, raise_on_error: bool | None = None) -> FlowResult:
    """Run the dynamics on a rigid network to breakthrough (host loop over jitted chunks).

    Args:
      net: :class:`~jwet.flow.interface.FlowNetwork`
        (``jwet.coupling.rigid_network.rigid_flow_network``).
      fluid: :class:`~jwet.flow.interface.FluidProperties` (θ in degrees).
      options: static :class:`~jwet.flow.interface.FlowOptions`.
      state: a state to continue from (default :func:`~jwet.flow.interface.init_flow`).
      max_steps: cap on the steps (status ``MAX_STEPS`` when reached).
      chunk_steps: steps per jitted chunk (the host checks status between chunks).
      progress: callable(state) called after each chunk, or None.
      throw: raise :class:`FlowError` on a failed run (default), one line naming the layer
        and the error bits; ``False`` returns the result, ``status`` FAILED and ``error``
        the bits (:class:`jwet.flow.status.FlowError`).
      raise_on_error: the former name of ``throw`` (wins when given).
    """
    require_x64()
    throw = throw if raise_on_error is None else raise_on_error
    tables = initial_tables(net, fluid, options)
    st = fi.init_flow(net) if state is None else state
    store = {f: [] for f in _STEP_FIELDS + _EVENT_FIELDS}
    t0 = _time.perf_counter()
    chunk_times = []
    capacity = None
    while int(st.status) == fi.RUNNING and int(st.n_steps) < max_steps:
        tc = _time.perf_counter()
        st, rec, capacity = fi.with_event_room(
            lambda cap, st=st: fi.flow_chunk(net, tables, fluid, st, n_steps=chunk_steps, event_capacity=cap,
                                             options=options), chunk_steps, capacity)
        jax.block_until_ready(st)
        chunk_times.append(_time.perf_counter() - tc)
        _append(store, rec)
        if progress is not None:
            progress(st)
    if int(st.status) == fi.RUNNING:
        st = fi.FlowState(**{**st.__dict__, "status": jax.numpy.int32(fi.MAX_STEPS)})
    res = _result(store, st, _time.perf_counter() - t0, chunk_times)
    if throw and res.status == fi.FAILED:
        raise FlowError(_failure(res))
    return res


def member_tables(net: fi.FlowNetwork, fluids: fi.FluidProperties, options: fi.FlowOptions) -> fi.PoreTables:
    """The capillary tables of stacked members (a leading member axis on every leaf of
    ``fluids``), one ``vmap`` of :func:`~jwet.flow.interface.pore_tables` over the members.

    The tables do not depend on how they are compiled (standalone ``jit``, ``vmap`` over θ,
    ``lax.map``: every entry agrees to 1e-12 relative, tests/flow/test_interface.py,
    ``test_threshold_table_vmap_over_theta`` and ``test_capacitor_volume_vmap_over_theta``),
    so a batch of members equals the members run one by one (docs/capillary.md,
    "Compile-path independence").
    """
    return _member_tables_jit(net, fluids, options)


@functools.partial(jax.jit, static_argnames=("options",))
def _member_tables_jit(net, fluids, options):
    return jax.vmap(lambda f: fi.pore_tables(net, f, options))(fluids)


def stack_fluids(fluids) -> fi.FluidProperties:
    """Stack a list of :class:`FluidProperties` along a new leading axis (for vmap)."""
    return jax.tree.map(lambda *xs: jax.numpy.stack(xs), *fluids)


@functools.lru_cache(maxsize=None)
def _batched_chunk(chunk_steps: int, options: fi.FlowOptions, event_capacity: int | None = None):
    """One jitted, vmapped flow chunk per (chunk size, options, event capacity): compiled once per shape."""
    return jax.jit(jax.vmap(lambda net, tb, fl, s: fi.flow_chunk(net, tb, fl, s, n_steps=chunk_steps,
                                                                 event_capacity=event_capacity, options=options),
                            in_axes=(None, 0, 0, 0)))


def run_interface_batch(net: fi.FlowNetwork, fluids: fi.FluidProperties, options: fi.FlowOptions = fi.FlowOptions(),
                        *, max_steps: int = 100_000, chunk_steps: int = 128, progress=None,
                        throw: bool = False) -> list[FlowResult]:
    """Several members (a stacked :class:`FluidProperties`, e.g. over θ) on one network in
    one vmapped chunk per call. Members that stop keep their state (the chunk's loop runs
    until every member stops or fills its chunk).

    ``throw=False`` (default): nothing is raised; each member's result carries its own
    status and error bits, and a failed member does not change the others (they run on to
    their own end, equal to their runs alone). ``throw=True``: :class:`FlowError` after the
    chunk in which a member first fails, naming the member (``batch member i: …``).
    """
    require_x64()
    n = int(np.shape(fluids.contact_angle)[0])
    tables = member_tables(net, fluids, options)
    st = jax.vmap(lambda _: fi.init_flow(net))(np.arange(n))
    capacity = None
    stores = [{f: [] for f in _STEP_FIELDS + _EVENT_FIELDS} for _ in range(n)]
    t0 = _time.perf_counter()
    chunk_times = []
    while True:
        status = np.asarray(st.status)
        steps = np.asarray(st.n_steps)
        if not np.any((status == fi.RUNNING) & (steps < max_steps)):
            break
        tc = _time.perf_counter()
        st, rec, capacity = fi.with_event_room(
            lambda cap, st=st: _batched_chunk(chunk_steps, options, cap)(net, tables, fluids, st), chunk_steps, capacity)
        jax.block_until_ready(st)
        chunk_times.append(_time.perf_counter() - tc)
        for i in range(n):
            _append(stores[i], jax.tree.map(lambda a, i=i: a[i], rec))
        if progress is not None:
            progress(st)
        failed = np.flatnonzero(np.asarray(st.status) == fi.FAILED)
        if throw and failed.size:
            i = int(failed[0])
            res = _result(stores[i], jax.tree.map(lambda a, i=i: a[i], st), _time.perf_counter() - t0, chunk_times)
            raise FlowError(f"batch member {i}: {_failure(res)}")
    wall = _time.perf_counter() - t0
    out = []
    for i in range(n):
        si = jax.tree.map(lambda a, i=i: a[i], st)
        if int(si.status) == fi.RUNNING:
            si = fi.FlowState(**{**si.__dict__, "status": jax.numpy.int32(fi.MAX_STEPS)})
        out.append(_result(stores[i], si, wall, chunk_times))
    return out

"""A sweep, run: the members in batches, one batched call each, written as they finish.

:func:`sweep` expands the grid (:mod:`jwet.sweep.grid`), cuts the members, in grid order,
into batches of ``batch_size``, and runs each batch in one call of the batch engine
(:func:`jwet.sweep.engine.run_members`: one vmapped flow advance and one batched relaxation
per coupling step for all its running members; each member stops at its own breakthrough
or at the step cap and reports its own status). After each batch the sweep file is
rewritten (atomically) with the batch's members: a resume (the same call again) skips every
finished member and reruns a batch that was interrupted. The batches do not depend on how
many processes share the sweep (:mod:`jwet.sweep.distributed` gives each process whole
batches), so a member's run is the same in a resumed, a split and a straight sweep.

Choices (docs/sweeps.md): one DEM time step per batch, ``options.time_step`` or else
0.2 T_R of the smallest grain of the batch's members and materials (the rule of
:func:`jwet.coupling.simulate.init_padded`), written into each member's options so that
its run.h5 reruns it; packings made once per (φ0, seed), with the paper's material, and
kept in ``<out>/packings/`` so that a resume does not repack; Q from Ca* on the scene
(:func:`jwet.flow.interface.rate_for_capillary_number`), the paper's fluids otherwise.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from jwet.sweep import file as sf
from jwet.sweep.grid import MemberSpec, SweepGrid, load_grid
from jwet.validate import InputError


class SweepEvent(NamedTuple):
    """What a progress callback of :func:`sweep` receives, after every coupling step of a
    member (``step`` >= 1) and at the end of each batch (``step`` = -1, ``member`` = -1).

    ``member`` is the member's index in the grid, ``done`` the members finished so far
    (all batches), ``total`` the members of this process."""

    batch: int
    n_batches: int
    member: int
    step: int
    n_invaded: int
    done: int
    total: int


@dataclass
class SweepOutcome:
    """What :func:`sweep` did: the file it wrote, the stacked statuses (grid order; 0: not
    run, in another process's part), the members it ran now and those it found finished."""

    path: Path
    status: np.ndarray
    steps_done: np.ndarray
    ran: list = field(default_factory=list)
    resumed: list = field(default_factory=list)
    wall_time: float = 0.0


def sweep_id(grid: SweepGrid) -> str:
    """A name of the sweep that every process computes alike: a hash of its grid."""
    from jwet import io

    return hashlib.sha1(io.to_json(grid.to_dict()).encode()).hexdigest()[:16]


def batches_of(grid: SweepGrid) -> list[list[MemberSpec]]:
    """The members in grid order, cut into batches of ``grid.batch_size``."""
    specs = grid.members()
    return [specs[i:i + grid.batch_size] for i in range(0, len(specs), grid.batch_size)]


def packing_path(out: Path, spec: MemberSpec) -> Path:
    return Path(out) / "packings" / f"phi{spec.phi0:.4f}_seed{spec.seed}.h5"


def packing_for(grid: SweepGrid, spec: MemberSpec, out: Path, say=None):
    """The packing of ``spec``'s (φ0, seed): read from the sweep's cache, or made and cached.
    A cached file of another scene or φ0 is refused (one line)."""
    from jwet import io

    p = packing_path(out, spec)
    if p.exists():
        pk = io.load_packing(p, source="cached packing")
        if pk.scene.to_dict() != grid.scene.to_dict() or abs(pk.phi0 - spec.phi0) > 1e-9 or pk.seed != spec.seed:
            raise InputError(f"cached packing {str(p)!r} is not the sweep's (scene {pk.scene.name!r}, phi0 {pk.phi0}, "
                             f"seed {pk.seed}): remove it or choose another --out")
        return pk
    from jwet.grains.packing import pack

    if say:
        say(f"packing phi0 = {spec.phi0:g} (seed {spec.seed}) ...")
    pk = pack(grid.scene, spec.phi0, seed=spec.seed)
    io.save_packing(p, pk)
    return pk


def _material(spec: MemberSpec):
    from jwet.params import GrainMaterial

    return GrainMaterial(friction=spec.friction, shear_modulus=spec.shear_modulus)


def _resume_state(target: Path, grid: SweepGrid, sid: str, n: int):
    """(status, steps, reasons, sources) from an earlier file of this sweep at ``target``."""
    status, steps, reasons, sources = np.zeros(n, np.int64), np.zeros(n, np.int64), [""] * n, {}
    if not target.exists():
        return status, steps, reasons, sources
    rec = sf.load(target, "earlier sweep file")
    if not rec.grid.same_runs(grid):
        raise InputError(f"{str(target)!r} holds another sweep (another grid): choose another --out, or remove it")
    if rec.grid.batch_size != grid.batch_size or rec.sweep_id != sid:
        raise InputError(f"{str(target)!r} was run with batch_size {rec.grid.batch_size}, not {grid.batch_size}: "
                         "resume with the same batch size (the batches fix each member's time step and padding)")
    for k in sf.sources_of(rec):
        status[k], steps[k] = rec.status[k], rec.steps_done[k]
    reasons = list(rec.reasons)
    return status, steps, reasons, sf.sources_of(rec)


class _Display:
    """Progress of the sweep and of the members of the running batch, on stdout: one line
    per batch, and a line of the members' coupling steps rewritten in place on a terminal
    (every 10 steps otherwise)."""

    def __init__(self, total: int, stream=None):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.total = total
        self.t0 = time.perf_counter()
        self.steps: dict = {}

    def __call__(self, ev: SweepEvent) -> None:
        if ev.member < 0:
            if self.tty:
                print(file=self.stream)
            return
        self.steps[ev.member] = (ev.step, ev.n_invaded)
        line = (f"  batch {ev.batch + 1}/{ev.n_batches} | " + " ".join(f"m{k}:{s}" for k, (s, _) in
                                                                         sorted(self.steps.items()))
                + f" steps | {ev.done}/{ev.total} members done | {time.perf_counter() - self.t0:6.0f} s")
        if self.tty:
            print("\r" + line, end="", flush=True, file=self.stream)
        elif ev.step % 10 == 0:
            print(line, flush=True, file=self.stream)

    def batch_start(self, j, n_batches, specs):
        self.steps = {}
        print(f"jwet sweep: batch {j + 1}/{n_batches}: members "
              + ", ".join(f"{s.index} (θ {s.contact_angle:g}, φ0 {s.phi0:g}, seed {s.seed}, μ {s.friction:g}, "
                          f"G {s.shear_modulus:g})" for s in specs), flush=True, file=self.stream)

    def batch_end(self, specs, status, reasons):
        from jwet.status import RunStatus

        for s in specs:
            print(f"  member {s.index}: {RunStatus(int(status[s.index])).label}"
                  + (f" ({reasons[s.index]})" if reasons[s.index] else ""), flush=True, file=self.stream)


def _member_progress(callback, j, n_batches, specs, done, total):
    """The engine's per-member callback ``f(c)`` turned into :class:`SweepEvent`s.

    The engine steps its running members together and, after each round, calls ``f`` once
    per running member in member order (:func:`jwet.coupling.simulate.run_members`); a member
    that stopped in a round is still reported in that round and absent from the next. So the
    k-th call of a round is the k-th member still running (the states themselves are new
    objects every step and carry no member index)."""
    from jwet.status import RunStatus

    track = _Rounds(live=list(range(len(specs))), stopped=set(), step=-1, pos=0)

    def f(c):
        step = _scalar(c, "step")
        if step != track.step:
            track.live = [s for s in track.live if s not in track.stopped]
            track.step, track.pos = step, 0
        if track.pos >= len(track.live):
            return
        slot = track.live[track.pos]
        track.pos += 1
        if _scalar(getattr(c, "state", None), "status") not in (int(RunStatus.RUNNING), -1):
            track.stopped.add(slot)
        callback(SweepEvent(j, n_batches, specs[slot].index, step, _scalar(getattr(c, "flow", None), "n_invaded"),
                            done(), total))
    return f


@dataclass
class _Rounds:
    """Host bookkeeping of :func:`_member_progress`: the batch slots still running, those that
    stopped in the current round, the round's step and the next slot's position in it."""

    live: list
    stopped: set
    step: int
    pos: int


def _scalar(obj, name) -> int:
    """``int(obj.name)``, or -1 where the engine's state has no such scalar."""
    try:
        return int(getattr(obj, name))
    except (AttributeError, TypeError, ValueError):
        return -1


def sweep(grid, out, *, progress: Callable[[SweepEvent], None] | None = None, verbose: bool = False,
          process_index: int = 0, process_count: int = 1) -> SweepOutcome:
    """Run the sweep ``grid`` (a :class:`SweepGrid` or a grid TOML path) into the folder ``out``.

    Writes ``out/sweep.h5`` (``out/part<p>of<P>.h5`` for process p of P, joined by
    :func:`jwet.sweep.file.merge`; :mod:`jwet.sweep.distributed`), and caches the packings
    in ``out/packings/``. Called again on the same ``out`` it resumes: finished members
    are kept, the others run. ``progress(event)`` is called after every coupling step of
    every member and at every batch's end (:class:`SweepEvent`); an exception it raises
    (e.g. KeyboardInterrupt) stops the sweep, the batches finished before it kept.
    ``verbose`` prints the progress display. Returns a :class:`SweepOutcome`.
    """
    grid = grid if isinstance(grid, SweepGrid) else load_grid(grid)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is a file; a sweep writes into a folder")
    if not (0 <= process_index < process_count):
        raise InputError(f"process index {process_index} is outside 0..{process_count - 1}")
    from jwet.config import require_x64

    require_x64()
    from jwet import io
    from jwet.flow import interface as fi
    from jwet.flow.driver import stack_fluids
    from jwet.grains import dynamics as dyn
    from jwet.grains.packing import PackingError
    from jwet.status import RunStatus
    from jwet.sweep import engine

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    sid = sweep_id(grid)
    n = grid.n_members
    target = out / ("sweep.h5" if process_count == 1 else f"part{process_index}of{process_count}.h5")
    part = None if process_count == 1 else {"index": process_index, "count": process_count}
    status, steps, reasons, sources = _resume_state(target, grid, sid, n)
    resumed = [k for k in range(n) if status[k] != 0]
    all_batches = batches_of(grid)
    mine = [(j, b) for j, b in enumerate(all_batches) if j % process_count == process_index]
    total = sum(len(b) for _, b in mine)
    display = _Display(total) if verbose else None
    say = (lambda text: print(f"jwet sweep: {text}", flush=True)) if verbose else None

    def notify(ev):
        if display is not None:
            display(ev)
        if progress is not None:
            progress(ev)

    rate = fi.rate_for_capillary_number(grid.ca, grid.scene)
    ran = []
    if not target.exists():         # the grid and statuses before the first batch ends
        sf.write(target, grid, status, steps, sources, sweep_id=sid, part=part, reasons=reasons)
    for j, batch in mine:
        todo, packings = [], []
        for s in (s for s in batch if status[s.index] == 0):
            try:
                packings.append(packing_for(grid, s, out, say))
                todo.append(s)
            except PackingError as err:      # this member reports; the batch goes on without it
                status[s.index], reasons[s.index] = int(RunStatus.FAILED), f"packing: {err}"
                ran.append(s.index)
        if not todo:
            sf.write(target, grid, status, steps, sources, sweep_id=sid, part=part, reasons=reasons)
            continue
        if display is not None:
            display.batch_start(j, len(all_batches), todo)
        materials = [_material(s) for s in todo]
        dt = grid.options.get("time_step")
        if dt is None:
            dt = min(dyn.default_time_step(pk.grains(), m.as_arrays()) for pk, m in zip(packings, materials))
        options = engine.coupling_options(**{**grid.options, "time_step": float(dt)})
        fluids = stack_fluids([fi.paper_fluids(s.contact_angle, rate) for s in todo])
        done = lambda: int(np.count_nonzero(status[[s.index for _, b in mine for s in b]]))  # noqa: E731
        tb = time.perf_counter()
        results = engine.run_members(packings, fluids, materials, options,
                                     progress=_member_progress(notify, j, len(all_batches), todo, done, total))
        wall = time.perf_counter() - tb
        with tempfile.TemporaryDirectory(dir=out, prefix=".batch-") as tmp:
            for s, pk, res in zip(todo, packings, results):
                c = res.final
                info = {"sweep_id": sid, "member": s.index, "batch": j, "batch_members": [x.index for x in todo],
                        "batch_wall_time_s": wall, "timings_s": getattr(c, "timings", {}),
                        "retriangulations": getattr(c, "retriangulations", None)}
                info.update(engine.regime_info(res, pk))
                f = io.save_simulation(Path(tmp) / f"{s.index}.h5", res, pk, info=info, options=options,
                                       run_id=f"{sid}-{s.index}")
                sources[s.index] = (str(f), "")
                status[s.index] = int(res.status)
                steps[s.index] = int(getattr(c, "step", len(res.time)))
                reasons[s.index] = str(getattr(res, "reason", ""))
            sf.write(target, grid, status, steps, sources, sweep_id=sid, part=part, reasons=reasons)
        for s in todo:
            sources[s.index] = (str(target), f"members/{s.name}")
        ran += [s.index for s in todo]
        if display is not None:
            display.batch_end(todo, status, reasons)
        notify(SweepEvent(j, len(all_batches), -1, -1, -1, done(), total))
    return SweepOutcome(path=target, status=status, steps_done=steps, ran=ran, resumed=resumed,
                        wall_time=time.perf_counter() - t0)

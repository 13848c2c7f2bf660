"""A sweep split across processes (hosts) with JAX's multi-process runtime, ``jax.distributed``.

Each process calls :func:`jax.distributed.initialize` (coordinator address, process count,
its own id; on a cluster JAX can detect them, e.g. under SLURM), then runs the batches
``j`` with ``j % process_count == process_index`` (:func:`jwet.sweep.run.sweep`: whole
batches, so a member's run does not depend on the split) on its own devices and writes its
part, ``<out>/part<p>of<P>.h5``, in the layout of a sweep file. After a barrier of the
coordination service, process 0 joins the parts into ``<out>/sweep.h5``
(:func:`jwet.sweep.file.merge`) when it can read them all (a shared folder); otherwise copy
the parts into one folder and run ``jwet sweep --merge DIR``. Command lines (docs/sweeps.md)::

    # two processes on one machine (or one per host, with the coordinator's host:port)
    jwet sweep grid.toml --out S --coordinator localhost:12345 --num-processes 2 --process-id 0 &
    jwet sweep grid.toml --out S --coordinator localhost:12345 --num-processes 2 --process-id 1
    jwet sweep --merge S          # only if process 0 could not read every part

A part file is resumable as a sweep file is: rerun the same command after an interrupt.
"""

from __future__ import annotations

from pathlib import Path

#: Seconds without a heartbeat before the runtime declares a process dead (JAX's default, 100 s,
#: killed both processes of a two-process sweep on a 2-core machine at load 23 while they compiled).
HEARTBEAT_TIMEOUT_S = 3600

#: Seconds a process waits at the barrier for the others to finish their parts.
BARRIER_TIMEOUT_S = 7 * 24 * 3600


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> tuple[int, int]:
    """``jax.distributed.initialize`` (all None: JAX's cluster detection); returns
    (process_index, process_count)."""
    import jax

    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id, heartbeat_timeout_seconds=HEARTBEAT_TIMEOUT_S)
    return jax.process_index(), jax.process_count()


def barrier(name: str, timeout_s: float = BARRIER_TIMEOUT_S) -> None:
    """Wait until every process of the runtime has reached the barrier ``name``."""
    from jax._src import distributed

    client = distributed.global_state.client
    if client is None:
        return
    client.wait_at_barrier(name, timeout_in_ms=int(timeout_s * 1000))


def part_files(out: Path, count: int) -> list[Path]:
    return [Path(out) / f"part{p}of{count}.h5" for p in range(count)]


def find_parts(out: Path) -> list[Path]:
    """The part files in ``out`` of the one process count they were written with."""
    from jwet.validate import InputError

    found = sorted(Path(out).glob("part*of*.h5"))
    counts = {p.stem.split("of")[-1] for p in found}
    if not found:
        raise InputError(f"{str(out)!r} holds no part files (part<p>of<P>.h5) to merge")
    if len(counts) != 1:
        raise InputError(f"{str(out)!r} holds parts of different process counts ({sorted(counts)}): keep one set")
    count = int(counts.pop())
    missing = [p.name for p in part_files(out, count) if not p.exists()]
    if missing:
        raise InputError(f"{str(out)!r} lacks the part file(s) {', '.join(missing)}")
    return part_files(out, count)


def sweep_distributed(grid, out, *, coordinator_address=None, num_processes=None, process_id=None,
                      progress=None, verbose=False, merge: bool = True):
    """Initialize the runtime, run this process's part of the sweep, wait for the others and
    (process 0, ``merge``) join the parts into ``out/sweep.h5``. Returns this process's
    :class:`jwet.sweep.run.SweepOutcome`, with ``path`` the merged file on process 0."""
    import jax

    from jwet.sweep import file as sf
    from jwet.sweep.run import sweep

    index, count = initialize(coordinator_address, num_processes, process_id)
    try:
        outcome = sweep(grid, out, progress=progress, verbose=verbose, process_index=index, process_count=count)
        barrier("jwet-sweep-parts-written")
        if index == 0 and merge:
            outcome.path = sf.merge(part_files(out, count), Path(out) / "sweep.h5")
        barrier("jwet-sweep-merged")
    finally:
        jax.distributed.shutdown()
    return outcome

"""``jwet sweep``: a grid of coupled runs in batched calls, into one sweep file.

    jwet sweep GRID.toml [--out DIR] [--batch-size N] [--max-steps N] [-q]
    jwet sweep GRID.toml --out DIR --coordinator HOST:PORT --num-processes P --process-id p
    jwet sweep --merge DIR

The grid file and the output folder are checked before JAX is imported (one line naming
the key, its range and the file). Rerunning the same command on the same ``--out`` resumes
the sweep: finished members are kept, an interrupted batch runs again. Exit codes
(:class:`jwet.status.ExitCode`): 0 every member of this process done (breakthrough or the
step cap); 2 refused input, or a member failed (its status and reason are in the file);
3 interrupted (SIGINT): the batches finished before it are in the file.
Registered by :func:`add_parsers` on the main parser's subparsers.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from jwet.status import ExitCode


def _plan(args):
    """The checked grid and output folder (no JAX)."""
    from jwet.sweep.grid import load_grid
    from jwet.sweep.run import _resume_state, sweep_id
    from jwet.validate import InputError, check_int

    if args.grid is None:
        raise InputError("give a grid file (jwet sweep GRID.toml) or --merge DIR")
    grid = load_grid(args.grid)
    if args.batch_size is not None:
        check_int("--batch-size", args.batch_size, 1, None, source="the command line")
        grid = dataclasses.replace(grid, batch_size=args.batch_size)
    if args.max_steps is not None:
        check_int("--max-steps", args.max_steps, 1, None, source="the command line")
        grid = dataclasses.replace(grid, options={**grid.options, "max_coupling_steps": args.max_steps})
    out = Path(args.out or f"sweep_{Path(args.grid).stem}")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is a file; a sweep writes into a folder")
    dist = [args.coordinator, args.num_processes, args.process_id]
    if any(v is not None for v in dist) and not all(v is not None for v in dist):
        raise InputError("--coordinator, --num-processes and --process-id go together (or none: one process)")
    if args.num_processes is not None:
        check_int("--num-processes", args.num_processes, 1, None, source="the command line")
        check_int("--process-id", args.process_id, 0, args.num_processes - 1, source="the command line")
        target = out / f"part{args.process_id}of{args.num_processes}.h5"
    else:
        target = out / "sweep.h5"
    _resume_state(target, grid, sweep_id(grid), grid.n_members)      # refuses another sweep's file
    return grid, out


def cmd_sweep(args) -> int:
    from jwet.status import RunStatus

    if args.merge:
        return _merge(args)
    grid, out = _plan(args)
    from jwet.cli import _enable_x64

    _enable_x64()
    print(f"jwet sweep: {grid.n_members} member(s) on scene {grid.scene.name!r}, batches of {grid.batch_size}, "
          f"into {out}", flush=True)
    try:
        if args.num_processes is not None:
            from jwet.sweep.distributed import sweep_distributed

            outcome = sweep_distributed(grid, out, coordinator_address=args.coordinator,
                                        num_processes=args.num_processes, process_id=args.process_id,
                                        verbose=args.verbose)
        else:
            from jwet.sweep.run import sweep

            outcome = sweep(grid, out, verbose=args.verbose)
    except KeyboardInterrupt:
        print(f"jwet sweep: interrupted; the finished batches are in {out} (rerun the command to resume)",
              file=sys.stderr)
        return int(ExitCode.STOPPED)
    st = outcome.status
    ran = set(outcome.ran) | set(outcome.resumed)
    counts = {RunStatus(int(v)).label: int(sum(st[k] == v for k in ran)) for v in sorted(set(int(st[k]) for k in ran))}
    print(f"jwet sweep: {len(outcome.ran)} member(s) run now, {len(outcome.resumed)} finished before; "
          + ", ".join(f"{v} {k}" for k, v in counts.items()) + f"; {outcome.wall_time:.0f} s; wrote {outcome.path}")
    failed = [k for k in ran if st[k] == RunStatus.FAILED]
    return int(ExitCode.FAILED if failed else ExitCode.OK)


def _merge(args) -> int:
    from jwet.sweep import distributed as dist
    from jwet.sweep.file import merge

    if args.grid is not None:
        from jwet.validate import InputError

        raise InputError("--merge DIR takes no grid file: it joins the part files in DIR")
    folder = Path(args.merge)
    parts = dist.find_parts(folder)
    path = merge(parts, Path(args.out) if args.out else folder / "sweep.h5")
    print(f"jwet sweep: merged {len(parts)} part file(s) into {path}")
    return int(ExitCode.OK)


def add_parsers(sub) -> None:
    """Add the ``sweep`` subcommand to ``sub`` (argparse subparsers)."""
    s = sub.add_parser("sweep", help="a θ × φ0 × seed × μ × G grid of coupled runs in batched calls; one HDF5 file",
                       epilog="exit codes: 0 done; 2 refused input or a failed member; 3 interrupted "
                              "(rerun to resume)")
    s.add_argument("grid", nargs="?", help="grid file (TOML: [sweep], [grid], [options]; docs/sweeps.md)")
    s.add_argument("--out", help="output folder (default sweep_<grid name>); for --merge, the merged file")
    s.add_argument("--batch-size", type=int, help="members per batched call (default: the grid's, else 4)")
    s.add_argument("--max-steps", type=int, help="cap on coupling steps per member (overrides the grid's)")
    s.add_argument("--coordinator", help="jax.distributed coordinator HOST:PORT (with --num-processes, --process-id)")
    s.add_argument("--num-processes", type=int, help="processes sharing the sweep")
    s.add_argument("--process-id", type=int, help="this process's id, 0..P-1")
    s.add_argument("--merge", metavar="DIR", help="join the part files in DIR into DIR/sweep.h5")
    s.add_argument("-q", "--quiet", dest="verbose", action="store_false", help="no progress display")
    s.set_defaults(func=cmd_sweep)

"""The sweep file: the grid, the stacked member statuses, and one group per finished member.

Layout (SI units; θ in degrees; read by :func:`jwet.analysis.sweepfile.load_sweep` and
``jwet plot`` as well as by :func:`load`)::

    attrs: the stamp of every jwet file (:func:`jwet.io.stamp`, kind = "sweep"),
           grid (JSON of :meth:`SweepGrid.to_dict`), axes (JSON list of the grid axes),
           n_members, member_names (JSON list, all members in grid order), sweep_id,
           part (JSON: {"index": p, "count": P} for one process's part, or null), status_names,
           reasons (JSON list: why each member ended, "" while not run)
    /grid/contact_angle  (n_θ,)  sorted distinct θ [deg]   (as the files of write_sweep)
    /grid/phi0           (n_φ,)  sorted distinct φ0
    /grid/index          (n, 2)  int: (i_θ, i_φ) of member k
    /grid/seed, /grid/friction, /grid/shear_modulus   distinct values of the other axes
    /grid/members/{contact_angle, phi0, seed, friction, shear_modulus}   (n,) member k's values
    /status              (n,) int  :class:`jwet.status.RunStatus` of member k; 0 (RUNNING):
                         not run yet, or its batch was interrupted (a resume runs it)
    /steps_done          (n,) int  coupling steps of member k
    /members/<name>/     each finished member: exactly the layout of run.h5
                         (:func:`jwet.io.save_simulation`): its attributes and /steps,
                         /measures, /snapshots, /flow, /events, /grains

Every write goes to a temporary file renamed over the target (:func:`jwet.io.atomic_h5`):
an interrupt leaves the previous complete file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from jwet.sweep.grid import AXES, SweepGrid, grid_from_dict
from jwet.validate import InputError


@dataclass
class SweepRecord:
    """A sweep file read back: the grid, every member's spec and status, and the records of
    the finished members (:class:`jwet.analysis.sweepfile.Member`, keyed by member index)."""

    grid: SweepGrid
    status: np.ndarray
    steps_done: np.ndarray
    names: list
    reasons: list
    members: dict
    sweep_id: str
    part: dict | None
    path: str

    @property
    def finished(self) -> np.ndarray:
        """(n,) bool: the members whose run is done (any final status)."""
        return self.status != 0


def _copy_run(src_group, dst_group) -> None:
    """Copy a run record (attributes and groups) from ``src_group`` into ``dst_group``."""
    for k, v in src_group.attrs.items():
        dst_group.attrs[k] = v
    for name in src_group:
        src_group.file.copy(src_group[name], dst_group, name=name)


def write(path, grid: SweepGrid, status, steps_done, sources: dict, *, sweep_id: str, part: dict | None = None,
          reasons=None) -> Path:
    """Write the sweep file ``path`` (module docstring).

    ``sources`` maps a member index to where its run record is: ``(file, group)`` with
    group "" for a run.h5 file written by :func:`jwet.io.save_simulation`, or
    ``"members/<name>"`` of an earlier sweep file (which may be ``path`` itself).
    ``reasons``: one line per member on why it ended ("" while not run).
    """
    from jwet import io
    from jwet.status import RunStatus

    specs = grid.members()
    status = np.asarray(status, dtype=np.int64)
    steps_done = np.asarray(steps_done, dtype=np.int64)
    opened: dict = {}
    try:
        with io.atomic_h5(path) as f:
            io.stamp(f, "sweep", "coupled runs over a θ × φ0 × seed × μ × G grid (jwet sweep): the grid, the "
                     "members' statuses, one group per finished member with run.h5's layout")
            f.attrs["grid"] = io.to_json(grid.to_dict())
            f.attrs["axes"] = json.dumps(list(AXES))
            f.attrs["n_members"] = len(specs)
            f.attrs["member_names"] = json.dumps([s.name for s in specs])
            f.attrs["sweep_id"] = sweep_id
            f.attrs["part"] = io.to_json(part)
            f.attrs["status_names"] = io.to_json({int(s): s.label for s in RunStatus})
            f.attrs["reasons"] = io.to_json(list(reasons) if reasons is not None else [""] * len(specs))
            g = f.create_group("grid")
            thetas, phis = np.unique(grid.contact_angle), np.unique(np.round(grid.phi0, 10))
            io.dataset(g, "contact_angle", thetas, "deg", "sorted distinct contact angles")
            io.dataset(g, "phi0", phis, "1", "sorted distinct initial packing fractions")
            idx = np.array([[int(np.argmin(abs(thetas - s.contact_angle))), int(np.argmin(abs(phis - s.phi0)))]
                            for s in specs], dtype=np.int64)
            io.dataset(g, "index", idx, "1", "(i_theta, i_phi0) of each member on the grid")
            for a, u in (("seed", "1"), ("friction", "1"), ("shear_modulus", "Pa")):
                io.dataset(g, a, np.unique(getattr(grid, a)), u, f"sorted distinct {a} values")
            m = g.create_group("members")
            for a, u in zip(AXES, ("deg", "1", "1", "1", "Pa")):
                io.dataset(m, a, np.array([getattr(s, a) for s in specs]), u, f"{a} of each member")
            io.dataset(f, "status", status, "1", "RunStatus of each member (code table: status_names; "
                       "0: not run yet)")
            io.dataset(f, "steps_done", steps_done, "1", "coupling steps of each member")
            mg = f.create_group("members")
            for k in sorted(sources):
                src_file, src_group = sources[k]
                key = str(Path(src_file).resolve())
                if key not in opened:
                    opened[key] = h5py.File(src_file, "r")
                src = opened[key][src_group] if src_group else opened[key]
                _copy_run(src, mg.create_group(specs[k].name))
    finally:
        for h in opened.values():
            h.close()
    return Path(path)


def load(path, source: str = "sweep file") -> SweepRecord:
    """Read a sweep file written by :func:`write` (checked: :func:`jwet.io.open_checked`)."""
    from jwet import io
    from jwet.analysis.sweepfile import _read_member

    what = f"{source} {str(path)!r}"
    with io.open_checked(path, "sweep", source) as f:
        if "grid" not in f.attrs or "status" not in f:
            raise InputError(f"{what} is a sweep file of write_sweep (no grid or status): not a `jwet sweep` file")
        grid = grid_from_dict(json.loads(io._attr(f, "grid")), source=what)
        names = json.loads(io._attr(f, "member_names"))
        status = np.array(f["status"])
        if status.shape != (len(names),) or len(names) != grid.n_members:
            raise InputError(f"{what}: {status.shape[0]} statuses for {len(names)} members and a grid of "
                             f"{grid.n_members}")
        members = {k: _read_member(f, f"members/{n}", str(path), n) for k, n in enumerate(names)
                   if n in f.get("members", {})}
        part = json.loads(io._attr(f, "part", "null"))
        reasons = json.loads(io._attr(f, "reasons", "null")) or [""] * len(names)
        return SweepRecord(grid=grid, status=status, steps_done=np.array(f["steps_done"]), names=names, reasons=reasons,
                           members=members, sweep_id=io._attr(f, "sweep_id", ""), part=part, path=str(path))


def sources_of(record: SweepRecord) -> dict:
    """{member index: (file, group)} of the finished members of ``record`` (for :func:`write`)."""
    return {k: (record.path, f"members/{record.names[k]}") for k in record.members if record.status[k] != 0}


def merge(parts, out) -> Path:
    """Join the part files of one sweep (one per process, :mod:`jwet.sweep.distributed`)
    into one sweep file ``out``: each member from the part that ran it. Refuses parts of
    different sweeps (grid or sweep id) and a member finished in two parts."""
    parts = [Path(p) for p in parts]
    if not parts:
        raise InputError("no part files to merge")
    recs = [load(p, "part file") for p in parts]
    first = recs[0]
    status = np.zeros_like(first.status)
    steps = np.zeros_like(first.steps_done)
    reasons = [""] * len(first.names)
    sources: dict = {}
    for r in recs:
        if r.sweep_id != first.sweep_id or r.grid.to_dict() != first.grid.to_dict():
            raise InputError(f"part file {r.path!r} belongs to another sweep than {first.path!r}")
        for k, src in sources_of(r).items():
            if k in sources:
                raise InputError(f"member {r.names[k]} is finished in two part files ({sources[k][0]!r}, {r.path!r})")
            sources[k] = src
            status[k], steps[k], reasons[k] = r.status[k], r.steps_done[k], r.reasons[k]
    return write(out, first.grid, status, steps, sources, sweep_id=first.sweep_id, part=None, reasons=reasons)

"""Sweep files: many coupled runs on a (θ, φ0) grid in one HDF5 file, and run records.

Layout (SI units; θ in degrees)::

    attrs: kind = "sweep", jwet_version, n_members, axes = '["contact_angle", "phi0"]'
    /grid/contact_angle   (n_θ,)  sorted distinct θ of the members [deg]
    /grid/phi0            (n_φ,)  sorted distinct φ0
    /grid/index           (n, 2)  int: (i_θ, i_φ) of member k on the grid
    /members/<name>/      one group per member, named "theta<θ>_phi<φ0>" (a repeated cell
                          gets a suffix "_2", "_3", …), holding exactly the layout of a
                          run.h5 file (:func:`jwet.io.save_simulation`): its attributes and
                          /steps, /measures, /snapshots, /flow, /events, /grains

so a reader of one run reads a member unchanged. ``jwet sweep`` (:mod:`jwet.sweep.file`)
writes the same layout with more: the full grid (θ, φ0, seed, μ, G of each member), the
stacked member statuses ``/status`` (0: not run yet) and only the finished members' groups;
:func:`load_sweep` reads both kinds (``Sweep.status`` is None for a file of
:func:`write_sweep`). :func:`write_sweep` builds it from run.h5 paths or from
:func:`jwet.coupling.simulate.simulate_batch` results; :func:`load_sweep` and
:func:`load_run` read a sweep or a single run.h5 into :class:`Member` records.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np


_GROUPS = ("steps", "measures", "snapshots", "flow", "events", "grains")


@dataclass
class Member:
    """One run read from a run.h5 or a sweep member (host numpy, SI units).

    ``steps``, ``measures``, ``flow`` hold the datasets of those groups; snapshots are read
    on demand (:meth:`snapshot`, :meth:`n_snapshots`) from ``source`` / ``group``.
    """

    name: str
    contact_angle: float
    phi0: float
    status: str
    scene: dict
    info: dict
    attrs: dict
    steps: dict
    measures: dict
    flow: dict
    radius: np.ndarray
    source: str
    group: str
    _n_snap: int = field(default=0, repr=False)

    @property
    def regime(self) -> str:
        return str(self.info.get("regime", "?"))

    @property
    def pressure_scale(self) -> float:
        """γ/d [Pa], the unit of P*."""
        return float(self.attrs.get("surface_tension", 13e-3)) / float(self.scene.get("mean_diameter", 300e-6))

    @property
    def mean_p_star(self) -> float:
        ev = self.info.get("evidence", {})
        if "mean_injection_pressure_star" in ev:
            return float(ev["mean_injection_pressure_star"])
        t = np.concatenate([[0.0], self.steps["time"]])
        p = self.steps["inlet_pressure"] / self.pressure_scale
        w = np.diff(t)
        return float(np.sum(p * w) / max(np.sum(w), 1e-300)) if p.size else math.nan

    def jamming_phi(self) -> np.ndarray:
        """φ of the jamming analysis: inside the interface when the run is under suction
        (capillary compaction, mean P* < 0: the paper measures φ there), else outside the
        cavity."""
        key = "phi_invaded" if self.mean_p_star < 0 else "phi_outside"
        return np.asarray(self.measures[key])

    def n_snapshots(self) -> int:
        return self._n_snap

    def snapshot(self, k: int):
        """(positions (N, 2), pore_states (P,), pore_triangles (P, 3, 2)) of snapshot k."""
        with h5py.File(self.source, "r") as f:
            g = f[self.group]["snapshots"] if self.group else f["snapshots"]
            return np.array(g["positions"][k]), np.array(g["pore_states"][k]), np.array(g["pore_triangles"][k])

    def p_star_at_measures(self) -> np.ndarray:
        """P*_inj at the measure times (the coupling step's inlet pressure at or before)."""
        t, p = self.steps["time"], self.steps["inlet_pressure"] / self.pressure_scale
        tm = self.measures["time"]
        if t.size == 0:
            return np.full(tm.shape, np.nan)
        i = np.clip(np.searchsorted(t, tm, side="right") - 1, 0, t.size - 1)
        return p[i]


def _decode(v):
    return v.decode() if isinstance(v, bytes) else v


def _read_member(f, group: str, source: str, name: str) -> Member:
    g = f[group] if group else f
    attrs = {k: _decode(v) for k, v in g.attrs.items()}
    if attrs.get("kind") != "simulation":
        raise ValueError(f"{source}:{group or '/'} is not a run record (kind = {attrs.get('kind')!r})")
    read = lambda name_: {k: np.array(v) for k, v in g[name_].items()} if name_ in g else {}  # noqa: E731
    info = json.loads(attrs.get("info", "{}"))
    return Member(name=name, contact_angle=float(attrs["contact_angle"]), phi0=float(attrs["phi0"]),
                  status=str(attrs.get("status", "")), scene=json.loads(attrs["scene"]), info=info,
                  attrs=attrs, steps=read("steps"), measures=read("measures"), flow=read("flow"),
                  radius=np.array(g["grains/radius"]), source=str(source), group=group,
                  _n_snap=int(g["snapshots/positions"].shape[0]) if "snapshots" in g else 0)


def load_run(path) -> Member:
    """A single run.h5 (:func:`jwet.io.save_simulation`) as a :class:`Member`."""
    path = Path(path)
    with h5py.File(path, "r") as f:
        return _read_member(f, "", str(path), path.stem)


@dataclass
class Sweep:
    """The members of a sweep file and its grid."""

    members: list
    contact_angles: np.ndarray
    phi0s: np.ndarray
    index: np.ndarray
    path: str = ""
    status: np.ndarray | None = None     #: (n,) RunStatus codes of all members (jwet sweep files)
    names: list | None = None            #: all member names, in grid order (jwet sweep files)

    def cell(self, i_theta: int, i_phi: int):
        """The members at grid cell (i_θ, i_φ) (a list: a cell may be repeated or empty)."""
        return [m for m, (a, b) in zip(self.members, self.index) if a == i_theta and b == i_phi]

    def at(self, theta: float, phi0: float, tol: float = 1e-6):
        return [m for m in self.members if abs(m.contact_angle - theta) < tol and abs(m.phi0 - phi0) < tol]


def kind_of(path) -> str:
    """The ``kind`` attribute of a jwet HDF5 file ("simulation", "sweep", …).

    A missing, empty, damaged or non-HDF5 file raises :class:`jwet.validate.InputError`
    with one line (the same checks as :func:`jwet.io.open_checked`)."""
    from jwet.validate import InputError

    p = Path(path)
    if not p.exists():
        raise InputError(f"{str(p)!r} does not exist")
    if p.is_dir():
        raise InputError(f"{str(p)!r} is a folder, not a jwet run or sweep file")
    if p.stat().st_size == 0 or not h5py.is_hdf5(p):
        raise InputError(f"{str(p)!r} is not an HDF5 file (not a jwet run or sweep file)")
    try:
        with h5py.File(p, "r") as f:
            return str(_decode(f.attrs.get("kind", "")))
    except OSError as err:
        raise InputError(f"{str(p)!r} is damaged (truncated or half-written?): {str(err).splitlines()[0]}") from None


def load_sweep(path) -> Sweep:
    """A sweep file, or a single run.h5 read as a one-member sweep."""
    path = Path(path)
    k = kind_of(path)
    if k == "simulation":
        m = load_run(path)
        return Sweep([m], np.array([m.contact_angle]), np.array([m.phi0]), np.zeros((1, 2), int), str(path))
    if k != "sweep":
        raise ValueError(f"{path} is neither a jwet run nor a sweep file (kind = {k!r})")
    with h5py.File(path, "r") as f:
        names = json.loads(_decode(f.attrs["member_names"]))
        held = f.get("members", {})
        present = [k for k, n in enumerate(names) if n in held]     # a jwet sweep file holds the finished ones
        members = [_read_member(f, f"members/{names[k]}", str(path), names[k]) for k in present]
        index = np.array(f["grid/index"])[present] if present else np.zeros((0, 2), int)
        status = np.array(f["status"]) if "status" in f else None
        return Sweep(members, np.array(f["grid/contact_angle"]), np.array(f["grid/phi0"]), index, str(path),
                     status=status, names=names)


def _member_name(theta: float, phi0: float, taken: set) -> str:
    base = f"theta{theta:g}_phi{phi0:.2f}"
    name, k = base, 1
    while name in taken:
        k += 1
        name = f"{base}_{k}"
    taken.add(name)
    return name


def write_sweep(path, runs) -> Path:
    """Write a sweep file from ``runs``: run.h5 paths, or (SimulationResult, packing, info)
    triples (``simulate_batch`` results, each written as :func:`jwet.io.save_simulation`
    writes a run.h5). Members are ordered as given; the grid is the sorted distinct θ and φ0.
    """
    from jwet import io

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    runs = list(runs)
    if not runs:
        raise ValueError("a sweep needs at least one run")
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for k, r in enumerate(runs):
            if isinstance(r, (str, Path)):
                files.append(Path(r))
            else:
                res, packing, info = r
                files.append(io.save_simulation(Path(tmp) / f"member{k}.h5", res, packing, info=info))
        keys = []
        for p in files:
            with h5py.File(p, "r") as f:
                if _decode(f.attrs.get("kind")) != "simulation":
                    raise ValueError(f"{p} is not a run record (kind = {f.attrs.get('kind')!r})")
                keys.append((float(f.attrs["contact_angle"]), float(f.attrs["phi0"])))
        thetas = np.unique([k[0] for k in keys])
        phis = np.unique([round(k[1], 10) for k in keys])
        index = np.array([[int(np.argmin(abs(thetas - t))), int(np.argmin(abs(phis - p)))] for t, p in keys])
        taken: set = set()
        names = [_member_name(t, p, taken) for t, p in keys]
        tmp_out = path.with_suffix(path.suffix + ".tmp")
        with h5py.File(tmp_out, "w") as out:
            io.stamp(out, "sweep")
            out.attrs["n_members"] = len(files)
            out.attrs["axes"] = json.dumps(["contact_angle", "phi0"])
            out.attrs["member_names"] = json.dumps(names)
            g = out.create_group("grid")
            g.create_dataset("contact_angle", data=thetas).attrs["units"] = "deg"
            g.create_dataset("phi0", data=phis)
            g.create_dataset("index", data=index)
            mg = out.create_group("members")
            for p, name in zip(files, names):
                with h5py.File(p, "r") as src:
                    dst = mg.create_group(name)
                    for k, v in src.attrs.items():
                        dst.attrs[k] = v
                    for grp in _GROUPS:
                        if grp in src:
                            src.copy(src[grp], dst, name=grp)
        tmp_out.replace(path)
    return path

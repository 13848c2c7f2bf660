"""HDF5 in and out. Nothing else in jwet touches files.

Every file jwet writes carries the same stamp (:func:`stamp`): ``kind`` (packing, flow,
simulation, checkpoint), ``schema_version`` (:data:`SCHEMA_VERSION`; files of another schema
are refused with a message, :func:`open_checked`), the versions of jwet, jax, jaxlib,
jax-md, numpy and h5py, the command line, the creation time (UTC, ISO 8601), and a
``description``. Every dataset has ``units`` and a one-line ``description``. JSON attributes
are strict JSON (NaN and inf written as null). Files are written to a temporary name in the
same folder and renamed over the target when complete (:func:`atomic_h5`), so an interrupted
write leaves the previous file or none, never a truncated one.

Packing file layout (SI units; attributes say so)::

    /grains/position   (N, 2) float64   grain centres [m], origin at the cell centre
    /grains/radius     (N,)   float64   [m]
    attrs: phi0, seed, scene (JSON of jwet.scene.Scene), info (JSON), kind = "packing", stamp

This module imports no JAX at import time: the command line checks files before the heavy
imports (:func:`check_packing_file`, :func:`check_checkpoint_file`).
"""

from __future__ import annotations

import contextlib
import datetime
import json
import math
import os
import shlex
import sys
from pathlib import Path

import h5py
import numpy as np

import jwet
from jwet.scene import scene_from_dict
from jwet.validate import InputError

#: Version of the file layout. 2: stamp, dataset descriptions, checkpoint leaves by path
#: name, run options/material/fluid/Ca* in run files, events with pore and pressure.
SCHEMA_VERSION = 2

#: What each kind of file holds (the ``description`` attribute of its root).
KIND_DESCRIPTIONS = {
    "packing": "a packing of disks at rest in a radial Hele-Shaw cell (jwet pack)",
    "flow": "two-phase flow on a rigid pore network (jwet.flow.driver)",
    "simulation": "a coupled injection run: flow + grains (jwet run)",
    "checkpoint": "the restartable state of a coupled run (jwet run --restart)",
    "sweep": "coupled runs over a (θ, φ0) grid, one group per member with run.h5's layout",
}


def versions() -> dict:
    """Versions of jwet and of the libraries its results depend on (None: not installed)."""
    from importlib import metadata

    out = {"jwet": jwet.__version__, "python": sys.version.split()[0]}
    for dist in ("jax", "jaxlib", "jax-md", "numpy", "h5py", "scipy"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def to_json(obj) -> str:
    """Strict JSON of ``obj``: NaN and ±inf become null, numpy scalars and arrays plain values."""
    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, (bool, np.bool_)):
            return bool(x)
        if isinstance(x, (int, np.integer)):
            return int(x)
        if isinstance(x, (float, np.floating)):
            return float(x) if math.isfinite(x) else None
        if x is None or isinstance(x, str):
            return x
        if hasattr(x, "__array__"):
            return clean(np.asarray(x))
        return str(x)

    return json.dumps(clean(obj), allow_nan=False)


def stamp(f: h5py.File, kind: str, description: str | None = None) -> None:
    """The attributes every jwet file carries (module docstring)."""
    f.attrs["kind"] = kind
    f.attrs["schema_version"] = SCHEMA_VERSION
    f.attrs["description"] = description or KIND_DESCRIPTIONS[kind]
    v = versions()
    f.attrs["versions"] = to_json(v)
    f.attrs["jwet_version"] = v["jwet"]
    f.attrs["command"] = shlex.join(sys.argv) if sys.argv and sys.argv[0] else ""
    f.attrs["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def dataset(group, name: str, data, units: str, description: str, **kwargs):
    """A dataset with its ``units`` and one-line ``description``."""
    ds = group.create_dataset(name, data=data, **kwargs)
    ds.attrs["units"] = units
    ds.attrs["description"] = description
    return ds


@contextlib.contextmanager
def atomic_h5(path: str | Path):
    """An HDF5 file open for writing at a temporary name beside ``path``, renamed to ``path``
    when the block ends normally; removed when it raises (or is interrupted)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"cannot write {str(path)!r}: it is a folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def open_checked(path: str | Path, kind: str, source: str | None = None) -> h5py.File:
    """Open a jwet file of ``kind`` for reading, or raise :class:`InputError` with one line:
    missing, a folder, empty, not HDF5, damaged (truncated), another kind, another schema."""
    p = Path(path)
    what = f"{source} {str(p)!r}" if source else repr(str(p))
    if not p.exists():
        raise InputError(f"{what} does not exist")
    if p.is_dir():
        raise InputError(f"{what} is a folder, not a jwet {kind} file")
    if p.stat().st_size == 0:
        raise InputError(f"{what} is empty (0 bytes), not a jwet {kind} file")
    try:
        if not h5py.is_hdf5(p):
            raise InputError(f"{what} is not an HDF5 file (not a jwet {kind} file)")
        f = h5py.File(p, "r")
    except InputError:
        raise
    except OSError as err:
        raise InputError(f"{what} is damaged (truncated or half-written?): {str(err).splitlines()[0]}") from None
    found = _attr(f, "kind")
    if found != kind:
        f.close()
        raise InputError(f"{what} is a jwet {found!r} file, not a {kind} file" if found
                         else f"{what} is an HDF5 file but not a jwet {kind} file (no 'kind' attribute)")
    version = int(f.attrs.get("schema_version", 1))
    if version != SCHEMA_VERSION:
        f.close()
        hint = " (convert it with `jwet upgrade FILE`)" if kind == "checkpoint" and version == 1 else ""
        raise InputError(f"{what} has schema version {version}; this jwet reads version {SCHEMA_VERSION}{hint}")
    return f


def _attr(f, name, default=None):
    v = f.attrs.get(name, default)
    return v.decode() if isinstance(v, bytes) else v


def _read(f, path: str, what: str, shape_tail: tuple | None = None) -> np.ndarray:
    """A dataset as numpy, or an InputError naming what is missing or wrong."""
    try:
        arr = np.array(f[path])
    except KeyError:
        raise InputError(f"{what} lacks the dataset /{path}") from None
    except OSError as err:
        raise InputError(f"{what}: /{path} cannot be read (damaged file?): {str(err).splitlines()[0]}") from None
    if shape_tail is not None and arr.shape[1:] != shape_tail:
        raise InputError(f"{what}: /{path} has shape {arr.shape}, expected (N, {', '.join(map(str, shape_tail))})")
    return arr


def _json_attr(f, name, what):
    try:
        return json.loads(_attr(f, name))
    except KeyError:
        raise InputError(f"{what} lacks the attribute {name!r}") from None
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: attribute {name!r} is not valid JSON ({err})") from None


def _grains_from(f, what: str, source: str):
    """(positions, radii, scene, phi0, seed, info) of a packing or checkpoint file, checked:
    finite, positive radii, one radius per centre, the scene valid, φ0 in range."""
    from jwet.scene import check_phi0

    pos = _read(f, "grains/position", what, (2,))
    rad = _read(f, "grains/radius", what)
    if rad.ndim != 1 or rad.shape[0] != pos.shape[0]:
        raise InputError(f"{what}: {pos.shape[0]} grain centres but radius has shape {rad.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rad)) and np.all(rad > 0)):
        raise InputError(f"{what}: grain positions or radii are not finite and positive")
    scene = scene_from_dict(_json_attr(f, "scene", what), source=what)
    try:
        phi0, seed = float(f.attrs["phi0"]), int(f.attrs["seed"])
    except KeyError as err:
        raise InputError(f"{what} lacks the attribute {err}") from None
    check_phi0(phi0, source=what)
    r = np.linalg.norm(pos, axis=1)
    if np.any(r > scene.outer_radius) or np.any(r < scene.inner_radius):   # a centre outside the annulus
        raise InputError(f"{what}: grains lie outside its scene {scene.name!r} "
                         f"(R_in {scene.inner_radius:g} m, R_out {scene.outer_radius:g} m)")
    return pos, rad, scene, phi0, seed, _json_attr(f, "info", what)


def check_packing_file(path: str | Path, source: str = "--packing") -> dict:
    """Check a packing file without importing JAX: {scene, phi0, seed, n_grains} or InputError."""
    what = f"{source} {str(path)!r}"
    with open_checked(path, "packing", source) as f:
        pos, rad, scene, phi0, seed, info = _grains_from(f, what, source)
    return dict(scene=scene, phi0=phi0, seed=seed, n_grains=int(rad.shape[0]))


def save_packing(path: str | Path, packing) -> Path:
    path = Path(path)
    with atomic_h5(path) as f:
        stamp(f, "packing")
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["scene"] = to_json(packing.scene.to_dict())
        f.attrs["info"] = to_json(packing.info)
        _write_grains(f, packing)
    return path


def _write_grains(f, packing):
    g = f.create_group("grains")
    g.attrs["description"] = "the packing the run started from"
    dataset(g, "position", np.asarray(packing.positions, dtype=np.float64), "m",
            "grain centres, origin at the cell centre")
    dataset(g, "radius", np.asarray(packing.radii, dtype=np.float64), "m", "grain radii")


def load_packing(path: str | Path, source: str = "packing"):
    """Read a packing file (checked: :func:`open_checked`, :func:`check_packing_file`)."""
    from jwet.grains.packing import Packing

    what = f"{source} {str(path)!r}"
    with open_checked(path, "packing", source) as f:
        pos, rad, scene, phi0, seed, info = _grains_from(f, what, source)
    return Packing(positions=pos, radii=rad, scene=scene, phi0=phi0, seed=seed, info=info)


# Flow result layout (jwet.flow.driver.FlowResult; SI units)::
#
#     /steps/{time, inlet_pressure, injected_volume, front_volume, invaded_volume, n_invaded, n_front, solves}
#     /events/{time, pore, kind, pressure}        kind names in attrs["kind_names"] (JSON)
#     /pores/{invasion_time, state, front_volume, coords, volume}
#     attrs: kind = "flow", status, error, message, contact_angle, injection_rate, jwet_version, info (JSON)

_FLOW_UNITS = {"time": "s", "inlet_pressure": "Pa", "injected_volume": "m^3", "front_volume": "m^3",
               "invaded_volume": "m^3", "n_invaded": "1", "n_front": "1", "solves": "1"}


_FLOW_DESCRIPTIONS = {"time": "time at the end of each flow step", "inlet_pressure": "injection pressure P_inj",
                      "injected_volume": "invading fluid injected, Q t", "front_volume": "invading fluid held in front pores",
                      "invaded_volume": "volume of the invaded pores", "n_invaded": "invaded pores",
                      "n_front": "untrapped front pores", "solves": "pressure solves in the step"}


def _code_tables(f) -> None:
    """The code tables of the integer datasets, as JSON attributes of the root."""
    from jwet.flow import trapping as tr
    from jwet.flow.interface import EVENT_NAMES

    f.attrs["pore_state_names"] = to_json({int(k): v for k, v in tr.STATE_NAMES.items()})
    f.attrs["event_kind_names"] = to_json({int(k): v for k, v in EVENT_NAMES.items()})


def save_flow_result(path: str | Path, result, net=None, fluid=None, info: dict | None = None) -> Path:
    """Write a :class:`jwet.flow.driver.FlowResult` (and the pore coordinates/volumes of
    ``net``, the fluid parameters of ``fluid`` when given) to HDF5."""
    from jwet.flow.interface import EVENT_NAMES

    path = Path(path)
    with atomic_h5(path) as f:
        stamp(f, "flow")
        _code_tables(f)
        f.attrs["status"] = int(result.status)
        f.attrs["error"] = int(result.error)
        f.attrs["message"] = result.message
        f.attrs["info"] = to_json(info or {})
        if fluid is not None:
            f.attrs["fluid"] = to_json(_fluid_dict(fluid))
            f.attrs["contact_angle"] = float(fluid.contact_angle)
            f.attrs["injection_rate"] = float(fluid.injection_rate)
        s = f.create_group("steps")
        for name, unit in _FLOW_UNITS.items():
            dataset(s, name, np.asarray(getattr(result, name)), unit, _FLOW_DESCRIPTIONS[name])
        e = f.create_group("events")
        e.attrs["kind_names"] = to_json({int(k): v for k, v in EVENT_NAMES.items()})
        for name, src, unit, d in (("time", "event_time", "s", "event time"),
                                   ("pore", "event_pore", "1", "pore index of the event"),
                                   ("kind", "event_kind", "1", "event kind (code table: event_kind_names)"),
                                   ("pressure", "event_pressure", "Pa", "P_inj at the event")):
            dataset(e, name, np.asarray(getattr(result, src)), unit, d)
        p = f.create_group("pores")
        dataset(p, "invasion_time", np.asarray(result.invasion_time), "s", "time each pore was invaded (NaN: never)")
        dataset(p, "state", np.asarray(result.final.pore_state), "1", "final pore state (code table: pore_state_names)")
        dataset(p, "front_volume", np.asarray(result.final.front_volume), "m^3", "invading fluid in each front pore")
        if net is not None:
            dataset(p, "coords", np.asarray(net.pore_coords), "m", "pore centres")
            dataset(p, "volume", np.asarray(net.pore_volume), "m^3", "pore volumes")
    return path


def load_flow_result(path: str | Path) -> dict:
    """Read a flow file written by :func:`save_flow_result` into a dict of numpy arrays
    (keys ``steps/...``, ``events/...``, ``pores/...`` and the attributes)."""
    out = {}
    with open_checked(path, "flow") as f:
        out.update({k: _attr(f, k) for k in f.attrs})
        for g in ("steps", "events", "pores"):
            for name, ds in f[g].items():
                out[f"{g}/{name}"] = np.array(ds)
    return out


def _fluid_dict(fluid) -> dict:
    import dataclasses

    return {k.name: float(np.asarray(getattr(fluid, k.name))) for k in dataclasses.fields(fluid)}


def _material_dict(material) -> dict:
    import dataclasses

    return {k.name: float(np.asarray(getattr(material, k.name))) for k in dataclasses.fields(material)}


# Checkpoint layout (jwet.coupling.checkpoint): /state/<name> arrays of state_arrays()
# (grain state leaves by their pytree path, e.g. /state/grain/neighbors.idx), /grains (as a
# packing file's), attrs: kind = "checkpoint", stamp, scene, phi0, seed, info, fluid,
# material, options (JSON), step, run_id (the run it belongs to).


def _options_to_json(options) -> str:
    import dataclasses

    return to_json(dataclasses.asdict(options))


def _options_from_json(text: str, what: str = "file"):
    from jwet.coupling.simulate import CouplingOptions
    from jwet.flow.interface import FlowOptions
    from jwet.flow.pressure import SolverOptions

    try:
        d = json.loads(text)
        flow = d.pop("flow")
        solver = flow.pop("solver")
        # checkpoints written before these options existed ran the scatter-Jacobi CG: keep it,
        # so that their restarts stay bit-identical
        flow.setdefault("coarse_grid", 0)
        solver.setdefault("max_degree", 0)
        return CouplingOptions(**d, flow=FlowOptions(**flow, solver=SolverOptions(**solver)))
    except (TypeError, KeyError, ValueError, AttributeError) as err:
        raise InputError(f"{what}: its run options do not match this jwet ({err})") from None


def _check_fluid(fluid: dict, where: str) -> None:
    from jwet.validate import check_range

    need = ("contact_angle", "surface_tension", "viscosity_invading", "viscosity_defending", "injection_rate")
    missing = [k for k in need if k not in fluid]
    if missing:
        raise InputError(f"{where}: fluid lacks {', '.join(missing)}")
    check_range("contact_angle", fluid["contact_angle"], 0.0, 180.0, lo_open=True, hi_open=True, unit="deg",
                source=where)
    for k in need[1:]:
        check_range(k, fluid[k], 0.0, None, lo_open=True, source=where)


def check_checkpoint_file(path: str | Path, source: str = "--restart") -> dict:
    """Check a checkpoint without importing JAX: its grains, scene, fluid (θ in (0, 180)),
    material, options and state datasets. Returns {scene, phi0, seed, n_grains, fluid, step,
    run_id}; raises :class:`InputError` with one line."""
    what = f"{source} {str(path)!r}"
    with open_checked(path, "checkpoint", source) as f:
        pos, rad, scene, phi0, seed, info = _grains_from(f, what, source)
        fluid = _json_attr(f, "fluid", what)
        _check_fluid(fluid, what)
        material = _json_attr(f, "material", what)
        from jwet.validate import MATERIAL_RANGES, check_range

        for name, lo, hi, lo_open, hi_open, unit in MATERIAL_RANGES:
            if name not in material:
                raise InputError(f"{what}: material lacks {name}")
            check_range(name, material[name], lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, source=what)
        _json_attr(f, "options", what)
        if "state" not in f or "grain" not in f["state"]:
            raise InputError(f"{what} lacks the run state (/state/grain)")
        listed = _json_attr(f["state"], "names", what) if "names" in f["state"].attrs else []
        missing = [n for n in listed if n not in f["state"]]
        if missing:
            more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
            raise InputError(f"{what} lacks the state dataset /state/{missing[0]}{more} that it lists "
                             "(a damaged or edited checkpoint)")
        gp = f["state/grain"].get("position")
        if gp is None:
            raise InputError(f"{what} lacks the dataset /state/grain/position")
        if gp.shape != pos.shape:
            raise InputError(f"{what}: the state holds {gp.shape[0]} grains, its packing {pos.shape[0]} "
                             "(a state of another scene or packing)")
        step = int(f.attrs.get("step", -1))
        run_id = _attr(f, "run_id", "")
    return dict(scene=scene, phi0=phi0, seed=seed, n_grains=int(rad.shape[0]), fluid=fluid, step=step,
                run_id=run_id)


#: Units of the checkpoint's state arrays, by the last part of their name (``grain/position``
#: → ``position``); integers, booleans, codes and ratios are "1". A name not here is written
#: without units, which tests/test_reliability.py catches: add it when a state gains a field.
STATE_UNITS = {
    "m": ("position", "reference_position", "initial_positions", "pore_coords", "centres", "radii",
          "floor_width", "gap", "inner_radius", "inscribed_radius", "reference_open_width", "reference_positions"),
    "m^3": ("front_volume", "injected_volume", "invaded_volume", "pore_volume", "cavity_fill_volume",
            "excess_volume", "capacitor_volume", "transmissivity"),
    "m^3/s": ("front_flux", "pore_volume_rate"),
    "Pa": ("inlet_pressure", "pressure", "pore_pressure", "entry_pressure", "fill_pressure", "battery"),
    "s": ("time", "invasion_time"),
    "m/s": ("velocity",), "rad/s": ("spin",), "rad": ("angle",), "N": ("force", "pair_history", "wall_history"),
    "N m": ("torque",), "1/m": ("kappa",), "1": ("unbalanced_ratio",),
}
_STATE_UNIT_OF = {name: unit for unit, names in STATE_UNITS.items() for name in names}

#: Where each group of the checkpoint's state comes from (the class documents every field).
_STATE_SOURCES = {"grain": "jwet.grains.state.GrainState", "flow": "jwet.flow.state.FlowState",
                  "topology": "jwet.network.triangulate.Topology", "tables": "jwet.flow.tables.PoreTables",
                  "net": "jwet.flow.network.FlowNetwork", "scalar": "jwet.coupling.state.CoupledState"}


def _state_units(name: str, arr) -> str | None:
    leaf = name.rsplit("/", 1)[-1].rsplit(".", 1)[-1]
    if leaf in _STATE_UNIT_OF:
        return _STATE_UNIT_OF[leaf]
    if np.asarray(arr).dtype.kind in "biu":
        return "1"                        # counts, flags, codes, indices
    return None


def _state_description(name: str) -> str:
    group, _, leaf = name.partition("/")
    if group in _STATE_SOURCES and leaf:
        return f"field {leaf!r} of the run's {_STATE_SOURCES[group]} (see its docstring), by pytree path"
    return {"pore_pressure": "pressure of each pore as the grains see it (jwet.coupling.state.CoupledState)",
            "initial_positions": "grain centres at the start of the run (displacements are measured from them)"
            }.get(name, f"state array {name!r} of the run (jwet.coupling.checkpoint.state_arrays)")


def save_checkpoint(path: str | Path, coupled, packing, options, *, run_id: str = "") -> Path:
    """Write a restartable checkpoint of a coupled run (:mod:`jwet.coupling.checkpoint`)."""
    from jwet.coupling.checkpoint import state_arrays

    path = Path(path)
    with atomic_h5(path) as f:
        stamp(f, "checkpoint")
        f.attrs["scene"] = to_json(packing.scene.to_dict())
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["info"] = to_json(packing.info)
        f.attrs["fluid"] = to_json(_fluid_dict(coupled.fluid))
        f.attrs["material"] = to_json(_material_dict(coupled.material))
        f.attrs["options"] = _options_to_json(options)
        f.attrs["step"] = int(coupled.step)
        f.attrs["run_id"] = run_id
        _write_grains(f, packing)
        s = f.create_group("state")
        s.attrs["description"] = "the run's state, by name (jwet.coupling.checkpoint.state_arrays)"
        arrays = state_arrays(coupled)
        s.attrs["names"] = to_json(sorted(arrays))       # checked before a restart: a missing array is refused
        for name, arr in arrays.items():
            ds = s.create_dataset(name, data=arr)
            units = _state_units(name, arr)
            if units is not None:
                ds.attrs["units"] = units
            ds.attrs["description"] = _state_description(name)
    return path


def _read_checkpoint(f, what, source):
    import jax.numpy as jnp

    from jwet.flow.interface import FluidProperties
    from jwet.grains.packing import Packing
    from jwet.params import GrainMaterial

    pos, rad, scene, phi0, seed, info = _grains_from(f, what, source)
    packing = Packing(positions=pos, radii=rad, scene=scene, phi0=phi0, seed=seed, info=info)
    fl = _json_attr(f, "fluid", what)
    _check_fluid(fl, what)
    fluid = FluidProperties(**{k: jnp.asarray(v) for k, v in fl.items()})
    try:
        material = GrainMaterial(**_json_attr(f, "material", what))
    except TypeError as err:
        raise InputError(f"{what}: its material does not match this jwet ({err})") from None
    options = _options_from_json(_attr(f, "options"), what)
    arrays = {}
    f["state"].visititems(lambda name, obj: arrays.__setitem__(name, np.array(obj))
                          if isinstance(obj, h5py.Dataset) else None)
    return packing, fluid, material, options, arrays


def load_checkpoint(path: str | Path, source: str = "checkpoint"):
    """Read a checkpoint: returns (coupled, packing, fluid, material, options)."""
    from jwet.coupling.checkpoint import restore_state

    what = f"{source} {str(path)!r}"
    with open_checked(path, "checkpoint", source) as f:
        packing, fluid, material, options, arrays = _read_checkpoint(f, what, source)
    return restore_state(arrays, packing, fluid, material, options, source=what), packing, fluid, material, options


def upgrade_checkpoint(path: str | Path, out: str | Path | None = None) -> Path:
    """Convert a schema-1 checkpoint (grain state stored by leaf position, ``grain/000``…) to
    the current schema (leaves by path name), in place or to ``out``. The positions are
    mapped through the leaf order of this jwet's grain state, which is what schema-1 files
    were written with; a file whose leaf count does not match is refused."""
    from jwet.coupling.checkpoint import restore_state

    path = Path(path)
    what = f"checkpoint {str(path)!r}"
    with h5py.File(path, "r") as f:
        if _attr(f, "kind") != "checkpoint" or int(f.attrs.get("schema_version", 1)) != 1:
            raise InputError(f"{what} is not a schema-1 checkpoint")
        packing, fluid, material, options, arrays = _read_checkpoint(f, what, "checkpoint")
    c = restore_state(arrays, packing, fluid, material, options, source=what, legacy=True)
    return save_checkpoint(out or path, c, packing, options)


_STEP_FIELDS = (("time", "s", "time at the end of each coupling step"),
                ("inlet_pressure", "Pa", "injection pressure P_inj at the end of each coupling step"),
                ("n_invaded", "1", "invaded pores"),
                ("relax_steps", "1", "DEM steps of the run so far"),
                ("unbalanced_ratio", "1", "unbalanced-force ratio after the relaxation"),
                ("max_displacement", "m", "largest grain displacement from the start of the run"),
                ("volume_error", "1", "relative error of the fluid volume balance"))
_MEASURE_FIELDS = (("step", "measure_step", "1", "coupling step of the measure"),
                   ("time", "measure_time", "s", "time of the measure"),
                   ("phi_outside", "phi_outside", "1", "packing fraction outside the cavity (NaN: no room)"),
                   ("phi_invaded", "phi_invaded", "1", "packing fraction inside the interface (NaN: none invaded)"),
                   ("cavity_radius", "cavity_radius", "m", "inscribed radius of the grain-free cavity"),
                   ("cavity_area", "cavity_area", "m^2", "port area plus the invaded port-fan pores"),
                   ("tau_max", "tau_max", "Pa", "mean over the grains of the maximum shear stress"),
                   ("pressure_grains", "pressure_grains", "Pa", "mean over the grains of P = tr(sigma)/2"),
                   ("contact_number", "contact_number", "1", "mean contacts per grain Z, walls included"))


def save_simulation(path: str | Path, result, packing, info: dict | None = None, *, options=None,
                    run_id: str = "", continues: dict | None = None) -> Path:
    """Write a coupled run (:class:`jwet.coupling.simulate.SimulationResult`) to HDF5.

    Layout: /steps/* per coupling step; /measures/*; /snapshots/{positions (M,N,2),
    pore_states (M,P), pore_triangles (M,P,3,2)}; /flow/{time, inlet_pressure} per flow
    step; /events/{time, pore, kind, pressure}; /grains as a packing file; attrs: stamp,
    status (int, :class:`jwet.status.RunStatus`), status_name, reason, fluid, material,
    options (JSON: everything :func:`load_run_config` needs to rerun it), capillary_number
    (Ca*), phi0, seed, scene, run_id, continues (JSON: the checkpoint and run this leg
    continues, or null), info (JSON), the code tables; and the fluid scalars as before
    (contact_angle, injection_rate, surface_tension, viscosity_invading, viscosity_defending).
    """
    from jwet.flow.interface import capillary_number

    path = Path(path)
    c = result.final
    with atomic_h5(path) as f:
        stamp(f, "simulation")
        _code_tables(f)
        status = getattr(result, "status", "")
        f.attrs["status"] = int(status) if not isinstance(status, str) else -1
        f.attrs["status_name"] = str(status)
        f.attrs["reason"] = str(getattr(result, "reason", "") or "")
        fluid = _fluid_dict(c.fluid)
        for k, v in fluid.items():
            f.attrs[k] = v
        f.attrs["fluid"] = to_json(fluid)
        f.attrs["material"] = to_json(_material_dict(c.material))
        f.attrs["options"] = _options_to_json(options) if options is not None else "null"
        f.attrs["capillary_number"] = float(capillary_number(c.fluid, packing.scene))
        f.attrs["steps_done"] = int(c.step)
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["scene"] = to_json(packing.scene.to_dict())
        f.attrs["packing_info"] = to_json(packing.info)
        f.attrs["run_id"] = run_id
        f.attrs["continues"] = to_json(continues)
        f.attrs["info"] = to_json(info or {})
        _write_grains(f, packing)
        s = f.create_group("steps")
        for k, u, d in _STEP_FIELDS:
            dataset(s, k, np.asarray(getattr(result, k)), u, d)
        m = f.create_group("measures")
        for k, src, u, d in _MEASURE_FIELDS:
            dataset(m, k, np.asarray(getattr(result, src)), u, d)
        sn = f.create_group("snapshots")
        active = np.asarray(c.grains.active)          # a padded batch member: its own grains only
        dataset(sn, "positions", result.positions[:, active], "m", "grain centres at each measure", compression="gzip")
        dataset(sn, "pore_states", result.pore_states, "1", "pore states at each measure (code table: "
                "pore_state_names)", compression="gzip")
        dataset(sn, "pore_triangles", result.pore_triangles, "m", "corners of each pore's triangle at each measure",
                compression="gzip")
        fl = f.create_group("flow")
        dataset(fl, "time", result.flow_time, "s", "time of each flow step")
        dataset(fl, "inlet_pressure", result.flow_inlet_pressure, "Pa", "P_inj at each flow step")
        ev = f.create_group("events")
        ev.attrs["kind_names"] = _attr(f, "event_kind_names")
        dataset(ev, "time", result.event_time, "s", "event time")
        dataset(ev, "kind", result.event_kind, "1", "event kind (code table: event_kind_names)")
        n_ev = np.shape(result.event_time)[0]
        dataset(ev, "pore", np.asarray(getattr(result, "event_pore", np.full(n_ev, -1))), "1",
                "pore index of the event (in the network of that coupling step)")
        dataset(ev, "pressure", np.asarray(getattr(result, "event_pressure", np.full(n_ev, np.nan))), "Pa",
                "P_inj at the event")
    return path


def load_run_config(path: str | Path, source: str = "run file") -> dict:
    """What a run file says about how to rerun it: {packing, fluid, material, options,
    status, reason, steps_done, run_id, continues}. With ``packing`` and these, calling
    :func:`jwet.coupling.simulate.simulate` repeats the run (tested)."""
    import jax.numpy as jnp

    from jwet.flow.interface import FluidProperties
    from jwet.grains.packing import Packing
    from jwet.params import GrainMaterial

    what = f"{source} {str(path)!r}"
    with open_checked(path, "simulation", source) as f:
        pos, rad, scene, phi0, seed, _ = _grains_from(f, what, source)
        packing = Packing(positions=pos, radii=rad, scene=scene, phi0=phi0, seed=seed,
                          info=_json_attr(f, "packing_info", what))
        fl = _json_attr(f, "fluid", what)
        _check_fluid(fl, what)
        fluid = FluidProperties(**{k: jnp.asarray(v) for k, v in fl.items()})
        material = GrainMaterial(**_json_attr(f, "material", what))
        text = _attr(f, "options")
        options = None if text in (None, "null") else _options_from_json(text, what)
        return dict(packing=packing, fluid=fluid, material=material, options=options,
                    status=int(f.attrs["status"]), reason=_attr(f, "reason"), steps_done=int(f.attrs["steps_done"]),
                    run_id=_attr(f, "run_id"), continues=_json_attr(f, "continues", what))


def describe(path: str | Path) -> list[str]:
    """Lines saying what a jwet file holds (``jwet info FILE``): its stamp and attributes,
    then every dataset with shape, dtype, units and description. Any HDF5 file is shown;
    damaged or non-HDF5 files raise :class:`InputError`."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{str(p)!r} does not exist")
    if p.is_dir():
        raise InputError(f"{str(p)!r} is a folder, not a file")
    if p.stat().st_size == 0:
        raise InputError(f"{str(p)!r} is empty (0 bytes), not a jwet file")
    try:
        if not h5py.is_hdf5(p):
            raise InputError(f"{str(p)!r} is not an HDF5 file")
        f = h5py.File(p, "r")
    except OSError as err:
        raise InputError(f"{str(p)!r} is damaged: {str(err).splitlines()[0]}") from None
    lines = []
    with f:
        kind = _attr(f, "kind", "?")
        lines.append(f"{p}: jwet {kind} file, schema {int(f.attrs.get('schema_version', 1))}"
                     + (f" ({_attr(f, 'description')})" if "description" in f.attrs else ""))
        for k in sorted(f.attrs):
            v = _attr(f, k)
            text = str(v)
            if len(text) > 200:
                text = text[:197] + "..."
            lines.append(f"  @{k} = {text}")

        def show(name, obj):
            if isinstance(obj, h5py.Dataset):
                u = _attr(obj, "units", "")
                d = _attr(obj, "description", "")
                lines.append(f"  /{name}  {obj.shape} {obj.dtype}" + (f" [{u}]" if u else "") + (f"  {d}" if d else ""))

        f.visititems(show)
    return lines


def export_vtk(path: str | Path, out: str | Path | None = None) -> Path:
    """ParaView files of a run (``jwet vtk RUN.h5``): per measure, the grains as points
    (``radius`` [m], and ``displacement`` [m] from the first snapshot) and the pore network
    as triangles (``state``, code table in the run file), in VTK XML PolyData files, with a
    ``run.pvd`` collection that orders them in time. Coordinates in metres, z = 0. Returns
    the path of the .pvd file (in ``out``, default a ``vtk`` folder beside the run file)."""
    path = Path(path)
    what = f"run file {str(path)!r}"
    with open_checked(path, "simulation", "run file") as f:
        times = _read(f, "measures/time", what)
        steps = _read(f, "measures/step", what)
        pos = _read(f, "snapshots/positions", what)
        tri = _read(f, "snapshots/pore_triangles", what)
        state = _read(f, "snapshots/pore_states", what)
        radius = _read(f, "grains/radius", what)
    out = Path(out) if out else path.parent / "vtk"
    out.mkdir(parents=True, exist_ok=True)

    def arr(name, a, ncomp=1, kind="Float64"):
        text = " ".join(repr(float(x)) if kind == "Float64" else str(int(x)) for x in np.ravel(a))
        return (f'<DataArray type="{kind}" Name="{name}" NumberOfComponents="{ncomp}" format="ascii">'
                f"{text}</DataArray>")

    def write(file, points, point_data, polys=None, cell_data=""):
        n_pts = points.shape[0]
        pts3 = np.c_[points, np.zeros(n_pts)]
        if polys is None:
            cells = f'<Verts>{arr("connectivity", np.arange(n_pts), kind="Int64")}' \
                    f'{arr("offsets", np.arange(1, n_pts + 1), kind="Int64")}</Verts>'
            counts = f'NumberOfVerts="{n_pts}" NumberOfPolys="0"'
        else:
            cells = f'<Polys>{arr("connectivity", polys.ravel(), kind="Int64")}' \
                    f'{arr("offsets", 3 * np.arange(1, polys.shape[0] + 1), kind="Int64")}</Polys>'
            counts = f'NumberOfVerts="0" NumberOfPolys="{polys.shape[0]}"'
        xml = (f'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">'
               f'<PolyData><Piece NumberOfPoints="{n_pts}" {counts} NumberOfLines="0" NumberOfStrips="0">'
               f'<PointData>{point_data}</PointData><CellData>{cell_data}</CellData>'
               f'<Points>{arr("points", pts3, 3)}</Points>{cells}</Piece></PolyData></VTKFile>\n')
        tmp = file.with_name(f".{file.name}.tmp-{os.getpid()}")
        tmp.write_text(xml)
        os.replace(tmp, file)

    entries = []
    for m in range(times.shape[0]):
        g = out / f"grains_{int(steps[m]):06d}.vtp"
        disp = np.linalg.norm(pos[m] - pos[0], axis=1)
        write(g, pos[m], arr("radius", radius) + arr("displacement", disp))
        real = np.any(tri[m] != 0, axis=(1, 2)) & np.all(np.isfinite(tri[m]), axis=(1, 2))
        t = tri[m][real]
        p = out / f"pores_{int(steps[m]):06d}.vtp"
        write(p, t.reshape(-1, 2), "", polys=np.arange(3 * t.shape[0]).reshape(-1, 3),
              cell_data=arr("state", state[m][real], kind="Int32") + arr("index", np.flatnonzero(real), kind="Int32"))
        tm = float(times[m]) if np.isfinite(times[m]) else float(m)
        entries += [f'<DataSet timestep="{tm!r}" part="0" file="{g.name}"/>',
                    f'<DataSet timestep="{tm!r}" part="1" file="{p.name}"/>']
    pvd = out / "run.pvd"
    pvd.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1"><Collection>\n'
                   + "\n".join(entries) + "\n</Collection></VTKFile>\n")
    return pvd

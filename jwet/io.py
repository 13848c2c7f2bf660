"""HDF5 in and out. Nothing else in jwet touches files.

Packing file layout (SI units; attributes say so)::

    /grains/position   (N, 2) float64   grain centres [m], origin at the cell centre
    /grains/radius     (N,)   float64   [m]
    attrs: phi0, seed, scene (JSON of jwet.scene.Scene), info (JSON), jwet_version, kind = "packing"
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

import jwet
from jwet.grains.packing import Packing
from jwet.scene import scene_from_dict


def save_packing(path: str | Path, packing: Packing) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = "packing"
        f.attrs["jwet_version"] = jwet.__version__
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["scene"] = json.dumps(packing.scene.to_dict())
        f.attrs["info"] = json.dumps(packing.info)
        g = f.create_group("grains")
        pos = g.create_dataset("position", data=np.asarray(packing.positions, dtype=np.float64))
        pos.attrs["units"] = "m"
        rad = g.create_dataset("radius", data=np.asarray(packing.radii, dtype=np.float64))
        rad.attrs["units"] = "m"
    return path


def load_packing(path: str | Path) -> Packing:
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "packing":
            raise ValueError(f"{path} is not a jwet packing file (kind = {f.attrs.get('kind')!r})")
        scene = scene_from_dict(json.loads(f.attrs["scene"]))
        return Packing(
            positions=np.array(f["grains/position"]),
            radii=np.array(f["grains/radius"]),
            scene=scene,
            phi0=float(f.attrs["phi0"]),
            seed=int(f.attrs["seed"]),
            info=json.loads(f.attrs["info"]),
        )


# Flow result layout (jwet.flow.driver.FlowResult; SI units)::
#
#     /steps/{time, inlet_pressure, injected_volume, front_volume, invaded_volume, n_invaded, n_front, solves}
#     /events/{time, pore, kind, pressure}        kind names in attrs["kind_names"] (JSON)
#     /pores/{invasion_time, state, front_volume, coords, volume}
#     attrs: kind = "flow", status, error, message, contact_angle, injection_rate, jwet_version, info (JSON)

_FLOW_UNITS = {"time": "s", "inlet_pressure": "Pa", "injected_volume": "m^3", "front_volume": "m^3",
               "invaded_volume": "m^3", "n_invaded": "1", "n_front": "1", "solves": "1"}


def save_flow_result(path: str | Path, result, net=None, fluid=None, info: dict | None = None) -> Path:
    """Write a :class:`jwet.flow.driver.FlowResult` (and the pore coordinates/volumes of
    ``net``, the fluid parameters of ``fluid`` when given) to HDF5."""
    from jwet.flow.interface import EVENT_NAMES

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = "flow"
        f.attrs["jwet_version"] = jwet.__version__
        f.attrs["status"] = result.status
        f.attrs["error"] = result.error
        f.attrs["message"] = result.message
        f.attrs["info"] = json.dumps(info or {})
        if fluid is not None:
            f.attrs["contact_angle"] = float(fluid.contact_angle)
            f.attrs["injection_rate"] = float(fluid.injection_rate)
        s = f.create_group("steps")
        for name, unit in _FLOW_UNITS.items():
            s.create_dataset(name, data=np.asarray(getattr(result, name))).attrs["units"] = unit
        e = f.create_group("events")
        e.attrs["kind_names"] = json.dumps({int(k): v for k, v in EVENT_NAMES.items()})
        for name, src, unit in (("time", "event_time", "s"), ("pore", "event_pore", "1"),
                                ("kind", "event_kind", "1"), ("pressure", "event_pressure", "Pa")):
            e.create_dataset(name, data=np.asarray(getattr(result, src))).attrs["units"] = unit
        p = f.create_group("pores")
        p.create_dataset("invasion_time", data=np.asarray(result.invasion_time)).attrs["units"] = "s"
        p.create_dataset("state", data=np.asarray(result.final.pore_state))
        p.create_dataset("front_volume", data=np.asarray(result.final.front_volume)).attrs["units"] = "m^3"
        if net is not None:
            p.create_dataset("coords", data=np.asarray(net.pore_coords)).attrs["units"] = "m"
            p.create_dataset("volume", data=np.asarray(net.pore_volume)).attrs["units"] = "m^3"
    return path


def load_flow_result(path: str | Path) -> dict:
    """Read a flow file written by :func:`save_flow_result` into a dict of numpy arrays
    (keys ``steps/...``, ``events/...``, ``pores/...`` and the attributes)."""
    out = {}
    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "flow":
            raise ValueError(f"{path} is not a jwet flow file (kind = {f.attrs.get('kind')!r})")
        out.update({k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()})
        for g in ("steps", "events", "pores"):
            for name, ds in f[g].items():
                out[f"{g}/{name}"] = np.array(ds)
    return out

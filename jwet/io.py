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


# Checkpoint layout (jwet.coupling.checkpoint): /state/<name> arrays of state_arrays(),
# /packing (as a packing file's /grains), attrs: kind = "checkpoint", scene, phi0, seed,
# fluid (JSON), material (JSON), options (JSON of CouplingOptions).


def _options_to_json(options) -> str:
    import dataclasses

    return json.dumps(dataclasses.asdict(options))


def _options_from_json(text: str):
    from jwet.coupling.simulate import CouplingOptions
    from jwet.flow.interface import FlowOptions
    from jwet.flow.pressure import SolverOptions

    d = json.loads(text)
    flow = d.pop("flow")
    solver = flow.pop("solver")
    # checkpoints written before these options existed ran the scatter-Jacobi CG: keep it,
    # so that their restarts stay bit-identical
    flow.setdefault("coarse_grid", 0)
    solver.setdefault("max_degree", 0)
    return CouplingOptions(**d, flow=FlowOptions(**flow, solver=SolverOptions(**solver)))


def save_checkpoint(path: str | Path, coupled, packing: Packing, options) -> Path:
    """Write a restartable checkpoint of a coupled run (:mod:`jwet.coupling.checkpoint`)."""
    import dataclasses

    from jwet.coupling.checkpoint import state_arrays

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["kind"] = "checkpoint"
        f.attrs["jwet_version"] = jwet.__version__
        f.attrs["scene"] = json.dumps(packing.scene.to_dict())
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["info"] = json.dumps(packing.info)
        f.attrs["fluid"] = json.dumps({k.name: float(getattr(coupled.fluid, k.name))
                                       for k in dataclasses.fields(coupled.fluid)})
        f.attrs["material"] = json.dumps({k.name: float(getattr(coupled.material, k.name))
                                          for k in dataclasses.fields(coupled.material)})
        f.attrs["options"] = _options_to_json(options)
        g = f.create_group("grains")
        g.create_dataset("position", data=np.asarray(packing.positions))
        g.create_dataset("radius", data=np.asarray(packing.radii))
        s = f.create_group("state")
        for name, arr in state_arrays(coupled).items():
            s.create_dataset(name, data=arr)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path):
    """Read a checkpoint: returns (coupled, packing, fluid, material, options)."""
    import jax.numpy as jnp

    from jwet.coupling.checkpoint import restore_state
    from jwet.flow.interface import FluidProperties
    from jwet.params import GrainMaterial

    with h5py.File(path, "r") as f:
        if f.attrs.get("kind") != "checkpoint":
            raise ValueError(f"{path} is not a jwet checkpoint (kind = {f.attrs.get('kind')!r})")
        packing = Packing(positions=np.array(f["grains/position"]), radii=np.array(f["grains/radius"]),
                          scene=scene_from_dict(json.loads(f.attrs["scene"])), phi0=float(f.attrs["phi0"]),
                          seed=int(f.attrs["seed"]), info=json.loads(f.attrs["info"]))
        fluid = FluidProperties(**{k: jnp.asarray(v) for k, v in json.loads(f.attrs["fluid"]).items()})
        material = GrainMaterial(**json.loads(f.attrs["material"]))
        options = _options_from_json(f.attrs["options"])
        arrays = {}
        f["state"].visititems(lambda name, obj: arrays.__setitem__(name, np.array(obj))
                              if isinstance(obj, h5py.Dataset) else None)
    return restore_state(arrays, packing, fluid, material, options), packing, fluid, material, options


def save_simulation(path: str | Path, result, packing: Packing, info: dict | None = None) -> Path:
    """Write a coupled run (:class:`jwet.coupling.simulate.SimulationResult`) to HDF5.

    Layout: /steps/* per coupling step (time, inlet_pressure, n_invaded, relax_steps,
    unbalanced_ratio, max_displacement, volume_error); /measures/* (step, time, phi_outside,
    phi_invaded, cavity_radius, tau_max, pressure_grains, contact_number); /snapshots/
    {positions (M,N,2), pore_states (M,P), pore_triangles (M,P,3,2)}; /flow/{time,
    inlet_pressure} per flow step; /events/{time, kind}; /grains as a packing file; attrs:
    kind = "simulation", status, contact_angle, injection_rate, surface_tension,
    viscosity_invading, viscosity_defending, phi0, seed, scene, info (JSON).
    """
    from jwet.flow.interface import EVENT_NAMES

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    c = result.final
    with h5py.File(path, "w") as f:
        f.attrs["kind"] = "simulation"
        f.attrs["jwet_version"] = jwet.__version__
        f.attrs["status"] = result.status
        f.attrs["contact_angle"] = float(c.fluid.contact_angle)
        f.attrs["injection_rate"] = float(c.fluid.injection_rate)
        f.attrs["surface_tension"] = float(c.fluid.surface_tension)
        f.attrs["viscosity_invading"] = float(c.fluid.viscosity_invading)
        f.attrs["viscosity_defending"] = float(c.fluid.viscosity_defending)
        f.attrs["phi0"] = packing.phi0
        f.attrs["seed"] = packing.seed
        f.attrs["scene"] = json.dumps(packing.scene.to_dict())
        f.attrs["info"] = json.dumps(info or {})
        g = f.create_group("grains")
        g.create_dataset("position", data=np.asarray(packing.positions)).attrs["units"] = "m"
        g.create_dataset("radius", data=np.asarray(packing.radii)).attrs["units"] = "m"
        units = {"time": "s", "inlet_pressure": "Pa", "n_invaded": "1", "relax_steps": "1", "unbalanced_ratio": "1",
                 "max_displacement": "m", "volume_error": "1"}
        s = f.create_group("steps")
        for k, u in units.items():
            s.create_dataset(k, data=np.asarray(getattr(result, k))).attrs["units"] = u
        m = f.create_group("measures")
        for k, src, u in (("step", "measure_step", "1"), ("time", "measure_time", "s"),
                          ("phi_outside", "phi_outside", "1"), ("phi_invaded", "phi_invaded", "1"),
                          ("cavity_radius", "cavity_radius", "m"), ("cavity_area", "cavity_area", "m^2"),
                          ("tau_max", "tau_max", "Pa"),
                          ("pressure_grains", "pressure_grains", "Pa"), ("contact_number", "contact_number", "1")):
            m.create_dataset(k, data=np.asarray(getattr(result, src))).attrs["units"] = u
        sn = f.create_group("snapshots")
        active = np.asarray(c.grains.active)          # a padded batch member: its own grains only
        sn.create_dataset("positions", data=result.positions[:, active], compression="gzip").attrs["units"] = "m"
        sn.create_dataset("pore_states", data=result.pore_states, compression="gzip")
        sn.create_dataset("pore_triangles", data=result.pore_triangles, compression="gzip").attrs["units"] = "m"
        fl = f.create_group("flow")
        fl.create_dataset("time", data=result.flow_time).attrs["units"] = "s"
        fl.create_dataset("inlet_pressure", data=result.flow_inlet_pressure).attrs["units"] = "Pa"
        ev = f.create_group("events")
        ev.attrs["kind_names"] = json.dumps({int(k): v for k, v in EVENT_NAMES.items()})
        ev.create_dataset("time", data=result.event_time).attrs["units"] = "s"
        ev.create_dataset("kind", data=result.event_kind)
    return path

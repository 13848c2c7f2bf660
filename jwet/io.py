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

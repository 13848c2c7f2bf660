"""Small, loaded packs for the sensitivity tests, the notebook and the benchmark.

The ``mini`` scene is the smallest annulus the scene rules allow (R_out = 1.7 mm, width
4 d): 93 grains at φ0 = 0.80 (0.84 needs overlaps beyond the packing limit in a cell this
small). A load of the kind the fluid exerts, radial from the port plus an azimuthal part
on the outer grains (a shear), keeps every grain in contact.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.grains.state import Grains
from jwet.params import GrainMaterial
from jwet.scene import Scene

MINI_SCENE = Scene(name="mini", outer_radius=1.7e-3)


def mini_packing(phi0: float = 0.80, seed: int = 3, cache: str | Path | None = None):
    """(positions (N, 2), radii (N,)) of ``jwet.grains.packing.pack(MINI_SCENE, phi0, seed)``;
    read from / written to the ``.npz`` file ``cache`` when given."""
    if cache is not None and Path(cache).exists():
        d = np.load(cache)
        return d["positions"], d["radii"]
    from jwet.grains.packing import pack

    p = pack(MINI_SCENE, phi0, seed=seed)
    if cache is not None:
        np.savez(cache, positions=p.positions, radii=p.radii)
    return p.positions, p.radii


@dataclass
class LoadedPack:
    """A pack relaxed by jwet's DEM under a constant load (host objects)."""

    dem: dyn.DEM
    grains: Grains
    state: object
    load: jnp.ndarray
    material: GrainMaterial
    result: object


def shear_load(positions, radial: float = 2e-4, azimuthal: float = 2e-4, r_shear: float = 1.0e-3):
    """Load (N, 2) [N]: ``radial`` outward on every grain, plus ``azimuthal`` (counter-clockwise)
    on the grains farther than ``r_shear`` from the centre."""
    x = jnp.asarray(positions)
    r = jnp.linalg.norm(x, axis=1, keepdims=True)
    er = x / r
    et = jnp.stack([-er[:, 1], er[:, 0]], axis=1)
    return radial * er + azimuthal * et * (r > r_shear)


def loaded_pack(positions, radii, scene: Scene = MINI_SCENE, material: GrainMaterial | None = None, load=None,
                tolerance: float = 1e-7, max_steps: int = 100_000) -> LoadedPack:
    """Relax the pack under ``load`` (default :func:`shear_load`) with jwet's Cundall DEM."""
    material = (GrainMaterial() if material is None else material).as_arrays()
    n = len(radii)
    grains = Grains(jnp.asarray(radii), jnp.ones(n, bool))
    dem = dyn.dem_for_scene(scene, n)
    load = shear_load(positions) if load is None else jnp.asarray(load)
    st = dyn.init_state(dem, jnp.asarray(positions), grains, material, external_force=load)
    dt = dyn.default_time_step(grains, material)
    st, res = dyn.relax(dem, st, grains, material, dt, tolerance=tolerance, external_force=load, max_steps=max_steps)
    st = st.replace(velocity=jnp.zeros_like(st.velocity), spin=jnp.zeros_like(st.spin))
    return LoadedPack(dem, grains, st, load, material, res)

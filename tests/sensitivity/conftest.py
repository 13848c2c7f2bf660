"""Shared fixtures of the sensitivity tests: a loaded, relaxed mini pack and its reference."""

from pathlib import Path

import jax.numpy as jnp
import pytest

from jwet.params import GrainMaterial
from jwet.sensitivity import equilibrium as eq
from jwet.sensitivity import examples as ex

DATA = Path(__file__).resolve().parents[1] / "data"

#: Friction of the DEM relaxation, and the slightly lower friction of the reference: after a
#: relaxation no contact sits exactly on the Coulomb cone (the largest |F_t|/μF_n here is
#: 0.998), so dx*/dμ of the incremental equilibrium would be exactly zero; lowering μ by 1 %
#: puts the contacts above 0.99 of the cone on it (they slide), and μ then matters.
MU_RELAX, MU_REF = 0.1, 0.099


@pytest.fixture(scope="session")
def mini_loaded():
    """(LoadedPack, Reference, EquilibriumParams, material at MU_REF, window)."""
    pos, rad = ex.mini_packing(cache=DATA / "mini_pack_phi080_seed3.npz")
    lp = ex.loaded_pack(pos, rad, material=GrainMaterial(friction=MU_RELAX),
                        load=ex.shear_load(pos, radial=2e-4, azimuthal=1e-3))
    mat = lp.material.replace(friction=jnp.asarray(MU_REF))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    s = ex.MINI_SCENE
    window = (s.inner_radius + 0.5 * s.mean_diameter, s.outer_radius - 0.5 * s.mean_diameter)
    return lp, ref, prm, mat, window

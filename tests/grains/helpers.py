"""Small systems shared by the grain tests."""

import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.grains.state import Grains
from jwet.params import GrainMaterial

#: Pairs are placed this far from the cell centre, away from both walls of a cell
#: with R_in = 0.5 mm and R_out = 13.25 mm.
OFFSET = np.array([5e-3, 0.0])


def two_grain_system(radii, positions, velocities, spins=(0.0, 0.0), material=None, skin=None):
    """A DEM with two free grains far from the walls, in their initial state."""
    material = (material or GrainMaterial(local_damping=0.0)).as_arrays()
    radii = jnp.asarray(radii, dtype=jnp.float64)
    grains = Grains(radius=radii, active=jnp.ones(2, bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, 2, float(radii.max()), skin=skin, n_parked=0)
    state = dyn.init_state(dem, np.asarray(positions) + OFFSET, grains, material,
                           velocity=np.asarray(velocities), spin=np.asarray(spins))
    return dem, state, grains, material

"""jwet: fluid injection into wet granular media, in JAX.

A "moving capacitor" pore-network model of two-phase flow coupled two ways with a
discrete element model of frictional Hertz-Mindlin disks in a radial Hele-Shaw cell
(Meng, Primkulov, Yang, Kwok & Juanes, Phys. Rev. Research 2, 022012, 2020).

The package never changes JAX's global configuration at import. Float64 is the default
precision; entry points check that ``jax_enable_x64`` is on (see :mod:`jwet.config`).
"""

__version__ = "0.1.0"

from jwet.config import require_x64, x64_enabled  # noqa: F401
from jwet.scene import Scene, scene_by_name, load_scene  # noqa: F401
from jwet.params import GrainMaterial  # noqa: F401

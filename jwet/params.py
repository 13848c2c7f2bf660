"""Array parameters: the quantities a user sweeps and differentiates.

Each parameter set is a frozen dataclass registered as a JAX pytree whose fields are all
leaves, so a batch of materials is the same class holding arrays with a leading axis and
``jax.vmap`` maps over it. Static sizes (grain count, neighbour capacity) live elsewhere
(:mod:`jwet.scene`, :class:`jwet.grains.state.Capacities`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jwet.validate import MATERIAL_RANGES, check_range, is_checkable


def _register_checked(cls):
    """Register a frozen dataclass as a pytree whose leaves are all its fields, keyed by
    name. JAX rebuilds it without calling ``__init__`` (so without ``__post_init__``'s
    checks): a rebuilt instance may hold tracers, placeholders or cotangents (the gradient of
    a loss with respect to a material is a GrainMaterial of any signs); only instances built
    by hand are checked."""
    names = tuple(f.name for f in dataclasses.fields(cls))

    def flatten_with_keys(x):
        return [(jax.tree_util.GetAttrKey(n), getattr(x, n)) for n in names], None

    def flatten(x):
        return [getattr(x, n) for n in names], None

    def unflatten(_, leaves):
        obj = object.__new__(cls)
        for n, v in zip(names, leaves):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


@_register_checked
@dataclass(frozen=True)
class GrainMaterial:
    """Grain material and contact-law parameters (SI units). Paper values by default.

    Attributes:
      shear_modulus: G [Pa] (50 MPa).
      poisson_ratio: ν (0.5, quasi-incompressible).
      friction: Coulomb friction coefficient μ, grain-grain and grain-wall (0.3).
      density: ρ [kg/m³] (1040).
      local_damping: Cundall local damping coefficient α in F_d = −α|F| sign(v) (0.7,
        the common PFC choice for quasi-static work); 0 switches damping off.
    """

    shear_modulus: jax.Array | float = 50e6
    poisson_ratio: jax.Array | float = 0.5
    friction: jax.Array | float = 0.3
    density: jax.Array | float = 1040.0
    local_damping: jax.Array | float = 0.7

    def __post_init__(self):
        # concrete values only: JAX rebuilds this pytree with tracers or placeholders inside
        # jit/vmap, where the values were checked when they entered
        where = "GrainMaterial"
        for name, lo, hi, lo_open, hi_open, unit in MATERIAL_RANGES:
            value = getattr(self, name)
            if is_checkable(value):
                check_range(name, value, lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, source=where)

    def replace(self, **changes) -> "GrainMaterial":
        return dataclasses.replace(self, **changes)

    def as_arrays(self, dtype=None) -> "GrainMaterial":
        """The same parameters as JAX arrays of ``dtype`` (default: JAX's float)."""
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), self)

    # Derived moduli, for two grains of the same material (docs/model.md §R2.1).
    @property
    def young_modulus(self):
        """E = 2G(1 + ν)."""
        return 2.0 * self.shear_modulus * (1.0 + self.poisson_ratio)

    @property
    def effective_young_modulus(self):
        """E* = E / (2(1 − ν²)), the Hertz modulus of a pair of like grains (100 MPa)."""
        return self.young_modulus / (2.0 * (1.0 - self.poisson_ratio**2))

    @property
    def effective_shear_modulus(self):
        """G* = G / (2(2 − ν)), the Mindlin modulus of a pair of like grains."""
        return self.shear_modulus / (2.0 * (2.0 - self.poisson_ratio))


_MATERIAL_RANGES = MATERIAL_RANGES


def stack(params_list):
    """Stack parameter sets of one class along a new leading axis, for ``jax.vmap``."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *params_list)


def rayleigh_time(radius: float, material: GrainMaterial) -> float:
    """Rayleigh wave time T_R = π R √(ρ/G) / (0.1631 ν + 0.8766) [s] (docs/model.md §R2.3).

    2.24 µs for R = 150 µm with the paper's material. The critical DEM time step of a
    Hertzian packing is a fraction of T_R of the smallest grain. For a batch of
    materials (arrays), the smallest T_R of the batch.
    """
    import numpy as np

    rho = np.asarray(material.density, dtype=float)
    g = np.asarray(material.shear_modulus, dtype=float)
    nu = np.asarray(material.poisson_ratio, dtype=float)
    return float(np.min(math.pi * radius * np.sqrt(rho / g) / (0.1631 * nu + 0.8766)))

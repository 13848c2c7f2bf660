"""The two fluids and the injection: :class:`FluidProperties` and the capillary number.

The paper's water (invading) and oil (defending), γ = 13 mN/m, η_w = 8.9e-4 Pa·s,
η_o = 0.34 Pa·s, Q = 4.3e-11 m³/s (docs/model.md §R1), and the modified capillary number

    Ca* = η_def Q R_out / (γ h d²)                                                     (1)

(0.50 with the paper's values; R_out the cell radius, h the gap, d the mean grain diameter).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jwet.validate import InputError, check_range, is_checkable

#: (field, lo, hi, lo open, unit): θ in [0, 180] degrees, γ, η and Q strictly positive.
FLUID_RANGES = (("contact_angle", 0.0, 180.0, False, "deg"),
                ("surface_tension", 0.0, None, True, "N/m"),
                ("viscosity_invading", 0.0, None, True, "Pa s"),
                ("viscosity_defending", 0.0, None, True, "Pa s"),
                ("injection_rate", 0.0, None, True, "m^3/s"))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FluidProperties:
    """Array parameters of the two fluids and the injection (SI; vmappable).

    Attributes:
      contact_angle: θ through the invading fluid [degrees] (> 90 drainage, < 90 imbibition).
      surface_tension: γ [N/m].
      viscosity_invading, viscosity_defending: η_inv, η_def [Pa·s].
      injection_rate: Q [m³/s] at the port.

    Concrete values (every entry of an array) are checked at construction: finite,
    θ ∈ [0, 180], γ, η, Q > 0 (:class:`jwet.validate.InputError`, one line). Tracers
    (construction inside ``jit``/``vmap``/``grad``) are not checked: their values were
    checked where they entered.
    """

    contact_angle: jax.Array
    surface_tension: jax.Array
    viscosity_invading: jax.Array
    viscosity_defending: jax.Array
    injection_rate: jax.Array

    def __post_init__(self):
        for name, lo, hi, lo_open, unit in FLUID_RANGES:
            value = getattr(self, name)
            if is_checkable(value):
                check_range(name, value, lo, hi, lo_open=lo_open, unit=unit, source="FluidProperties")


def paper_fluids(contact_angle, injection_rate=4.3e-11) -> FluidProperties:
    """The paper's water (invading) and oil (defending), γ = 13 mN/m (docs/model.md §R1)."""
    f = jnp.result_type(float)
    # before the conversion, so that a string or a bool is refused by name, in one line
    for name, value in (("contact_angle", contact_angle), ("injection_rate", injection_rate)):
        if isinstance(value, str):
            raise InputError(f"{name} = {value!r} (from paper_fluids): expected a number, got a string")
    check_range("contact_angle", contact_angle, 0.0, 180.0, unit="deg", source="paper_fluids")
    check_range("injection_rate", injection_rate, 0.0, None, lo_open=True, unit="m^3/s", source="paper_fluids")
    return FluidProperties(contact_angle=jnp.asarray(contact_angle, f),
                           surface_tension=jnp.asarray(13e-3, f),
                           viscosity_invading=jnp.asarray(8.9e-4, f),
                           viscosity_defending=jnp.asarray(0.34, f),
                           injection_rate=jnp.asarray(injection_rate, f))


def capillary_number(fluid: FluidProperties, scene) -> jax.Array:
    """Ca* = η_def Q R_out / (γ h d²) of the paper, Eq. (1) (0.50 with its values)."""
    return (fluid.viscosity_defending * fluid.injection_rate * scene.outer_radius
            / (fluid.surface_tension * scene.gap * scene.mean_diameter ** 2))


def rate_for_capillary_number(ca, scene, surface_tension=13e-3, viscosity_defending=0.34) -> float:
    """The injection rate Q [m³/s] that gives Ca* = ``ca`` in ``scene``, Eq. (1)."""
    return float(ca) * surface_tension * scene.gap * scene.mean_diameter ** 2 / (
        viscosity_defending * scene.outer_radius)

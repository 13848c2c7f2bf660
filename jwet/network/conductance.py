"""Throat conductance: the Hele-Shaw-like law with a floor aperture for touching beads.

docs/model.md §R3.1: the grains are beads (d = 300 µm) in a gap h = 330 µm, so fluid passes
over and under them and the in-plane gap w between two disks is not the aperture that
matters. Ca* = η Q R_out / (γ h d²) presumes a sheet transmissivity of order h d²; the
rectangular-duct law h w³/(12 η L) makes the pack 10⁴ times less permeable than that and
turns every injection into viscous fingering. jwet uses the Hele-Shaw-like law

    g = w_eff h³ / (12 η L),      w_eff = max(w, w_floor),                      (1)

the flow rate per unit pressure drop of a slot of in-plane width w_eff and height h over
a length L (plane Poiseuille, q = −h³/(12η) ∂p/∂x per unit width). L is the throat length
of :mod:`jwet.network.geometry` (distance between the two pore centres) and is floored
at ``min_length``.

The floor aperture stands for the lens-shaped opening above and below the equator of two
touching spheres. Summing slot flow over the height, with two spheres of radius R in
contact at mid-gap and the layers above and below the beads (|z| > R) counted as a slot
one bead wide (2R), as in docs/model.md §R3.2:

    ∫ width(z)³/12 dz = (2/3) R³ [h − (15π/8 − 4) R],  width(z) = 2R − 2√(R² − z²),

(∫_{−1}^{1} (1 − √(1 − u²))³ du = 6 − 15π/8), so the equivalent Hele-Shaw width is

    w_floor = 8 R³ [h − (15π/8 − 4) R] / h³                                     (2)

= 34.9 µm = 0.116 d for the paper's R = 150 µm, h = 330 µm (docs/model.md §R3.2: 1.04e-16 m⁴).

Beads larger than the gap (2R > h: the scene's size distribution reaches R = 1.25 R̄ = 187 µm,
h/2 = 165 µm) are spheres cut by the plates: no layers above and below, the same lens
width(z) over |z| ≤ h/2. With a = h/(2R) ≤ 1,

    w_floor = 8 R⁴ F(a) / h³,   F(a) = ∫_{−a}^{a} (1 − √(1 − u²))³ du
            = 2 [4a − a³ − 2(a s + asin a) + asin(a)/8 − a s (1 − 2a²)/8],  s = √(1 − a²),   (2b)

(expanding (1 − s)³ with s² = 1 − u²: 4 − 3u² − (4 − u²) s); F(1) = 6 − 15π/8, so (2b)
meets (2) at 2R = h with the same value and slope (18.07 µm there). w_floor is largest at
R = 3h/(4(15π/8 − 4)) = 0.40 h and falls for larger beads on both branches: at a fixed gap a
larger pair leaves thinner layers above and below (h/2 − R) and flatter flanks at the
contact. Before (2b) every pair with R̄ ≥ h/2 was clipped to R̄ = h/2, i.e. one and the
same aperture 18.07 µm. For
w > 0 the same sum (layers above and below still one bead wide) gives 1.46e-16 m⁴ at
w = 45 µm, i.e. w_eq = 48.6 µm ≈ w: the law (1) follows the bead estimate within 25 %
from touching grains to w = d/2 (ratios 0.81 to 1.23). The floor keeps touching
grains from sealing throats (60 % of the edges of a dense pack join touching grains);
their higher capillary entry pressure is the flow layer's business.

The viscosity is an argument, so that the flow layer can use per-fluid values (water
8.9e-4 Pa·s, oil 0.34 Pa·s) and two fluids in series.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

#: Water and oil of the paper [Pa·s].
VISCOSITY_WATER = 8.9e-4
VISCOSITY_OIL = 0.34


def bead_floor_aperture(radius, gap):
    """Equivalent Hele-Shaw width of the opening round two touching beads [m]: Eq. (2) for
    2R ≤ h, Eq. (2b) (spheres cut by the plates) for 2R > h. Works on floats and arrays."""
    c = 15.0 * math.pi / 8.0 - 4.0
    r = jnp.asarray(radius, jnp.result_type(float))
    fits = 2.0 * r <= gap
    small = 8.0 * r**3 * (gap - c * r) / gap**3
    a = jnp.where(fits, 1.0, gap / (2.0 * jnp.where(fits, 1.0, r)))
    s = jnp.sqrt(jnp.maximum(1.0 - a * a, 0.0))
    asn = jnp.arcsin(jnp.clip(a, -1.0, 1.0))
    f = 2.0 * (4.0 * a - a**3 - 2.0 * (a * s + asn) + asn / 8.0 - a * s * (1.0 - 2.0 * a * a) / 8.0)
    return jnp.where(fits, small, 8.0 * r**4 * f / gap**3)


def default_floor_aperture(spec) -> float:
    """Eq. (2) for the mean grain of the scene (34.9 µm in the paper's cell).

    A static number of the scene: evaluated eagerly even when called inside a trace."""
    with jax.ensure_compile_time_eval():
        return float(bead_floor_aperture(0.5 * spec.mean_diameter, spec.gap))


def default_min_length(spec) -> float:
    """Floor of the throat length in Eq. (1): 5 % of the mean diameter."""
    return 0.05 * spec.mean_diameter


def hydraulic_conductance(width, length, gap, viscosity, floor_aperture, min_length=0.0):
    """Eq. (1): g = max(w, w_floor) h³ / (12 η max(L, L_min)) [m³/(Pa·s)].

    Args:
      width: in-plane aperture w [m] (w ≤ 0 for touching or overlapping grains).
      length: throat length L [m].
      gap: h [m].
      viscosity: η [Pa·s], scalar or per throat.
      floor_aperture: w_floor [m]; pass 0 for an open boundary (no floor).
      min_length: L_min [m].
    """
    w_eff = jnp.maximum(width, floor_aperture)
    ell = jnp.maximum(length, min_length)
    ok = ell > 0
    return jnp.where(ok, w_eff * gap**3 / (12.0 * viscosity * jnp.where(ok, ell, 1.0)), 0.0)


def throat_conductance(topology, geometry, spec, viscosity, *, floor_aperture=None, min_length=None):
    """Conductance of every throat of a network, Eq. (1); zero on padded lanes.

    Pore–pore throats use the floor aperture; inlet and outlet throats (the port and the
    rim are open boundaries, their width is the arc of the wall inside the pore) do not.

    Args:
      topology, geometry: from :func:`jwet.network.triangulate.triangulate` and
        :func:`jwet.network.geometry.network_geometry`.
      spec: the :class:`~jwet.network.spec.NetworkSpec` (for h and the defaults).
      viscosity: η [Pa·s], scalar or (T,).
      floor_aperture: w_floor [m] (default :func:`default_floor_aperture`).
      min_length: L_min [m] (default :func:`default_min_length`).
    """
    if floor_aperture is None:
        floor_aperture = default_floor_aperture(spec)
    if min_length is None:
        min_length = default_min_length(spec)
    boundary = topology.throat_inlet | topology.throat_outlet
    floor = jnp.where(boundary, 0.0, floor_aperture)
    g = hydraulic_conductance(geometry.throat_width, geometry.throat_length, spec.gap, viscosity, floor, min_length)
    return jnp.where(topology.throat_mask, g, 0.0)

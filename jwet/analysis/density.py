"""Packing fraction in a radial window, from exact disk-annulus intersection areas.

φ(r_1, r_2) = Σ_i |D_i ∩ {r_1 ≤ |x| ≤ r_2}| / (π (r_2² − r_1²)),

with |D ∩ B_ρ| the area of disk D (centre distance d from the cell centre, radius R)
inside the centred circle of radius ρ (the circle-circle lens):

    0                                   if d ≥ R + ρ
    π min(R, ρ)²                        if d ≤ |ρ − R|
    R² acos(c_1) + ρ² acos(c_2) − ½ √((−d+R+ρ)(d+R−ρ)(d−R+ρ)(d+R+ρ))   otherwise,
    c_1 = (d² + R² − ρ²)/(2dR),  c_2 = (d² + ρ² − R²)/(2dρ).

Overlaps between grains are counted twice, as in φ0 = Σ π R²/A (the paper's definition).
"""

from __future__ import annotations

import math

import jax.numpy as jnp


def _safe_acos(x):
    return jnp.arccos(jnp.clip(x, -1.0 + 1e-15, 1.0 - 1e-15))


def disk_area_inside_circle(distance, radius, rho):
    """Area of the disk (centre at ``distance`` from the origin, ``radius``) inside |x| ≤ ρ."""
    d, r = distance, radius
    rho = jnp.asarray(rho, dtype=jnp.result_type(d))
    outside = d >= r + rho
    inside = d <= jnp.abs(rho - r)
    lens = ~(outside | inside)
    d_s = jnp.where(lens, d, 1.0)
    r_s = jnp.where(lens, r, 1.0)
    rho_s = jnp.where(lens, rho, 1.0)
    c1 = (d_s**2 + r_s**2 - rho_s**2) / (2 * d_s * r_s)
    c2 = (d_s**2 + rho_s**2 - r_s**2) / (2 * d_s * rho_s)
    k = (-d_s + r_s + rho_s) * (d_s + r_s - rho_s) * (d_s - r_s + rho_s) * (d_s + r_s + rho_s)
    lens_area = r_s**2 * _safe_acos(c1) + rho_s**2 * _safe_acos(c2) - 0.5 * jnp.sqrt(jnp.maximum(k, 0.0))
    full = math.pi * jnp.minimum(r, rho) ** 2
    return jnp.where(outside, 0.0, jnp.where(inside, full, lens_area))


def packing_fraction_window(position, radius, r_inner, r_outer, active=None):
    """φ of the grains in the annulus r_inner ≤ |x| ≤ r_outer (exact areas)."""
    d = jnp.sqrt(jnp.sum(position**2, axis=-1))
    area = disk_area_inside_circle(d, radius, r_outer) - disk_area_inside_circle(d, radius, r_inner)
    if active is not None:
        area = jnp.where(active, area, 0.0)
    return jnp.sum(area) / (math.pi * (r_outer**2 - r_inner**2))

"""Per-grain Cauchy stress and its invariants (the jamming analysis of Meng et al. 2020).

    σ_ab = −(1/V) Σ_c (x^c − x)_a F^c_b

summed over the contacts c of a grain (grain-grain and grain-wall), with x^c the contact
point, x^c − x = (R − δ/2) n, and F^c the force *on* the grain. The minus sign makes
compression positive (the convention of granular mechanics, and the one in which the
paper's P "rises above a near-zero background"). V is the grain's volume as a bead,
(4/3)πR³, the same body whose mass the dynamics use (docs/model.md, 'Mass'), so σ is in
pascals.

    P = tr σ = σ_xx + σ_yy                       (the paper's definition)
    τ_max = (σ_max − σ_min)/2 = √(((σ_xx − σ_yy)/2)² + σ_xy²)

with the eigenvalues of the symmetric part of σ (the Love-Weber sum is symmetric at
equilibrium, and only approximately so while grains accelerate).
"""

from __future__ import annotations

import math

import jax.numpy as jnp


def grain_stress(pairs: dict, walls: dict, radius, active=None):
    """σ (N, 2, 2) of each grain from the contact dicts of ``jwet.grains.dynamics.evaluate``."""
    branch_p = pairs["lever"][..., None] * pairs["normal"]  # (N, M, 2)
    branch_w = walls["lever"][..., None] * walls["normal"]  # (N, 2, 2)
    fp = jnp.where(pairs["in_contact"][..., None], pairs["force"], 0.0)
    fw = jnp.where(walls["in_contact"][..., None], walls["force"], 0.0)
    moment = jnp.einsum("nma,nmb->nab", branch_p, fp) + jnp.einsum("nma,nmb->nab", branch_w, fw)
    volume = (4.0 / 3.0) * math.pi * radius**3
    sigma = -moment / volume[:, None, None]
    if active is not None:
        sigma = jnp.where(active[:, None, None], sigma, 0.0)
    return sigma


def pressure(sigma):
    """P = tr σ [Pa] per grain."""
    return sigma[..., 0, 0] + sigma[..., 1, 1]


def max_shear_stress(sigma):
    """τ_max = (σ_max − σ_min)/2 of the symmetric part of σ [Pa], finite-gradient at 0."""
    sxy = 0.5 * (sigma[..., 0, 1] + sigma[..., 1, 0])
    half_diff = 0.5 * (sigma[..., 0, 0] - sigma[..., 1, 1])
    sq = half_diff**2 + sxy**2
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def region_mean(values, mask):
    """Mean of per-grain ``values`` over the grains in ``mask`` (0 when the mask is empty)."""
    count = jnp.sum(mask)
    return jnp.sum(jnp.where(mask, values, 0.0)) / jnp.maximum(count, 1)

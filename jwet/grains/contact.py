"""Grain-grain contact law: Hertz normal force and Mindlin tangential force with Coulomb slip.

Normal force (Hertz), for an overlap δ = R_i + R_j − r > 0::

    F_n = (4/3) E* √R* δ^{3/2},      R* = R_i R_j / (R_i + R_j),  E* = E / (2(1 − ν²))

It is evaluated as the radial derivative of jax-md's ``energy.soft_sphere`` with α = 5/2,
which is this law when ε_ij = (4/3) E* √R*_ij σ_ij^{5/2} and σ_ij = R_i + R_j
(docs/model.md §R2.1: equal to round-off).

Tangential force (Mindlin, incremental, as PFC and LAMMPS ``tangential mindlin/force``)::

    k_t = 8 G* a,  a = √(R* δ),  G* = G / (2(2 − ν))
    F_t ← clip(F_t − k_t v_t Δt, ±μ F_n)

with the clipped value stored as history. In 2D the tangent space is one-dimensional,
so the history is one scalar per contact, in the contact frame; it is zeroed when the
contact opens. Conventions (LAMMPS; docs/model.md §R2.2): the relative tangential velocity uses
the full radii, the torque lever is R − δ/2.

Frame of a contact seen from grain i: n = (x_j − x_i)/r points from i to j and
t = ẑ × n = (−n_y, n_x). The scalar tangential velocity of i's contact point relative to
j's is v_t = (v_i − v_j)·t + ω_i R_i + ω_j R_j; it is the same number seen from j (n and
t both flip), so the two halves of a Dense neighbour list carry identical scalar
histories and the forces they give are exactly opposite.

References: Hertz (1882); Mindlin, J. Appl. Mech. 16 (1949); Cundall & Strack,
Géotechnique 29 (1979); LAMMPS ``pair_style granular`` documentation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax_md import energy

#: Hertz exponent of the soft-sphere energy, as an array: a Python float crashes inside
#: ``soft_sphere`` (docs/model.md §R2.1, jax-md pitfalls).
HERTZ_ALPHA = 2.5


def safe_norm(v: jax.Array, axis: int = -1, eps: float = 0.0) -> jax.Array:
    """|v| with a finite gradient at v = 0 (padded or coincident lanes)."""
    sq = jnp.sum(v * v, axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), eps)


def hertz_epsilon(effective_young, reduced_radius, sigma):
    """ε = (4/3) E* √R* σ^{5/2}: the soft-sphere energy scale that makes it Hertz."""
    return (4.0 / 3.0) * effective_young * jnp.sqrt(reduced_radius) * sigma**2.5


def hertz_normal_force(distance, sigma, effective_young, reduced_radius):
    """F_n ≥ 0, the repulsive Hertz force at centre distance r, from jax-md's energy.

    F_n = −dU/dr with U = jax_md.energy.soft_sphere(r; σ, ε, α = 5/2); zero for r ≥ σ.
    """
    eps = hertz_epsilon(effective_young, reduced_radius, sigma)
    alpha = jnp.asarray(HERTZ_ALPHA, dtype=jnp.result_type(distance))

    # Each pair energy depends on its own distance only, so the gradient of the sum is
    # the element-wise derivative.
    def total_energy(r):
        return jnp.sum(energy.soft_sphere(r, sigma, eps, alpha))

    return -jax.grad(total_energy)(distance)


def mindlin_stiffness(effective_shear, reduced_radius, overlap):
    """k_t = 8 G* a with contact radius a = √(R* δ) (zero where δ ≤ 0)."""
    positive = overlap > 0
    a = jnp.sqrt(jnp.where(positive, reduced_radius * overlap, 0.0))
    return jnp.where(positive, 8.0 * effective_shear * a, 0.0)


def coulomb_clip(tangential_force, normal_force, friction):
    """Clip a tangential force to the Coulomb cone |F_t| ≤ μ F_n."""
    limit = friction * jnp.maximum(normal_force, 0.0)
    return jnp.clip(tangential_force, -limit, limit)


def mindlin_update(history, tangential_velocity, stiffness, dt, normal_force, friction):
    """One incremental Mindlin step: F_t = clip(F_t,old − k_t v_t Δt, ±μF_n).

    Returns the new tangential force, which is also the history to store.
    ``dt = 0`` evaluates the force of the stored history without advancing it.
    """
    trial = history - stiffness * tangential_velocity * dt
    return coulomb_clip(trial, normal_force, friction)


def pair_contacts(
    position_i,
    position_j,
    velocity_i,
    velocity_j,
    spin_i,
    spin_j,
    radius_i,
    radius_j,
    history,
    valid,
    effective_young,
    effective_shear,
    friction,
    dt,
):
    """Forces of contact between grain i and neighbour j, on i, for arrays of pairs.

    All arguments broadcast over the pair shape (for a Dense list: (N, M)); positions
    and velocities carry a trailing axis of 2. ``valid`` masks padded lanes.

    Returns a dict of arrays over the pair shape:
      ``force`` (…, 2) on i; ``torque`` (…) on i about its centre; ``history``, the new
      tangential force scalar (zero where not in contact); ``normal_force``;
      ``normal`` (…, 2) from i to j; ``overlap`` δ; ``in_contact``; ``lever`` R_i − δ/2;
      ``stiffness_n`` dF_n/dδ = 2 E* a and ``stiffness_t`` k_t (for time-step checks).
    """
    dx = position_j - position_i
    r = safe_norm(dx)
    sigma = radius_i + radius_j
    overlap = sigma - r
    in_contact = valid & (overlap > 0) & (r > 0)
    safe_r = jnp.where(r > 0, r, 1.0)
    normal = jnp.where(in_contact[..., None], dx / safe_r[..., None], 0.0)
    tangent = jnp.stack([-normal[..., 1], normal[..., 0]], axis=-1)

    reduced = radius_i * radius_j / jnp.where(sigma > 0, sigma, 1.0)
    fn = hertz_normal_force(jnp.where(in_contact, r, sigma), sigma, effective_young, reduced)
    fn = jnp.where(in_contact, fn, 0.0)
    overlap_c = jnp.where(in_contact, overlap, 0.0)

    v_t = jnp.sum((velocity_i - velocity_j) * tangent, axis=-1) + spin_i * radius_i + spin_j * radius_j
    k_t = mindlin_stiffness(effective_shear, reduced, overlap_c)
    ft = mindlin_update(history, v_t, k_t, dt, fn, friction)
    ft = jnp.where(in_contact, ft, 0.0)

    force = -fn[..., None] * normal + ft[..., None] * tangent
    lever = radius_i - 0.5 * overlap_c
    torque = lever * ft
    a = jnp.sqrt(jnp.where(in_contact, reduced * overlap_c, 0.0))
    return dict(
        force=force,
        torque=torque,
        history=ft,
        normal_force=fn,
        normal=normal,
        overlap=overlap_c,
        in_contact=in_contact,
        lever=jnp.where(in_contact, lever, 0.0),
        stiffness_n=2.0 * effective_young * a,
        stiffness_t=k_t,
    )

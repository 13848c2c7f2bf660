"""Contacts of grains with the two rigid walls of the annulus.

The cell is centred on the origin. Grains live outside the inner wall (the injection
port, radius R_in) and inside the outer wall (the rim, radius R_out). A wall is a rigid,
motionless circle made of the grain material, so a grain-wall contact follows the same
Hertz-Mindlin law as a grain pair (:mod:`jwet.grains.contact`) with the wall's radius of
curvature in R*::

    inner wall (convex):   δ = R_in + R_i − |x_i|,   R* = R_i R_in / (R_in + R_i)
    outer wall (concave):  δ = |x_i| + R_i − R_out,  R* = R_i R_out / (R_out − R_i)

as LAMMPS ``fix wall/gran/region`` does with a curved region (negative radius for a
concave surface). The wall's velocity is zero; each grain carries one tangential-force
history scalar per wall.
"""

from __future__ import annotations

import jax.numpy as jnp

from jwet.grains.contact import coulomb_clip, hertz_normal_force, mindlin_stiffness, safe_norm

INNER, OUTER = 0, 1


def wall_contacts(position, velocity, spin, radius, active, history, inner_radius, outer_radius,
                  effective_young, effective_shear, friction, dt):
    """Forces of the inner and outer walls on every grain.

    Args:
      position, velocity: (N, 2); spin, radius: (N,); active: (N,) bool;
      history: (N, 2) tangential-force scalars, column 0 the inner wall, 1 the outer.

    Returns a dict of arrays of shape (N, 2) over (grain, wall) — ``force`` (N, 2, 2),
    ``torque``, ``history``, ``normal_force``, ``normal`` (N, 2, 2) from the grain
    towards the wall, ``overlap``, ``in_contact``, ``lever``, ``stiffness_n``,
    ``stiffness_t`` — with the same meaning as :func:`jwet.grains.contact.pair_contacts`.
    """
    dist = safe_norm(position)
    safe_dist = jnp.where(dist > 0, dist, 1.0)
    radial = position / safe_dist[:, None]

    overlap = jnp.stack([inner_radius + radius - dist, dist + radius - outer_radius], axis=1)
    in_contact = active[:, None] & (overlap > 0) & (dist > 0)[:, None]
    overlap = jnp.where(in_contact, overlap, 0.0)
    # Normal from the grain towards the wall: inward for the port, outward for the rim.
    normal = jnp.stack([-radial, radial], axis=1)
    normal = jnp.where(in_contact[..., None], normal, 0.0)
    tangent = jnp.stack([-normal[..., 1], normal[..., 0]], axis=-1)

    reduced = jnp.stack(
        [radius * inner_radius / (inner_radius + radius), radius * outer_radius / (outer_radius - radius)],
        axis=1,
    )
    # F_n at δ > 0 is the Hertz law at "distance" σ − δ for any σ > δ; take σ = 2R so the
    # soft-sphere form is evaluated well inside its range.
    sigma = 2.0 * radius[:, None] + jnp.zeros_like(overlap)
    fn = jnp.where(in_contact, hertz_normal_force(sigma - overlap, sigma, effective_young, reduced), 0.0)

    v_t = jnp.sum(velocity[:, None, :] * tangent, axis=-1) + (spin * radius)[:, None]
    k_t = mindlin_stiffness(effective_shear, reduced, overlap)
    ft = coulomb_clip(history - k_t * v_t * dt, fn, friction)
    ft = jnp.where(in_contact, ft, 0.0)

    force = -fn[..., None] * normal + ft[..., None] * tangent
    lever = jnp.where(in_contact, radius[:, None] - 0.5 * overlap, 0.0)
    a = jnp.sqrt(jnp.where(in_contact, reduced * overlap, 0.0))
    return dict(
        force=force,
        torque=lever * ft,
        history=ft,
        normal_force=fn,
        normal=normal,
        overlap=overlap,
        in_contact=in_contact,
        lever=lever,
        stiffness_n=2.0 * effective_young * a,
        stiffness_t=k_t,
    )

"""Contact numbers: mean coordination Z, with and without rattlers.

Z = 2 N_c / N over the grains counted, N_c the force-bearing grain-grain contacts among
them; wall contacts count for the grain that touches the wall when ``include_walls``.

Rattlers are grains that take no part in the force network: a grain with fewer than
``min_contacts`` force-bearing contacts is removed, its contacts no longer count for its
neighbours, and removal repeats until nothing changes. The default, 3 = d + 1, is the
minimum for a stable disk without friction (the common rule in jamming studies); frictional
disks can rest on 2, so the threshold is a parameter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def contact_counts(pairs: dict, walls: dict, include_walls: bool = True):
    """Force-bearing contacts per grain (grain-grain, plus walls when asked)."""
    z = jnp.sum(pairs["in_contact"], axis=1)
    if include_walls:
        z = z + jnp.sum(walls["in_contact"], axis=1)
    return z


def rattlers(pairs: dict, walls: dict, neighbor_idx, active, min_contacts: int = 3, include_walls: bool = True):
    """Boolean mask of rattlers (iterative removal; see the module docstring)."""
    n = active.shape[0]
    j = jnp.minimum(neighbor_idx, n - 1)
    wall_z = jnp.sum(walls["in_contact"], axis=1) if include_walls else 0

    def body(carry):
        keep, _ = carry
        partner_kept = keep[j] & pairs["in_contact"]
        z = jnp.sum(partner_kept, axis=1) + wall_z
        new_keep = keep & (z >= min_contacts)
        return new_keep, jnp.any(new_keep != keep)

    keep, _ = jax.lax.while_loop(lambda c: c[1], body, (active, jnp.array(True)))
    return active & ~keep


def mean_contact_number(pairs: dict, walls: dict, neighbor_idx, active, *, exclude_rattlers: bool = False,
                        min_contacts: int = 3, include_walls: bool = True, mask=None):
    """Z over the active grains (in ``mask`` if given), optionally without rattlers."""
    n = active.shape[0]
    counted = active if mask is None else active & mask
    if exclude_rattlers:
        counted = counted & ~rattlers(pairs, walls, neighbor_idx, active, min_contacts, include_walls)
    j = jnp.minimum(neighbor_idx, n - 1)
    # A contact counts when both its grains are counted (walls: the one grain).
    z = jnp.sum(pairs["in_contact"] & counted[j], axis=1)
    if include_walls:
        z = z + jnp.sum(walls["in_contact"], axis=1)
    z = jnp.where(counted, z, 0)
    return jnp.sum(z) / jnp.maximum(jnp.sum(counted), 1)

"""Neighbour lists (jax-md, Dense format) for grains in the annulus, and contact history.

jax-md builds the list with a cell list in a square box [0, L)²; jwet's cell is centred
on the origin, so positions are shifted by L/2 on the way in. The list holds every pair
closer than ``2 R_max + skin`` when it was built and is rebuilt (inside ``update``) as
soon as a grain has moved more than skin/2 since then, so no contact can be missed.

Two things the list does not do for us:

* **Overflow.** ``allocate`` fixes the row capacity; when a rebuild finds more neighbours
  than that, jax-md sets an error bit and the list is not usable. The dynamics reject
  such a step and the host re-allocates (:func:`reallocate`), never truncating.
* **Contact history.** Rows are reordered at every rebuild; the tangential-force history
  is carried over by matching neighbour indices row by row (:func:`remap_history`).

Inactive (padding) grains are parked outside the rim on a lattice whose spacing exceeds
the cut-off, so they never enter anyone's list, and a batch of scenes with different
grain counts shares one capacity.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space


@dataclass(frozen=True)
class NeighborConfig:
    """Static settings of the grain neighbour list.

    Attributes:
      n_grains: N, the padded number of grains (active and parked).
      interaction_range: 2 R_max, the largest centre distance at which two grains touch.
      skin: extra distance kept in the list [m]; the list is rebuilt when a grain moves
        more than skin/2.
      half_box: half the side of jax-md's square box; grains and parking spots lie within.
      capacity_multiplier: head-room over the occupancy found at allocation.
    """

    n_grains: int
    interaction_range: float
    skin: float
    half_box: float
    capacity_multiplier: float = 1.5

    @property
    def cutoff(self) -> float:
        return self.interaction_range + self.skin


def box_half_width(outer_radius: float, cutoff: float, n_parked: int) -> float:
    """Half side of a square box holding the cell and ``n_parked`` parking spots.

    Parking spots sit on a square lattice of spacing 1.5 × cut-off, at least one cut-off
    outside the rim; the box grows until the lattice has room for all of them.
    """
    half = outer_radius + 2.0 * cutoff
    while len(parking_positions(n_parked, outer_radius, cutoff, half)) < n_parked:
        half *= 1.25
    return half


def parking_positions(n: int, outer_radius: float, cutoff: float, half_box: float) -> np.ndarray:
    """Up to ``n`` lattice points in the box corners, farther than R_out + cut-off from the centre."""
    if n <= 0:
        return np.zeros((0, 2))
    spacing = 1.5 * cutoff
    margin = 0.5 * cutoff
    ticks = np.arange(-half_box + margin, half_box - margin, spacing)
    gx, gy = np.meshgrid(ticks, ticks, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    far = np.hypot(pts[:, 0], pts[:, 1]) > outer_radius + 1.5 * cutoff
    return pts[far][:n]


@functools.lru_cache(maxsize=None)
def make_neighbor_fn(config: NeighborConfig):
    """The jax-md neighbour-list functions for ``config`` (Dense format, cell list), one
    object per config: a list carries its ``update_fn`` in a static field, so lists made by
    two calls of ``partition.neighbor_list`` have different tree structures, and every
    jitted function of a grain state (the fused coupling step among them) compiles again
    for each; with one object per config, every run on equal settings shares them."""
    displacement, _ = space.free()
    box = 2.0 * config.half_box
    return partition.neighbor_list(
        displacement,
        box,
        r_cutoff=config.interaction_range,
        dr_threshold=config.skin,
        capacity_multiplier=config.capacity_multiplier,
        format=partition.NeighborListFormat.Dense,
    )


def to_box(position, config: NeighborConfig):
    """Cell coordinates (origin at the centre) to jax-md box coordinates [0, L)²."""
    return position + config.half_box


#: One cell-list function per (neighbour functions, cell capacity, cell size): jax-md makes
#: a new closure at every allocation, and a new closure in a static field means a new jit
#: compilation and lists that cannot be stacked for vmap. The closures of equal keys are
#: built from the same arguments and behave identically.
_CELL_LIST_FNS: dict = {}


def allocate(neighbor_fn, position, config: NeighborConfig, extra_capacity: int = 0):
    """Allocate a list on the host (not jittable: it fixes the row capacity)."""
    nbrs = neighbor_fn.allocate(to_box(jnp.asarray(position), config), extra_capacity=extra_capacity)
    key = (id(neighbor_fn), nbrs.cell_list_capacity, float(nbrs.cell_size) if nbrs.cell_size is not None else None)
    cached = _CELL_LIST_FNS.setdefault(key, (neighbor_fn, nbrs.cell_list_fn))
    return dataclasses.replace(nbrs, cell_list_fn=cached[1])


def update(neighbors, position, config: NeighborConfig):
    """Update (rebuilding when needed) inside jit; check ``did_buffer_overflow`` after."""
    return neighbors.update(to_box(position, config))


def force_rebuild(neighbors, position, config: NeighborConfig):
    """Rebuild at the list's current capacity, whatever the displacements (jittable).

    Used to give every member of a batch a list of one shared capacity: allocate once
    from the densest member, then rebuild that template for each member.
    """
    far = jnp.full_like(neighbors.reference_position, jnp.inf)
    return update(dataclasses.replace(neighbors, reference_position=far), position, config)


def was_rebuilt(old, new) -> jax.Array:
    """True when ``new`` was rebuilt from scratch rather than carried over from ``old``."""
    return jnp.any(old.reference_position != new.reference_position)


def remap_history(old_idx, old_history, new_idx, n_grains: int):
    """Carry per-pair history from old rows to new rows by neighbour index.

    new[i, k] = old[i, l] where old_idx[i, l] == new_idx[i, k] (a real neighbour), else 0.
    Works on rows of different widths (after a re-allocation). O(N M_old M_new).
    """
    match = (new_idx[:, :, None] == old_idx[:, None, :]) & (new_idx[:, :, None] < n_grains)
    return jnp.sum(jnp.where(match, old_history[:, None, :], 0.0), axis=-1)


def reallocate(neighbor_fn, old_neighbors, old_history, position, config: NeighborConfig):
    """Host-side recovery from an overflow: a bigger list, with the history carried over.

    ``old_neighbors`` must be the last list that did not overflow (its ``idx`` is valid).
    The new capacity is the occupancy found now times the capacity multiplier.
    """
    new = allocate(neighbor_fn, position, config)
    if new.idx.shape[1] <= old_neighbors.idx.shape[1]:
        new = allocate(neighbor_fn, position, config,
                       extra_capacity=old_neighbors.idx.shape[1] + 1 - new.idx.shape[1])
    history = remap_history(old_neighbors.idx, old_history, new.idx, config.n_grains)
    return new, history


def suggested_skin(mean_diameter: float) -> float:
    """Default skin: a tenth of the mean diameter (rebuilds every ~skin/(2 v Δt) steps)."""
    return 0.1 * mean_diameter


class HalfList(NamedTuple):
    """Each pair of a symmetric Dense list once, with the way back to the (N, M) slots.

    P = ⌊N M / 2⌋ lanes (a full list of capacity M holds at most N M / 2 pairs); lane p
    holds the pair (first[p], second[p]) with first < second, read from slot
    ``first_slot[p]`` of the flattened (N M) list (its history is read there) and seen
    from the other side at ``second_slot[p]`` (N M for an unused lane). Unused lanes have first = second = N.
    ``lane`` (N, M) is the lane of each slot (P for an empty slot), ``sign`` (N, M) is +1
    where the slot's grain is ``first``, −1 where it is ``second``, 0 for an empty slot.
    """

    first: jax.Array
    second: jax.Array
    first_slot: jax.Array
    second_slot: jax.Array
    lane: jax.Array
    sign: jax.Array


def half_list(idx, n_grains: int) -> HalfList:
    """The half list of a symmetric Dense list ``idx`` (N, M) (jittable; O(N M²)).

    The owner of a pair is its smaller index; its slot keeps the pair's history. The
    other slot of the pair (j's slot that holds i) is found by matching j's row against
    i; jax-md's Dense list is symmetric (d(i, j) = d(j, i) exactly), so it exists.
    """
    n, m = idx.shape
    p_cap = (n * m) // 2
    rows = jnp.arange(n, dtype=idx.dtype)[:, None]
    owner = (idx < n_grains) & (idx > rows)
    j = jnp.minimum(idx, n - 1)
    mirror = jnp.argmax(idx[j] == rows[:, :, None], axis=-1).astype(idx.dtype)   # slot of i in j's row
    flat_owner = owner.ravel()
    where = jnp.where(flat_owner, jnp.cumsum(flat_owner) - 1, p_cap).astype(idx.dtype)   # lane of each owner slot
    flat = jnp.arange(n * m, dtype=idx.dtype)
    first = jnp.full((p_cap + 1,), n, idx.dtype).at[where].set(jnp.broadcast_to(rows, (n, m)).ravel())[:p_cap]
    second = jnp.full((p_cap + 1,), n, idx.dtype).at[where].set(idx.ravel())[:p_cap]
    first_slot = jnp.full((p_cap + 1,), n * m, idx.dtype).at[where].set(flat)[:p_cap]
    second_slot = (j * m + mirror).ravel()
    lanes = jnp.arange(p_cap + 1, dtype=idx.dtype)
    lane = (jnp.full((n * m + 1,), p_cap, idx.dtype)
            .at[jnp.where(flat_owner, flat, n * m)].set(lanes[jnp.minimum(where, p_cap)])
            .at[jnp.where(flat_owner, second_slot, n * m)].set(lanes[jnp.minimum(where, p_cap)]))[:n * m]
    sign = jnp.where(owner, 1, jnp.where(idx < n_grains, -1, 0)).astype(jnp.int8)
    second_lane = jnp.full((p_cap + 1,), n * m, idx.dtype).at[where].set(second_slot)[:p_cap]
    return HalfList(first=first, second=second, first_slot=first_slot, second_slot=second_lane,
                    lane=lane.reshape(n, m), sign=sign)

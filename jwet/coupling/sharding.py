"""The batch axis over the devices JAX sees: a 1-D mesh and a :class:`jax.sharding.NamedSharding`.

A batch of B members (the leading axis of every stacked leaf) is split over the D devices
of ``jax.devices()`` when B is a multiple of D (each device holds B/D members); the
vmapped flow advance and the batched relaxation then run partitioned by XLA (GSPMD), and
their results equal the unsharded ones (tested on two forced host devices:
``XLA_FLAGS=--xla_force_host_platform_device_count=2``). Otherwise, or on one device, the
arrays are left where they are. docs/coupling.md, "Batches and devices".
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

#: The mesh axis of the batch.
BATCH_AXIS = "members"


@functools.lru_cache(maxsize=None)
def batch_mesh(n_devices: int) -> Mesh:
    """The 1-D mesh over the first ``n_devices`` devices."""
    return Mesh(np.array(jax.devices()[:n_devices]), (BATCH_AXIS,))


def batch_sharding(n_members: int) -> NamedSharding | None:
    """The sharding of a leading batch axis of ``n_members``, or None (one device, or B not a
    multiple of the device count)."""
    d = jax.device_count()
    if d < 2 or n_members % d:
        return None
    return NamedSharding(batch_mesh(d), PartitionSpec(BATCH_AXIS))


def shard_batch(tree, enabled: bool = True):
    """``tree`` (every leaf with the batch as its leading axis) placed over the devices
    (:func:`batch_sharding`); unchanged where it does not apply or ``enabled`` is False."""
    leaves = jax.tree.leaves(tree)
    if not leaves or not enabled:
        return tree
    sharding = batch_sharding(int(np.shape(leaves[0])[0]))
    if sharding is None:
        return tree
    return jax.device_put(tree, sharding)

"""The batch axis over the devices JAX sees: a 1-D mesh, and each device running its own
block of members (:func:`jax.shard_map`).

A batch of B members (the leading axis of every stacked leaf) is split over the D devices
of ``jax.local_devices()`` (this process's: a multi-process sweep splits its grid by
process first) when B is a multiple of D: each device holds B/D members and runs the
batch's program, unpartitioned, on them (:func:`over_devices`: ``jax.shard_map`` over the
batch axis, the members being independent). Automatic SPMD partitioning (a
``NamedSharding`` on the inputs of the jitted step) cannot be used: the flow's
breakpoint search calls its kept sparse factor through side-effecting FFI custom calls
(klujax, :mod:`jwet.flow.direct`), which XLA's SPMD partitioner refuses ("Side-effect HLO
must have sharding"); under ``shard_map`` the body is per device and the calls need no
partitioning. Otherwise, or on one device, the program runs as it is. Tested on two forced
host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=2``): the sharded batch
equals the unsharded one. docs/coupling.md, "Batches and devices".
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
    """The 1-D mesh over the first ``n_devices`` devices of this process (under
    ``jax.distributed`` each process runs its own batches: :mod:`jwet.sweep.distributed`)."""
    return Mesh(np.array(jax.local_devices()[:n_devices]), (BATCH_AXIS,))


def batch_devices(n_members: int) -> int:
    """How many devices a batch of ``n_members`` is split over: the device count D when
    D ≥ 2 divides B, else 0 (not split)."""
    d = jax.local_device_count()
    return d if d >= 2 and n_members and n_members % d == 0 else 0


def batch_sharding(n_members: int) -> NamedSharding | None:
    """The sharding of a leading batch axis of ``n_members``, or None (:func:`batch_devices`)."""
    d = batch_devices(n_members)
    return NamedSharding(batch_mesh(d), PartitionSpec(BATCH_AXIS)) if d else None


def shard_batch(tree, enabled: bool = True):
    """``tree`` (every leaf with the batch as its leading axis) placed over the devices
    (:func:`batch_sharding`); unchanged where it does not apply or ``enabled`` is False.
    For programs without side-effecting custom calls (XLA partitions them itself); the
    flow's programs go through :func:`over_devices`."""
    leaves = jax.tree.leaves(tree)
    if not leaves or not enabled:
        return tree
    sharding = batch_sharding(int(np.shape(leaves[0])[0]))
    if sharding is None:
        return tree
    return jax.device_put(tree, sharding)


@functools.lru_cache(maxsize=64)
def over_devices(fn, n_members: int, batched: tuple[bool, ...]):
    """``fn`` (a pure function of its positional arguments, every output leaf with the batch
    axis first) run one block of members per device: ``jax.jit(jax.shard_map(fn))`` with
    the arguments flagged in ``batched`` split along their leading axis and the others
    replicated; ``fn`` itself where the batch is not split (:func:`batch_devices`). Cached
    on (``fn``, ``n_members``, ``batched``): give a hashable ``fn`` (a module-level function
    or a ``functools.partial`` of hashable static values) to reuse the compiled program."""
    d = batch_devices(n_members)
    if not d:
        return fn
    spec = PartitionSpec(BATCH_AXIS)
    in_specs = tuple(spec if b else PartitionSpec() for b in batched)
    # check_vma off: the body's while loops and FFI calls are per member, nothing is shared
    return jax.jit(jax.shard_map(fn, mesh=batch_mesh(d), in_specs=in_specs, out_specs=spec, check_vma=False))

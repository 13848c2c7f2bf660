"""Checkpoints of a coupled run: the state as named arrays, and back, bit for bit.

:func:`state_arrays` flattens a :class:`~jwet.coupling.simulate.Coupled` into a dict of
numpy arrays (the grain state's pytree leaves, the flow state, topology, capillary tables,
counters); :func:`restore_state` rebuilds the run from them and the run's inputs
(packing, fluid, material, options), re-allocating the neighbour list at the saved
capacity so that the jitted functions see identical shapes. On the same machine and
software a restarted run then repeats the uninterrupted one bit for bit (tested). The
file side is :func:`jwet.io.save_checkpoint` / :func:`jwet.io.load_checkpoint`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jwet.coupling import simulate as sim
from jwet.coupling.rigid_network import flow_network
from jwet.flow import interface as fi
from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.network import network_geometry
from jwet.network.triangulate import Topology

_SCALARS = ("step", "cavity_fill_volume", "excess_volume", "retriangulations", "relax_steps", "pushed_invasions")


def state_arrays(c: sim.Coupled) -> dict:
    """The run's state as {name: numpy array} (module docstring)."""
    out = {}
    leaves = jax.tree.leaves(c.grain_state)
    for i, leaf in enumerate(leaves):
        out[f"grain/{i:03d}"] = np.asarray(leaf)
    for name, obj in (("flow", c.flow), ("topology", c.topology), ("tables", c.tables)):
        for f in dataclasses.fields(obj):
            out[f"{name}/{f.name}"] = np.asarray(getattr(obj, f.name))
    out["pore_pressure"] = np.asarray(c.pore_pressure)
    out["initial_positions"] = np.asarray(c.initial_positions)
    for k in _SCALARS:
        out[f"scalar/{k}"] = np.asarray(getattr(c, k))
    return out


def restore_state(arrays: dict, packing, fluid: fi.FluidProperties, material=None,
                  options: sim.CouplingOptions = sim.CouplingOptions()) -> sim.Coupled:
    """Rebuild a :class:`Coupled` from :func:`state_arrays` and the run's inputs."""
    c = sim.init_coupled(packing, fluid, material, options)
    n_leaves = len(jax.tree.leaves(c.grain_state))
    saved = [arrays[f"grain/{i:03d}"] for i in range(n_leaves)]
    if f"grain/{n_leaves:03d}" in arrays:
        raise ValueError("checkpoint grain state does not match this jwet version (leaf count)")
    # neighbour list at the saved capacity (the row count of idx fixes the compiled shapes)
    template = c.grain_state
    idx_pos = [i for i, leaf in enumerate(jax.tree.leaves(template)) if leaf is template.neighbors.idx][0]
    cap = saved[idx_pos].shape[1]
    pos = jnp.asarray(template.position)
    if template.neighbors.idx.shape[1] != cap:
        extra = cap - template.neighbors.idx.shape[1]
        nbrs = nb.allocate(c.dem.neighbor_fn, pos, c.dem.neighbor, extra_capacity=extra)
        template = dyn.init_state(c.dem, pos, c.grains, c.material, neighbors=nbrs)
    treedef = jax.tree.structure(template)
    c.grain_state = jax.tree.unflatten(treedef, [jnp.asarray(a) for a in saved])
    c.flow = fi.FlowState(**{f.name: jnp.asarray(arrays[f"flow/{f.name}"]) for f in dataclasses.fields(fi.FlowState)})
    c.topology = Topology(**{f.name: jnp.asarray(arrays[f"topology/{f.name}"]) for f in dataclasses.fields(Topology)})
    c.tables = fi.PoreTables(**{f.name: jnp.asarray(arrays[f"tables/{f.name}"])
                                for f in dataclasses.fields(fi.PoreTables)})
    positions = np.asarray(c.grain_state.position)
    radii = np.asarray(c.grains.radius)
    c.geometry = network_geometry(c.topology, positions, radii, c.spec)
    c.net = flow_network(c.topology, c.geometry, positions, radii, c.spec)
    c.pore_pressure = jnp.asarray(arrays["pore_pressure"])
    c.initial_positions = np.asarray(arrays["initial_positions"])
    for k in _SCALARS:
        v = arrays[f"scalar/{k}"]
        setattr(c, k, type(getattr(c, k))(v))
    return c

"""Checkpoints of a coupled run: the state as named arrays, and back, bit for bit.

:func:`state_arrays` flattens the :class:`~jwet.coupling.state.CoupledState` of a
:class:`~jwet.coupling.state.Coupled` into a dict of numpy arrays by path (the grain state's
pytree leaves, the flow state, topology, capillary tables, counters and status); :func:`restore_state` rebuilds the run from them and the run's inputs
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

from jwet.coupling.options import CouplingOptions
from jwet.coupling.state import Coupled, init_coupled
from jwet.coupling.rigid_network import flow_network
from jwet.flow import interface as fi
from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.network import network_geometry
from jwet.network.triangulate import Topology

_SCALARS = ("step", "cavity_fill_volume", "excess_volume", "retriangulations", "relax_steps", "pushed_invasions")
#: Counters of the state written since the pure state (absent from older checkpoints: 0 there).
_NEW_SCALARS = ("capped_relaxations", "status", "error")


def _leaf_names(tree) -> list[tuple[str, object]]:
    """(name, leaf) of each pytree leaf, named by its path (``position``, ``neighbors.idx``)."""
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(jax.tree_util.keystr(path).lstrip(".").replace("/", "|"), leaf) for path, leaf in flat]


def state_arrays(c) -> dict:
    """The run's state as {name: numpy array} (module docstring). The grain state's leaves
    are named by their pytree path (``grain/position``, ``grain/neighbors.idx``), so that a
    reordered or renamed field is a missing name on restore, never a silent swap."""
    out = {}
    for name, leaf in _leaf_names(c.grain_state):
        out[f"grain/{name}"] = np.asarray(leaf)
    for name, obj in (("flow", c.flow), ("topology", c.topology), ("tables", c.tables)):
        for f in dataclasses.fields(obj):
            out[f"{name}/{f.name}"] = np.asarray(getattr(obj, f.name))
    for name, leaf in _leaf_names(c.net):
        out[f"net/{name}"] = np.asarray(leaf)
    out["pore_pressure"] = np.asarray(c.pore_pressure)
    out["initial_positions"] = np.asarray(c.initial_positions)
    for k in _SCALARS + _NEW_SCALARS:
        out[f"scalar/{k}"] = np.asarray(getattr(c.state, k))
    return out


def _refuse(source, text):
    from jwet.validate import InputError

    raise InputError(f"{source}: {text}")


def _take(arrays: dict, name: str, like, source: str, check_shape: bool = True):
    """arrays[name] as a JAX array, refused (one line) when missing or of another shape/dtype kind."""
    if name not in arrays:
        _refuse(source, f"lacks the state array {name!r} (written by another jwet version?)")
    a = arrays[name]
    like = np.asarray(like)
    if check_shape and a.shape != like.shape:
        _refuse(source, f"state array {name!r} has shape {a.shape}, this run needs {like.shape} "
                        "(a state of another scene, packing or option set?)")
    if a.dtype.kind != like.dtype.kind:
        _refuse(source, f"state array {name!r} is {a.dtype}, this run needs {like.dtype}")
    return jnp.asarray(a)


def restore_state(arrays: dict, packing, fluid: fi.FluidProperties, material=None,
                  options: CouplingOptions = CouplingOptions(), *, source: str = "checkpoint",
                  legacy: bool = False) -> Coupled:
    """Rebuild a :class:`Coupled` from :func:`state_arrays` and the run's inputs.

    Every array is checked against the shape and kind this run needs; a mismatch raises
    :class:`jwet.validate.InputError` naming the array. ``legacy``: the grain leaves are
    stored by position (``grain/000``…, schema 1) and are mapped through this version's
    leaf order (:func:`jwet.io.upgrade_checkpoint`)."""
    c = init_coupled(packing, fluid, material, options)
    template = c.grain_state
    names = _leaf_names(template)
    if legacy:
        n_saved = len([k for k in arrays if k.startswith("grain/")])
        if n_saved != len(names):
            _refuse(source, f"holds {n_saved} grain state leaves, this jwet has {len(names)}: cannot map them")
        arrays = dict(arrays)
        for i, (name, _) in enumerate(names):
            arrays[f"grain/{name}"] = arrays.pop(f"grain/{i:03d}")
    extra = {k for k in arrays if k.startswith("grain/")} - {f"grain/{n}" for n, _ in names}
    if extra:
        _refuse(source, f"holds grain state arrays this jwet does not know: {sorted(extra)}")
    # neighbour list at the saved capacity (the row count of idx fixes the compiled shapes)
    idx_name = [n for n, leaf in names if leaf is template.neighbors.idx][0]
    saved_idx = _take(arrays, f"grain/{idx_name}", template.neighbors.idx, source, check_shape=False)
    if saved_idx.ndim != 2 or saved_idx.shape[0] != template.neighbors.idx.shape[0]:
        _refuse(source, f"neighbour list has shape {saved_idx.shape}, this run needs "
                        f"({template.neighbors.idx.shape[0]}, capacity)")
    cap = saved_idx.shape[1]
    pos = jnp.asarray(template.position)
    if template.neighbors.idx.shape[1] != cap:
        extra_cap = cap - template.neighbors.idx.shape[1]
        nbrs = nb.allocate(c.dem.neighbor_fn, pos, c.dem.neighbor, extra_capacity=extra_cap)
        template = dyn.init_state(c.dem, pos, c.grains, c.material, neighbors=nbrs)
        names = _leaf_names(template)
    treedef = jax.tree.structure(template)
    st = c.state
    grain_state = jax.tree.unflatten(treedef, [_take(arrays, f"grain/{n}", leaf, source) for n, leaf in names])
    fresh = {"flow": st.flow, "topology": st.topology, "tables": st.tables}
    flow = fi.FlowState(**{f.name: _take(arrays, f"flow/{f.name}", getattr(fresh["flow"], f.name), source,
                                         check_shape=False) for f in dataclasses.fields(fi.FlowState)})
    topology = Topology(**{f.name: _take(arrays, f"topology/{f.name}", getattr(fresh["topology"], f.name), source,
                                         check_shape=False) for f in dataclasses.fields(Topology)})
    tables = fi.PoreTables(**{f.name: _take(arrays, f"tables/{f.name}", getattr(fresh["tables"], f.name), source,
                                            check_shape=False) for f in dataclasses.fields(fi.PoreTables)})
    positions = np.asarray(grain_state.position)
    radii = np.asarray(st.grains.radius)
    geometry = network_geometry(topology, positions, radii, c.spec)
    if any(k.startswith("net/") for k in arrays):     # the gathered network as it was (bit for bit)
        net = jax.tree.unflatten(jax.tree.structure(st.net),
                                 [_take(arrays, f"net/{n}", leaf, source, check_shape=False)
                                  for n, leaf in _leaf_names(st.net)])
    else:                                               # older checkpoints: gathered again on the host
        net = flow_network(topology, geometry, positions, radii, c.spec)
    scalars = {}
    for k in _SCALARS + _NEW_SCALARS:
        ref = getattr(st, k)
        if f"scalar/{k}" not in arrays:
            if k in _NEW_SCALARS:
                continue
            _refuse(source, f"lacks the state array 'scalar/{k}'")
        scalars[k] = jnp.asarray(arrays[f"scalar/{k}"], dtype=ref.dtype)
    st = dataclasses.replace(
        st, grain_state=grain_state, flow=flow, topology=topology, tables=tables, geometry=geometry, net=net,
        pore_pressure=_take(arrays, "pore_pressure", st.pore_pressure, source, check_shape=False),
        initial_positions=_take(arrays, "initial_positions", st.initial_positions, source), **scalars)
    return c.with_state(st)

"""Topology of the pore network: pores, throats, the inlet and the outlet (docs/network.md, “Vertices, pores and throats”).

Pores are the triangles of the regular triangulation (weights R², :mod:`.regular`) of the
grain centres together with the ghost vertices of :mod:`.spec` (the port vertex at the
cell centre and the rim ring outside the rim). Throats are the edges shared by two pores.
With the ghosts the triangles tile a polygon that contains the whole cell, so the void
between the grains and the port wall, and between the grains and the rim, belongs to pores
(those with a ghost vertex), however far the grains have moved: a cavity round the port is
tiled by long triangles fanning out from the port vertex.

Boundaries:

* the **inlet** node (the port, where the flux Q enters) connects to every pore whose
  triangle meets the port disk r ≤ R_in (the fan round the port vertex, and any triangle
  whose edge dips into the port); one inlet throat per such pore;
* the **outlet** node (the rim, p = 0) connects to every pore whose triangle reaches beyond
  the rim r = R_out (those with a ring vertex); one outlet throat per such pore.

Everything lives in fixed-size arrays sized by :class:`.spec.NetworkSpec`, padded and
masked. The triangulation itself runs on the host (Qhull); :func:`triangulate_jax` wraps it
in ``jax.pure_callback`` so that it can be called inside ``jit`` and ``vmap``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jwet.config import require_x64
from jwet.network import spec as sp
from jwet.network.conductance import default_floor_aperture
from jwet.network.regular import TriangulationError, regular_triangulation


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Topology:
    """The connectivity of one pore network, in padded arrays (P = max_pores, T = max_throats).

    Vertex ids are those of :mod:`.spec` (grains 0…N−1, port vertex N, rim ring N+1…).
    Node ids in ``throat_conns`` are pores 0…P−1, the inlet node P and the outlet node P+1.

    Attributes:
      pore_vertices: (P, 3) int32, the triangle's vertices, counter-clockwise.
      pore_neighbors: (P, 3) int32, the pore across the edge opposite vertex k (−1: none).
      pore_mask: (P,) bool.
      pore_inlet: (P,) bool, the pore meets the port (has an inlet throat).
      pore_outlet: (P,) bool, the pore meets the rim (has an outlet throat).
      throat_conns: (T, 2) int32 node ids. Pore–pore throats first (conns[0] < conns[1]),
        then inlet throats (pore, P), then outlet throats (pore, P+1); padded throats
        join the outlet node to itself.
      throat_vertices: (T, 2) int32, the two vertices of the shared edge (pore–pore
        throats; −1 for inlet, outlet and padded throats).
      throat_mask, throat_inlet, throat_outlet: (T,) bool.
      reference_positions: (N, 2) grain centres at triangulation [m].
      reference_open_width: () the smallest grain–grain throat width above the floor
        aperture at triangulation [m] (the trigger's length scale, :mod:`.trigger`).
      n_pores, n_throats: () int32 counts of valid entries.
      error: () int32 bit field of :mod:`.spec` error codes (0: healthy).
    """

    pore_vertices: jax.Array
    pore_neighbors: jax.Array
    pore_mask: jax.Array
    pore_inlet: jax.Array
    pore_outlet: jax.Array
    throat_conns: jax.Array
    throat_vertices: jax.Array
    throat_mask: jax.Array
    throat_inlet: jax.Array
    throat_outlet: jax.Array
    reference_positions: jax.Array
    reference_open_width: jax.Array
    n_pores: jax.Array
    n_throats: jax.Array
    error: jax.Array


def vertex_arrays(positions, radii, spec: sp.NetworkSpec):
    """Positions (V, 2) and radii (V,) of all vertices: grains, then the ghosts (radius 0)."""
    xp = jnp if isinstance(positions, jax.Array) else np
    ghosts = xp.asarray(sp.ghost_positions(spec), dtype=positions.dtype)
    pos = xp.concatenate([positions, ghosts], axis=0)
    rad = xp.concatenate([radii, xp.zeros(spec.n_rim + 1, dtype=radii.dtype)])
    return pos, rad


def grain_ids(vertices, spec: sp.NetworkSpec):
    """Map vertex ids to grain ids: the grain for v < N, −1 for ghosts and padding.

    ``grain_ids(topology.pore_vertices, spec)`` gives each pore's three grains,
    ``grain_ids(topology.throat_vertices, spec)`` the two grains bounding each throat
    (−1 on a side bounded by the port wall or the rim).
    """
    xp = jnp if isinstance(vertices, jax.Array) else np
    return xp.where((vertices >= 0) & (vertices < spec.n_grains), vertices, -1)


def _point_triangle_distance(tri: np.ndarray) -> np.ndarray:
    """Distance from the origin to each triangle (F, 3, 2) (0 when the origin is inside)."""
    a = tri
    b = np.roll(tri, -1, axis=1)
    d = b - a
    t = np.clip(-(a * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-300), 0.0, 1.0)
    closest = a + t[..., None] * d
    dist = np.sqrt((closest**2).sum(-1)).min(1)
    cr = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]  # orientation of (0, a, b)
    inside = (cr >= 0).all(1)
    return np.where(inside, 0.0, dist)


def _empty(spec: sp.NetworkSpec):
    p, t = spec.max_pores, spec.max_throats
    return dict(
        pore_vertices=np.full((p, 3), spec.port_vertex, np.int32),
        pore_neighbors=np.full((p, 3), -1, np.int32),
        pore_mask=np.zeros(p, bool),
        pore_inlet=np.zeros(p, bool),
        pore_outlet=np.zeros(p, bool),
        throat_conns=np.full((t, 2), spec.outlet_node, np.int32),
        throat_vertices=np.full((t, 2), -1, np.int32),
        throat_mask=np.zeros(t, bool),
        throat_inlet=np.zeros(t, bool),
        throat_outlet=np.zeros(t, bool),
    )


def _triangulate_arrays(positions: np.ndarray, radii: np.ndarray, spec: sp.NetworkSpec, active=None) -> dict:
    """Host implementation of :func:`triangulate`: a dict of numpy arrays."""
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    if positions.shape != (spec.n_grains, 2) or radii.shape != (spec.n_grains,):
        raise ValueError(f"expected positions ({spec.n_grains}, 2) and radii ({spec.n_grains},), "
                         f"got {positions.shape} and {radii.shape}")
    chosen = np.arange(spec.n_grains) if active is None else np.flatnonzero(np.asarray(active, bool))
    if chosen.size == 0:
        raise ValueError("no active grain to triangulate")
    out = _empty(spec)
    err = 0
    rc = np.sqrt((positions[chosen]**2).sum(1))
    if (np.any(rc <= spec.inner_radius) or np.any(rc >= spec.outer_radius)
            or not np.all(np.isfinite(positions[chosen]))):
        err |= sp.ERR_GRAIN_OUTSIDE
    pos, rad = vertex_arrays(positions, radii, spec)
    # Qhull sees the active grains then the ghosts, in that order (the same input, hence the
    # same triangles, as an unpadded system of those grains); ids go back to the padded layout.
    to_global = np.concatenate([chosen, spec.n_grains + np.arange(spec.n_rim + 1)])
    try:
        simp, nb, hidden = regular_triangulation(pos[to_global], rad[to_global]**2, scale=spec.rim_radius)
        simp, hidden = to_global[simp], to_global[hidden]
    except (TriangulationError, ValueError):
        out.update(error=np.int32(err | sp.ERR_QHULL), n_pores=np.int32(0), n_throats=np.int32(0),
                   reference_open_width=np.float64(0.0))
        return out
    if np.any(hidden < spec.n_grains):
        err |= sp.ERR_HIDDEN_GRAIN
    if np.any(hidden >= spec.n_grains):
        err |= sp.ERR_QHULL
    tri = pos[simp]
    orient = ((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
              - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0]))
    if np.any(orient <= 0):
        err |= sp.ERR_QHULL
    n_f = len(simp)
    if n_f > spec.max_pores:
        err |= sp.ERR_PORE_CAPACITY
        keep = spec.max_pores
        simp, nb, tri = simp[:keep], nb[:keep], tri[:keep]
        nb = np.where(nb < keep, nb, -1)
        n_f = keep
    out["pore_vertices"][:n_f] = simp
    out["pore_neighbors"][:n_f] = nb
    out["pore_mask"][:n_f] = True

    # Pore–pore throats: each interior edge once, from the pore with the lower id.
    f_idx, k_idx = np.nonzero(nb > np.arange(n_f)[:, None])
    conns = np.column_stack([f_idx, nb[f_idx, k_idx]])
    edge = np.column_stack([simp[f_idx, (k_idx + 1) % 3], simp[f_idx, (k_idx + 2) % 3]])
    inlet_pores = np.flatnonzero(_point_triangle_distance(tri) < spec.inner_radius)
    outlet_pores = np.flatnonzero((np.sqrt((tri**2).sum(-1)) > spec.outer_radius).any(1))
    n_int, n_in, n_out = len(conns), len(inlet_pores), len(outlet_pores)
    if n_int > spec.n_interior_throats or n_in > spec.max_inlet_throats or n_out > spec.max_outlet_throats:
        err |= sp.ERR_THROAT_CAPACITY
    n_int = min(n_int, spec.n_interior_throats)
    n_in = min(n_in, spec.max_inlet_throats)
    n_out = min(n_out, spec.max_outlet_throats)
    c, v = out["throat_conns"], out["throat_vertices"]
    c[:n_int], v[:n_int] = conns[:n_int], edge[:n_int]
    s = n_int
    c[s:s + n_in, 0], c[s:s + n_in, 1] = inlet_pores[:n_in], spec.inlet_node
    out["throat_inlet"][s:s + n_in] = True
    s += n_in
    c[s:s + n_out, 0], c[s:s + n_out, 1] = outlet_pores[:n_out], spec.outlet_node
    out["throat_outlet"][s:s + n_out] = True
    s += n_out
    out["throat_mask"][:s] = True
    out["pore_inlet"][inlet_pores[:n_in]] = True
    out["pore_outlet"][outlet_pores[:n_out]] = True

    # The trigger's length scale: the narrowest grain–grain gap that is hydraulically open.
    grains = (edge[:n_int] < spec.n_grains).all(1)
    e = edge[:n_int][grains]
    w = np.sqrt(((positions[e[:, 0]] - positions[e[:, 1]]) ** 2).sum(1)) - radii[e[:, 0]] - radii[e[:, 1]]
    floor = default_floor_aperture(spec)
    open_w = w[w > floor]
    out.update(
        reference_open_width=np.float64(open_w.min() if open_w.size else floor),
        n_pores=np.int32(n_f),
        n_throats=np.int32(s),
        error=np.int32(err),
    )
    return out


def _to_topology(arrays: dict, positions) -> Topology:
    return Topology(reference_positions=positions, **{k: jnp.asarray(v) for k, v in arrays.items()})


def triangulate(positions, radii, spec: sp.NetworkSpec, active=None) -> Topology:
    """Build the pore network topology of a packing (host, Qhull).

    Args:
      positions: (N, 2) grain centres [m], origin at the cell centre.
      radii: (N,) grain radii [m].
      spec: :func:`jwet.network.spec.network_spec` of the scene and N.
      active: (N,) bool, the grains that are vertices (default all). Padding grains of a
        batch (parked outside the rim, :mod:`jwet.grains.batch`) are left out; the
        triangles of the active grains are those of the unpadded system, with the ghost
        ids of the padded layout and the spare pore and throat rows masked.
    Returns:
      A :class:`Topology`; check ``error`` (0 when healthy, see
      :func:`jwet.network.spec.describe_error`).
    Raises:
      RuntimeError: when JAX is in 32-bit mode (:func:`jwet.config.require_x64`): the
        geometry needs float64 (a position near the rim resolves 0.93 nm in float32).
    """
    require_x64()
    arrays = _triangulate_arrays(np.asarray(positions), np.asarray(radii), spec, active)
    return _to_topology(arrays, jnp.asarray(positions, dtype=jnp.float64))


def _result_shapes(spec: sp.NetworkSpec) -> dict:
    return {k: jax.ShapeDtypeStruct(np.shape(v), np.asarray(v).dtype)
            for k, v in {**_empty(spec), "reference_open_width": np.float64(0), "n_pores": np.int32(0),
                         "n_throats": np.int32(0), "error": np.int32(0)}.items()}


def triangulate_jax(positions, radii, spec: sp.NetworkSpec) -> Topology:
    """:func:`triangulate` through ``jax.pure_callback``: callable inside ``jit`` and ``vmap``.

    The triangulation runs on the host (Qhull) whatever the device: the grain positions
    are copied to the host and the padded arrays back. Under ``vmap`` the callback runs
    once per batch member, sequentially. Under a ``vmap``ped ``lax.cond`` both branches
    run, so decide whether to rebuild once for the whole batch, outside the ``vmap``.
    """
    require_x64()

    def host(p, r):
        return _triangulate_arrays(np.asarray(p), np.asarray(r), spec)

    arrays = jax.pure_callback(host, _result_shapes(spec), positions, radii, vmap_method="sequential")
    return Topology(reference_positions=positions, **arrays)

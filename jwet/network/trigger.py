"""When to re-triangulate a moving packing (pure JAX, one scalar answer per network).

Between re-triangulations the geometry is recomputed on the fixed topology
(:func:`jwet.network.geometry.network_geometry`); it stays exact (the pore areas still sum
to the void area of the cell) as long as the triangles keep their orientation. What goes
stale is the topology: the triangulation stops being the regular one, so some throats no
longer join the grains whose gap actually constricts the flow. Three reasons, as bits:

* ``TRIGGER_INVERTED`` (1): a pore triangle has non-positive orientation. The fixed
  topology no longer tiles the cell; the geometry of this configuration is not valid.
  The caller must re-triangulate *at these positions* before using it.
* ``TRIGGER_MOVED`` (2): the grains have moved far enough since the last triangulation
  that a gap may have changed by a fraction of the narrowest open throat:

      2 max_i |x_i − x_i^ref| ≥ f · w_open,                                    (1)

  w_open the smallest grain–grain width above the floor aperture at triangulation
  (``Topology.reference_open_width``; throats narrower than the floor conduct like
  touching ones), f = ``move_fraction`` (default 1/2). 2 max|Δx| bounds the change of
  any gap. This is the skin criterion of docs/model.md §R3.4.
* ``TRIGGER_NONREGULAR`` (4): an edge has become non-regular: the opposite vertex q of
  the neighbouring pore has negative power with respect to the orthogonal circle of the
  pore (u, v, p),

      π_q = |q − o|² − w_q − ρ² = −det / (2 |uvp|) < −τ d²,                     (2)

  det the lifted in-circle determinant (rows (x − q, |x − q|² − w_x + w_q) for x = u, v, p)
  and |uvp| the signed area. This is the exact test that a re-triangulation would flip
  the edge; τ = ``power_tolerance`` (default 1e-3) keeps near-cocircular quadruples from
  triggering on round-off.

:func:`needs_retriangulation` ORs the reasons selected by ``mask`` (default: all three).
Under ``vmap`` reduce the answer over the batch (``jnp.any``) and branch once outside the
``vmap``: a ``vmap``ped ``lax.cond`` runs both branches, and the rebuild is a host callback.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jwet.network import circles as cg
from jwet.network import spec as sp
from jwet.network.triangulate import vertex_arrays

TRIGGER_INVERTED = 1
TRIGGER_MOVED = 2
TRIGGER_NONREGULAR = 4
TRIGGER_ALL = TRIGGER_INVERTED | TRIGGER_MOVED | TRIGGER_NONREGULAR


@functools.partial(jax.jit, static_argnames=("spec",))
def edge_power(topology, positions, radii, spec: sp.NetworkSpec):
    """π_q of Eq. (2) for every pore–pore throat [m²]; +inf on other lanes. > 0: regular."""
    pos, rad = vertex_arrays(jnp.asarray(positions), jnp.asarray(radii), spec)
    w = rad * rad
    n_p = spec.max_pores
    tv = topology.throat_vertices
    interior = topology.throat_mask & (tv >= 0).all(1)
    tvc = jnp.clip(tv, 0, spec.n_vertices - 1)
    pa = jnp.clip(topology.throat_conns[:, 0], 0, n_p - 1)
    pb = jnp.clip(topology.throat_conns[:, 1], 0, n_p - 1)
    s = tvc[:, 0] + tvc[:, 1]
    p = topology.pore_vertices[pa].sum(1) - s          # the vertex of pore a off the edge
    q = topology.pore_vertices[pb].sum(1) - s          # the vertex of pore b off the edge
    u, v = tvc[:, 0], tvc[:, 1]
    xq = pos[q]

    def row(i):
        d = pos[i] - xq
        return d, cg.dot(d, d) - w[i] + w[q]

    (du, lu), (dv, lv), (dp, lp) = row(u), row(v), row(p)
    det = (du[:, 0] * (dv[:, 1] * lp - lv * dp[:, 1])
           - du[:, 1] * (dv[:, 0] * lp - lv * dp[:, 0])
           + lu * (dv[:, 0] * dp[:, 1] - dv[:, 1] * dp[:, 0]))
    orient = cg.cross(pos[v] - pos[u], pos[p] - pos[u])   # (u, v, p) is counter-clockwise
    ok = interior & (orient > 0)
    return jnp.where(ok, -det / jnp.where(ok, orient, 1.0), jnp.inf)


@functools.partial(jax.jit, static_argnames=("spec",))
def retriangulation_reasons(topology, geometry, positions, radii, spec: sp.NetworkSpec, *,
                            move_fraction=0.5, power_tolerance=1e-3):
    """The bit field of reasons to re-triangulate (0: keep the topology). Pure JAX, scalar."""
    inverted = jnp.any(topology.pore_mask & (geometry.pore_signed_area <= 0))
    disp = cg.safe_norm(jnp.asarray(positions) - topology.reference_positions).max()
    moved = 2.0 * disp >= move_fraction * topology.reference_open_width
    nonregular = jnp.any(edge_power(topology, positions, radii, spec) < -power_tolerance * spec.mean_diameter**2)
    return (jnp.where(inverted, TRIGGER_INVERTED, 0) | jnp.where(moved, TRIGGER_MOVED, 0)
            | jnp.where(nonregular, TRIGGER_NONREGULAR, 0)).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("spec", "mask"))
def needs_retriangulation(topology, geometry, positions, radii, spec: sp.NetworkSpec, *,
                          mask=TRIGGER_ALL, move_fraction=0.5, power_tolerance=1e-3):
    """True when any reason selected by ``mask`` holds (a scalar bool array)."""
    r = retriangulation_reasons(topology, geometry, positions, radii, spec,
                                move_fraction=move_fraction, power_tolerance=power_tolerance)
    return (r & mask) != 0

"""Independent references for the flow tests (numpy/scipy; no jwet.flow code).

* :func:`random_network`: a padded random circuit (P pores, inlet P, outlet P+1) with
  masked lanes holding garbage, padded self-loops and, usually, isolated pieces.
* :func:`reference_solve`: the same circuit solved by ``scipy.sparse.linalg.spsolve`` on
  the nodes connected to the outlet (found with ``scipy.sparse.csgraph``).
* :func:`network_case`: a pore network of jwet.network on a packing, with the oil
  conductances (the tests' bridge between the two layers).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spl
from scipy.sparse.csgraph import connected_components


def random_network(seed, n_pores=60, capacity=200, n_edges=110, n_inlet=3, n_outlet=4):
    """A padded random circuit: (conns (T,2), g (T,), mask (T,)).

    Conductances are spread over two decades (1e-13…1e-11 m³/(Pa·s), the network's
    range); masked lanes carry garbage (negative, huge, NaN) that must be ignored.
    """
    rng = np.random.default_rng(seed)
    p = n_pores
    e = np.array([rng.choice(p, 2, replace=False) for _ in range(n_edges)])
    inl = np.column_stack([rng.choice(p, n_inlet, replace=False), np.full(n_inlet, p)])
    out = np.column_stack([rng.choice(p, n_outlet, replace=False), np.full(n_outlet, p + 1)])
    real = np.vstack([e, inl, out])
    conns = np.full((capacity, 2), p + 1, np.int64)
    mask = np.zeros(capacity, bool)
    conns[: len(real)] = real
    mask[: len(real)] = True
    g = 10.0 ** rng.uniform(-13, -11, capacity)
    pad = np.flatnonzero(~mask)
    garbage = np.array([-1.0, 1e30, np.nan, 5e-12])
    g[pad] = garbage[np.arange(len(pad)) % 4]
    # A few masked lanes between real pores, to check that masking (not only padding) works.
    hide = rng.choice(len(e), 5, replace=False)
    mask[hide] = False
    return conns, g, mask


def reference_solve(conns, g, mask, n_pores, sources, jumps=None, node_mask=None):
    """Pressures (n,) by spsolve on the nodes connected to the outlet; NaN elsewhere.

    Same equations as jwet.flow.pressure, written independently: the Laplacian is
    assembled as a scipy sparse matrix, the outlet row and column are removed.
    """
    n = n_pores + 2
    outlet = n_pores + 1
    a, b = conns[:, 0], conns[:, 1]
    keep = mask & (a != b) & np.isfinite(g) & (g > 0)
    if node_mask is not None:
        node_mask = node_mask.copy()
        node_mask[outlet] = True
        keep &= node_mask[a] & node_mask[b]
    a, b, gg = a[keep], b[keep], g[keep]
    adj = sps.coo_matrix((np.r_[gg, gg], (np.r_[a, b], np.r_[b, a])), shape=(n, n)).tocsr()
    _, lab = connected_components(adj, directed=False)
    free = lab == lab[outlet]
    if node_mask is not None:
        free &= node_mask
    free[outlet] = False
    lap = (sps.diags(np.asarray(adj.sum(1)).ravel()) - adj).tocsr()
    rhs = np.array(sources, float).copy()
    if jumps is not None:
        j = jumps[keep]
        np.add.at(rhs, a, gg * j)
        np.add.at(rhs, b, -gg * j)
    idx = np.flatnonzero(free)
    p = np.full(n, np.nan)
    p[outlet] = 0.0
    p[idx] = spl.spsolve(lap[idx][:, idx].tocsc(), rhs[idx])
    return p, free


def network_case(packing, viscosity):
    """(spec, topology, geometry, conductance) of jwet.network on a packing."""
    from jwet.network import network_geometry, network_spec, throat_conductance, triangulate

    spec = network_spec(packing.scene, len(packing.radii))
    topo = triangulate(packing.positions, packing.radii, spec)
    geom = network_geometry(topo, packing.positions, packing.radii, spec)
    g = throat_conductance(topo, geom, spec, viscosity)
    return spec, topo, geom, np.asarray(g)

"""Topology: the triangulation is the regular one, sizes follow Euler, errors are reported."""

import numpy as np
import pytest
from scipy.spatial import Delaunay

from net_reference import regularity_margin

from jwet.network import describe_error, network_spec, triangulate
from jwet.network import spec as sp
from jwet.network.regular import regular_triangulation
from jwet.network.triangulate import vertex_arrays


def _triples(simplices):
    return set(map(tuple, np.sort(np.asarray(simplices), axis=1)))


@pytest.mark.parametrize("which", ["loose_equal", "dense_equal"])
def test_equal_weights_is_scipy_delaunay(request, tiny, which):
    # With equal weights the regular triangulation is the Delaunay triangulation: the
    # lifting-map routine must return exactly scipy.spatial.Delaunay's triangles for the
    # grain centres plus the ghost vertices, at φ0 = 0.68 and 0.84. Exact set equality:
    # random positions have no four cocircular points (the ring ghosts are cocircular but
    # no triangle has three of them).
    pos, radii = request.getfixturevalue(which)
    spec = network_spec(tiny, len(radii))
    vpos, _ = vertex_arrays(pos, radii, spec)
    simp, nb, hidden = regular_triangulation(vpos, np.full(len(vpos), radii[0] ** 2))
    assert hidden.size == 0
    assert _triples(simp) == _triples(Delaunay(vpos).simplices)
    # Neighbour table: symmetric, and the two pores really share the edge opposite vertex k.
    for f in range(len(simp)):
        for k in range(3):
            g = nb[f, k]
            if g >= 0:
                assert f in nb[g]
                assert set(simp[f]) - {simp[f, k]} <= set(simp[g])


def test_weighted_is_regular_by_brute_force(case):
    # Polydisperse grains with weights R² and weight-0 ghosts: every pore's orthogonal
    # circle must be empty (no vertex of negative power), checked against all vertices by
    # brute force, independently of Qhull. The margin is ≥ 0 up to round-off; 1e-12 d² is
    # far below the smallest genuine margin (~1e-4 d² in these packings) and far above
    # round-off (~1e-16 of R_out²).
    vpos, vrad = vertex_arrays(case.pos, case.radii, case.spec)
    simp = np.asarray(case.topo.pore_vertices)[np.asarray(case.topo.pore_mask)]
    assert regularity_margin(vpos, vrad**2, simp) > -1e-12 * case.spec.mean_diameter**2


def test_sizes_follow_euler_and_every_grain_is_a_vertex(case):
    # F = 2N + M triangles and 3N + M interior edges when no vertex is hidden (spec.py);
    # every grain and ghost is a vertex; orientation counter-clockwise; healthy error code.
    t, s = case.topo, case.spec
    assert int(t.error) == 0, describe_error(int(t.error))
    assert int(t.n_pores) == s.max_pores == 2 * s.n_grains + s.n_rim
    interior = np.asarray(t.throat_mask & ~t.throat_inlet & ~t.throat_outlet)
    assert interior.sum() == s.n_interior_throats
    assert set(np.asarray(t.pore_vertices).ravel()) == set(range(s.n_vertices))
    vpos, _ = vertex_arrays(case.pos, case.radii, s)
    tri = vpos[np.asarray(t.pore_vertices)]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    orient = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert (orient > 0).all()


def test_inlet_and_outlet_attach_to_the_right_pores(case):
    # Inlet throats: exactly the pores meeting the port disk, including the whole fan
    # round the port vertex; outlet throats: exactly the pores with a rim-ring vertex.
    # Padded throats join the outlet node to itself (harmless in a Laplacian).
    t, s = case.topo, case.spec
    pv = np.asarray(t.pore_vertices)
    fan = (pv == s.port_vertex).any(1)
    ring = (pv > s.port_vertex).any(1)
    inlet = np.asarray(t.pore_inlet)
    assert (inlet[fan]).all()
    assert np.array_equal(np.asarray(t.pore_outlet), ring)
    conns = np.asarray(t.throat_conns)
    tin, tout, tmask = (np.asarray(x) for x in (t.throat_inlet, t.throat_outlet, t.throat_mask))
    assert (conns[tin, 1] == s.inlet_node).all() and (conns[tout, 1] == s.outlet_node).all()
    assert sorted(conns[tin, 0]) == sorted(np.flatnonzero(inlet))
    assert sorted(conns[tout, 0]) == sorted(np.flatnonzero(ring))
    assert (conns[~tmask] == s.outlet_node).all()
    inner = tmask & ~tin & ~tout
    assert (conns[inner, 0] < conns[inner, 1]).all() and (conns[inner, 1] < s.max_pores).all()


def test_cavity_is_tiled_by_the_fan(cavity):
    # After the cavity opened (no grain centre within 1.1 mm + R), the fan round the port
    # vertex reaches the grains lining the cavity: its pores are long wedges with the
    # cavity's void, and each of them touches the port.
    t, s = cavity.topo, cavity.spec
    pv = np.asarray(t.pore_vertices)
    fan = (pv == s.port_vertex).any(1)
    grains = pv[fan][pv[fan] < s.n_grains]
    rc = np.sqrt((cavity.pos**2).sum(1))
    assert rc[grains].min() > 1.1e-3
    assert fan.sum() >= 12


def test_error_codes(tiny, loose):
    # A grain inside another is hidden (its power cell is empty): reported, not silent.
    pos = np.vstack([loose.pos, loose.pos[:1] + 1e-6])
    radii = np.concatenate([loose.radii, [0.2 * loose.radii[0]]])
    t = triangulate(pos, radii, network_spec(tiny, len(radii)))
    assert int(t.error) & sp.ERR_HIDDEN_GRAIN
    # A grain centre beyond the rim.
    pos = loose.pos.copy()
    pos[0] = [tiny.outer_radius * 1.01, 0.0]
    t = triangulate(pos, loose.radii, loose.spec)
    assert int(t.error) & sp.ERR_GRAIN_OUTSIDE
    # Too small a boundary capacity: the overflow is flagged and the arrays stay in bounds.
    small = sp.NetworkSpec(**{**loose.spec.__dict__, "max_inlet_throats": 2})
    t = triangulate(loose.pos, loose.radii, small)
    assert int(t.error) & sp.ERR_THROAT_CAPACITY
    assert int(t.throat_inlet.sum()) == 2
    assert describe_error(int(t.error)) != "ok" and describe_error(0) == "ok"


def test_padding_grains_are_left_out(tiny, loose):
    # A batch pads a packing with inactive grains parked beyond the rim. Left out with
    # `active`, the network is the unpadded one: the same triangles in the same order (Qhull
    # sees the same input), ghost ids shifted to the padded layout, the same throats, and
    # healthy error code; the spare pore and throat rows are masked.
    n, extra = len(loose.radii), 25
    pos = np.vstack([loose.pos, np.column_stack([np.full(extra, 2 * tiny.outer_radius), np.arange(extra) * 1e-3])])
    radii = np.concatenate([loose.radii, np.full(extra, loose.radii.mean())])
    active = np.arange(n + extra) < n
    spec = network_spec(tiny, n + extra)
    padded = triangulate(pos, radii, spec, active=active)
    plain = triangulate(loose.pos, loose.radii, loose.spec)
    assert int(padded.error) == 0 and int(padded.n_pores) == int(plain.n_pores)
    k = int(plain.n_pores)
    pv = np.asarray(plain.pore_vertices)[:k]
    shifted = np.where(pv >= n, pv + extra, pv)
    np.testing.assert_array_equal(np.asarray(padded.pore_vertices)[:k], shifted)
    np.testing.assert_array_equal(np.asarray(padded.pore_neighbors)[:k], np.asarray(plain.pore_neighbors)[:k])
    assert not np.asarray(padded.pore_mask)[k:].any()
    assert int(padded.n_throats) == int(plain.n_throats)
    # every grain that is a vertex is an active one
    assert np.asarray(padded.pore_vertices)[:k].max() < spec.n_vertices
    used = np.unique(np.asarray(padded.pore_vertices)[:k])
    assert np.all(active[used[used < spec.n_grains]])
    # without `active` the parked grains are outside the cell: reported
    assert int(triangulate(pos, radii, spec).error) & sp.ERR_GRAIN_OUTSIDE

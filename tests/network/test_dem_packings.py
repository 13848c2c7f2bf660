"""The network on the DEM packings of jwet.grains (slow: they take ~20 s each to make)."""

import warnings

import numpy as np
import pytest

from net_reference import analytic_void_area, quadrature_void_area, regularity_margin

from jwet.network import network_geometry, network_spec, retriangulation_reasons, triangulate
from jwet.network.triangulate import vertex_arrays


@pytest.mark.slow
@pytest.mark.parametrize("phi0", [0.68, 0.84])
def test_network_of_dem_packing(tiny_packings, phi0):
    # The same checks as on the geometric packings, on the packings the simulations use:
    # a healthy regular triangulation (brute-force empty power circles), void areas summing
    # to the analytic void area (1e-9), each pore against quadrature (1e-9 of its cell
    # area, every fourth pore), and no reason to re-triangulate.
    pk = tiny_packings[phi0]
    pos, radii = np.asarray(pk.positions), np.asarray(pk.radii)
    spec = network_spec(pk.scene, len(radii))
    topo = triangulate(pos, radii, spec)
    assert int(topo.error) == 0
    geom = network_geometry(topo, pos, radii, spec)
    assert int(geom.error) == 0
    vpos, vrad = vertex_arrays(pos, radii, spec)
    pv = np.asarray(topo.pore_vertices)
    assert regularity_margin(vpos, vrad**2, pv) > -1e-12 * spec.mean_diameter**2
    ref = analytic_void_area(pos, radii, pk.scene)
    assert abs(float(geom.pore_area.sum()) - ref) <= 1e-9 * ref
    area, cell = np.asarray(geom.pore_area), np.asarray(geom.pore_cell_area)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        err = [abs(area[i] - quadrature_void_area(vpos[pv[i]], pos, radii, pk.scene)) / cell[i]
               for i in range(0, int(topo.n_pores), 4)]
    assert max(err) < 1e-9
    assert int(retriangulation_reasons(topo, geom, pos, radii, spec)) == 0

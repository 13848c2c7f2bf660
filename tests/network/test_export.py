"""Export in OpenPNM's naming: the HDF5 round trip, and (peers) loading it in OpenPNM."""

import numpy as np
import pytest

from net_reference import inlet_pressure

from jwet.network.export import read_openpnm_hdf5, write_openpnm_hdf5

Q = 4.3e-11   # the paper's injection rate [m³/s]


@pytest.fixture(scope="module")
def exported(dense, tmp_path_factory):
    path = tmp_path_factory.mktemp("net") / "network.h5"
    d = write_openpnm_hdf5(path, dense.topo, dense.geom, dense.spec, positions=dense.pos, radii=dense.radii)
    return path, d


def test_hdf5_round_trip_and_consistency(dense, exported):
    # What is read back is what was written; the arrays are consistent with the network:
    # one inlet pore, one boundary pore per outlet throat, sorted in-range conns, the
    # internal pore volumes summing to h × the void area, no padded lanes.
    path, d = exported
    back = read_openpnm_hdf5(path)
    assert set(back) == set(d)
    for k in d:
        assert np.array_equal(back[k], d[k]), k
    n_p, n_t = len(d["pore.coords"]), len(d["throat.conns"])
    assert d["pore.coords"].shape == (n_p, 3)
    assert all(len(v) == n_p for k, v in d.items() if k.startswith("pore."))
    assert all(len(v) == n_t for k, v in d.items() if k.startswith("throat."))
    t = dense.topo
    assert n_t == int(t.n_throats)
    assert n_p == int(t.n_pores) + 1 + int(t.throat_outlet.sum())
    assert d["pore.inlet"].sum() == 1 and d["pore.outlet"].sum() == int(t.throat_outlet.sum())
    c = d["throat.conns"]
    assert (c[:, 0] < c[:, 1]).all() and c.max() < n_p
    internal = d["pore.internal"]
    assert d["pore.volume"][internal].sum() == pytest.approx(float(dense.geom.pore_volume.sum()), rel=1e-14)
    assert (d["throat.diameter"][d["throat.internal"]] >= 34.8e-6).all()   # the floor


@pytest.mark.peers
def test_openpnm_loads_it_and_solves_the_same_flow(exported):
    # The exported file loads as an openpnm Network (through the same flat dict OpenPNM's
    # own porespy importer takes), passes OpenPNM's health check, and OpenPNM's StokesFlow
    # with a rate Q at pore.inlet and p = 0 at pore.outlet gives the pressures of a direct
    # sparse solve of the same problem, to 1e-10 (both are direct solves of one system).
    op = pytest.importorskip("openpnm")
    path, _ = exported
    d = read_openpnm_hdf5(path)
    pn = op.io.network_from_porespy(d)
    assert pn.Np == len(d["pore.coords"]) and pn.Nt == len(d["throat.conns"])
    health = op.utils.check_network_health(pn)
    assert all(len(v) == 0 for v in health.values()), health
    phase = op.phase.Phase(network=pn)
    phase["throat.hydraulic_conductance"] = pn["throat.hydraulic_conductance"]
    sf = op.algorithms.StokesFlow(network=pn, phase=phase)
    sf.set_rate_BC(pores=pn.pores("inlet"), rates=Q)
    sf.set_value_BC(pores=pn.pores("outlet"), values=0.0)
    sf.run()
    p_opm = np.asarray(sf["pore.pressure"])
    # Direct solve: all outlet boundary pores merged into one p = 0 node.
    n = len(d["pore.coords"])
    out = np.flatnonzero(d["pore.outlet"])
    c = d["throat.conns"].copy()
    merged = np.where(np.isin(c, out), n, c)
    inlet = int(np.flatnonzero(d["pore.inlet"])[0])
    p_in, full = inlet_pressure(merged, d["throat.hydraulic_conductance"], n - 1, inlet, n, Q)
    ref = full[:n]
    ref[out] = 0.0
    assert np.abs(p_opm - ref).max() <= 1e-10 * p_in
    assert float(sf.rate(pores=pn.pores("inlet"))[0]) == pytest.approx(Q, rel=1e-10)

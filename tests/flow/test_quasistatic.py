"""Quasi-static invasion (jwet.flow.quasistatic) on the tiny scene's DEM packings.

* burst only: the invasion order, thresholds, trapped set and stop reason equal those of an
  independent invasion percolation with trapping (tests/flow/ip_reference.py);
* all events: drainage (140°) is more ramified than imbibition (46°), measured;
* the applied pressure is positive in drainage and falls with θ; trapping happens;
* vmap over θ equals the sequential runs; the threshold table equals pore_threshold.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ip_reference import invasion_percolation, network_thresholds

from jwet.coupling import rigid_network
from jwet.flow import capillary as cap
from jwet.flow import quasistatic as qs
from jwet.flow import trapping as tr
from jwet.network import (
    network_geometry,
    network_spec,
    triangulate,
)

GAMMA_D = qs.GAMMA / 300e-6  # the capillary pressure scale γ/d [Pa]


@pytest.fixture(scope="module")
def cases(tiny_packings):
    out = {}
    for phi, pk in tiny_packings.items():
        spec = network_spec(pk.scene, len(pk.radii))
        topo = triangulate(pk.positions, pk.radii, spec)
        geom = network_geometry(topo, pk.positions, pk.radii, spec)
        net = rigid_network.invasion_network(topo, geom, pk.positions, pk.radii, spec)
        out[phi] = (spec, topo, geom, pk, net)
    return out


@pytest.fixture(scope="module")
def padded(cases):
    """Both networks padded to common sizes: one compilation serves both packings."""
    p = max(c[4].n_pores for c in cases.values())
    t = max(c[4].throat_conns.shape[0] for c in cases.values())
    return {phi: qs.pad_network(c[4], p, t) for phi, c in cases.items()}


@pytest.fixture(scope="module")
def all_events(padded):
    """events='all' runs at 140°, 120°, 90°, 60°, 46° on both packings (vmap over θ)."""
    thetas = jnp.array([140.0, 120.0, 90.0, 60.0, 46.0])
    run = jax.jit(jax.vmap(lambda net, t: qs.invade(net, t, events="all"), in_axes=(None, 0)))
    return thetas, {phi: run(net, thetas) for phi, net in padded.items()}


@pytest.fixture(scope="module")
def sealed_events(padded):
    """The same runs with the contacts sealed (floor_width = 0: touching throats κ = +inf, no
    cap): the Cieplak–Robbins arc events alone, as in their model of disks in a plane."""
    thetas = jnp.array([140.0, 120.0, 90.0, 60.0, 46.0])
    run = jax.jit(jax.vmap(lambda net, t: qs.invade(net, t, events="all"), in_axes=(None, 0)))
    return thetas, {phi: run(dataclasses.replace(net, floor_width=jnp.zeros_like(net.floor_width)), thetas)
                    for phi, net in padded.items()}


def pick(inv, i):
    return jax.tree.map(lambda a: a[i], inv)


def perimeter(net, state):
    """Throats between an invaded and a non-invaded pore (pore–pore throats only)."""
    c = np.asarray(net.throat_conns)
    p = net.n_pores
    m = np.asarray(net.throat_mask) & (c[:, 0] < p) & (c[:, 1] < p)
    inv = np.asarray(state) == tr.INVADED
    return int(np.sum(inv[c[m, 0]] != inv[c[m, 1]]))


@pytest.mark.parametrize("phi", [0.68, 0.84])
@pytest.mark.parametrize("theta", [140.0, 120.0])
def test_burst_only_equals_invasion_percolation(cases, phi, theta):
    # Same rule, independent code: the order must be identical pore for pore (ties go to the
    # lowest pore id in both), the thresholds equal to 1e-12 relative (quadratic root vs
    # bisection to round-off), the trapped set and the stop reason identical.
    spec, topo, geom, pk, net = cases[phi]
    inv = qs.invade(net, theta, events="burst")
    a, b, kap, inlet, outlet = network_thresholds(spec, topo, geom, pk.positions, pk.radii, theta)
    ref = invasion_percolation(spec.max_pores, a, b, kap, inlet, outlet, 1.0 / spec.inner_radius)
    n = int(inv.n_invaded)
    assert int(inv.status) == qs.BREAKTHROUGH and ref["status"] == "breakthrough"
    assert n == len(ref["order"])
    np.testing.assert_array_equal(np.asarray(inv.order[:n]), ref["order"])
    np.testing.assert_allclose(np.asarray(inv.kappa[:n]), ref["kappa"], rtol=1e-12)
    state = np.asarray(inv.state)
    pmask = np.asarray(net.pore_mask)
    assert set(np.flatnonzero(state == tr.TRAPPED)) == {t for t in ref["trapped"] if pmask[t]}
    assert set(np.flatnonzero(state == tr.INVADED)) == set(ref["order"])
    assert int(inv.n_breakthrough) == n == ref["n_breakthrough"]


def test_drainage_more_ramified_than_imbibition(padded, all_events, sealed_events):
    # Cieplak–Robbins with the contacts sealed (their disks in a plane). Ramification of the
    # invaded cluster at breakthrough, measured two ways on the loose pack (φ0 = 0.68, whose
    # open throats percolate): the isoperimetric ratio C = (throats between invaded and
    # non-invaded pores) / √(invaded pores), scale-free (bounded for a compact 2D cluster,
    # growing for a fractal one), and the number of pores invaded at breakthrough (a compact
    # front fills more before it reaches the rim). Required: C(140°) > 1.15 C(46°) and more
    # pores at 46° (measured C 6.44 vs 3.61, 73 vs 162 pores). With the floor law
    # (docs/model.md §R4.4) the contacts imbibe spontaneously (κ_floor < 0 below 90°) and the
    # quasi-static imbibition runs along them (loose pack: 24 pores, C 4.9 at 46° against 66
    # and 6.2 at 140°): printed, not asserted. On the dense pack (0.84) the open throats do not
    # percolate: sealed, no run reaches the rim (NO_FRONT); with the floor law breakthrough
    # goes through the contacts at every θ.
    for label, (_, runs) in (("sealed", sealed_events), ("floor law", all_events)):
        c, n = {}, {}
        for phi, inv in runs.items():
            for i in (0, 4):
                one = pick(inv, i)
                n[phi, i] = int(one.n_invaded)
                c[phi, i] = perimeter(padded[phi], one.state) / np.sqrt(max(n[phi, i], 1))
        print(label, "ramification (phi, theta index): C =", c, "n =", n,
              "status:", {phi: np.asarray(inv.status).tolist() for phi, inv in runs.items()})
    _, runs = sealed_events
    c, n = {}, {}
    for i in (0, 4):
        one = pick(runs[0.68], i)
        assert int(one.status) == qs.BREAKTHROUGH
        n[i] = int(one.n_invaded)
        c[i] = perimeter(padded[0.68], one.state) / np.sqrt(n[i])
    assert c[0] > 1.15 * c[4], c
    assert n[4] > n[0], n
    assert np.all(np.asarray(runs[0.84].status) == qs.NO_FRONT)
    assert np.all(np.asarray(all_events[1][0.84].status) == qs.BREAKTHROUGH)


def test_applied_pressure_and_kinds(all_events, sealed_events):
    # P_app at breakthrough is positive in drainage and decreases strictly with θ (the
    # battery −2γcosθ/h alone falls by 2.66 γ/d from 140° to 46°; the floor law falls with
    # −cosθ too); P_app is the running maximum of the entry pressures (exactly); avalanches
    # start only where the pressure rises. Bursts dominate at 140°. With the floor law the
    # contacts imbibe spontaneously: at 46° more than 90 % of the invasions enter at P_e < 0
    # (measured 100 % on both packs) and the applied pressure at breakthrough is negative
    # (measured −0.66 γ/d, the inlet: the port's 1/R_in). With sealed contacts (the
    # Cieplak–Robbins disks) touches and overlaps outnumber bursts at 46° on the loose pack
    # (measured 154 vs 1).
    thetas, runs = all_events
    for phi, inv in runs.items():
        pb = []
        for i in range(len(thetas)):
            one = pick(inv, i)
            n = int(one.n_invaded)
            pe = np.asarray(one.entry_pressure[:n])
            pa = np.asarray(one.applied_pressure[:n])
            np.testing.assert_array_equal(pa, np.maximum.accumulate(pe))
            av = np.asarray(one.avalanche[:n])
            rises = np.r_[True, pe[1:] >= pa[:-1]]
            np.testing.assert_array_equal(av, np.cumsum(rises) - 1)
            pb.append(pa[-1])
        print(phi, "P_app at breakthrough / (γ/d):", np.array(pb) / GAMMA_D)
        assert pb[0] > 0
        assert np.all(np.diff(pb) < 0), (phi, np.array(pb) / GAMMA_D)
        assert pb[-1] < 0
        pe46 = np.asarray(inv.entry_pressure[4, : int(inv.n_invaded[4])])
        assert np.mean(pe46 < 0) > 0.9
    k140 = np.asarray(runs[0.68].kind[0, : int(runs[0.68].n_invaded[0])])
    assert np.mean(k140 == cap.BURST) > 0.5
    s46 = sealed_events[1][0.68]
    k46 = np.asarray(s46.kind[4, : int(s46.n_invaded[4])])
    assert np.sum((k46 == cap.TOUCH) | (k46 == cap.OVERLAP)) > np.sum(k46 == cap.BURST)


@pytest.mark.parametrize("phi", [0.68, 0.84])
def test_trapping_in_drainage(cases, phi):
    # Full drainage (burst only, 140°, on past breakthrough until no front pore is left):
    # defending clusters are cut off (trapped > 0), trapped pores are never invaded, every
    # pore ends invaded or trapped, and order, trapped set and breakthrough step equal the
    # independent reference. (At breakthrough itself trapping depends on the packing: the
    # tiny cell is only 8 d across.)
    spec, topo, geom, pk, net = cases[phi]
    inv = qs.invade(net, 140.0, events="burst", stop_at_breakthrough=False)
    a, b, kap, inlet, outlet = network_thresholds(spec, topo, geom, pk.positions, pk.radii, 140.0)
    ref = invasion_percolation(spec.max_pores, a, b, kap, inlet, outlet, 1.0 / spec.inner_radius,
                               stop_at_breakthrough=False)
    n = int(inv.n_invaded)
    state = np.asarray(inv.state)
    assert int(inv.status) == qs.NO_FRONT
    assert int(inv.n_trapped) > 0
    assert not set(np.flatnonzero(state == tr.TRAPPED)) & set(np.asarray(inv.order[:n]).tolist())
    assert np.all(np.isin(state[np.asarray(net.pore_mask)], [tr.INVADED, tr.TRAPPED]))
    np.testing.assert_array_equal(np.asarray(inv.order[:n]), ref["order"])
    assert set(np.flatnonzero(state == tr.TRAPPED)) == ref["trapped"] & set(np.flatnonzero(net.pore_mask))
    assert int(inv.n_breakthrough) == ref["n_breakthrough"] > 0


def test_vmap_equals_sequential(cases):
    # The batched run (vmap over θ: one while_loop for the batch, finished lanes idle) must
    # equal the runs one by one: the same integers exactly, the pressures to 4 ulp (P_e is
    # evaluated on the whole (P,) record after the loop; batched over θ, XLA may contract
    # γκ − 2γcosθ/h into another multiply-add: 1 ulp seen). Burst-only keeps the compilation
    # cheap; the table is elementwise in θ, the loop is what vmap changes.
    net = cases[0.84][4]
    thetas = jnp.array([150.0, 140.0, 120.0, 100.0])
    batched = jax.vmap(lambda t: qs.invade(net, t, events="burst"))(thetas)
    assert len(set(np.asarray(batched.n_invaded).tolist())) > 1   # lanes finish at different steps
    for i in range(len(thetas)):
        one = qs.invade(net, thetas[i], events="burst")
        b = pick(batched, i)
        for name in ("order", "kind", "avalanche", "state", "n_invaded", "n_trapped", "status"):
            np.testing.assert_array_equal(np.asarray(getattr(one, name)), np.asarray(getattr(b, name)))
        np.testing.assert_allclose(np.asarray(one.applied_pressure), np.asarray(b.applied_pressure),
                                   rtol=4 * np.finfo(float).eps, atol=0)


def test_padding_changes_nothing(cases, padded):
    # A padded network (masked pores and throats appended, boundary node ids shifted) gives
    # the same invasion as the original.
    for phi in (0.68, 0.84):
        a = qs.invade(cases[phi][4], 140.0, events="burst")
        b = qs.invade(padded[phi], 140.0, events="burst")
        p = cases[phi][4].n_pores
        np.testing.assert_array_equal(np.asarray(a.order), np.asarray(b.order[:p]))
        np.testing.assert_array_equal(np.asarray(a.state), np.asarray(b.state[:p]))
        assert int(a.n_trapped) == int(b.n_trapped)


@pytest.mark.slow
def test_table_matches_pore_threshold(cases):
    # The lookup table is pore_threshold of each meniscus set (open throats, no inlet), capped
    # by the floor −2cosθ/w_floor of the meniscus throats narrower than their floor
    # (docs/model.md §R4.4): checked to 1e-12 relative (measured 2e-14: another compilation
    # of the same graph) on pores of the dense pack whose three throats are open.
    net = cases[0.84][4]
    tab = qs.threshold_table(net, 120.0, "all")
    open3 = np.flatnonzero(~np.asarray(net.closed).any(1) & ~np.asarray(net.pore_inlet))[:40]
    wf = np.asarray(net.floor_width)[open3]
    cen, rad = np.asarray(net.centres)[open3], np.asarray(net.radii)[open3]
    i, j = [1, 2, 0], [2, 0, 1]
    w = np.linalg.norm(cen[:, j] - cen[:, i], axis=-1) - rad[:, i] - rad[:, j]
    kf = np.where((wf > 0) & (w < wf), -2.0 * np.cos(np.deg2rad(120.0)) / np.where(wf > 0, wf, 1.0), np.inf)
    for s in (1, 3, 7):
        men = jnp.asarray(np.broadcast_to(qs._BITS[s], (len(open3), 3)))
        th = cap.pore_threshold(net.centres[open3], net.radii[open3], 120.0, men)
        floor = np.min(np.where(qs._BITS[s], kf, np.inf), axis=1)
        want = np.minimum(np.asarray(th.kappa), floor)
        np.testing.assert_allclose(np.asarray(tab.kappa[open3, s]), want, rtol=1e-12)
        kind = np.where(np.asarray(th.kappa) <= floor, np.asarray(th.kind), cap.BURST)
        np.testing.assert_array_equal(np.asarray(tab.kind[open3, s]), kind)

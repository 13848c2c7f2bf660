"""Throat entry pressures (jwet.flow.throats) and the touching-grain law (docs/model.md §R4.4).

* touching grains: the threshold is the slot law κ = −2 cos θ / w_floor, P_e = −2γ cos θ
  (1/w_floor + 1/h), at every θ, in the public per-throat array and in the pore tables that
  the invasion models use (negative in imbibition, 0 at 90°, 2/w_floor at 180°);
* the floor aperture of pairs larger than the gap, Eq. (2b) of jwet.network.conductance,
  against quadrature, continuous at 2R = h, and distinct for distinct pairs;
* the public per-throat array equals the per-pore (P, 3) throat values and the one-meniscus
  entries of the burst table (no inlet curvature folded in).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from jwet.coupling import rigid_network
from jwet.flow import capillary as cap
from jwet.flow import quasistatic as qs
from jwet.flow import throats as th
from jwet.network import bead_floor_aperture, network_geometry, network_spec, triangulate

THETAS = (30.0, 46.0, 60.0, 90.0, 120.0, 140.0, 180.0)


@pytest.fixture(scope="module")
def dense(tiny_packings):
    pk = tiny_packings[0.84]
    spec = network_spec(pk.scene, len(pk.radii))
    topo = triangulate(pk.positions, pk.radii, spec)
    geom = network_geometry(topo, pk.positions, pk.radii, spec)
    net = rigid_network.invasion_network(topo, geom, pk.positions, pk.radii, spec)
    return spec, topo, geom, pk, net


def test_touching_threshold_follows_the_slot_law_at_every_angle(dense):
    # Closed form P_e = −2γ cos θ (1/w_floor + 1/h) on every touching throat of the dense tiny
    # pack (60 % of its pore–pore throats), in the public (T,) array, at seven angles; the
    # same κ = −2 cos θ / w_floor in the pore tables (a non-inlet pore whose only meniscus is
    # on a touching throat), for both event sets. Same arithmetic in different order: 1e-12.
    spec, topo, geom, pk, net = dense
    gamma, h = qs.GAMMA, spec.gap
    closed = np.asarray(net.closed)
    wf = np.asarray(net.floor_width)
    nonin = ~np.asarray(net.pore_inlet) & np.asarray(net.pore_mask)
    rows, slots = np.nonzero(closed & nonin[:, None] & (wf > 0))
    assert len(rows) > 100
    tw = np.asarray(geom.throat_width)
    conns = np.asarray(topo.throat_conns)
    tv = np.asarray(topo.throat_vertices)
    touch = (np.asarray(topo.throat_mask) & (conns[:, 1] < spec.max_pores) & (tv[:, 0] >= 0)
             & (tv[:, 0] < spec.n_grains) & (tv[:, 1] >= 0) & (tv[:, 1] < spec.n_grains) & (tw <= 0))
    from jwet.network.triangulate import vertex_arrays
    _, rad = vertex_arrays(np.asarray(pk.positions), np.asarray(pk.radii), spec)
    wf_t = np.asarray(bead_floor_aperture(0.5 * (rad[tv[touch, 0]] + rad[tv[touch, 1]]), h))
    signs = []
    for theta in THETAS:
        c = math.cos(math.radians(theta))
        pe = rigid_network.throat_entry_pressure(topo, geom, pk.positions, pk.radii, spec, theta)
        want = -2.0 * gamma * c * (1.0 / wf_t + 1.0 / h)
        np.testing.assert_allclose(pe[touch], want, rtol=1e-12, atol=1e-9)
        signs.append(np.sign(np.round(pe[touch] / (gamma / 300e-6), 9)))
        for events in ("burst", "all"):
            tab = qs.threshold_table(net, theta, events)
            k = np.asarray(tab.kappa)[rows, 1 << slots]
            np.testing.assert_allclose(k, -2.0 * c / wf[rows, slots], rtol=1e-12, atol=1e-9)
            assert np.all(np.asarray(tab.kind)[rows, 1 << slots] == cap.BURST)
    # negative (spontaneous imbibition) below 90°, zero at 90°, positive above
    assert np.all(signs[0] < 0) and np.all(signs[1] < 0) and np.all(signs[2] < 0)
    assert np.all(signs[3] == 0)
    assert np.all(signs[4] > 0) and np.all(signs[-1] > 0)
    # at 180° it is the classical slot value 2/w_floor (plus the out-of-plane 2/h)
    pe180 = rigid_network.throat_entry_pressure(topo, geom, pk.positions, pk.radii, spec, 180.0)
    np.testing.assert_allclose(pe180[touch], 2 * gamma * (1 / wf_t + 1 / h), rtol=1e-12)


def test_floor_aperture_beyond_the_gap_against_quadrature():
    # Eq. (2b): spheres of radius R > h/2 cut by the plates, the slot-flow sum
    # (1/h³) ∫_{−h/2}^{h/2} (2R − 2√(R² − z²))³ dz by quadrature (1e-10: both exact);
    # the two branches meet at 2R = h with the same value (±1 pm apart: 1e-6 relative, the
    # slope −1.56 times 2 pm is 2e-7 of the value) and the same slope, 2(3 − 2(15π/8 − 4)),
    # by one-sided differences over 1 pm (2e-3: the (2b) side's curvature has a square-root
    # singularity at 2R = h, F'(a) = 2(1 − √(1 − a²))³, so its difference converges like √d:
    # 3e-4 at 1 pm, 3 % at 10 nm); above R = 0.40 h the aperture falls strictly
    # with R, so pairs of different sizes get different thresholds (before, every pair with
    # R̄ ≥ h/2 got 18.07 µm).
    h = 330e-6
    for r in (166e-6, 175e-6, 187.5e-6, 250e-6):
        num = quad(lambda z: (2 * r - 2 * math.sqrt(r * r - z * z)) ** 3, -h / 2, h / 2, epsabs=0, epsrel=1e-13)[0]
        assert float(bead_floor_aperture(r, h)) == pytest.approx(num / h**3, rel=1e-10)
    w = lambda r: float(bead_floor_aperture(r, h))  # noqa: E731
    lo, hi = w(h / 2 - 1e-12), w(h / 2 + 1e-12)
    assert hi == pytest.approx(lo, rel=1e-6) and lo == pytest.approx(18.07e-6, rel=1e-3)
    d = 1e-12
    slope = 2 * (3 - 2 * (15 * math.pi / 8 - 4))
    slope_lo, slope_hi = (w(h / 2) - w(h / 2 - d)) / d, (w(h / 2 + d) - w(h / 2)) / d
    assert slope_lo == pytest.approx(slope, rel=2e-3) and slope_hi == pytest.approx(slope, rel=2e-3)
    r = np.linspace(0.41 * h, 0.6 * h, 200)
    w = np.asarray(bead_floor_aperture(r, h))
    assert np.all(np.diff(w) < 0) and np.all(w > 0)


def test_public_array_equals_pore_slots_and_burst_table(dense):
    # The (T,) array (host side, from the topology) and the (P, 3) per-pore values
    # (jit side, from the InvasionNetwork) are the same law on the same throats; the burst
    # table's one-meniscus entries of non-inlet pores are κ_t of that throat (4 ulp: two
    # compilations of the same arithmetic, 1 ulp seen; the inlet's 1/R_in is only in the
    # table: inlet pores differ there when 1/R_in is lower).
    spec, topo, geom, pk, net = dense
    theta, gamma, h = 46.0, qs.GAMMA, spec.gap
    pe_t = rigid_network.throat_entry_pressure(topo, geom, pk.positions, pk.radii, spec, theta)
    k3 = np.asarray(th.pore_throat_curvature(net, theta))
    pe3 = np.asarray(cap.entry_pressure(k3, gamma, theta, h))
    conns = np.asarray(topo.throat_conns)
    nb = np.asarray(net.neighbors)
    pp = np.flatnonzero(np.asarray(topo.throat_mask) & (conns[:, 0] < spec.max_pores) & (conns[:, 1] < spec.max_pores))
    assert np.all(np.isfinite(pe_t[pp]))
    for t in pp:
        a, b = conns[t]
        m = int(np.flatnonzero(nb[a] == b)[0])
        assert pe3[a, m] == pytest.approx(pe_t[t], rel=1e-12, abs=1e-9)
    bnd = np.asarray(topo.throat_inlet) | np.asarray(topo.throat_outlet)
    assert np.all(np.isnan(pe_t[bnd]))
    tab = np.asarray(qs.threshold_table(net, theta, "burst").kappa)
    ok = np.asarray(net.pore_mask) & ~np.asarray(net.pore_inlet)
    for m in range(3):
        sel = ok & (nb[:, m] >= 0)
        np.testing.assert_allclose(tab[sel, 1 << m], k3[sel, m], rtol=4 * np.finfo(float).eps, atol=0)
    inl = np.asarray(net.pore_inlet) & np.asarray(net.pore_mask)
    np.testing.assert_allclose(tab[inl, 1], np.minimum(k3[inl, 0], 1.0 / spec.inner_radius),
                               rtol=4 * np.finfo(float).eps, atol=0)


def test_nearly_touching_throat_is_never_harder_than_the_slot():
    # An open pair narrower than its floor (0 < w < w_floor): κ_t = min(κ_burst, κ_floor);
    # wider than the floor: κ_burst alone; sealed (w_floor = 0) and touching: +inf. θ = 46°
    # (floor negative, it wins) and 140° (the burst of a 5 µm gap is above 2·0.77/w_floor).
    r, wf = 150e-6, 34.88e-6
    for theta in (46.0, 140.0):
        c = math.cos(math.radians(theta))
        kb = float(cap.burst_curvature(2 * r + 5e-6, r, r, theta))
        k = float(th.throat_curvature(2 * r + 5e-6, r, r, wf, theta, False))
        assert k == pytest.approx(min(kb, -2 * c / wf), rel=1e-14) and k == pytest.approx(-2 * c / wf, rel=1e-14)
        wide = float(th.throat_curvature(2 * r + 50e-6, r, r, wf, theta, False))
        assert wide == float(cap.burst_curvature(2 * r + 50e-6, r, r, theta))
        assert float(th.throat_curvature(2 * r, r, r, 0.0, theta, True)) == np.inf
    # differentiable in θ through the floor law (the coupling differentiates thresholds)
    g = jax.grad(lambda t: th.throat_curvature(2 * r - 1e-6, r, r, wf, t, True))(jnp.float64(60.0))
    assert float(g) == pytest.approx(2 * math.sin(math.radians(60.0)) * math.pi / 180 / wf, rel=1e-12)

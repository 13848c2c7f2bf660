"""Throat conductance: the floor aperture, hand values, and the pressure scale it gives."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from net_reference import inlet_pressure

from jwet.network import (
    VISCOSITY_OIL,
    VISCOSITY_WATER,
    bead_floor_aperture,
    default_floor_aperture,
    hydraulic_conductance,
    throat_conductance,
)


def _bead_integral(r, h, w):
    """∫ width(z)³/12 dz over the gap for two spheres of radius r, in-plane gap w, by quadrature."""
    d = 2 * r + w
    inner = quad(lambda z: (d - 2 * math.sqrt(max(r * r - z * z, 0.0))) ** 3 / 12, -r, r, epsabs=0, epsrel=1e-13)[0]
    return inner + 2 * (h / 2 - r) * (2 * r) ** 3 / 12


def test_floor_aperture_is_the_touching_bead_lens():
    # Eq. (2) of conductance.py in closed form against direct quadrature of the slot-flow
    # integral for touching spheres (docs/model.md §R3.2: 1.04e-16 m⁴ for R = 150 µm, h = 330 µm),
    # and for other sizes. Both are exact, so 1e-10.
    for r, h in [(150e-6, 330e-6), (120e-6, 330e-6), (100e-6, 250e-6)]:
        w_floor = 12 * _bead_integral(r, h, 0.0) / h**3
        assert bead_floor_aperture(r, h) == pytest.approx(w_floor, rel=1e-10)
    assert _bead_integral(150e-6, 330e-6, 0.0) == pytest.approx(1.04e-16, rel=0.01)
    assert bead_floor_aperture(150e-6, 330e-6) == pytest.approx(34.88e-6, rel=1e-3)
    # Open throats: the law max(w, w_floor) stays within 25 % of the bead estimate from
    # touching grains to w = d/2 (measured ratios 0.81 to 1.23).
    for w in (5e-6, 15e-6, 30e-6, 45e-6, 90e-6, 150e-6):
        w_eq = 12 * _bead_integral(150e-6, 330e-6, w) / (330e-6) ** 3
        law = max(w, bead_floor_aperture(150e-6, 330e-6))
        assert 0.8 <= law / w_eq <= 1.25


def test_hand_conductances():
    # g = max(w, w_floor) h³ / (12 η max(L, L_min)), by hand, for an open throat (oil and
    # water), a touching one (floor) and a too-short one (length floor). Exact: 1e-14.
    h, w_floor, L_min = 330e-6, 34.88e-6, 15e-6
    cases = [  # (w, L, η, expected)
        (50e-6, 200e-6, VISCOSITY_OIL, 50e-6 * h**3 / (12 * 0.34 * 200e-6)),
        (50e-6, 200e-6, VISCOSITY_WATER, 50e-6 * h**3 / (12 * 8.9e-4 * 200e-6)),
        (-2e-6, 180e-6, VISCOSITY_OIL, w_floor * h**3 / (12 * 0.34 * 180e-6)),
        (60e-6, 1e-6, VISCOSITY_OIL, 60e-6 * h**3 / (12 * 0.34 * L_min)),
    ]
    for w, L, eta, g in cases:
        assert float(hydraulic_conductance(w, L, h, eta, w_floor, L_min)) == pytest.approx(g, rel=1e-14)
    # Per-throat viscosity broadcasts (two fluids in one call).
    g = hydraulic_conductance(np.array([50e-6, 50e-6]), 200e-6, h, np.array([0.34, 8.9e-4]), w_floor)
    assert float(g[1] / g[0]) == pytest.approx(0.34 / 8.9e-4, rel=1e-14)


def test_network_conductances_by_hand(dense):
    # On a real network: every pore–pore throat has max(w, w_floor) h³/(12 η max(L, L_min)),
    # boundary throats have no floor, padded throats 0.
    s, t, g = dense.spec, dense.topo, dense.geom
    c = np.asarray(throat_conductance(t, g, s, VISCOSITY_OIL))
    w, L = np.asarray(g.throat_width), np.asarray(g.throat_length)
    mask = np.asarray(t.throat_mask)
    bnd = np.asarray(t.throat_inlet | t.throat_outlet)
    expect = np.where(bnd, w, np.maximum(w, default_floor_aperture(s))) * s.gap**3 / (
        12 * VISCOSITY_OIL * np.maximum(L, 0.05 * s.mean_diameter))
    assert np.allclose(c[mask], expect[mask], rtol=1e-14, atol=0)
    assert (c[~mask] == 0).all()
    assert (w[mask & ~bnd] <= 0).mean() > 0.3      # the dense pack has many touching grains


def test_single_phase_pressure_is_capillary_scale(dense):
    # docs/model.md §R3.1: at the paper's rate (Q = 4.3e-11 m³/s, oil) the single-phase inlet
    # pressure of the Hele-Shaw-like law must be of order γ/d (Ca* = 0.5: capillarity
    # governs), and the rectangular-duct law h w³/(12 η L)(1 − 0.63 w/h) is ~10⁴ times
    # stiffer. Range [0.05, 20] γ/d in this small cell (R_out = 2.5 mm, so the log factor
    # ln(R_out/R_in) is half the paper's); the duct law must land above 100 γ/d, which
    # shows the check can fail.
    s, t, g = dense.spec, dense.topo, dense.geom
    gamma_d = 13e-3 / s.mean_diameter
    conns = np.asarray(t.throat_conns)[np.asarray(t.throat_mask)]
    hs = np.asarray(throat_conductance(t, g, s, VISCOSITY_OIL))[np.asarray(t.throat_mask)]
    p_hs, _ = inlet_pressure(conns, hs, s.max_pores, s.inlet_node, s.outlet_node, 4.3e-11)
    assert 0.05 < p_hs / gamma_d < 20

    w = np.asarray(g.throat_width)[np.asarray(t.throat_mask)]
    L = np.maximum(np.asarray(g.throat_length)[np.asarray(t.throat_mask)], 0.05 * s.mean_diameter)
    bnd = np.asarray(t.throat_inlet | t.throat_outlet)[np.asarray(t.throat_mask)]
    we = np.where(bnd, np.minimum(w, s.gap), np.clip(w, 1e-7, s.gap))   # duct law: touching ≈ sealed
    duct = s.gap * we**3 / (12 * VISCOSITY_OIL * L) * (1 - 0.63 * we / s.gap)
    p_duct, _ = inlet_pressure(conns, duct, s.max_pores, s.inlet_node, s.outlet_node, 4.3e-11)
    assert p_duct / gamma_d > 100

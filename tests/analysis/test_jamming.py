"""Jamming fits on synthetic data: the two-line φ_c and power laws above it."""

import math

import numpy as np
import pytest

from jwet.analysis import jamming as jm

PHI_C = 0.84


def two_branch_tau(seed, n=40, noise=20.0):
    """τ_max(φ): background 50 + 200(φ − φ_c), compacted 50 + 2e4(φ − φ_c), Gaussian noise."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0.77, 0.87, n)
    tau = np.where(phi < PHI_C, 50 + 200 * (phi - PHI_C), 50 + 2e4 * (phi - PHI_C))
    return phi, tau + rng.normal(0.0, noise, n)


def test_two_line_exact():
    phi = np.linspace(0.78, 0.88, 21)
    tau = np.where(phi < PHI_C, 1.0 + 10 * (phi - PHI_C), 1.0 + 500 * (phi - PHI_C))
    fit = jm.two_line_intersection(phi[::-1], tau[::-1])  # order does not matter
    assert fit.phi_c == pytest.approx(PHI_C, abs=1e-12)
    assert fit.y_c == pytest.approx(1.0, abs=1e-10)
    assert fit.background.slope == pytest.approx(10) and fit.compacted.slope == pytest.approx(500)
    assert fit.in_range and fit.ssr < 1e-20
    # A given split on the same side of the kink gives the same lines.
    fixed = jm.two_line_intersection(phi, tau, split=0.8375)  # between grid points
    assert fixed.phi_c == pytest.approx(PHI_C, abs=1e-12) and fixed.n_background == 12


def test_two_line_recovers_phi_c_from_noisy_data():
    # Noise σ = 20 on τ with slopes 200 and 2e4 over 40 points in φ ∈ [0.77, 0.87]: the
    # compacted line (≈ 12 points over Δφ ≈ 0.03) pins its value at φ_c to ≈ σ/√12 ≈ 6, so
    # φ_c to ≈ 6/|Δm| ≈ 3e-4 from that side, 1e-3 overall with the background's intercept
    # and the split search (measured over 200 seeds: std 8.5e-4, max 2.7e-3, reported
    # stderr 7e-4 with 99.5 % of errors within 3 stderr). Tolerance: 4 stderr and 5e-3.
    for seed in range(10):
        phi, tau = two_branch_tau(seed)
        fit = jm.two_line_intersection(phi, tau)
        err = abs(fit.phi_c - PHI_C)
        assert err < 4 * fit.phi_c_stderr + 1e-4, (seed, err, fit.phi_c_stderr)
        assert err < 5e-3
        assert 1e-4 < fit.phi_c_stderr < 3e-3


def test_two_line_errors():
    phi, tau = two_branch_tau(0, n=5)
    with pytest.raises(ValueError, match="at least 6 points"):
        jm.two_line_intersection(phi, tau)
    phi, tau = two_branch_tau(0)
    with pytest.raises(ValueError, match="on each side"):
        jm.two_line_intersection(phi, tau, split=0.771)
    with pytest.raises(ValueError, match="differ in length"):
        jm.two_line_intersection(phi, tau[:-1])
    with pytest.raises(ValueError, match="non-finite"):
        jm.two_line_intersection(np.r_[phi, np.nan], np.r_[tau, 1.0])
    with pytest.raises(ValueError, match="parallel"):
        x = np.linspace(0.7, 0.9, 10)
        jm.two_line_intersection(x, 2 * x, split=0.8)


def test_power_law_stress_exponent():
    # P = P_c + A (φ − φ_c)^ψ, ψ = 1.0, 25 points in φ − φ_c ∈ [0.002, 0.06], noise 1 % of the
    # range. With P_c given, ψ is found to ±0.01 (std over 50 seeds 0.0095, max 0.024); with
    # P_c fitted too, ±0.02 (std 0.022, max 0.061). Tolerances: 0.05 and 0.1, and 4 stderr.
    x = np.linspace(0.002, 0.06, 25)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        p = 100.0 + 1e5 * x
        p = p + rng.normal(0.0, 0.01 * np.ptp(p), x.size)
        held = jm.power_law_fit(PHI_C + x, p, PHI_C, y_c=100.0)
        free = jm.power_law_fit(PHI_C + x, p, PHI_C)
        assert abs(held.exponent - 1.0) < min(0.05, 4 * held.exponent_stderr + 0.01)
        assert abs(free.exponent - 1.0) < min(0.1, 4 * free.exponent_stderr + 0.01)
        assert held.y_c == 100.0 and held.y_c_stderr == 0.0
        assert free.y_c == pytest.approx(100.0, abs=0.05 * np.ptp(p))
        assert math.isnan(held.a)


def test_power_law_contact_exponent():
    # Z = Z_c + 2 (φ − φ_c)^β, β = 0.5, Z_c = 3.6 fitted, noise 0.5 % of the range:
    # std over 50 seeds 0.009, max 0.022; tolerance 0.05.
    x = np.linspace(0.002, 0.06, 25)
    rng = np.random.default_rng(3)
    z = 3.6 + 2.0 * np.sqrt(x)
    z = z + rng.normal(0.0, 0.005 * np.ptp(z), x.size)
    fit = jm.power_law_fit(PHI_C + x, z, PHI_C)
    assert abs(fit.exponent - 0.5) < 0.05
    assert fit.y_c == pytest.approx(3.6, abs=0.02)
    assert fit(PHI_C + x) == pytest.approx(3.6 + 2.0 * np.sqrt(x), abs=0.02)


def test_power_law_correction_to_scaling():
    # The paper's fit: Z − Z_c = A x^β (1 + a x^ω), β = 0.87, a = 8.94, ω = 0.3, A = 1, over
    # x ∈ [0.002, 0.1]. The fit is nearly degenerate (A x^β + A a x^(β+ω) is a sum of two
    # power laws): without noise β is found to 1e-8 (fixed or free Z_c); with noise 1e-5 on Z,
    # to ±0.001 (10 seeds); at 1e-4 some seeds land on a second minimum (β ≈ 1.03, a ≈ 0.7)
    # that fits the data as well as the truth, so no noisy case is asserted tighter than that.
    x = np.linspace(0.002, 0.1, 30)
    z = 3.6 + x**0.87 * (1 + 8.94 * x**0.3)
    for y_c in (3.6, None):
        fit = jm.power_law_fit(PHI_C + x, z, PHI_C, y_c=y_c, correction=True)
        assert fit.exponent == pytest.approx(0.87, abs=1e-5)
        assert fit.a == pytest.approx(8.94, rel=1e-4)
        assert fit.prefactor == pytest.approx(1.0, rel=1e-4)
        assert fit.omega == 0.3
    rng = np.random.default_rng(0)
    noisy = jm.power_law_fit(PHI_C + x, z + rng.normal(0, 1e-5, x.size), PHI_C, 3.6,
                             correction=True)
    assert noisy.exponent == pytest.approx(0.87, abs=0.01)


def test_power_law_errors():
    x = np.linspace(0.01, 0.05, 6)
    y = 1.0 + x
    with pytest.raises(ValueError, match=r"φ <= φ_c"):
        jm.power_law_fit(np.r_[PHI_C - 0.01, PHI_C + x], np.r_[1.0, y], PHI_C)
    with pytest.raises(ValueError, match=r"φ <= φ_c"):
        jm.power_law_fit(np.r_[PHI_C, PHI_C + x], np.r_[1.0, y], PHI_C)  # φ = φ_c itself
    dropped = jm.power_law_fit(np.r_[PHI_C - 0.01, PHI_C + x], np.r_[1.0, y], PHI_C,
                               y_c=1.0, below="drop")
    assert dropped.n == 6 and dropped.exponent == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="at least 4 points"):  # A, β, y_c: 3 parameters
        jm.power_law_fit(PHI_C + x[:3], y[:3], PHI_C)
    with pytest.raises(ValueError, match="at least 5 points"):  # + a
        jm.power_law_fit(PHI_C + x[:4], y[:4], PHI_C, correction=True)
    with pytest.raises(ValueError, match="at least 3 points"):  # A, β
        jm.power_law_fit(PHI_C + x[:2], y[:2], PHI_C, y_c=1.0)
    with pytest.raises(ValueError, match="below"):
        jm.power_law_fit(PHI_C + x, y, PHI_C, below="ignore")


def test_hinge_fit_recovers_phi_c_and_exponent():
    # P = 1e5 max(φ − φ_c, 0)^ψ, φ_c = 0.84, ψ = 1.5 (Hertzian disks), 30 points over
    # [0.80, 0.88], noise 1 % of the largest P, background held at 0 (zero load below φ_c).
    # The joint profile fit finds φ_c to ≈ 5e-4 and ψ to ≈ 0.03 (10 seeds: max errors 1.0e-3
    # and 0.06); tolerances 3 stderr + 1e-3 on φ_c, 0.12 on ψ.
    phi = np.linspace(0.80, 0.88, 30)
    for seed in range(4):
        rng = np.random.default_rng(seed)
        p = 1e5 * np.maximum(phi - PHI_C, 0.0) ** 1.5
        p = p + rng.normal(0.0, 0.01 * p.max(), phi.size)
        fit = jm.hinge_fit(phi, p, y0=0.0)
        assert abs(fit.phi_c - PHI_C) < 3 * fit.phi_c_stderr + 1e-3, (seed, fit)
        assert abs(fit.exponent - 1.5) < 0.12, (seed, fit)
        assert fit.y0 == 0.0 and fit.n_above >= 10
        assert np.isfinite(fit.phi_c_stderr) and fit.phi_c_stderr < 3e-3


def test_hinge_fit_sublinear_with_background():
    # Z-like: y = 3.7 + 5 (φ − φ_c)^0.5 above a flat background 3.7 that is fitted; the
    # square-root cusp is where a derivative-based fit of φ_c fails, the profile does not.
    # Noise 0.2 % of the rise; tolerances 2e-3 on φ_c and 0.1 on the exponent.
    phi = np.linspace(0.80, 0.88, 40)
    rng = np.random.default_rng(3)
    y = 3.7 + 5.0 * np.sqrt(np.maximum(phi - PHI_C, 0.0)) + rng.normal(0, 0.002, phi.size)
    fit = jm.hinge_fit(phi, y)
    assert abs(fit.phi_c - PHI_C) < 2e-3 and abs(fit.exponent - 0.5) < 0.1
    assert fit.y0 == pytest.approx(3.7, abs=0.01)
    with pytest.raises(ValueError, match="at least 6 points"):
        jm.hinge_fit(phi[:5], y[:5])


def test_analyse_jamming_recovers_psi_zc_beta():
    # The paper's Fig. 3 chain on synthetic data: τ kink at φ_c = 0.84 (slopes 200 and 2e4,
    # noise 5), then P − P_c = 1e4 x^1.2 (P_c = 50) and Z − Z_c = x^0.87 (1 + 8.94 x^0.3)
    # (Z_c = 3.7), noise 0.2 % on P and 1e-4 on Z, 60 points. ψ within 0.1, Z_c within 0.05,
    # β within 0.15 (the correction fit is nearly degenerate: docs/analysis.md); a series
    # without a kink in range reports a note, not an exception.
    rng = np.random.default_rng(0)
    phi = np.sort(rng.uniform(0.78, 0.90, 60))
    x = np.maximum(phi - PHI_C, 0.0)
    tau = np.where(phi < PHI_C, 50 + 200 * (phi - PHI_C), 50 + 2e4 * (phi - PHI_C)) + rng.normal(0, 5, 60)
    p = 50 + 1e4 * x**1.2
    p = p * (1 + 0.002 * rng.normal(size=60))
    z = np.where(x > 0, 3.7 + x**0.87 * (1 + 8.94 * x**0.3), 2.0) + rng.normal(0, 1e-4, 60)
    ja = jm.analyse_jamming(phi, tau, p, z)
    assert abs(ja.phi_c - PHI_C) < 3e-3 and ja.tau_fit.in_range
    assert abs(ja.psi - 1.2) < 0.1 and ja.p_c == pytest.approx(50, abs=10)
    assert abs(ja.z_c - 3.7) < 0.05 and abs(ja.beta - 0.87) < 0.15
    d = ja.as_dict()
    assert d["phi_c"] == ja.phi_c and d["notes"] == []
    # two near-parallel branches (slopes 10 and 10.5, a step of 1 between them) meet at
    # φ = −2, far outside the data: no jamming transition, so no power law is fitted
    xs = np.linspace(0.78, 0.82, 12)
    step = np.where(xs < 0.80, 10 * xs, 10.5 * xs + 1)
    out = jm.analyse_jamming(xs, step, step, step)
    assert not out.tau_fit.in_range and out.phi_c == pytest.approx(-2.0)
    assert out.pressure_fit is None and out.contact_fit is None and "outside the data" in out.notes[0]
    few = jm.analyse_jamming(phi[:4], tau[:4], p[:4], z[:4])
    assert math.isnan(few.phi_c) and few.notes and few.pressure_fit is None

"""Moving-capacitor dynamics (jwet.flow.interface, jwet.flow.driver) on the tiny DEM packs.

Checked, measured on the tiny scene (R_out 2.5 mm, 413 pores at φ0 = 0.68):

* fluid volume is conserved to round-off over whole runs and at every step;
* burst-only at Ca* → 0 reproduces invasion percolation with trapping (ip_reference.py):
  pore for pore, except the order *inside the tie group of the inlet pores*;
* drainage (140°) vs imbibition (46°): more pores invaded and more compact in imbibition —
  a strict xfail since the touching-throat slot law (issue 16 item 4, numbers in the test);
* stick-slip at low Ca*, a smooth pressure at high Ca*; P_inj falls with θ;
* vmap over θ equals the sequential runs (drainage; imbibition: a known divergence);
* implicit capacitors are stable where explicit ones oscillate;
* a cut-off or singular network gives a FlowError, not garbage;
* the event log is consistent (one FILLED per invaded pore, ordered times, kinds by θ).

γ/d = 13e-3 / 300e-6 Pa is the pressure scale.
"""

import dataclasses

import jax.numpy as jnp
import jax
import numpy as np
import pytest
from ip_reference import invasion_percolation, network_thresholds

from jwet.coupling.rigid_network import rigid_flow_network
from jwet.flow import capillary as cap
from jwet.flow import driver
from jwet.flow import interface as fi
from jwet.flow import pressure as ps
from jwet.flow import trapping as tr

GAMMA_D = 13e-3 / 300e-6          # pressure scale γ/d [Pa]
DEFAULT = fi.FlowOptions()
BURST = fi.FlowOptions(events="burst")
EXPLICIT = fi.FlowOptions(scheme="explicit")
CA_QS = 1e-4                      # the "Ca → 0" runs (1e-3 already gives the same order)


@pytest.fixture(scope="module")
def nets(tiny_packings):
    """{φ: (FlowNetwork, (spec, topo, geom), packing)} on both tiny packs."""
    return {phi: (*rigid_flow_network(pk.positions, pk.radii, pk.scene), pk) for phi, pk in tiny_packings.items()}


@pytest.fixture(scope="module")
def ca05(nets):
    """Default options, Ca* = 0.5, tiny 0.68, θ = 140, 90, 46: {θ: FlowResult}."""
    net, _, pk = nets[0.68]
    q = fi.rate_for_capillary_number(0.5, pk.scene)
    return {t: driver.run_interface(net, fi.paper_fluids(t, q), DEFAULT) for t in (140.0, 90.0, 46.0)}


def mean_pressure(res):
    """Time average of P_inj, each step's value weighted by the step's duration."""
    dt = np.diff(np.r_[0.0, res.time])
    return float(np.sum(res.inlet_pressure * dt) / res.time[-1])


# --------------------------------------------------------------------------------------
# 1. volume


@pytest.mark.parametrize("theta", [140.0, 46.0])
def test_volume_conserved(ca05, theta):
    """Σ v + invaded volume = Q t to round-off, at the end and after every step.

    The increments of v are Δt × the meniscus fluxes of one solve, so the balance holds to
    the solve's residual: measured 2.6e-12 (140°) and 2.0e-13 (46°) at the end, at most
    1.9e-11 over the steps (the first steps, Q t smallest). 1e-9 leaves the ε/Ca growth of
    docs/model.md §R5.5 room but would catch a lost pore volume (≳ 1e-3 of Q t here).
    """
    res = ca05[theta]
    assert res.status == fi.BREAKTHROUGH, res.message
    assert abs(res.volume_error()) < 1e-9
    held = res.front_volume + res.invaded_volume
    rel = np.abs(res.injected_volume - held) / res.injected_volume
    print(theta, "end", res.volume_error(), "max over steps", rel.max())
    assert np.all(np.isfinite(rel)) and rel.max() < 1e-9


# --------------------------------------------------------------------------------------
# 2. Ca → 0, burst only: invasion percolation


def _compare_with_ip(nets, phi, theta):
    net, (spec, topo, geom), pk = nets[phi]
    q = fi.rate_for_capillary_number(CA_QS, pk.scene)
    res = driver.run_interface(net, fi.paper_fluids(theta, q), BURST)
    a, b, kap, inlet, outlet = network_thresholds(spec, topo, geom, pk.positions, pk.radii, theta)
    ref = invasion_percolation(spec.max_pores, a, b, kap, inlet, outlet, 1.0 / spec.inner_radius)
    filled = res.event_pore[res.event_kind == fi.FILLED]
    order = np.asarray(ref["order"])
    n_in = len(inlet)
    mism = np.flatnonzero(filled[: len(order)] != order[: len(filled)])
    print(phi, theta, "n", len(filled), len(order), "first raw mismatch", mism[:1], "inlet pores", n_in,
          "volume error", res.volume_error())
    assert res.status == fi.BREAKTHROUGH and ref["status"] == "breakthrough"
    assert len(filled) == len(order)
    # the inlet pores all enter at κ_in = 1/R_in: a tie broken by pore id in the reference,
    # by the charging dynamics (volumes, conductances) here; they fill first, as a set
    assert set(filled[:n_in]) == set(order[:n_in]) == set(inlet.tolist())
    np.testing.assert_array_equal(filled[n_in:], order[n_in:])
    trapped = set(np.flatnonzero(res.final.pore_state == tr.TRAPPED).tolist())
    assert trapped == ref["trapped"] & set(np.flatnonzero(np.asarray(net.invasion.pore_mask)).tolist())


@pytest.mark.parametrize("theta", [140.0, 110.0])
def test_quasistatic_limit_is_invasion_percolation(nets, theta):
    """Burst-only at Ca* = 1e-4 fills the pores in the invasion-percolation order.

    At Ca → 0 the invading pressure is uniform and the front pore of lowest P_e fires first,
    so after the inlet pores the order must equal the heap order of ip_reference pore for
    pore (no tolerance: an order). Measured on tiny 0.68 (and 0.84, slow test) at 1e-3,
    1e-4 and 1e-5: identical after the inlet tie group; the inlet pores (9 at 0.68, all
    at κ_in = 1/R_in) fill first in a dynamic order (e.g. 46, 378, 190, 380, 120, ... vs
    46, 120, 121, 190, ... by id). Trapped sets equal. (Volume error grows like ε/Ca:
    5e-9 at 1e-4, 3.5e-8 at 1e-5, not asserted here.)
    """
    _compare_with_ip(nets, 0.68, theta)


@pytest.mark.slow
@pytest.mark.parametrize("theta", [140.0, 110.0])
def test_quasistatic_limit_dense_pack(nets, theta):
    """As above on the dense pack (0.84; another network shape: a recompilation)."""
    _compare_with_ip(nets, 0.84, theta)


# --------------------------------------------------------------------------------------
# 3. drainage vs imbibition


def compactness(net, invaded, r_in):
    """(Σ invaded pore area + π R_in²) / (π r_max²), r_max the farthest invaded reach."""
    h = float(net.invasion.gap)
    pts = np.asarray(net.pore_coords)[invaded]
    area = np.asarray(net.pore_volume)[invaded] / h
    reach = np.hypot(pts[:, 0], pts[:, 1]) + np.sqrt(area / np.pi)
    r_max = max(r_in, reach.max())
    return (area.sum() + np.pi * r_in**2) / (np.pi * r_max**2)


@pytest.mark.xfail(strict=True, reason=(
    "issue 16 item 4: with the slot law of touching throats (kappa_floor = -2cos(theta)/w_floor, "
    "docs/model.md R4.4) imbibition at 46 deg enters through the contacts and is LESS compact than "
    "drainage on this cell: 31 vs 49 pores, compactness 0.059 vs 0.094 (Ca* 0.5, tiny 0.68); the "
    "contrast of the old test came from the theta-independent 2/w_floor law (see the docstring)"))
def test_drainage_vs_imbibition(nets, ca05):
    """Imbibition (46°) invades more pores and more compactly than drainage (140°) — the
    low-Ca contrast of the literature (Cieplak & Robbins 1990; Zhao et al. 2016 at 46°), NOT
    reproduced by the model as shipped: a strict xfail that records it (an XPASS fails).

    Measured at Ca* 0.5 on tiny 0.68 at breakthrough, compactness by the formula below
    (= patterns.front_roughness), trapped pores in brackets:

    ==========================================  ===================  ===================
    touching-throat law                         140°                 46°
    ==========================================  ===================  ===================
    slot law −2cosθ/w_floor (the model)          49 pores, 0.094 (0)  31 pores, 0.059 (0)
    old law 2/w_floor at every θ (before)        47 pores, 0.092 (0)  86 pores, 0.105 (0)
    contacts sealed (floor_width = 0)            73 pores, 0.112 (3)  86 pores, 0.105 (0)
    ==========================================  ===================  ===================

    (old law by monkeypatching jwet.flow.throats.floor_curvature on this code; 46° with the
    old law equals the sealed run: 2/w_floor ≈ 57 000 1/m is never the easiest threshold
    there.) So the old test's margins (pores ×1.83, compactness ×1.14) came from treating the
    contacts differently in the two runs — passable in drainage, closed in imbibition. Treated
    alike, the contrast is gone: sealed, drainage is the more compact (0.112 vs 0.105, pores
    ×1.18); with the slot law (negative in imbibition: P_e* ≈ −13 for the paper's pair) the
    wetting fluid runs along the contacts (35 of its 44 threshold events are floor entries,
    test_event_log) and the pattern thins. The tiny cell is 8 d across, breakthrough comes
    early; whether the contrast returns on larger cells or at lower Ca is not measured here.
    Asserted (the original test, unchanged): pores ×1.4, compactness ×1.05, trapping
    drainage ≥ imbibition. The box-counting dimension of jwet.analysis.patterns cannot be
    fitted on this cell (1–2 box sizes in its default range): not used.
    """
    net, (spec, _, _), pk = nets[0.68]
    r_in = float(spec.inner_radius)
    d, i = ca05[140.0].final.pore_state, ca05[46.0].final.pore_state
    n_d, n_i = int(np.sum(d == tr.INVADED)), int(np.sum(i == tr.INVADED))
    t_d, t_i = int(np.sum(d == tr.TRAPPED)), int(np.sum(i == tr.TRAPPED))
    c_d, c_i = compactness(net, d == tr.INVADED, r_in), compactness(net, i == tr.INVADED, r_in)
    try:
        from jwet.analysis import patterns as pt
        h = float(net.invasion.gap)
        fr = pt.front_roughness(np.asarray(net.pore_coords), np.asarray(net.pore_volume) / h, d == tr.INVADED,
                                r_in, float(pk.scene.outer_radius))
        np.testing.assert_allclose(fr.compactness, c_d, rtol=1e-9)
        print("trapped fraction", pt.trapped_fraction(d), pt.trapped_fraction(i))
    except ImportError:
        pass
    print("invaded", n_d, n_i, "trapped", t_d, t_i, "compactness", c_d, c_i)
    assert n_i > 1.4 * n_d
    assert c_i > 1.05 * c_d
    assert t_d >= t_i


# --------------------------------------------------------------------------------------
# 4. stick-slip


def drop_measures(res):
    """(Σ of the step-to-step pressure drops, largest drop) / mean P_inj."""
    d = np.diff(res.inlet_pressure)
    drops = -d[d < 0]
    pm = mean_pressure(res)
    return drops.sum() / pm, drops.max() / pm


def test_stick_slip_low_ca_smooth_high_ca(nets):
    """θ = 140°: a sawtooth at Ca* = 0.005, a smooth viscous signal at Ca* = 50.

    Measures (relative to the time-averaged P_inj): Σ drops 38.7 at 0.005 vs 1.71 at 50;
    largest drop 2.73 (13.1 γ/d, of order γ/w) vs 0.064. (Drops / total variation is no
    measure: 0.50 vs 0.79, since at high Ca P_inj falls steadily as the viscous defending
    path shortens.) Asserted with factor-2 margins and a ratio: Σ drops > 15 vs < 4, largest
    > 1 vs < 0.2, largest drop at low Ca > 5 γ/d.
    """
    net, _, pk = nets[0.68]
    out = {}
    for ca in (0.005, 50.0):
        res = driver.run_interface(net, fi.paper_fluids(140.0, fi.rate_for_capillary_number(ca, pk.scene)), DEFAULT)
        assert res.status == fi.BREAKTHROUGH, res.message
        out[ca] = drop_measures(res) + (np.max(-np.diff(res.inlet_pressure)) / GAMMA_D,)
    print("(sum drops/mean, max drop/mean, max drop/(γ/d))", out)
    assert out[0.005][0] > 15 and out[50.0][0] < 4
    assert out[0.005][1] > 1 and out[50.0][1] < 0.2
    assert out[0.005][2] > 5


# --------------------------------------------------------------------------------------
# 5. pressure vs θ


def test_injection_pressure_falls_with_theta(ca05):
    """Time-averaged P_inj at Ca* 0.5: 6.12, 3.32, −0.43 γ/d at 140°, 90°, 46° (measured).

    Decreasing in θ with margins of ≥ 1 γ/d between neighbours (measured 2.8 and 3.7), and
    negative at 46° (the battery −2γcosθ/h and the in-plane laws pull the fluid in).
    """
    pm = [mean_pressure(ca05[t]) / GAMMA_D for t in (140.0, 90.0, 46.0)]
    print("mean P_inj / (γ/d):", pm)
    assert pm[0] > pm[1] + 1.0 > pm[2] + 2.0
    assert pm[2] < 0


# --------------------------------------------------------------------------------------
# 6. vmap over θ


@pytest.fixture(scope="module")
def batch(nets, ca05):
    net, _, pk = nets[0.68]
    q = fi.rate_for_capillary_number(0.5, pk.scene)
    return driver.run_interface_batch(net, driver.stack_fluids([fi.paper_fluids(t, q) for t in (140.0, 46.0)]))


def test_vmap_equals_sequential_drainage(batch, ca05):
    """Lane 140° of run_interface_batch((140°, 46°)) equals run_interface(140°).

    Same events (pores, kinds) and step count; P_inj within 1e-6 relative: measured 3.9e-9
    relative (1.2e-6 Pa absolute), times 1.6e-9 relative: the CG of a batched evaluation
    sums in another order. (Batch: ~35–45 s with its compilation, hence slow.)
    """
    b, s = batch[0], ca05[140.0]
    assert b.status == s.status == fi.BREAKTHROUGH
    np.testing.assert_array_equal(b.event_pore, s.event_pore)
    np.testing.assert_array_equal(b.event_kind, s.event_kind)
    np.testing.assert_allclose(b.inlet_pressure, s.inlet_pressure, rtol=1e-6)
    np.testing.assert_allclose(b.time, s.time, rtol=1e-6)


def test_vmap_equals_sequential_imbibition(batch, ca05):
    """Lane 46° equals run_interface(46°). This once failed (233 vs 263 events): the cause was
    not the solve but the capillary tables, which under a vmap over θ gave other touch onsets
    for 4 of 3300 (pore, set) entries; they no longer depend on the compilation and
    run_interface_batch vmaps them. Same tolerance as at 140° (CG round-off only)."""
    b, s = batch[1], ca05[46.0]
    np.testing.assert_array_equal(b.event_pore, s.event_pore)
    np.testing.assert_allclose(b.inlet_pressure, s.inlet_pressure, rtol=1e-6)


@pytest.fixture(scope="module")
def compiled_tables(nets):
    """The tables of the tiny 0.68 network at 46° (imbibition, where touches crowd against the
    receding limit κ_min) and 120°, compiled three ways: standalone jit, vmap over θ
    (driver.member_tables), lax.map over θ. Returns the pairs of tables that must agree."""
    net, _, pk = nets[0.68]
    fl = fi.paper_fluids(46.0, 1e-10)
    one = fi.pore_tables(net, fl, DEFAULT)
    fls = driver.stack_fluids([fl, fi.paper_fluids(120.0, 1e-10)])
    two = jax.jit(jax.vmap(lambda f: fi.pore_tables(net, f, DEFAULT)))(fls)
    three = jax.jit(lambda fs: jax.lax.map(lambda f: fi.pore_tables(net, f, DEFAULT), fs))(fls)
    member = lambda t, i: jax.tree.map(lambda a: a[i], t)  # noqa: E731
    pairs = [(one, member(two, 0)), (one, member(three, 0)), (member(two, 1), member(three, 1))]
    return net, pairs


def test_threshold_table_vmap_over_theta(compiled_tables):
    """The capillary thresholds are the same however the tables are compiled.

    Once this failed (strict xfail): 4–360 of 3300 κ entries differed, e.g. pore 196, set 1,
    a touch at −4306 1/m unbatched against −7768 1/m (= κ_min) under vmap. The cause was in
    the onset search evaluating its predicate on the degenerate arc at κ_min, whose result
    depends on the rounding of the compiled code: docs/capillary.md, "Compile-path
    independence". Now every entry must agree to 1e-12 of (|κ| + 1/ℓ), ℓ the mean radius
    of the pore's grains (the curvature scale): the same search on the same inputs, where
    different fusions only reorder floating-point operations. The 1/ℓ term matters for
    near-flat arcs only: an onset function's round-off ε/|∂f/∂κ| is fixed in absolute terms
    (measured up to 9e-10 1/m at κ = −18.7 1/m, a nearly tangential touch; 1/ℓ ≈ 1e4 1/m).
    A branch taken differently moves κ by ≳ 1e-3 relative. Kinds exactly.
    """
    net, pairs = compiled_tables
    inv_ell = 3.0 / np.asarray(net.invasion.radii).sum(axis=1, keepdims=True)   # 1/ℓ per pore
    for x, y in pairs:
        ka, kb = np.asarray(x.kappa), np.asarray(y.kappa)
        np.testing.assert_array_equal(np.isfinite(ka), np.isfinite(kb))
        fin = np.isfinite(ka)
        err = np.abs(kb - ka)[fin] / (np.abs(ka) + inv_ell)[fin]
        assert err.max() <= 1e-12, (err.max(), np.argwhere(fin)[np.argmax(err)])
        np.testing.assert_array_equal(np.asarray(x.kind), np.asarray(y.kind))


def test_capacitor_volume_vmap_over_theta(compiled_tables):
    """Every capacitor volume agrees to 1e-12 relative across the compile paths (zeros
    exactly): v_c carries κ's rounding, Δv ≈ (∂v/∂κ)Δκ, and at a burst threshold (the arc at
    the end of its family, where ∂v/∂κ is infinite) the arc is taken at that end exactly.

    Once this failed (strict xfail): 2 of 3304 entries, e.g. pore 38 set 2 at its burst
    κ = 4040 1/m, 3.98e-13 m³ standalone against 9.33e-12 m³ (the right value) under vmap.
    At κ_burst the arc is degenerate (H² = 0 up to round-off); XLA had copied the predicate
    H² > 0 of the guarded square root into two fusions that rounded H² differently, and the
    guard value leaked: H = √1 = 1 m. Fixed by a leak-free guard and the factored H²
    (docs/capillary.md, "Compile-path independence")."""
    net, pairs = compiled_tables
    for x, y in pairs:
        vx, vy = np.asarray(x.capacitor_volume), np.asarray(y.capacitor_volume)
        dv = np.abs(vx - vy)
        rel = dv[vx != 0] / np.abs(vx[vx != 0])
        print("capacitor volumes: max relative difference", rel.max(), "entries", vx.size)
        assert np.all(dv <= 1e-12 * np.abs(vx))


# --------------------------------------------------------------------------------------
# 7. implicit vs explicit capacitors


def test_implicit_stable_where_explicit_fails(nets):
    """advance_fixed at a large fixed Δt from the initial state (inlet pores charging).

    Explicit capacitors (jump frozen at v^n) need Δt < C/G_eff. C = v_c/(P_e − P_0) from the
    tables; G of the pore's meniscus throats. At the first Δt = factor × min C/G (factor
    5, 50, 500, 5000) where explicit v goes negative or falls back (oscillates), backward Euler
    must stay ≥ 0 and rise monotonically over 12 steps (advance_fixed has no events, so v
    may pass v_c: no upper bound is asserted).
    """
    net, _, pk = nets[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    tables = fi.pore_tables(net, fluid, DEFAULT)
    st0 = fi.init_flow(net)
    ids = np.arange(net.n_pores)
    front = np.flatnonzero(np.asarray(st0.pore_state) == tr.FRONT)
    s = np.asarray(st0.meniscus_set)
    vc = np.asarray(tables.capacitor_volume)[ids, s][front]
    pe = np.asarray(tables.entry_pressure)[ids, s][front]
    c = vc / (pe - float(tables.battery))
    # meniscus throats of the front pores: the throats to the inlet node (P)
    conns = np.asarray(net.invasion.throat_conns)
    k = np.asarray(net.transmissivity)
    eta = 0.5 * (float(fluid.viscosity_invading) + float(fluid.viscosity_defending))
    g = np.array([k[((conns[:, 0] == f) & (conns[:, 1] == net.n_pores)) | ((conns[:, 1] == f) & (conns[:, 0] == net.n_pores))].sum()
                  for f in front]) / eta
    tau = c / g
    j = int(np.argmin(tau))
    print("front", front, "C/G [s]", tau)

    def march(opt, dt, n=12):
        tb = fi.pore_tables(net, fluid, opt)
        st, v = st0, []
        for _ in range(n):
            st = fi.advance_fixed(net, tb, fluid, st, dt, opt)
            v.append(np.asarray(st.front_volume)[front])
        return np.array(v) / vc                # v / v_c per step (n, n_front)

    def unstable(v):   # negative volume, or v falls back by > 5 % v_c while Q charges it
        return not np.all(np.isfinite(v)) or v.min() < -0.05 or np.any(np.diff(v, axis=0) < -0.05)

    # G of the meniscus throat alone overestimates the conductance a capacitor sees (the
    # defending network is in series), so Δt = 5 C/G is still stable (measured): scan up.
    for factor in (5.0, 50.0, 500.0, 5000.0):
        dt = factor * tau[j]
        exp = march(EXPLICIT, dt)
        if unstable(exp):
            break
    imp = march(DEFAULT, dt)
    print("factor", factor, "dt", dt, "explicit v/vc (stiffest):", exp[:, j], "min/max", exp.min(), exp.max())
    print("implicit v/vc (stiffest):", imp[:, j], "min/max", imp.min(), imp.max())
    assert unstable(exp), "explicit never went unstable"
    assert np.all(np.isfinite(imp)) and imp.min() > -1e-9
    assert np.all(np.diff(imp, axis=0) >= -1e-12)


# --------------------------------------------------------------------------------------
# 8. errors


def _outlet_throats(net):
    c = np.asarray(net.invasion.throat_conns)
    return (c[:, 0] == net.n_pores + 1) | (c[:, 1] == net.n_pores + 1)


def test_cut_outlet_is_a_trapped_front(nets):
    """Outlet throats masked off: every pore is trapped at once; a FlowError names it, and
    with raise_on_error=False the result is FAILED with the bit set and finite records."""
    net, _, pk = nets[0.68]
    out = _outlet_throats(net)
    inv = dataclasses.replace(net.invasion, throat_mask=net.invasion.throat_mask & ~jnp.asarray(out))
    cut = dataclasses.replace(net, invasion=inv)
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    with pytest.raises(driver.FlowError, match="trapped|singular"):
        driver.run_interface(cut, fluid, DEFAULT)
    res = driver.run_interface(cut, fluid, DEFAULT, raise_on_error=False)
    print(res.message, "steps", len(res.time), "P", res.inlet_pressure)
    assert res.status == fi.FAILED
    assert res.error & (fi.ERR_TRAPPED_FRONT | fi.ERR_SINGULAR)
    for f in ("time", "inlet_pressure", "injected_volume", "front_volume", "invaded_volume", "event_time"):
        assert not np.any(np.isnan(getattr(res, f))), f


def test_zero_outlet_transmissivity_is_singular(nets):
    """k = 0 on every outlet throat, topology intact (nothing trapped): the inlet has no
    conducting path to the rim → ERR_SINGULAR and a FlowError saying 'singular'."""
    net, _, pk = nets[0.68]
    out = jnp.asarray(_outlet_throats(net))
    sing = dataclasses.replace(net, transmissivity=jnp.where(out, 0.0, net.transmissivity))
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    assert not np.any(np.asarray(fi.init_flow(sing).pore_state) == tr.TRAPPED)
    with pytest.raises(driver.FlowError, match="singular"):
        driver.run_interface(sing, fluid, DEFAULT)
    res = driver.run_interface(sing, fluid, DEFAULT, raise_on_error=False)
    print(res.message)
    assert res.status == fi.FAILED and res.error & fi.ERR_SINGULAR
    assert not np.any(np.isnan(res.inlet_pressure))


# --------------------------------------------------------------------------------------
# 9. events


def floor_entries(net, pores, theta):
    """(n,) bool: the pore's easiest throat is a floor slot, κ_floor = −2 cos θ / w_floor
    (docs/model.md §R4.4) below every open arc's burst curvature. The event log labels a floor
    entry "burst" (the table's kind of the slot law); this tells the two apart, written out
    here from the geometry (a heuristic over all three throats of the pore, not only its
    meniscus throats: exact where one kind dominates, as at 46° and 140° below)."""
    inv = net.invasion
    i, j = np.array([1, 2, 0]), np.array([2, 0, 1])
    cen, rad = np.asarray(inv.centres)[pores], np.asarray(inv.radii)[pores]
    dist = np.linalg.norm(cen[:, j] - cen[:, i], axis=-1)
    wf, closed = np.asarray(inv.floor_width)[pores], np.asarray(inv.closed)[pores]
    has = np.asarray(inv.neighbors)[pores] >= 0
    floor = has & (wf > 0) & (closed | (dist - rad[:, i] - rad[:, j] < wf))
    kf = np.where(floor, -2.0 * np.cos(np.deg2rad(theta)) / np.where(floor, wf, 1.0), np.inf)
    kb = np.where(has & ~closed, np.asarray(cap.burst_curvature(dist, rad[:, i], rad[:, j], theta)), np.inf)
    return kf.min(axis=1) < kb.min(axis=1)


def test_event_log(nets, ca05):
    """Event log at Ca* 0.5 (140° vs 46°): kinds by θ, and its consistency.

    Measured kinds at 140°: burst 28, touch 13, inlet 9, filled 49, pinned 3; at 90°: burst
    64, touch 8, overlap 2; at 46°: burst 35, touch 5, overlap 4, inlet 2, filled 31, pinned 29.
    Model change (issue 16 item 4, docs/model.md §R4.4): the touching-grain throats follow the
    slot law κ_floor = −2 cos θ / w_floor; at 46° it is negative (P_e* ≈ −13 for the paper's
    pair), so imbibition enters most pores through the slots above and below a contact, which
    the log labels "burst": 35 of the 35 bursts at 46° are such floor entries (1 of 28 at
    140°). Before (2/w_floor at every θ, measured on this code by monkeypatching the law) the
    kinds at 46° were burst 1, touch 54, overlap 26 (touch+overlap share 0.99 against 0.34 at
    140°). Asserted: bursts are most threshold events in drainage; at 46° the floor entries
    are most of them (35/44 measured, asserted > 1/2) and at 140° few (1/41, asserted < 0.2);
    among the arc events (the Cieplak–Robbins bursts, touches and overlaps, floor entries
    left out) the cooperative touch+overlap share is larger at 46° by > 0.3 (measured 9/9 =
    1.0 vs 13/40 = 0.33: the paper's "cooperative pore-filling events" of imbibition);
    every invaded pore has exactly one FILLED event and nothing else does; event and step
    times non-decreasing; P_inj finite.
    """
    net = nets[0.68][0]
    share, floor_share = {}, {}
    for theta in (140.0, 90.0, 46.0):
        res = ca05[theta]
        k = res.event_kind
        print(theta, {fi.EVENT_NAMES[x]: int(np.sum(k == x)) for x in np.unique(k)})
        filled = res.event_pore[k == fi.FILLED]
        invaded = np.flatnonzero(res.final.pore_state == tr.INVADED)
        assert len(filled) == len(set(filled.tolist()))
        assert set(filled.tolist()) == set(invaded.tolist())
        assert np.all(np.isfinite(res.invasion_time[invaded]))
        assert np.all(np.diff(res.event_time) >= 0) and np.all(np.diff(res.time) > 0)
        assert np.all(np.isfinite(res.inlet_pressure)) and np.all(np.isfinite(res.event_pressure))
        thr = np.isin(k, [cap.BURST, cap.TOUCH, cap.OVERLAP])
        fl = np.zeros(len(k), bool)
        fl[k == cap.BURST] = floor_entries(net, res.event_pore[k == cap.BURST], theta)
        arc = thr & ~fl
        floor_share[theta] = np.sum(fl) / np.sum(thr)
        share[theta] = np.sum(np.isin(k, [cap.TOUCH, cap.OVERLAP])) / np.sum(arc)
    print("floor-entry share", floor_share, "touch+overlap share of the arc events", share)
    assert np.sum(ca05[140.0].event_kind == cap.BURST) > 0.5 * np.sum(
        np.isin(ca05[140.0].event_kind, [cap.BURST, cap.TOUCH, cap.OVERLAP]))
    assert floor_share[46.0] > 0.5 and floor_share[140.0] < 0.2, floor_share
    assert share[46.0] > share[140.0] + 0.3, share


def test_event_log_overflow_is_redone_with_more_room(nets):
    """An event log too small for a chunk is not a reason to stop (a coupled small-scene run
    once failed on it after the grains moved): with_event_room runs the chunk again from the same state with 4× the room until it fits. The first call at 1
    slot overflows (ERR_EVENT_LOG); the repeated chunk has no error bit and its steps are
    those of a chunk with ample room, bit for bit (same pure steps; only where the chunk
    stops depends on the room)."""
    net, _, pk = nets[0.68]
    fluid = fi.paper_fluids(46.0, fi.rate_for_capillary_number(0.5, pk.scene))
    tables = jax.tree.map(lambda a: a[0], driver.member_tables(net, driver.stack_fluids([fluid]), DEFAULT))
    st0 = fi.init_flow(net)
    # every inlet pore just below its v_c: they all fire in the first step (many events at once)
    front = np.asarray(st0.pore_state) == tr.FRONT
    vc = np.asarray(fi.pore_laws(tables, st0, net).vc)
    v = np.where(front, np.maximum(vc - 1e-9 * np.asarray(net.pore_volume), 0.0), 0.0)
    st0 = dataclasses.replace(st0, front_volume=jnp.asarray(v), injected_volume=jnp.asarray(v.sum()))
    run = lambda cap: fi.flow_chunk(net, tables, fluid, st0, n_steps=16, event_capacity=cap, options=DEFAULT)  # noqa: E731
    small, rec_small = run(1)
    assert int(rec_small.n_events) > 1 and int(small.error) & fi.ERR_EVENT_LOG
    st, rec, cap_used = fi.with_event_room(run, 16, 1)
    assert cap_used > 1 and int(st.error) == 0
    _, ref = run(4 * cap_used)
    n = int(rec.n_records)
    assert n >= 1
    np.testing.assert_array_equal(np.asarray(rec.time)[:n], np.asarray(ref.time)[:n])
    np.testing.assert_array_equal(np.asarray(rec.inlet_pressure)[:n], np.asarray(ref.inlet_pressure)[:n])


def test_a_pinned_pore_never_ends_a_step_below_empty():
    """The pinning rule's passes can cycle on one pore: pinned at v = 0 its drive (menisci
    closed) is positive, released its flux is negative. The state is a real one, step 72
    of the small-scene 46° loose coupled run (tests/data, a jwet checkpoint): its pore 254
    recedes to v = 0 and is pinned, and the next flow step alternated pinned/released until
    the pass cap, ending at v = −1.69e-13 m³ (−1.5 % of the pore), fluid the coupling's
    remap then clipped. With "the pin wins" the flow to the next invasion keeps every front
    volume ≥ 0 exactly (a pinned pore's v is not changed) and the volume to the solve's
    residual (1e-8 relative, the coupled runs' bound)."""
    from pathlib import Path

    from jwet.io import load_checkpoint

    c, _, _, _, opts = load_checkpoint(Path(__file__).parent.parent / "data" / "small_46deg_step72_checkpoint.h5")
    st = c.flow
    st2, _ = fi.flow_chunk(c.net, c.tables, c.fluid, st, n_steps=64, event_capacity=1024, options=opts.flow,
                           max_invaded=int(st.n_invaded) + 1)
    assert int(st2.n_invaded) == int(st.n_invaded) + 1 and int(st2.error) == 0
    front = np.asarray(st2.pore_state) == tr.FRONT
    assert np.all(np.asarray(st2.front_volume)[front] >= 0.0)
    assert abs(float(st2.volume_error())) < 1e-8


# --------------------------------------------------------------------------------------
# solver choices


def test_coarse_grid_rule():
    # about 50 pores per coarse cell, clipped to [4, 24]; none below 400 pores
    assert fi.coarse_grid_for(413) == 4 and fi.coarse_grid_for(399) == 0
    assert fi.coarse_grid_for(1026) == 5 and fi.coarse_grid_for(13238) == 16
    assert fi.coarse_grid_for(10**7) == 24
    with pytest.raises(ValueError):
        fi.FlowOptions(coarse_grid=-2)


@pytest.mark.slow   # 102 s on 2 cores (one run per solver path); every path against spsolve stays in tests/flow/test_pressure.py
def test_solver_choices_give_the_same_run(nets, ca05):
    """The linear-solver options change how the pressures are found, not the physics.

    The default (the KLU direct solve on CPU), the CG with the gathered operator
    (max_degree 5) and the two-level preconditioner on the automatic 4 × 4 grid at 413
    pores, the plain scatter-Jacobi CG and the gathered Jacobi CG give
    the same events in the same order, and each conserves volume to 1e-9 as in
    test_volume_conserved. The CG paths share one breakpoint search (the two-point
    prediction): their event times agree to 1e-9 relative (each solve stops at rtol
    1e-13; round-off moves a breakpoint far less than the event window). The direct path
    searches with the Δt model of its kept factor (jwet.flow.search._model_root), so its
    accepted Δt lies elsewhere in the same window [−1e-7, 0] of a pore volume: its event
    times agree with CG's to 2e-6 relative (measured 4.7e-7 against the previous search;
    the window, not round-off, sets this). It also runs the flow circuit through the
    max_degree check: ERR_DEGREE would fail the run (ERR_SOLVE)."""
    net, _, pk = nets[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    cg = lambda **kw: ps.SolverOptions(rtol=1e-13, method="cg", **kw)  # noqa: E731
    runs = {"default (direct)": ca05[140.0],
            "scatter": driver.run_interface(net, fluid, fi.FlowOptions(solver=cg(), coarse_grid=0)),
            "gathered Jacobi": driver.run_interface(net, fluid, fi.FlowOptions(solver=cg(max_degree=5),
                                                                               coarse_grid=0)),
            "gathered two-level": driver.run_interface(net, fluid, fi.FlowOptions(solver=cg(max_degree=5)))}
    assert fi.coarse_grid_for(net.n_pores) == 4
    ref = runs["scatter"]
    for name, res in runs.items():
        assert res.status == fi.BREAKTHROUGH, (name, res.message)
        assert abs(res.volume_error()) < 1e-9, name
        np.testing.assert_array_equal(res.event_pore, ref.event_pore, err_msg=name)
        np.testing.assert_array_equal(res.event_kind, ref.event_kind, err_msg=name)
        rtol = 2e-6 if name.startswith("default") else 1e-9
        np.testing.assert_allclose(res.event_time, ref.event_time, rtol=rtol, err_msg=name)


def test_a_stopped_status_never_goes_back(nets, ca05):
    """flow_step on a state that has stopped (FAILED, BREAKTHROUGH) returns it unchanged.

    Under vmap a while loop steps every member until all stop, so a member that failed
    is stepped again: its status must stay, and its state and record must not move."""
    net, _, pk = nets[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    tables = fi.pore_tables(net, fluid)
    st0 = fi.init_flow(net)
    rec0 = fi._empty_record(4, 16, st0.front_volume.dtype)
    step = jax.jit(fi.flow_step)
    for status in (fi.FAILED, fi.BREAKTHROUGH):
        st = dataclasses.replace(st0, status=jnp.int32(status), error=jnp.int32(fi.ERR_SOLVE))
        out, rec = step(net, tables, fluid, st, rec0)
        assert int(out.status) == status
        for a, b in zip(jax.tree.leaves((out, rec)), jax.tree.leaves((st, rec0))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    out, _ = step(net, tables, fluid, st0, rec0)      # a RUNNING state does advance
    assert int(out.n_steps) == 1


def test_breakpoint_search_needs_few_solves(ca05):
    """Each breakpoint is found in a few pressure solves (pinning passes included).

    Measured on these runs (tiny 0.68, Ca* 0.5, the direct solve), mean solves per step
    with the Δt model of each solve's kept factor (search._model_root; 8 Lanczos steps,
    SolverOptions.subspace_dim) and the pinning passes started from the last evaluation's set:
    140°: 2.08, 90°: 2.02, 46°: 2.46 (issue 16's target: 2.5). Before it, with the
    two-point capacitor prediction (search._predict, still the CG path's): 5.66, 5.55,
    6.32; before that (secant extrapolation, Illinois on max f): 8.4, 9.4, 10.4. The
    bounds, 1.15× the measured, catch a search that creeps again. Deterministic on CPU;
    other devices may round differently."""
    bound = {140.0: 2.4, 90.0: 2.35, 46.0: 2.85}
    means = {theta: float(np.mean(res.solves)) for theta, res in ca05.items()}
    print("mean solves per step", means)
    for theta, mean in means.items():
        assert mean <= bound[theta], (theta, mean)


def test_dt_model_predicts_another_solve(nets):
    """The Δt model of one direct solve (circuit.DtModel, Eq. 3: Woodbury on the capacitor
    links, 8 Lanczos steps of the kept factor) gives the front volumes of the solve at
    another Δt with the same pinned set.

    At the start of the tiny 0.68 drainage run (9 charging inlet pores) the model from
    Δt₁ = min gap / Q predicts the solves at 0.5, 0.8, 1.25 and 2 Δt₁ to 1e-9 of the
    volume change (measured 1e-13: the capacitor space is nearly all in the 8-vector
    Krylov space), where the constant-flux extrapolation v⁰ + Δt q₁ is 0.6–2.5 % off (the
    test would see a model that ignores the basis)."""
    from jwet.flow import circuit as ci
    from jwet.flow import search as se

    net, _, pk = nets[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    tables = fi.pore_tables(net, fluid)
    st = fi.init_flow(net)
    laws = fi.pore_laws(tables, st, net)
    roles = ci._throat_roles(net, st)

    @jax.jit
    def two(dt1, dt2):
        pat = ci.circuit_pattern(net, laws, st, DEFAULT, roles)
        e1 = ci._evaluate(net, laws, fluid, st, dt1, DEFAULT, roles, pat)
        e2 = ci._evaluate(net, laws, fluid, st, dt2, DEFAULT, roles, pat, e1.pinned)
        return e1, e2, ci.model_volumes(e1.model, st.front_volume, e1.q_front, dt2)

    front = np.asarray(st.pore_state) == tr.FRONT
    target, _, _ = se._targets(net, laws, st, DEFAULT)
    dt1 = float(np.min(np.where(front, np.asarray(target) - np.asarray(st.front_volume), np.inf))
                / float(fluid.injection_rate))
    v0 = np.asarray(st.front_volume)
    for f in (0.5, 0.8, 1.25, 2.0):
        e1, e2, pred = two(dt1, f * dt1)
        assert int(e1.err) == 0 and int(e2.err) == 0
        np.testing.assert_array_equal(np.asarray(e1.pinned), np.asarray(e2.pinned))
        v2 = np.asarray(e2.v_new)
        change = np.abs(v2 - v0)[front].max()
        assert np.abs(np.asarray(pred) - v2)[front].max() <= 1e-9 * change, f
        const = v0 + f * dt1 * np.asarray(e1.q_front)
        assert np.abs(const - v2)[front].max() > 1e-3 * change, f


# --------------------------------------------------------------------------------------
# 10. input checks and the layout


@pytest.mark.parametrize("field, value", [("contact_angle", -1.0), ("contact_angle", 181.0),
                                          ("contact_angle", float("nan")), ("surface_tension", 0.0),
                                          ("viscosity_invading", -1e-3), ("viscosity_defending", float("inf")),
                                          ("injection_rate", 0.0)])
def test_fluid_properties_refuse_values_outside_their_range(field, value):
    """θ in [0, 180] degrees, γ, η, Q > 0 and finite, checked when FluidProperties is built
    (one-line InputError naming the field): a θ in radians or a zero rate would otherwise
    give a run that is wrong, not one that fails. The valid values next to each bad one
    pass (the test would fail if the check refused everything)."""
    from jwet.validate import InputError

    good = fi.paper_fluids(120.0)
    with pytest.raises(InputError, match=field) as info:
        dataclasses.replace(good, **{field: jnp.asarray(value)})
    assert "\n" not in str(info.value)
    dataclasses.replace(good, **{field: getattr(good, field)})


@pytest.mark.parametrize("theta, rate", [(200.0, 4.3e-11), (90.0, -4.3e-11), ("90", 4.3e-11), (True, 4.3e-11)])
def test_paper_fluids_refuses_bad_input(theta, rate):
    """paper_fluids checks θ and Q before converting them (a string or bool by name)."""
    from jwet.validate import InputError

    with pytest.raises(InputError):
        fi.paper_fluids(theta, rate)


def test_fluid_checks_skip_tracers_and_accept_batches():
    """Inside jit/vmap the values are tracers (checked where they entered): building the
    fluids there must not fail; a stacked batch is checked entry by entry."""
    from jwet.validate import InputError

    f = jax.jit(lambda t: fi.paper_fluids(t).contact_angle * 2.0)
    assert float(f(45.0)) == 90.0
    assert np.allclose(jax.vmap(lambda t: fi.paper_fluids(t).contact_angle)(jnp.array([10.0, 170.0])), [10, 170])
    fi.paper_fluids(np.array([46.0, 90.0, 140.0]))
    with pytest.raises(InputError):
        fi.paper_fluids(np.array([46.0, 190.0]))


def test_facade_reexports_the_split_modules():
    """jwet.flow.interface stays the one import of the dynamics: every name it lists is the
    object of the module that defines it (no copy that could drift)."""
    from jwet.flow import circuit, fluids, network, record, state, step, tables

    for name in fi.__all__:
        assert hasattr(fi, name), name
    assert fi.FluidProperties is fluids.FluidProperties and fi.FlowNetwork is network.FlowNetwork
    assert fi.pore_tables is tables.pore_tables and fi.FlowState is state.FlowState
    assert fi.flow_chunk is step.flow_chunk and fi.FlowRecord is record.FlowRecord
    assert fi.coarse_grid_for is circuit.coarse_grid_for

"""The coupled model (jwet.coupling.simulate) on the tiny scene's loose DEM packing.

* frozen grains reproduce the rigid flow model bit for bit;
* with moving grains (drainage into the loose pack: the cavity grows) the fluid volume is
  conserved to 1e-8 relative at every coupling step, cavity growth included;
* the coupling rule: each flow advance invades exactly ``invasions_per_step`` pores;
* a run restarted from a checkpoint repeats the uninterrupted run bit for bit (CPU);
* the grains move under drainage in the loose pack and the pack compacts outside the cavity.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.coupling import ledger, remesh, step
from jwet.coupling import simulate as sim
from jwet.coupling.rigid_network import rigid_flow_network
from jwet.flow import driver
from jwet.flow import interface as fi
from jwet.io import load_checkpoint, save_checkpoint

N_STEPS = 8


@pytest.fixture(scope="module")
def loose(tiny_packings):
    pk = tiny_packings[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    return pk, fluid


@pytest.fixture(scope="module")
def moving_run(loose):
    pk, fluid = loose
    return sim.simulate(pk, fluid, options=sim.CouplingOptions(max_coupling_steps=N_STEPS))


def test_frozen_grains_reproduce_the_rigid_flow(loose):
    """Frozen grains skip forces, relaxation and geometry: the flow steps (times and inlet
    pressures of every breakpoint) must equal the rigid driver's exactly, since both apply
    the same pure flow_step to the same states; only the chunking differs."""
    pk, fluid = loose
    res = sim.simulate(pk, fluid, options=sim.CouplingOptions(frozen=True))
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    ref = driver.run_interface(net, fluid)
    assert res.status == "breakthrough" and ref.status == fi.BREAKTHROUGH
    np.testing.assert_array_equal(res.flow_time, ref.time)
    np.testing.assert_array_equal(res.flow_inlet_pressure, ref.inlet_pressure)
    np.testing.assert_array_equal(np.asarray(res.final.flow.pore_state), np.asarray(ref.final.pore_state))
    assert res.max_displacement.max() == 0.0


def test_volume_conserved_with_moving_grains(moving_run):
    """Σ v + Σ_invaded V = Q t after every coupling step, with the grains moving and the
    invaded pores growing (the growth is taken from the fronts or paid by the next injected
    fluid). Tolerance 1e-8 relative: the flow solve alone keeps 1e-12; the remap of the
    invaded fractions at each re-triangulation and the clip of fronts pinned within the
    event tolerance (1e-7 of a pore) add a few 1e-9 (measured 3.5e-9 here)."""
    res = moving_run
    c = res.final
    assert np.max(np.abs(res.volume_error)) < 1e-8
    assert c.retriangulations > 0                   # the remap path was exercised
    assert res.max_displacement[-1] > 0.1 * 300e-6  # the grains really moved
    assert c.excess_volume == 0.0


def test_each_flow_advance_invades_one_pore(moving_run):
    """The coupling rule (module docstring): the flow advances until one more pore is
    invaded, then the grains relax. Checked on the counts of every coupling step."""
    n = np.concatenate([[0], moving_run.n_invaded])
    assert np.all(np.diff(n) == 1)


def test_drainage_pushes_grains_and_compacts_the_loose_pack(moving_run):
    """Regime I's start (docs/model.md §R6.3): at θ = 140° the invading pressure pushes the grains
    of the loose pack (φ0 = 0.68) outwards: the grain-free cavity grows beyond the port and
    φ outside it rises. Measured after 8 steps: cavity radius 0.50 → ~0.65 mm, φ +0.02."""
    res = moving_run
    assert res.cavity_radius[-1] > 1.2 * res.cavity_radius[0]
    assert res.phi_outside[-1] > res.phi_outside[0] + 0.005
    assert np.all(np.isfinite(res.tau_max)) and np.all(np.isfinite(res.contact_number))


@pytest.mark.slow   # ~60 s; run with -m slow (passed in the last full run, see the issue note)
def test_restart_is_bit_identical(loose, tmp_path):
    """A run stopped after 3 coupling steps, written to a checkpoint, read back and run to
    6 steps equals the uninterrupted 6-step run bit for bit (same CPU, same software)."""
    pk, fluid = loose
    o8 = sim.CouplingOptions(max_coupling_steps=6)
    full = sim.simulate(pk, fluid, options=o8)
    half = sim.simulate(pk, fluid, options=dataclasses.replace(o8, max_coupling_steps=3))
    path = save_checkpoint(tmp_path / "ck.h5", half.final, pk, o8)
    c, pk2, fl2, mat2, o = load_checkpoint(path)
    assert c.step == 3 and o == o8
    rest = sim.simulate(pk2, fl2, mat2, o, state=c)
    a, b = full.final, rest.final
    np.testing.assert_array_equal(np.asarray(a.grain_state.position), np.asarray(b.grain_state.position))
    for f in dataclasses.fields(fi.FlowState):
        np.testing.assert_array_equal(np.asarray(getattr(a.flow, f.name)), np.asarray(getattr(b.flow, f.name)))
    np.testing.assert_array_equal(full.inlet_pressure[3:], rest.inlet_pressure)


@pytest.mark.slow   # ~90 s; the padded-batch test below covers the batched pieces by default
def test_batch_of_two_equals_runs_apart(tiny_packings):
    """simulate_batch over (140°, 120°) on the dense tiny pack equals the two simulate runs:
    the flow advances of both members are one vmapped flow_chunk, their relaxations one
    batch_relax. Same invasion counts; P_inj to 1e-9 relative (the vmapped solve sums in
    another order: measured 7e-13); grain positions to 1e-12 m. The dense pack is used
    because its relaxations converge: in the loose pack the capped (unconverged)
    relaxations amplify a 1e-14 rounding difference by ~1e3 per coupling step (measured),
    so batched and separate loose runs agree only to round-off grown that way."""
    pk = tiny_packings[0.84]
    q = fi.rate_for_capillary_number(0.5, pk.scene)
    o = sim.CouplingOptions(max_coupling_steps=3)
    fluids = driver.stack_fluids([fi.paper_fluids(t, q) for t in (140.0, 120.0)])
    batch = sim.simulate_batch(pk, fluids, options=o)
    for k, theta in enumerate((140.0, 120.0)):
        apart = sim.simulate(pk, fi.paper_fluids(theta, q), options=o)
        np.testing.assert_array_equal(batch[k].n_invaded, apart.n_invaded)
        np.testing.assert_allclose(batch[k].inlet_pressure, apart.inlet_pressure, rtol=1e-9)
        np.testing.assert_allclose(np.asarray(batch[k].final.grain_state.position),
                                   np.asarray(apart.final.grain_state.position), rtol=0, atol=1e-12)


@pytest.mark.slow   # ~80 s; run with -m slow (passed in the last full run, see the issue note)
def test_padded_batch_of_two_packings_equals_runs_apart(tiny_packings):
    """simulate_batch over (140°, φ0 0.84) and (120°, φ0 0.68): members with different grain
    counts (222 and 180) padded to one size (the loose member's 42 extra grains parked
    outside the rim, left out of its triangulation; one network layout of 2·222 + M pores)
    equal the two runs made apart at the batch's time step.

    The dense member is the widest, so its network is the unpadded one: same invasion
    counts, P_inj to 1e-9 relative (measured 3e-15), positions to 1e-12 m (measured 0).
    The loose member's network and neighbour list are padded, so its sums run in another
    order; its flow agrees to 1e-9 (measured 9e-15 after one step), but its capped,
    unconverged relaxations amplify that rounding (measured 4e-9 m after one 4000-step
    relaxation; 1e-5 m after three): after two steps of at most 1000 DEM steps its
    positions must agree to 1e-8 m (5e-5 d) and its P_inj to 1e-6."""
    pks = [tiny_packings[0.84], tiny_packings[0.68]]
    q = fi.rate_for_capillary_number(0.5, pks[0].scene)
    thetas = (140.0, 120.0)
    fluids = driver.stack_fluids([fi.paper_fluids(t, q) for t in thetas])
    dt = sim.init_padded(pks, fluids)[0].dt
    o = sim.CouplingOptions(max_coupling_steps=2, max_relax_steps=1000, time_step=dt)
    batch = sim.simulate_batch(pks, fluids, options=o)
    assert [int(np.asarray(b.final.grains.active).sum()) for b in batch] == [pk.n_grains for pk in pks]
    for k, (pk, theta, rtol, atol) in enumerate(zip(pks, thetas, (1e-9, 1e-6), (1e-12, 1e-8))):
        apart = sim.simulate(pk, fi.paper_fluids(theta, q), options=o)
        np.testing.assert_array_equal(batch[k].n_invaded, apart.n_invaded)
        np.testing.assert_allclose(batch[k].inlet_pressure, apart.inlet_pressure, rtol=rtol)
        np.testing.assert_allclose(np.asarray(batch[k].final.grain_state.position)[:pk.n_grains],
                                   np.asarray(apart.final.grain_state.position), rtol=0, atol=atol)
        parked = np.asarray(batch[k].final.grain_state.position)[pk.n_grains:]
        np.testing.assert_array_equal(parked, batch[k].final.initial_positions[pk.n_grains:])


def _held(st, pore_volume) -> float:
    """Invading fluid held: Σ v over the pores plus the volumes of the invaded pores [m³]."""
    from jwet.flow import trapping as tr

    invaded = np.asarray(st.pore_state) == tr.INVADED
    return float(np.sum(st.front_volume) + np.sum(np.where(invaded, np.asarray(pore_volume), 0.0)))


def test_fluid_pushed_out_by_grains_invades_the_fronts(tiny_packings):
    """Capillary compaction drags grains into the invading fluid: the invaded pores shrink
    and push out more fluid than the fronts have room for. That fluid must fill the fronts,
    which are then invaded (their neighbours become fronts), until it fits: Σ v + Σ_invaded V
    stays equal to the injected volume (to 1e-12 relative: sums of ~100 pore volumes), no
    excess is left, and the pore states stay consistent (every defending neighbour of an
    invaded pore is a front, and the front volumes fit their pores)."""
    from jwet.flow import trapping as tr

    pk = tiny_packings[0.68]
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    vol = np.asarray(net.pore_volume)
    st = fi.init_flow(net)
    inlet = np.asarray(net.invasion.pore_inlet) & np.asarray(net.invasion.pore_mask)
    st = fi.invade(net, st, inlet)
    st = dataclasses.replace(st, front_volume=np.where(np.asarray(st.pore_state) == tr.FRONT, 0.5 * vol, 0.0))
    st = dataclasses.replace(st, injected_volume=_held(st, vol), invaded_volume=float(vol[inlet].sum()))
    front = np.asarray(st.pore_state) == tr.FRONT
    room = float(np.sum(np.where(front, 0.5 * vol, 0.0)))
    new_vol = vol.copy()
    shrink = 1.5 * room / vol[inlet].sum()                       # push out 1.5× the fronts' room
    assert shrink < 1.0
    new_vol[inlet] *= 1.0 - shrink
    st2, paid, excess, pushed = ledger.pay_volume_change(net, st, vol, new_vol, 1e-9)
    assert paid == 0.0 and excess == 0.0
    assert pushed >= front.sum()                                   # every old front filled and invaded
    np.testing.assert_allclose(_held(st2, new_vol), float(st.injected_volume), rtol=1e-12)
    np.testing.assert_allclose(float(st2.volume_error()), 0.0, atol=1e-12)
    state = np.asarray(st2.pore_state)
    nb = np.asarray(net.invasion.neighbors)
    inv = state == tr.INVADED
    touching = np.any((nb >= 0) & inv[np.clip(nb, 0, None)], axis=1) & np.asarray(net.invasion.pore_mask)
    assert not np.any(touching & (state == tr.DEFENDING))
    assert np.all(np.asarray(st2.front_volume) <= new_vol * (1 + 1e-12))
    assert int(st2.n_invaded) == int(st.n_invaded) + pushed


def _inlet_fan_invaded(c, trap_one_front=False):
    """``c`` in a state with fluid in it: the inlet pores invaded, their front neighbours
    half full (one of them trapped, if asked), the ledger equal to the fluid held. Returns
    (the new Coupled, the held volume [m³])."""
    from jwet.flow import trapping as tr

    net = c.net
    vol = np.asarray(net.pore_volume)
    inlet = np.asarray(net.invasion.pore_inlet) & np.asarray(net.invasion.pore_mask)
    st = fi.invade(net, c.flow, inlet)
    state = np.asarray(st.pore_state).copy()
    fronts = state == tr.FRONT
    if trap_one_front:
        state[np.flatnonzero(fronts)[0]] = tr.TRAPPED
    v = np.where(fronts, 0.5 * vol, 0.0)
    held = float(v.sum() + vol[inlet].sum())
    flow = dataclasses.replace(st, pore_state=jnp.asarray(state), front_volume=jnp.asarray(v),
                               injected_volume=jnp.asarray(held), invaded_volume=jnp.asarray(float(vol[inlet].sum())))
    return c.with_state(dataclasses.replace(c.state, flow=flow)), held


def test_retriangulation_keeps_the_fluid_of_trapped_pores(loose):
    """A front pore cut off from the outlet (trapped) keeps the invading fluid it held; the
    volume-conserving remap at a re-triangulation must carry it too (it once dropped it: a
    1.1 % volume loss in the 46° loose run). Checked at the same positions, where the new
    network is the old one: the held volume is unchanged to 1e-12 relative."""

    pk, fluid = loose
    c, held = _inlet_fan_invaded(sim.init_coupled(pk, fluid), trap_one_front=True)
    _, _, net2, st2 = remesh.rebuild_network(c.system, c.state, np.asarray(c.grain_state.position))
    np.testing.assert_allclose(_held(st2, net2.pore_volume), held, rtol=1e-12)


def test_retriangulation_keeps_the_ledger_with_a_pore_of_no_volume(loose):
    """An invaded pore whose computed volume is ≤ 0 (a sliver pore before the geometry
    followed bulges through it, test_a_bulge_passing_through_a_sliver_pore) carries no
    fraction into the remap; the ledger's offset must leave its volume out too. It once
    kept it, and the ledger gained |V| (3.8e-4 of the injected volume in the small II run).
    Here one invaded pore's volume is set to −0.3 of its true value: the ledger
    Σ v + invaded volume after the re-triangulation equals the one before to 1e-12
    relative (round-off of sums over ~100 pores)."""
    from jwet.flow import trapping as tr

    pk, fluid = loose
    c, _ = _inlet_fan_invaded(sim.init_coupled(pk, fluid))
    vol = np.asarray(c.net.pore_volume).copy()
    p = np.flatnonzero(np.asarray(c.flow.pore_state) == tr.INVADED)[0]
    vol[p] *= -0.3
    inv = np.asarray(c.flow.pore_state) == tr.INVADED
    c = c.with_state(dataclasses.replace(c.state, net=dataclasses.replace(c.net, pore_volume=jnp.asarray(vol)),
                                         flow=dataclasses.replace(c.flow, invaded_volume=jnp.asarray(vol[inv].sum()))))
    def ledger(st):
        return float(np.sum(st.front_volume)) + float(st.invaded_volume)

    before = ledger(c.flow)
    _, _, _, st2 = remesh.rebuild_network(c.system, c.state, np.asarray(c.grain_state.position))
    np.testing.assert_allclose(ledger(st2), before, rtol=1e-12)


def test_network_follows_grains_that_travel_far_in_one_relaxation(loose):
    """A loose pack can move grains so far in one capped relaxation that the old topology
    inverts pores at the new positions, where the fluid cannot be remapped (a small-scene
    46° run once stopped on it). The network then goes along the straight path to the
    new positions, re-triangulating at the last valid point each time. Checked with every
    grain turned 25° about the port in one "relaxation" (rim pores invert, the ghost ring
    stays): several re-triangulations, a valid network at the end, and the fluid volume
    kept to 1e-9 relative (remaps of a few 1e-12 each, the front clip within 1e-7 of a pore)."""
    from jwet.grains import dynamics as dyn
    from jwet.network import network_geometry

    pk, fluid = loose
    c, _ = _inlet_fan_invaded(sim.init_coupled(pk, fluid))
    a = np.deg2rad(25.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    x1 = np.asarray(c.grain_state.position) @ rot.T
    assert int(network_geometry(c.topology, x1, np.asarray(c.grains.radius), c.spec).error) != 0
    moved = c.grain_state.replace(position=jnp.asarray(x1))
    c = c.with_state(step.after_relax(c.system, c.state, moved, dyn.RelaxResult(dyn.RelaxOutcome.CONVERGED, 1, 0.0,
                                                                                 0, 0), sim.CouplingOptions(), {}))
    assert c.retriangulations >= 2
    assert int(network_geometry(c.topology, x1, np.asarray(c.grains.radius), c.spec).error) == 0
    np.testing.assert_allclose(np.asarray(c.topology.reference_positions), x1)
    assert abs(float(c.flow.volume_error())) < 1e-9


def test_fluid_squeezed_out_of_a_trapped_pore_goes_to_the_fronts(loose):
    """A trapped pore (its defending fluid cut off) still holds invading fluid joined to the
    invaded cluster. Grains that squeeze it below that volume push the fluid back into the
    cluster, so into the fronts' room, like an over-full front. It was once clipped at the
    next re-triangulation instead: a 2.2e-4 loss in the small 46° run (step 53). Checked by
    shrinking the trapped pore to a quarter of its volume (it held a half): the trapped
    pore is left full, and the held volume equals the injected one to 1e-12 relative."""
    from jwet.flow import trapping as tr

    pk, fluid = loose
    c, held = _inlet_fan_invaded(sim.init_coupled(pk, fluid), trap_one_front=True)
    vol = np.asarray(c.net.pore_volume)
    state = np.asarray(c.flow.pore_state)
    trapped = np.flatnonzero(state == tr.TRAPPED)[0]
    new_vol = vol.copy()
    new_vol[trapped] *= 0.25
    st2, paid, excess, pushed = ledger.pay_volume_change(c.net, c.flow, vol, new_vol, 1e-9)
    assert paid == 0.0 and excess == 0.0 and pushed == 0
    v2 = np.asarray(st2.front_volume)
    np.testing.assert_allclose(v2[trapped], new_vol[trapped], rtol=1e-12)
    np.testing.assert_allclose(_held(st2, new_vol), held, rtol=1e-12)
    np.testing.assert_allclose(float(st2.volume_error()), 0.0, atol=1e-12)


def test_paying_a_volume_change_keeps_the_ledger_of_filled_pores(loose):
    """A pore counts as filled once v ≥ (1 − 1e-7) V (the event tolerance), so the flow's
    ledger of invaded fluid can sit a little below Σ_invaded V. Paying a volume change must
    move the ledger by the invaded pores' change, not reset it to Σ_invaded V: the reset
    once gained that shortfall at every relaxation with moving grains (jumps of 2–3e-10 of
    Q t in the small 46° run). Checked with a shortfall of 1e-7 of the invaded volume and
    the invaded pores grown by 1 %: the volume error stays at round-off (1e-13; the sums
    hold ~100 pore volumes) where the reset gives ~1e-7."""
    pk, fluid = loose
    c, held = _inlet_fan_invaded(sim.init_coupled(pk, fluid))
    shortfall = 1e-7 * float(c.flow.invaded_volume)
    flow = dataclasses.replace(c.flow, invaded_volume=jnp.asarray(float(c.flow.invaded_volume) - shortfall),
                               injected_volume=jnp.asarray(held - shortfall))
    c = c.with_state(dataclasses.replace(c.state, flow=flow))
    from jwet.flow import trapping as tr

    vol = np.asarray(c.net.pore_volume)
    new_vol = np.where(np.asarray(c.flow.pore_state) == tr.INVADED, 1.01 * vol, vol)
    st2, paid, excess, pushed = ledger.pay_volume_change(c.net, c.flow, vol, new_vol, 1e-9)
    assert excess == 0.0 and pushed == 0
    assert abs(float(st2.volume_error())) < 1e-13


def test_regime_evidence_measures_the_grain_displacements(moving_run, loose):
    """regime_evidence's displacement statistics are those of the final positions against
    the packing, in units of d: max, median and the 99th percentile that rule 1 of the
    classifier compares (checked against numpy on the same arrays; exact up to the float
    ordering of np.quantile's interpolation, hence 1e-12)."""
    pk, _ = loose
    ev = sim.regime_evidence(moving_run, pk)
    c = moving_run.final
    disp = np.linalg.norm(np.asarray(c.grain_state.position) - pk.positions, axis=1) / pk.scene.mean_diameter
    np.testing.assert_allclose(ev.max_grain_displacement, disp.max(), rtol=1e-12)
    np.testing.assert_allclose(ev.median_grain_displacement, np.median(disp), rtol=1e-12)
    np.testing.assert_allclose(ev.moving_grain_displacement, np.quantile(disp, 0.99), rtol=1e-12)
    assert ev.median_grain_displacement <= ev.moving_grain_displacement <= ev.max_grain_displacement
    assert ev.collective_displacement == ev.moving_grain_displacement > 0.1   # drainage moves the loose pack


def test_regime_evidence_scales_pressure_by_the_runs_own_surface_tension(moving_run, loose, tmp_path):
    """P* = P_inj/(γ/d) takes γ from the run's fluid (it was the paper's 13e-3 hard-coded):
    doubling γ halves every P* statistic, exactly but for one rounding of the scale (1e-14),
    and an explicit ``gamma`` overrides it. The run record stores γ and both viscosities, so
    that scripts reading run.h5 scale P* the same way."""
    import h5py

    from jwet import io

    pk, fluid = loose
    c = moving_run.final
    ev = sim.regime_evidence(moving_run, pk)
    doubled = dataclasses.replace(c.fluid, surface_tension=2.0 * c.fluid.surface_tension)
    res2 = dataclasses.replace(moving_run, final=c.with_state(dataclasses.replace(c.state, fluid=doubled)))
    ev2 = sim.regime_evidence(res2, pk)
    for name in ("mean_injection_pressure_star", "min_injection_pressure_star", "final_injection_pressure_star"):
        np.testing.assert_allclose(getattr(ev2, name), 0.5 * getattr(ev, name), rtol=1e-14)
    np.testing.assert_allclose(sim.regime_evidence(res2, pk, gamma=float(fluid.surface_tension))
                               .mean_injection_pressure_star, ev.mean_injection_pressure_star, rtol=1e-14)
    path = io.save_simulation(tmp_path / "run.h5", res2, pk)
    with h5py.File(path, "r") as f:
        assert f.attrs["surface_tension"] == 2.0 * float(fluid.surface_tension)
        assert f.attrs["viscosity_defending"] == float(fluid.viscosity_defending)
        assert f.attrs["viscosity_invading"] == float(fluid.viscosity_invading)


def test_the_cavity_threshold_is_twice_the_port_whatever_the_record_starts_with(loose):
    """The cavity rule compares the cavity with the one before any invasion, the port alone:
    measures() of a run at rest gives exactly one port area (the port plus no invaded pore;
    one rounding, 1e-15), and the threshold is CAVITY_GROWTH port areas for every run. It
    was twice the record's first measure, so a leg restarted with a grown cavity (16.7 port
    areas in the paper-scene 0.77 run) was judged against 33 port areas and labelled II."""
    pk, fluid = loose
    c = sim.init_coupled(pk, fluid)
    port = np.pi * pk.scene.inner_radius ** 2
    np.testing.assert_allclose(sim.measures(c)["cavity_area"] / port, 1.0, rtol=1e-15)
    assert sim.regime_thresholds().cavity_area_ratio == sim.CAVITY_GROWTH == 2.0


def test_a_stopped_run_keeps_its_completed_steps(loose):
    """``stop()`` (what ``jwet run`` sets on SIGINT/SIGTERM) is checked between coupling steps:
    the run ends with status "stopped" and a record of exactly the completed steps, whose
    volume balance holds as for any other run (1e-8, as above)."""
    pk, fluid = loose
    calls = []
    res = sim.simulate(pk, fluid, options=sim.CouplingOptions(max_coupling_steps=N_STEPS),
                       stop=lambda: calls.append(1) or len(calls) > 2)
    assert res.status == "stopped"
    assert res.final.step == 2 and res.n_invaded.shape == (2,) and res.time.shape == (2,)
    assert np.max(np.abs(res.volume_error)) < 1e-8


@pytest.mark.slow   # 200 s at load 2 (its own compilation of the fused step at 64 rows)
def test_a_refresh_of_the_reachable_rows_is_all_the_flow_reads(loose, monkeypatch):
    """Networks of more than 512 pores refresh only the table rows the front can reach in
    the next advance (`follow.reachable_pores`). Forced here on the tiny pack (64 rows),
    the rows left stale must never be read: at every coupling step the next flow advance
    and the grain-facing pressures with the run's tables equal, bit for bit, those with
    every row computed afresh (`pore_tables` of the current network). Bit-equality, not a
    tolerance: the rows read are the same numbers or the flow would take other events.
    The run must leave stale rows (else the check is empty)."""
    import jax

    from jwet.coupling import follow
    from jwet.flow.tables import pore_tables

    monkeypatch.setattr(follow, "table_rows",
                        lambda n_pores, n_reach: min(n_pores, max(64, 1 << int(np.ceil(np.log2(max(n_reach, 1)))))))
    pk, fluid = loose
    opts = sim.CouplingOptions(max_coupling_steps=N_STEPS)
    chunk = jax.jit(lambda net, tb, st, cap: fi.flow_chunk(net, tb, fluid, st, n_steps=opts.max_flow_steps,
                                                           event_capacity=4 * opts.max_flow_steps,
                                                           options=opts.flow, max_invaded=cap))
    seen = {"stale": 0, "steps": 0}

    def check(c):
        fresh = pore_tables(c.net, c.fluid, opts.flow)
        for f in ("kappa", "entry_pressure", "fill_pressure", "capacitor_volume", "kind"):
            a, b = np.asarray(getattr(c.tables, f)), np.asarray(getattr(fresh, f))
            seen["stale"] += int(np.sum(~((a == b) | (np.isnan(a) & np.isnan(b))).all(1)))
        cap = c.flow.n_invaded + opts.invasions_per_step
        ours, _ = chunk(c.net, c.tables, c.flow, cap)
        ref, _ = chunk(c.net, fresh, c.flow, cap)
        for f in ("pore_state", "pressure", "front_volume", "time", "inlet_pressure"):
            np.testing.assert_array_equal(np.asarray(getattr(ours, f)), np.asarray(getattr(ref, f)), err_msg=f)
        np.testing.assert_array_equal(np.asarray(step.grain_facing_pressure(c.net, c.tables, ref, c.pore_pressure)),
                                      np.asarray(step.grain_facing_pressure(c.net, fresh, ref, c.pore_pressure)))
        seen["steps"] += 1

    res = sim.simulate(pk, fluid, options=opts, progress=check)
    assert seen["steps"] == len(res.time) == N_STEPS
    assert seen["stale"] > 0, "no stale row: the forced partial refresh did not happen"


def test_runs_on_equal_settings_share_one_compiled_step(loose):
    """Two runs on the same packing and options must hit the same compiled programs: their
    states have one tree structure (a jax-md neighbour list carries its update function as
    static data, so a new function per run made every jitted step, the fused coupling step
    among them, compile again for each run: 40 s a run on the tiny scene, and thousands of
    code mappings, until a long session ran out of them)."""
    import jax

    pk, fluid = loose
    opts = sim.CouplingOptions(max_coupling_steps=1)
    a, b = sim.init_coupled(pk, fluid, None, opts), sim.init_coupled(pk, fluid, None, opts)
    assert jax.tree.structure(a.state) == jax.tree.structure(b.state)
    assert a.system == b.system and hash(a.system) == hash(b.system)

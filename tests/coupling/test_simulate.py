"""The coupled model (jwet.coupling.simulate) on the tiny scene's loose DEM packing.

* frozen grains reproduce the rigid flow model bit for bit;
* with moving grains (drainage into the loose pack: the cavity grows) the fluid volume is
  conserved to 1e-8 relative at every coupling step, cavity growth included;
* the coupling rule: each flow advance invades exactly ``invasions_per_step`` pores;
* a run restarted from a checkpoint repeats the uninterrupted run bit for bit (CPU);
* the grains move under drainage in the loose pack and the pack compacts outside the cavity.
"""

import dataclasses

import numpy as np
import pytest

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
    """Regime I's start (MODEL_NOTES §6): at θ = 140° the invading pressure pushes the grains
    of the loose pack (φ0 = 0.68) outwards: the grain-free cavity grows beyond the port and
    φ outside it rises. Measured after 8 steps: cavity radius 0.50 → ~0.65 mm, φ +0.02."""
    res = moving_run
    assert res.cavity_radius[-1] > 1.2 * res.cavity_radius[0]
    assert res.phi_outside[-1] > res.phi_outside[0] + 0.005
    assert np.all(np.isfinite(res.tau_max)) and np.all(np.isfinite(res.contact_number))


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

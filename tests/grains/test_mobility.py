"""Overdamped beads in the viscous defending fluid (jwet.grains.mobility).

Analytic cases first:

* the drag law: ξ = 6πηR K_t with the two-plate lubrication factor, K_t = 3.37 for the
  paper's mean bead (R = 150 µm, gap 330 µm), and the Stokes number of the scene ≪ 1;
* a free grain under a constant load F moves F·Δt/ξ in flow time Δt, whatever the number
  of backward-Euler sub-steps (the scheme is exact for a constant force and no contact);
* a grain pressed against the rim ends, in one advance, in the backward-Euler balance
  F_wall = F − ξ Δx/Δt (closed form), and after a second advance from rest in the Hertz
  equilibrium δ = (3F / (4E*√R*))^{2/3};
* a grain pushing a free one: both move together, each (F Δt/ξ + gap)/2 (the pair has
  drag 2ξ once it closes the gap), and the displacement per coupling step converges
  (first order) as the sub-step is refined;
* the iteration guard reports CAPPED.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains import mobility as mo
from jwet.grains.state import Grains
from jwet.params import GrainMaterial

R = 150e-6
GAP = 330e-6
ETA = 0.34


def system(positions, radii=None, friction=0.3):
    n = len(positions)
    radii = np.full(n, R) if radii is None else np.asarray(radii)
    mat = GrainMaterial(friction=friction).as_arrays()
    grains = Grains(radius=jnp.asarray(radii), active=jnp.ones(n, bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, n, float(radii.max()), n_parked=0)
    state = dyn.init_state(dem, np.asarray(positions, float), grains, mat)
    return dem, state, grains, mat, mo.bead_mobility(grains.radius, GAP, ETA)


def test_drag_law_and_stokes_number():
    """K_t = 1 + 2[(8/15) ln(R/ε) − 0.0412] with ε = 15 µm: 3.374 (hand value); ξ = 6πηR K_t;
    the bead's m/ξ (4.5 µs) against 0.1 s of flow per pore: St ~ 5e-5 ≪ 1 (overdamped)."""
    k_t, k_r = mo.wall_factors(R, GAP)
    assert abs(float(k_t) - (1 + 2 * (8 / 15 * np.log(10.0) - 0.0412))) < 1e-12
    assert 3.3 < float(k_t) < 3.45 and 1.0 < float(k_r) < mo.ZETA3 ** 2
    xi = float(mo.bead_mobility(R, GAP, ETA).translational)
    assert abs(xi - 6 * np.pi * ETA * R * float(k_t)) < 1e-15
    assert mo.stokes_number(R, GAP, ETA, 1040.0, 0.1) < 1e-4
    # a bead too large for the gap gets the roughness floor, a finite drag
    assert np.isfinite(float(mo.bead_mobility(170e-6, GAP, ETA).translational))


@pytest.mark.parametrize("substeps", [1, 3])
def test_free_grain_moves_F_dt_over_xi(substeps):
    """Closed form x = x₀ + F Δt/ξ (no contact), independent of the sub-step count; the
    Newton solve is exact for a linear residual, so the tolerance is the solver's 1e-9."""
    dem, st, grains, mat, mob = system([[5e-3, 0.0]])
    force = jnp.asarray([[2e-6, -1e-6]])
    flow_time = 0.05
    s, res = mo.advance(dem, st, grains, mat, mob, flow_time, substeps=substeps, external_force=force, tolerance=1e-10)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
    expected = np.asarray(force) * flow_time / float(mob.translational[0])
    np.testing.assert_allclose(np.asarray(s.position) - [[5e-3, 0.0]], expected, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(s.velocity), expected / flow_time, rtol=1e-9)


def test_grain_pressed_against_the_rim_reaches_the_hertz_equilibrium():
    """First advance: the grain travels its 10 µm gap in ~3 ms of the 0.1 s, then rests on
    the rim; backward Euler balances F = F_wall + ξ Δx/Δt exactly (to the solver
    tolerance 1e-10). Second advance (from rest, Δx ≈ 0): the Hertz overlap of the wall
    law, R* = R R_out/(R_out − R), to 1e-5: the second advance moves the grain by the
    first one's deficit, ~0.7 nm, whose drag ξΔx/Δt is 2e-6 F, so δ is off by 2/3 of that
    (measured 1.6e-6)."""
    r_out = 13.25e-3
    x0 = np.array([[r_out - R - 10e-6, 0.0]])
    dem, st, grains, mat, mob = system(x0)
    load = 1e-5
    force = jnp.asarray([[load, 0.0]])
    # one backward-Euler step (max_drift = inf: no drift sub-steps), for the closed form
    s, res = mo.advance(dem, st, grains, mat, mob, 0.1, external_force=force, tolerance=1e-10, max_drift=np.inf)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
    _, _, _, walls = dyn.contacts_now(dem, s, grains, mat)
    drag = float(mob.translational[0]) * (float(s.position[0, 0]) - x0[0, 0]) / 0.1
    np.testing.assert_allclose(float(walls["normal_force"][0, 1]), load - drag, rtol=1e-8)
    s, res = mo.advance(dem, s, grains, mat, mob, 0.1, external_force=force, tolerance=1e-10, max_drift=np.inf)
    overlap = float(np.linalg.norm(s.position[0])) + R - r_out
    r_star = R * r_out / (r_out - R)
    hertz = (3 * load / (4 * float(mat.effective_young_modulus) * np.sqrt(r_star))) ** (2 / 3)
    np.testing.assert_allclose(overlap, hertz, rtol=1e-5)


def test_pushed_pair_and_convergence_in_the_sub_step():
    """Grain 0 (load F) closes a 0.5 µm gap to grain 1 and pushes it: each moves
    (F Δt/ξ + gap)/2 along x (closed form of the two-grain backward Euler once in contact,
    to the Hertz overlap ~ 5 nm: rtol 1e-3). The small offset of grain 1 (0.3 µm) makes
    the contact oblique, so the pair also turns: its transverse displacement depends on
    the sub-step (friction is explicit within one) and converges at first order: the
    differences between successive halvings shrink, by about 2 each."""
    x0 = np.array([[5e-3, 0.0], [5e-3 + 2 * R + 0.5e-6, 0.3e-6]])
    dem, st, grains, mat, mob = system(x0)
    force = jnp.asarray([[1e-6, 0.0], [0.0, 0.0]])
    flow_time = 0.05
    ys = []
    # from 2: the drift criterion already asks for 2 sub-steps (F Δt/ξ = 15.6 µm > 0.1 R)
    for n in (2, 4, 8, 16, 32):
        s, res = mo.advance(dem, st, grains, mat, mob, flow_time, substeps=n, external_force=force, tolerance=1e-7,
                            max_steps=2000)
        assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
        d = np.asarray(s.position) - x0
        expected = 0.5 * (1e-6 * flow_time / float(mob.translational[0]) + 0.5e-6)
        np.testing.assert_allclose(d[0, 0], expected, rtol=1e-3)          # grain 0: (F Δt/ξ + gap)/2
        np.testing.assert_allclose(d[:, 0].sum(), 2 * expected - 0.5e-6, rtol=1e-6)   # drag balances F
        ys.append(d[0, 1])
    diffs = np.abs(np.diff(ys))
    assert np.all(diffs[1:] < 0.8 * diffs[:-1]), (ys, diffs)
    assert diffs[-1] < 0.3 * diffs[0]


def test_guard_reports_capped():
    """A solve stopped by the iteration guard says so (CAPPED), never converged: here the
    drift criterion asks for ~1e5 sub-steps of one iteration each, the guard allows 1."""
    dem, st, grains, mat, mob = system([[5e-3, 0.0]])
    s, res = mo.advance(dem, st, grains, mat, mob, 10.0, external_force=jnp.asarray([[1e-4, 0.0]]), max_steps=1)
    assert res.outcome == dyn.RelaxOutcome.CAPPED and res.steps == 1


def test_default_sub_steps_reach_the_hertz_equilibrium_on_the_rim():
    """With the default drift criterion (21 sub-steps here: F Δt/ξ = 312 µm against 0.1 R
    per sub-step) the grain crosses its 10 µm gap and rests on the rim; after a second
    advance from rest the overlap is the Hertz one, to 1e-5 (as the one-step test)."""
    r_out = 13.25e-3
    dem, st, grains, mat, mob = system(np.array([[r_out - R - 10e-6, 0.0]]))
    load = 1e-5
    force = jnp.asarray([[load, 0.0]])
    assert mo.substep_count(grains, mob, 0.1, force, mo.MAX_DRIFT * R) == 21
    s, res = mo.advance(dem, st, grains, mat, mob, 0.1, external_force=force, tolerance=1e-10, max_steps=2000)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
    s, res = mo.advance(dem, s, grains, mat, mob, 0.1, external_force=force, tolerance=1e-10, max_steps=2000)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
    overlap = float(np.linalg.norm(s.position[0])) + R - r_out
    r_star = R * r_out / (r_out - R)
    hertz = (3 * load / (4 * float(mat.effective_young_modulus) * np.sqrt(r_star))) ** (2 / 3)
    np.testing.assert_allclose(overlap, hertz, rtol=1e-5)


def test_approach_limiter_lets_a_pair_close_its_gap_plus_min_move_only():
    """A Newton move of 10 µm towards a neighbour 1 µm away is cut to gap + min_move
    (1.1 µm: the contact is entered min_move deep, where the next linearization sees it; the
    pair's factor applies to both its grains, grain 1's zero move stays zero);
    two touching-free grains drifting together by 10 µm are not slowed (relative approach 0);
    a move of 30 µm (more than half the 37.5 µm skin) is cut to half the skin."""
    x0 = np.array([[5e-3, 0.0], [5e-3 + 2 * R + 1e-6, 0.0]])
    dem, st, grains, mat, mob = system(x0)
    m = 0.1e-6
    dx = jnp.asarray([[10e-6, 0.0], [0.0, 0.0]])
    scale = np.asarray(mo.approach_scale(dem, st.position, dx, st.neighbors, grains, m))
    np.testing.assert_allclose(scale, 1.1e-6 / 10e-6, rtol=1e-9)
    together = jnp.asarray([[10e-6, 0.0], [10e-6, 0.0]])
    np.testing.assert_array_equal(np.asarray(mo.approach_scale(dem, st.position, together, st.neighbors, grains, m)),
                                  [1.0, 1.0])
    far = jnp.asarray([[0.0, 30e-6], [0.0, 30e-6]])
    skin = float(dem.neighbor.skin)
    np.testing.assert_allclose(np.asarray(mo.approach_scale(dem, st.position, far, st.neighbors, grains, m)),
                               0.5 * skin / 30e-6, rtol=1e-12)


def test_a_sub_step_that_does_not_converge_is_halved():
    """With a per-sub-step budget of 2 Newton iterations the pushed pair's one sub-step
    (closing the gap and entering the Hertz contact takes more) is taken again in halves,
    down to MAX_HALVINGS, after which the rest of the guard is its budget; the advance
    still ends CONVERGED at the closed-form travel of grain 0 (rtol 1e-3, as the pair test).
    With no halving allowed and a guard of 2 it ends CAPPED, never a silent result."""
    x0 = np.array([[5e-3, 0.0], [5e-3 + 2 * R + 0.5e-6, 0.0]])
    dem, st, grains, mat, mob = system(x0)
    force = jnp.asarray([[1e-6, 0.0], [0.0, 0.0]])
    flow_time = 0.05
    s, res = mo.advance(dem, st, grains, mat, mob, flow_time, external_force=force, tolerance=1e-7, max_steps=4000,
                        substep_iterations=2, max_drift=np.inf)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message
    expected = 0.5 * (1e-6 * flow_time / float(mob.translational[0]) + 0.5e-6)
    np.testing.assert_allclose(float(s.position[0, 0]) - x0[0, 0], expected, rtol=1e-3)
    _, res = mo.advance(dem, st, grains, mat, mob, flow_time, external_force=force, tolerance=1e-7, max_steps=2,
                        substep_iterations=2, max_drift=np.inf, max_halvings=0)
    assert res.outcome == dyn.RelaxOutcome.CAPPED

"""Quasi-static relaxation under external loads: force and torque balance.

The dense tiny packing (φ0 = 0.84) is loaded with an inward radial force on every grain
(a stand-in for a fluid drag) and relaxed to an unbalanced-force ratio of 1e-5. Then:

* each grain is in balance: mean |ΣF| / mean |F_c| < 1e-5 (the criterion itself) and mean
  |ΣT| / (mean |F_c| · mean R) < 1e-4 (torques are not in the criterion: they relax with
  the forces, and a factor 10 leaves room for that);
* Newton's third law holds to round-off: the grain-grain contact forces sum to zero
  (1e-12 of their absolute sum);
* the walls carry the load: |Σ F_wall + Σ F_ext| < 1e-4 Σ |F_ext| (it equals the sum of
  the residual unbalanced forces, bounded by the tolerance times the number of grains
  times the mean contact force, well below this).
"""

import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.params import GrainMaterial


def test_relaxed_packing_is_in_force_and_torque_balance(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    x = jnp.asarray(p.positions)
    load = -2e-4 * x / jnp.linalg.norm(x, axis=1, keepdims=True)  # 0.2 mN inward per grain
    state = dyn.init_state(dem, x, grains, mat, external_force=load)
    dt = dyn.default_time_step(grains, mat)
    state, res = dyn.relax(dem, state, grains, mat, dt, tolerance=1e-5, max_steps=200_000, external_force=load)
    assert res.outcome == dyn.RelaxOutcome.CONVERGED, res.message

    force, torque, pairs, walls = dyn.contacts_now(dem, state, grains, mat, external_force=load)
    contact_f = np.concatenate([np.linalg.norm(np.asarray(pairs["force"]), axis=-1)[np.asarray(pairs["in_contact"])],
                                np.linalg.norm(np.asarray(walls["force"]), axis=-1)[np.asarray(walls["in_contact"])]])
    mean_fc = contact_f.mean()
    assert np.linalg.norm(np.asarray(force), axis=1).mean() / mean_fc < 1e-5
    assert np.abs(np.asarray(torque)).mean() / (mean_fc * p.radii.mean()) < 1e-4

    pair_sum = np.asarray(pairs["force"]).sum(axis=(0, 1))
    pair_abs = np.abs(np.asarray(pairs["force"])).sum()
    assert np.abs(pair_sum).max() < 1e-12 * pair_abs

    wall_total = np.asarray(walls["force"]).sum(axis=(0, 1))
    ext_total = np.asarray(load).sum(axis=0)
    assert np.abs(wall_total + ext_total).max() < 1e-4 * np.abs(np.asarray(load)).sum()
    # the inward load is carried by the port wall
    assert np.asarray(walls["in_contact"])[:, 0].sum() > 5


def test_relax_reports_capped_and_converged(tiny_packings):
    p = tiny_packings[0.68]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    x = jnp.asarray(p.positions)
    load = 1e-4 * x / jnp.linalg.norm(x, axis=1, keepdims=True)  # outward: the loose pack is pushed to the rim
    state = dyn.init_state(dem, x, grains, mat, external_force=load)
    dt = dyn.default_time_step(grains, mat)
    _, capped = dyn.relax(dem, state, grains, mat, dt, tolerance=1e-6, max_steps=50, external_force=load)
    assert capped.outcome == dyn.RelaxOutcome.CAPPED and capped.steps == 50
    assert "step cap" in capped.message
    # Unloaded, the generated packing is already at rest: converged at once.
    rest = dyn.init_state(dem, x, grains, mat)
    _, done = dyn.relax(dem, rest, grains, mat, dt, tolerance=1e-3, max_steps=10_000)
    assert done.outcome == dyn.RelaxOutcome.CONVERGED, done.message


def test_fire_relaxes_frictionless_pack_faster_than_cundall(tiny_packings):
    # FIRE (jwet.grains.minimize) minimises the energy of frictionless grains under a
    # constant (conservative) load: it must reach the same force balance as Cundall-damped
    # dynamics, in fewer steps. A frictional or damped material is refused.
    import pytest

    from jwet.grains.minimize import fire_relax

    p = tiny_packings[0.84]
    grains = p.grains()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    x = jnp.asarray(p.positions)
    load = -2e-4 * x / jnp.linalg.norm(x, axis=1, keepdims=True)
    smooth = GrainMaterial(friction=0.0, local_damping=0.0).as_arrays()
    damped = GrainMaterial(friction=0.0).as_arrays()
    dt = dyn.default_time_step(grains, smooth)
    s_fire, r_fire = fire_relax(dem, dyn.init_state(dem, x, grains, smooth, external_force=load), grains, smooth, dt,
                                tolerance=1e-5, max_steps=100_000, external_force=load)
    s_cun, r_cun = dyn.relax(dem, dyn.init_state(dem, x, grains, damped, external_force=load), grains, damped, dt,
                             tolerance=1e-5, max_steps=200_000, external_force=load)
    assert r_fire.outcome == dyn.RelaxOutcome.CONVERGED, r_fire.message
    assert r_cun.outcome == dyn.RelaxOutcome.CONVERGED, r_cun.message
    assert r_fire.steps < r_cun.steps
    force, _, _, walls = dyn.contacts_now(dem, s_fire, grains, smooth, external_force=load)
    assert float(jnp.abs(walls["force"].sum(axis=(0, 1)) + load.sum(axis=0)).max()) < 1e-4 * float(jnp.abs(load).sum())
    with pytest.raises(ValueError, match="frictionless"):
        fire_relax(dem, s_fire, grains, GrainMaterial().as_arrays(), dt)

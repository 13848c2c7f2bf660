"""G and μ recovered together from the creep of a loaded pack, with optax (slow).

jwet/sensitivity/calibrate_material.py, docs/sensitivity.md §3. The mini pack of the
fixture (relaxed by jwet's DEM at μ = 0.1 under a radial + shear load) is given a lower
friction μ* = 0.09: its 24 contacts with |F_t| ≥ 0.09 F_n slide and the pack creeps. The
observation (P, u) is made at the hidden (G*, μ*) = (50 MPa, 0.09); checks:

* the observable depends on μ, not only on G: the Jacobian of the scaled residuals in
  (ln G, ln μ) at the hidden value has condition number < 10 (measured 2.1) and ‖u‖ has an
  elasticity in μ of magnitude > 1 (measured −22; P's is 0.01);
* from (1.2 G*, 0.8 μ*) (20 % off) optax's L-BFGS recovers both to 1e-6 relative. The
  model that makes the observation is the one fitted, so the loss is 0 at the hidden value
  and L-BFGS converges superlinearly; 1e-6 is a residual ‖r‖ ≈ σ_min · 1e-6 ≈ 1e-5
  (loss 1e-10), far above the root's round-off (its residual ratio is 1e-13) and reached
  in ~8 iterations (measured: 5.0000000e7, 0.0900000 after 10). The run stops when the loss
  is below 1e-16 of its start (``rtol_loss``): past that the line search works at round-off.
"""

import jax
import jax.numpy as jnp
import pytest

from jwet.sensitivity import calibrate_material as cm
from jwet.sensitivity import equilibrium as eq

MU_HIDDEN = 0.09
NEWTON = dict(newton_steps=8)


@pytest.fixture(scope="module")
def creeping(mini_loaded):
    lp, _, _, _, window = mini_loaded
    mat = lp.material.replace(friction=jnp.asarray(MU_HIDDEN))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    g_star = float(mat.shear_modulus)
    target = jax.jit(lambda: cm.creep(ref, prm, g_star, MU_HIDDEN, window, **NEWTON))()
    return ref, prm, g_star, target, window


@pytest.mark.slow
def test_creep_identifies_g_and_mu(creeping):
    ref, prm, g_star, target, window = creeping
    n_slide = int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum())
    assert n_slide > 10
    c = cm.jacobian_conditioning(ref, prm, g_star, MU_HIDDEN, window, target=target, **NEWTON)
    assert c["condition_number"] < 10.0
    assert abs(c["elasticity_displacement_norm"][1]) > 1.0
    assert abs(c["elasticity_pressure"][0]) > 0.5


@pytest.mark.slow
def test_g_and_mu_recovered_from_creep(creeping):
    ref, prm, g_star, target, window = creeping
    res = cm.calibrate_material(ref, prm, target, (1.2 * g_star, 0.8 * MU_HIDDEN), window, iterations=20,
                                **NEWTON)
    g, mu = res.final
    assert res.shear_modulus[0] == pytest.approx(1.2 * g_star) and res.friction[0] == pytest.approx(0.8 * MU_HIDDEN)
    assert abs(g / g_star - 1.0) < 1e-6
    assert abs(mu / MU_HIDDEN - 1.0) < 1e-6
    assert res.loss[-1] < 1e-10 * res.loss[0]

"""Differentiability: gradients of DEM results with respect to material parameters.

* Two-grain oblique impact (stick then slip): reverse-mode gradients of the final spin
  and velocity w.r.t. G and μ through 250 steps of ``run_scan`` equal central finite
  differences. The response is smooth there (one contact, no switching within ±h), so
  the match is limited by the finite difference's own error, ~1e-6 relative here; the
  test allows 1e-4.
* On a packing most neighbour slots are not in contact and many grains touch nothing:
  those masked lanes must not poison the gradient with NaN (guarded sqrt, divisions).
  In a many-grain pack the response to μ is not smooth (contacts switch between stick
  and slip), so only finiteness is asserted there.
"""

import jax
import jax.numpy as jnp
import pytest

from jwet.grains import dynamics as dyn
from jwet.params import GrainMaterial

from helpers import two_grain_system


def test_impact_gradients_match_finite_differences():
    dem, state, grains, m0 = two_grain_system(
        [150e-6, 120e-6], [[-150.041e-6, -1.025e-8], [120.041e-6, 1.025e-8]], [[0.1, 0.025], [-0.1, -0.025]],
        material=GrainMaterial(local_damping=0.0))

    def response(g_mod, mu):
        s = dyn.run_scan(dem, state, grains, m0.replace(shear_modulus=g_mod, friction=mu), 2e-8, 250)
        return s.spin[0] + 1e3 * s.velocity[0, 1]

    d_g, d_mu = jax.grad(response, argnums=(0, 1))(50e6, 0.3)
    fd_g = (response(50e6 + 100.0, 0.3) - response(50e6 - 100.0, 0.3)) / 200.0
    fd_mu = (response(50e6, 0.3 + 1e-6) - response(50e6, 0.3 - 1e-6)) / 2e-6
    assert float(d_g) == pytest.approx(float(fd_g), rel=1e-4)
    assert float(d_mu) == pytest.approx(float(fd_mu), rel=1e-4)
    assert abs(float(d_mu)) > 0 and abs(float(d_g)) > 0


def test_gradients_are_finite_on_masked_lanes(tiny_packings):
    p = tiny_packings[0.68]
    grains = p.grains()
    x = jnp.asarray(p.positions)
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    load = 1e-4 * x / jnp.linalg.norm(x, axis=1, keepdims=True)
    m0 = GrainMaterial().as_arrays()
    state = dyn.init_state(dem, x, grains, m0, external_force=load)
    dt = dyn.default_time_step(grains, m0)

    def mean_travel(params):
        s = dyn.run_scan(dem, state, grains, params, dt, 30, load)
        return jnp.mean(jnp.linalg.norm(s.position - x, axis=1))

    grads = jax.grad(mean_travel)(m0)
    leaves = jax.tree.leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in leaves)
    assert abs(float(grads.density)) > 0  # inertia matters for grains accelerated by the load

"""The fused step kernel (jwet.grains.kernel) against the per-contact evaluation it replaces.

``dynamics.step`` gets its forces from :func:`jwet.grains.kernel.step_forces`;
``dynamics.evaluate`` (the per-contact dicts the measures read) is the reference. Both
implement the same law; they differ in rounding only (closed-form Hertz instead of the
derivative of jax-md's soft-sphere energy, another summation order), so totals agree to
~1e-12 relative on a dense pack whose histories are loaded, the grains moving, and both
walls in contact. The error bits and the unbalanced ratio must agree exactly/to round-off.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains import kernel
from jwet.grains.contact import hertz_normal_force
from jwet.grains.state import GrainError, bead_inertia, bead_mass
from jwet.params import GrainMaterial


def _kernel(dem, s, grains, mat, dt, load=None):
    m = bead_mass(grains.radius, mat.density)
    inertia = bead_inertia(grains.radius, mat.density)
    return kernel.step_forces(s.position, s.velocity, s.spin, s.pair_history, s.wall_history, s.neighbors.idx,
                              grains.radius, grains.active, 1.0 / m, grains.radius**2 / inertia, dem.inner_radius,
                              dem.outer_radius, mat.effective_young_modulus, mat.effective_shear_modulus,
                              mat.friction, dt, load)


def test_closed_form_hertz_equals_soft_sphere_derivative():
    # F_n = (4/3) E* √(R* δ) δ against −dU/dr of jax-md's soft sphere (α = 5/2): same law.
    # The soft-sphere form works with 1 − r/σ, which carries a rounding error of ~ε σ/δ
    # relative (ε = 2.2e-16): 7e-11 at δ = 1 nm, σ = 300 µm. The tolerance is 10 ε σ/δ.
    mat = GrainMaterial()
    reduced = np.asarray([75e-6, 60e-6, 130e-6])
    overlap = np.asarray([1e-9, 3e-7, 2e-6])
    sigma = np.asarray([300e-6, 270e-6, 290e-6])
    ref = np.asarray(hertz_normal_force(jnp.asarray(sigma - overlap), jnp.asarray(sigma),
                                        mat.effective_young_modulus, jnp.asarray(reduced)))
    closed = (4.0 / 3.0) * mat.effective_young_modulus * np.sqrt(reduced * overlap) * overlap
    rel = np.abs(closed - ref) / ref
    assert np.all(rel <= 10 * np.finfo(float).eps * sigma / overlap), rel


def test_kernel_matches_evaluate_on_a_moving_dense_pack(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    dt = dyn.default_time_step(grains, mat)
    rng = np.random.default_rng(3)
    n = p.n_grains
    load = 1e-3 * jnp.asarray(rng.standard_normal((n, 2)))
    state = dyn.init_state(dem, p.positions, grains, mat, external_force=load)
    # load the histories (and slide some contacts) by stepping a shaken pack
    state = state.replace(velocity=jnp.asarray(1e-3 * rng.standard_normal((n, 2))),
                          spin=jnp.asarray(10.0 * rng.standard_normal(n)))
    state = dyn.run_scan(dem, state, grains, mat, dt, 50, load)
    assert int(state.error) == 0
    f, t, pairs, walls = dyn.evaluate(dem, state.position, state.velocity, state.spin, state.pair_history,
                                      state.wall_history, state.neighbors, grains, mat, dt, load)
    assert int(jnp.sum(walls["in_contact"][:, 0])) > 0 and int(jnp.sum(walls["in_contact"][:, 1])) > 0
    assert float(jnp.max(jnp.abs(pairs["history"]))) > 0
    k = _kernel(dem, state, grains, mat, dt, load)
    scale = float(jnp.max(jnp.abs(f)))
    np.testing.assert_allclose(np.asarray(k.force), np.asarray(f), rtol=0, atol=1e-12 * scale)
    tscale = float(jnp.max(jnp.abs(t)))
    np.testing.assert_allclose(np.asarray(k.torque), np.asarray(t), rtol=0, atol=1e-12 * tscale)
    hscale = float(jnp.max(jnp.abs(pairs["history"])))
    np.testing.assert_allclose(np.asarray(k.pair_history), np.asarray(pairs["history"]), rtol=0, atol=1e-12 * hscale)
    np.testing.assert_allclose(np.asarray(k.wall_history), np.asarray(walls["history"]), rtol=0, atol=1e-12 * hscale)
    assert int(k.n_contacts) == int(jnp.sum(pairs["in_contact"]) + jnp.sum(walls["in_contact"]))
    ratio, err = kernel.ratio_and_error(state.position, state.velocity, k, grains.active, dt)
    ref_ratio = dyn.unbalanced_force_ratio(f, pairs, walls, grains.active)
    assert float(ratio) == pytest.approx(float(ref_ratio), rel=1e-12)
    m = bead_mass(grains.radius, mat.density)
    inertia = bead_inertia(grains.radius, mat.density)
    ref_err = dyn._error_bits(state.position, state.velocity, f, pairs, walls, grains, m, inertia,
                              state.neighbors.idx, dt)
    assert int(err) == int(ref_err) == 0
    # past the critical step both flag the same instability
    big = 8.0 * dyn.critical_time_step(grains, mat)
    _, err_big = kernel.ratio_and_error(state.position, state.velocity, k, grains.active, big)
    ref_big = dyn._error_bits(state.position, state.velocity, f, pairs, walls, grains, m, inertia,
                              state.neighbors.idx, big)
    assert int(err_big) == int(ref_big) and int(err_big) & GrainError.UNSTABLE_TIMESTEP


def test_nonfinite_values_are_flagged_by_the_one_sum():
    # x·0 is NaN for x = ±inf or NaN: the single sum of ratio_and_error sees any of them,
    # in positions, velocities or forces, and nothing when all are finite.
    n = 4
    zero = jnp.zeros((n, 2))
    forces = kernel.StepForces(force=zero, torque=jnp.zeros(n), pair_history=jnp.zeros((n, 1)),
                               wall_history=zero, w2_max=jnp.asarray(0.0), too_deep=jnp.asarray(False),
                               contact_force_sum=jnp.asarray(0.0), n_contacts=jnp.asarray(0.0))
    active = jnp.ones(n, bool)
    check = jax.jit(lambda x, v, f: kernel.ratio_and_error(x, v, forces._replace(force=f), active, 1e-7)[1])
    assert int(check(zero, zero, zero)) == 0
    for bad in (jnp.inf, -jnp.inf, jnp.nan):
        for which in range(3):
            args = [zero, zero, zero]
            args[which] = zero.at[2, 1].set(bad)
            assert int(check(*args)) & GrainError.NONFINITE

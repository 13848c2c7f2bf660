"""The relaxed equilibrium as a root of the force balance, and its implicit derivative.

What is differentiated (jwet/sensitivity/equilibrium.py, docs/sensitivity.md): the
incremental equilibrium about a DEM-relaxed reference at fixed contact set and frozen
stick/slip status. Checks:

* the frozen-history force balance at the reference is jwet's DEM force (same law);
* Newton polishes the DEM state (ratio 1e-7) to a root at round-off (ratio < 1e-11);
* (slow: ~150 s on the shared 2 cores, mostly compilation) the implicit derivative (custom_root, Eq. 1) of x*, φ, P, τ_max in (G, μ) equals central
  finite differences of the root. The root is smooth in (G, μ) at a fixed contact set, so
  the FD error is truncation O(h²) ~ 1e-8 plus the round-off of the root over h (h = 1e-4 G,
  1e-3 μ: dφ/dμ is small, 3e-6, and φ carries ~1e-15 of root noise): tolerance 1e-5
  relative to the largest entry; reverse mode (grad) equals forward mode to 1e-9 (slow);
* (slow) the implicit derivative equals the derivative unrolled through 3000 steps of
  jwet's own DEM (velocity Verlet, Hertz–Mindlin with its history and Coulomb clip) with a
  viscous velocity damping, to 1e-4 (measured 7.8e-6: the DEM state's own imbalance);
  GMRES equals the dense solve; vmap over parameter sets equals the loop.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.sensitivity import equilibrium as eq


def _with(prm, g, mu):
    return eq.EquilibriumParams(prm.material.replace(shear_modulus=g, friction=mu), prm.external_force, prm.radius)


def test_reference_has_sliding_and_sticking_contacts(mini_loaded):
    lp, ref, prm, mat, _ = mini_loaded
    n_contact = int(ref.pair_contact.sum()) // 2 + int(ref.wall_contact.sum())
    n_slide = int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum())
    assert n_contact > 150 and 0 < n_slide < n_contact


def test_force_balance_mirrors_the_dem_law(mini_loaded):
    """At the reference (Δq = 0) the frozen-history forces are those of dynamics.evaluate."""
    lp, ref, prm, mat, _ = mini_loaded
    s = lp.state
    force, torque, _, _ = dyn.evaluate(lp.dem, s.position, 0 * s.velocity, 0 * s.spin, s.pair_history,
                                       s.wall_history, s.neighbors, lp.grains, mat, 0.0, lp.load)
    fx, ft = eq.force_balance((s.position, jnp.zeros(s.position.shape[0])), ref, prm)
    scale = float(jnp.max(jnp.abs(lp.load)))
    assert float(jnp.max(jnp.abs(fx - force))) < 1e-12 * scale
    r_bar = float(jnp.mean(lp.grains.radius))
    assert float(jnp.max(jnp.abs(ft * r_bar - torque))) < 1e-12 * scale * r_bar


@pytest.mark.slow
def test_implicit_derivative_matches_finite_differences(mini_loaded):
    lp, ref, prm, mat, window = mini_loaded
    g0, mu0 = float(mat.shear_modulus), float(mat.friction)

    def outcome(g, mu):
        p = _with(prm, g, mu)
        q = eq.equilibrium(ref, p)
        m = eq.pack_measures(q, ref, p, window)
        return jnp.concatenate([q[0].ravel(), jnp.stack([m.phi, m.pressure, m.tau_max])]), eq.residual_ratio(q, ref, p)

    # one compilation: the jvp also returns the primal, which the finite differences use
    f = jax.jit(lambda g, mu, tg, tm: jax.jvp(outcome, (g, mu), (tg, tm)))
    (y0, ratio), _ = f(g0, mu0, 0.0, 0.0)
    assert float(ratio) < 1e-11
    for k, h in enumerate((1e-4 * g0, 1e-3 * mu0)):
        t = (1.0, 0.0) if k == 0 else (0.0, 1.0)
        _, (d, _) = f(g0, mu0, *t)
        (plus, _), _ = f(g0 + t[0] * h, mu0 + t[1] * h, 0.0, 0.0)
        (minus, _), _ = f(g0 - t[0] * h, mu0 - t[1] * h, 0.0, 0.0)
        fd = (plus - minus) / (2 * h)
        # positions and the three measures, each block against its own scale
        for sl in (slice(0, -3), slice(-3, -2), slice(-2, -1), slice(-1, None)):
            scale = float(jnp.max(jnp.abs(fd[sl])))
            assert scale > 0
            assert float(jnp.max(jnp.abs(d[sl] - fd[sl]))) < 1e-5 * scale, (k, sl)


@pytest.mark.slow
def test_reverse_mode_equals_forward_mode(mini_loaded):
    lp, ref, prm, mat, window = mini_loaded
    g0, mu0 = float(mat.shear_modulus), float(mat.friction)

    def pressure(g, mu):
        return eq.relaxed_measures(ref, _with(prm, g, mu), window).pressure

    gp = jax.jit(jax.grad(pressure, argnums=(0, 1)))(g0, mu0)
    jf = jax.jit(jax.jacfwd(pressure, argnums=(0, 1)))(g0, mu0)
    assert float(gp[0]) == pytest.approx(float(jf[0]), rel=1e-9)
    assert float(gp[1]) == pytest.approx(float(jf[1]), rel=1e-9)


@pytest.mark.slow
def test_implicit_derivative_matches_unrolled_dem(mini_loaded):
    """Unrolled through jwet's DEM from the relaxed state at the relaxation's own μ (every
    contact strictly inside the cone, so the stick/slip status cannot change): dx*/dG to
    1e-4, and dx*/dμ is zero in both (no contact on the cone). With the reference at the
    lowered μ the 4 contacts put on the cone stick again as the DEM re-balances (measured:
    none slides at the end), so there the DEM's derivative differs (by 23 %) from the
    frozen-status one: the status is part of what is differentiated (docs/sensitivity.md).
    Cundall's local damping cannot be unrolled: its tangent, −α sign(F) sign(v) dF with
    sign(v) flipping at rest, grew to 1e27 over 2000 steps; a viscous velocity damping is
    used for the unrolled run instead (same equilibrium)."""
    lp, _, _, _, _ = mini_loaded
    mat = lp.material
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    assert int(ref.pair_sliding.sum()) == 0 and int(ref.wall_sliding.sum()) == 0
    prm = eq.params_from(mat, lp.grains, lp.load)
    g0, mu0 = float(mat.shear_modulus), float(mat.friction)
    dt = dyn.default_time_step(lp.grains, mat)
    m0 = mat.replace(local_damping=jnp.asarray(0.0))
    damping, n_steps = 0.02, 3000

    def unrolled(g, mu):
        def body(_, s):
            s = dyn.step(lp.dem, s, lp.grains, m0.replace(shear_modulus=g, friction=mu), dt, lp.load)
            return s.replace(velocity=(1 - damping) * s.velocity, spin=(1 - damping) * s.spin)
        return jax.lax.fori_loop(0, n_steps, body, lp.state).position

    def implicit(g, mu):
        return eq.equilibrium(ref, _with(prm, g, mu))[0]

    f_imp = jax.jit(lambda g, mu, tg, tm: jax.jvp(implicit, (g, mu), (tg, tm))[1])
    f_unr = jax.jit(lambda g, mu, tg, tm: jax.jvp(unrolled, (g, mu), (tg, tm))[1])
    d_imp, d_unr = f_imp(g0, mu0, 1.0, 0.0), f_unr(g0, mu0, 1.0, 0.0)
    scale = float(jnp.max(jnp.abs(d_imp)))
    assert scale > 0
    assert float(jnp.max(jnp.abs(d_unr - d_imp))) < 1e-4 * scale
    m_imp, m_unr = f_imp(g0, mu0, 0.0, 1.0), f_unr(g0, mu0, 0.0, 1.0)
    assert float(jnp.max(jnp.abs(m_imp))) == 0.0
    assert float(jnp.max(jnp.abs(m_unr))) * mu0 < 1e-4 * scale * g0


@pytest.mark.slow
def test_gmres_and_vmap(mini_loaded):
    lp, ref, prm, mat, window = mini_loaded
    g0, mu0 = float(mat.shear_modulus), float(mat.friction)

    # forward mode: with GMRES as the tangent solve, reverse mode would transpose JAX's gmres
    # inside custom_root, which jax 0.10.1 does not implement (NotImplementedError)
    def dphi(g, mu, solver):
        return jax.jvp(lambda gg: eq.relaxed_measures(ref, _with(prm, gg, mu), window, solver=solver).pressure,
                       (g,), (1.0,))[1]

    dense = jax.jit(lambda g, mu: dphi(g, mu, "dense"))
    gm = jax.jit(lambda g, mu: dphi(g, mu, "gmres"))
    assert float(gm(g0, mu0)) == pytest.approx(float(dense(g0, mu0)), rel=1e-6)
    gs = jnp.array([0.9, 1.0, 1.1]) * g0
    mus = jnp.array([mu0, 1.05 * mu0, 0.95 * mu0])
    batched = jax.jit(jax.vmap(lambda g, mu: dphi(g, mu, "dense")))(gs, mus)
    seq = np.array([float(dense(g, mu)) for g, mu in zip(gs, mus)])
    np.testing.assert_allclose(np.asarray(batched), seq, rtol=1e-10)


@pytest.mark.slow
def test_newton_krylov_root_equals_dense_root(mini_loaded):
    """newton_solver="gmres" (matrix-free, block-Jacobi preconditioned by default: what scales
    past the small scene) finds the dense Newton's root and, with the GMRES tangent solve, its
    derivative. Both solves are Tikhonov-shifted/min-norm only in the floppy directions (rattlers), so the roots agree
    where the pack is stiff: centres to 1e-9 of the mean radius (the GMRES tolerance 1e-12
    on a stiffness spread over ~1e3), the residual ratio of the Krylov root below 1e-10,
    and dP/dG to 1e-6 relative (as GMRES against dense tangents in test_gmres_and_vmap)."""
    lp, ref, prm, mat, window = mini_loaded
    g0, mu0 = float(mat.shear_modulus), float(mat.friction)

    def run(solver):
        def f(g):
            p = _with(prm, g, mu0)
            q = eq.equilibrium(ref, p, newton_steps=6, solver=solver, newton_solver=solver)
            return q[0], eq.pack_measures(q, ref, p, window).pressure, eq.residual_ratio(q, ref, p)
        (x, pr, ratio), (_, dp, _) = jax.jit(lambda g: jax.jvp(f, (g,), (1.0,)))(g0)
        return x, float(dp), float(ratio)

    xd, dpd, _ = run("dense")
    xg, dpg, ratio_g = run("gmres")
    r_bar = float(jnp.mean(lp.grains.radius))
    assert float(jnp.max(jnp.abs(xg - xd))) < 1e-9 * r_bar
    assert ratio_g < 1e-10
    assert dpg == pytest.approx(dpd, rel=1e-6)

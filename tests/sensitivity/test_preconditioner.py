"""The block-Jacobi preconditioner of the matrix-free (GMRES) equilibrium solves.

Checks (jwet/sensitivity/equilibrium.py: diagonal_blocks, _krylov; docs/sensitivity.md §4.1):

* the 3 × 3 diagonal blocks from three jvps of the force balance with the neighbours held
  fixed are the diagonal blocks of the dense Jacobian (same arithmetic, so to round-off:
  1e-14 of the largest entry);
* on the mini pack's stiffness system at the reference (279 unknowns; condition number
  ~5e5, measured), right-preconditioned GMRES reaches the requested relative residual
  (1e-12; checked < 1e-11 against the dense matrix, the true residual being recomputed in
  float64 from a solution of magnitude ~‖y‖/λ_min) and agrees with the dense solve to
  1e-8 of the solution's size (condition number × 1e-12 tolerance, ~5e-7 at worst, is the
  bound; measured 1e-10 typical).
"""

import jax
import jax.numpy as jnp
import numpy as np

from jwet.sensitivity import equilibrium as eq


def _at_reference(ref, prm):
    n = ref.position.shape[0]
    z0 = eq._flat((ref.position, jnp.zeros(n, ref.position.dtype)))

    def f(z):
        fx, ft = eq.force_balance(eq._unflat(z, n), ref, prm)
        return jnp.concatenate([fx.ravel(), ft])
    return n, z0, f


def test_diagonal_blocks_are_the_jacobian_blocks(mini_loaded):
    _, ref, prm, _, _ = mini_loaded
    n, z0, f = _at_reference(ref, prm)
    jac = np.asarray(jax.jit(jax.jacfwd(f))(z0))
    blocks = np.asarray(jax.jit(lambda z: eq.diagonal_blocks(z, ref, prm))(z0))
    idx = np.stack([2 * np.arange(n), 2 * np.arange(n) + 1, 2 * n + np.arange(n)], axis=1)
    dense_blocks = jac[idx[:, :, None], idx[:, None, :]]
    assert np.abs(dense_blocks).max() > 0
    assert np.abs(blocks - dense_blocks).max() < 1e-14 * np.abs(jac).max()


def test_block_jacobi_gmres_solves_the_stiffness_system(mini_loaded):
    _, ref, prm, _, _ = mini_loaded
    n, z0, f = _at_reference(ref, prm)
    # a right-hand side with every grain loaded: the reference imbalance plus the load's pattern
    y = jax.jit(f)(z0) + jnp.concatenate([jnp.asarray(prm.external_force).ravel(), jnp.zeros(n)])
    jac = np.asarray(jax.jit(jax.jacfwd(f))(z0))

    @jax.jit
    def solve(y):
        blocks = eq.diagonal_blocks(z0, ref, prm)
        return eq._krylov(lambda v: jax.jvp(f, (z0,), (v,))[1], y, blocks)

    z = np.asarray(solve(y))
    shift = eq.SHIFT_PRECONDITIONED * np.abs(np.diag(jac)).max()
    a = jac - shift * np.eye(3 * n)
    y = np.asarray(y)
    assert np.linalg.norm(a @ z - y) < 1e-11 * np.linalg.norm(y)
    z_dense = np.linalg.solve(a, y)
    assert np.abs(z - z_dense).max() < 1e-8 * np.abs(z_dense).max()

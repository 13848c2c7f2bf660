"""Sparse direct solve of a padded symmetric system inside ``jit``: KLU through klujax.

KLU (Davis & Palamadai Natarajan, ACM TOMS 37, 36, 2010; SuiteSparse) factorises a sparse
matrix A = P L U Q after a block-triangular form and an AMD ordering; klujax runs its
analysis, numeric factorisation and triangular solves as XLA custom calls on CPU, in
float64, batched over matrices that share one sparsity pattern.

Assembly. The circuit's matrix arrives as coordinate entries on padded lanes: one
off-diagonal entry per lane (row r_e, column c_e, value v_e) and one diagonal entry per
node. KLU wants every (row, column) once, and padded lanes (self-loops, out-of-range ids,
parallel lanes) break that. :func:`assemble` sorts the lanes by key r·n + c, sums the
values of equal keys into the first of them, and moves every other lane (a repeat or an
invalid lane, value 0) into a block of D dummy unknowns n … n+D−1 appended to the system,
at strictly upper-triangular positions (n+i, n+j), i < j, of that block, whose diagonal is
the identity. The dummy block is triangular, so KLU's block-triangular form splits it into
D 1×1 blocks (no fill, no pivoting), its unknowns solve to 0 (zero right-hand side), and
the n × n leading block is exactly the assembled matrix. D is static: the smallest with
D(D−1)/2 ≥ the number of lanes. The pattern depends on the lane ids only, never on the
values, so members of a ``vmap`` that share the lane ids share one pattern (klujax batches
their factorisations); members whose ids differ are solved one after the other
(``lax.map``, :func:`solve_sparse`'s batching rule).

The pattern is analysed by KLU in the same call as the factorisation: measured at the
paper scene (13 240 nodes, benchmarks/flow_solve.py) the analysis is about a fifth of a
solve, and the circuit's pattern changes with the front at every step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import klujax


@functools.lru_cache(maxsize=None)
def _dummy_block(n_lanes: int):
    """(D, i, j): D dummy unknowns and ``n_lanes`` strictly upper-triangular positions."""
    d = 2
    while d * (d - 1) // 2 < max(n_lanes, 1):
        d += 1
    iu, ju = np.triu_indices(d, 1)
    return d, iu[:n_lanes].astype(np.int32), ju[:n_lanes].astype(np.int32)


def n_dummy(n_lanes: int) -> int:
    """D, the dummy unknowns :func:`assemble` appends for ``n_lanes`` off-diagonal lanes."""
    return _dummy_block(int(n_lanes))[0]


def assemble(rows, cols, values, diagonal):
    """Coordinate entries (Ai, Aj, Ax) of the (n + D) system with unique positions.

    Args:
      rows, cols: (M,) int lane ids (off-diagonal entries; a lane with r = c or an id
        outside [0, n) is dropped, its value ignored).
      values: (M,) their values (equal (r, c) are summed).
      diagonal: (n,) the diagonal (kept as it is; a node with no lane needs a nonzero).
    Returns:
      (Ai, Aj, Ax): (M + n + D,) int32, int32, float.
    """
    n = diagonal.shape[0]
    m = rows.shape[0]
    d, iu, ju = _dummy_block(m)
    r = rows.astype(jnp.int64)
    c = cols.astype(jnp.int64)
    valid = (r != c) & (r >= 0) & (r < n) & (c >= 0) & (c < n)
    big = jnp.int64(n) * n
    ids = jnp.arange(n, dtype=jnp.int64)
    # column-major keys (KLU's fill-reducing ordering, hence its speed, depends on the
    # order of the entries: sorted columns factorise about twice as fast here)
    key = jnp.concatenate([jnp.where(valid, c * n + r, big), ids * n + ids])
    val_in = jnp.concatenate([jnp.where(valid, values, 0.0), diagonal])
    order = jnp.argsort(key)
    ks = key[order]
    vs = val_in[order]
    real = ks < big
    first = real & jnp.concatenate([jnp.ones(1, bool), ks[1:] != ks[:-1]])
    mm = m + n
    group = jnp.clip(jnp.cumsum(first) - 1, 0, mm - 1)
    summed = jax.ops.segment_sum(jnp.where(real, vs, 0.0), group, num_segments=mm)
    val = jnp.where(first, summed[group], 0.0)
    k = jnp.clip(jnp.cumsum(~first) - 1, 0, m - 1)    # rank among the moved lanes
    ai = jnp.where(first, ks % n, n + jnp.asarray(iu)[k]).astype(jnp.int32)
    aj = jnp.where(first, ks // n, n + jnp.asarray(ju)[k]).astype(jnp.int32)
    dummy = jnp.arange(n, n + d, dtype=jnp.int32)
    ax = jnp.concatenate([val, jnp.ones(d, diagonal.dtype)])
    return jnp.concatenate([ai, dummy]), jnp.concatenate([aj, dummy]), ax


@jax.custom_batching.custom_vmap
def _klu_solve(ai, aj, ax, b):
    return klujax.solve(ai, aj, ax, b)


@_klu_solve.def_vmap
def _klu_solve_vmap(axis_size, in_batched, ai, aj, ax, b):
    bi, bj, bx, bb = in_batched
    bcast = lambda x, f: x if f else jnp.broadcast_to(x, (axis_size,) + x.shape)  # noqa: E731
    if not (bi or bj):
        # one pattern: klujax factorises the members' matrices in one call
        x = klujax.solve(ai, aj, bcast(ax, bx), bcast(b, bb)[:, :, None])
        return x[:, :, 0], True
    out = jax.lax.map(lambda t: _klu_solve(*t), (bcast(ai, bi), bcast(aj, bj), bcast(ax, bx), bcast(b, bb)))
    return out, True


def solve_sparse(rows, cols, values, diagonal, rhs):
    """x of A x = rhs, A the (n × n) matrix of :func:`assemble`'s entries (forward only).

    Not differentiable itself: callers wrap it in ``lax.custom_linear_solve`` (implicit
    differentiation with the same operator). Under ``vmap`` see the module docstring.
    """
    n = diagonal.shape[0]
    ai, aj, ax = assemble(rows, cols, values, diagonal)
    d = ai.shape[0] - n - rows.shape[0]                # the dummy unknowns D
    b = jnp.concatenate([rhs, jnp.zeros(d, rhs.dtype)])
    return _klu_solve(ai, aj, ax, b)[:n]

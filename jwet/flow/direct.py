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

Pattern once, values per solve. Everything that depends on the lane ids only — the sort,
the groups of repeated lanes, the dummy positions and KLU's symbolic analysis (block
triangular form, AMD ordering) — is a :class:`Pattern`, built once by :func:`pattern` and
reused by every :func:`solve_sparse` on the same ids: the dynamics builds one per step (its
circuit's lanes are fixed between events, only the values change with Δt and pinning), so
a solve is a gather, a segment sum, KLU's numeric factorisation and its triangular solves.
The symbolic handle lives in XLA buffers as an integer (klujax frees it with its owner).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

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


class Pattern(NamedTuple):
    """What :func:`assemble` and KLU need of the lane ids (a pytree of arrays; jittable).

    order: (M + n,) the sort of the keys (lanes, then the diagonal); real: (M + n,) bool,
    sorted entries of a valid lane or the diagonal; first: (M + n,) bool, the first of
    each group of equal keys; group: (M + n,) its group; ai, aj: (M + n + D,) int32 the
    unique positions (dummies included); symbolic: () uint64, KLU's analysis of (ai, aj)."""

    order: jax.Array
    real: jax.Array
    first: jax.Array
    group: jax.Array
    ai: jax.Array
    aj: jax.Array
    symbolic: jax.Array


def _positions(rows, cols, n):
    """(order, real, first, group, ai, aj) of the lanes: see :func:`assemble`."""
    m = rows.shape[0]
    d, iu, ju = _dummy_block(m)
    # int32 keys where r·n + c and the sentinel n² fit (n ≤ 46 340; XLA's CPU sort of the
    # paper circuit's 95 000 keys is ~1.45× faster than with int64 keys)
    kt = jnp.int32 if n * n + n < 2 ** 31 else jnp.int64
    r = rows.astype(kt)
    c = cols.astype(kt)
    valid = (r != c) & (r >= 0) & (r < n) & (c >= 0) & (c < n)
    big = jnp.asarray(n * n, kt)
    ids = jnp.arange(n, dtype=kt)
    # column-major keys (KLU's fill-reducing ordering, hence its speed, depends on the
    # order of the entries: sorted columns factorise about twice as fast here)
    key = jnp.concatenate([jnp.where(valid, c * n + r, big), ids * n + ids])
    order = jnp.argsort(key)
    ks = key[order]
    real = ks < big
    first = real & jnp.concatenate([jnp.ones(1, bool), ks[1:] != ks[:-1]])
    mm = m + n
    group = jnp.clip(jnp.cumsum(first) - 1, 0, mm - 1)
    k = jnp.clip(jnp.cumsum(~first) - 1, 0, m - 1)    # rank among the moved lanes
    ai = jnp.where(first, ks % n, n + jnp.asarray(iu)[k]).astype(jnp.int32)
    aj = jnp.where(first, ks // n, n + jnp.asarray(ju)[k]).astype(jnp.int32)
    dummy = jnp.arange(n, n + d, dtype=jnp.int32)
    return (order.astype(jnp.int32), real, first, group.astype(jnp.int32), jnp.concatenate([ai, dummy]),
            jnp.concatenate([aj, dummy]))


def _values(order, real, first, group, values, diagonal):
    """Ax of the (n + D) system for the lanes' values (a gather and a sorted segment sum)."""
    n = diagonal.shape[0]
    mm = order.shape[0]
    d = n_dummy(mm - n)
    vs = jnp.concatenate([values, diagonal])[order]
    summed = jax.ops.segment_sum(jnp.where(real, vs, 0.0), group, num_segments=mm, indices_are_sorted=True)
    val = jnp.where(first, summed[group], 0.0)
    return jnp.concatenate([val, jnp.ones(d, diagonal.dtype)])


def _masked(rows, cols, values, n):
    """The lane values with invalid lanes (self-loops, ids out of range) set to 0."""
    valid = (rows != cols) & (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
    return jnp.where(valid, values, 0.0)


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
    order, real, first, group, ai, aj = _positions(rows, cols, n)
    return ai, aj, _values(order, real, first, group, _masked(rows, cols, values, n), diagonal)


@functools.lru_cache(maxsize=None)
def _symbolic_fn(n_col: int):
    """KLU's analysis of a pattern of ``n_col`` unknowns; under ``vmap`` one per member."""

    @jax.custom_batching.custom_vmap
    def analyse(ai, aj):
        return klujax.analyze(ai, aj, n_col)

    @analyse.def_vmap
    def _analyse_vmap(axis_size, in_batched, ai, aj):
        bi, bj = in_batched
        if not (bi or bj):
            return analyse(ai, aj), False
        ai = ai if bi else jnp.broadcast_to(ai, (axis_size,) + ai.shape)
        aj = aj if bj else jnp.broadcast_to(aj, (axis_size,) + aj.shape)
        return jax.lax.map(lambda t: analyse(*t), (ai, aj)), True

    return analyse


def pattern(rows, cols, n: int) -> Pattern:
    """The :class:`Pattern` of the lanes (rows, cols) on ``n`` nodes: the sort and KLU's
    symbolic analysis, once per topology (the values may change, the ids may not)."""
    order, real, first, group, ai, aj = _positions(rows, cols, n)
    sym = _symbolic_fn(n + n_dummy(rows.shape[0]))(ai, aj)
    return Pattern(order=order, real=real, first=first, group=group, ai=ai, aj=aj, symbolic=sym)


def _bind_solve(ai, aj, ax, b, sym):
    """KLU numeric factorisation + solve with a kept analysis; ax (L, nnz), b (L, n) for L
    matrices of one pattern. The entries are already unique (no re-sort, unlike
    ``klujax.solve_with_symbol``)."""
    x = klujax.solve_with_symbol_f64.bind(ai, aj, ax.astype(jnp.float64), b.astype(jnp.float64)[:, :, None],
                                          sym.astype(jnp.uint64))
    return x.reshape(b.shape)


@jax.custom_batching.custom_vmap
def _klu_solve(ai, aj, ax, b, sym):
    return _bind_solve(ai, aj, ax[None], b[None], sym)[0]


@_klu_solve.def_vmap
def _klu_solve_vmap(axis_size, in_batched, ai, aj, ax, b, sym):
    bi, bj, bx, bb, bs = in_batched
    bcast = lambda x, f: x if f else jnp.broadcast_to(x, (axis_size,) + x.shape)  # noqa: E731
    if not (bi or bj or bs):
        # one pattern: KLU factorises the members' matrices in one call
        return _bind_solve(ai, aj, bcast(ax, bx), bcast(b, bb), sym), True
    out = jax.lax.map(lambda t: _klu_solve(*t),
                      (bcast(ai, bi), bcast(aj, bj), bcast(ax, bx), bcast(b, bb), bcast(sym, bs)))
    return out, True


def solve_sparse(rows, cols, values, diagonal, rhs, pat: Pattern | None = None):
    """x of A x = rhs, A the (n × n) matrix of :func:`assemble`'s entries (forward only).

    ``pat``: the :class:`Pattern` of (rows, cols) on n = len(diagonal) nodes, kept from an
    earlier call on the same ids (None: built here). Not differentiable itself: callers
    wrap it in ``lax.custom_linear_solve`` (implicit differentiation with the same
    operator). Under ``vmap`` see the module docstring.
    """
    n = diagonal.shape[0]
    if pat is None:
        pat = pattern(rows, cols, n)
    ax = _values(pat.order, pat.real, pat.first, pat.group, _masked(rows, cols, values, n), diagonal)
    d = pat.ai.shape[0] - n - rows.shape[0]                # the dummy unknowns D
    b = jnp.concatenate([rhs, jnp.zeros(d, rhs.dtype)])
    return _klu_solve(pat.ai, pat.aj, ax, b, pat.symbolic)[:n]


class Subspace(NamedTuple):
    """A Krylov basis of the Schur complement M = Eᵀ A⁻¹ E of a kept factor (:func:`solve_with_subspace`).

    solves: (m, n) Z = A⁻¹ E U, the solves of the basis vectors; projected: (m, m) T = Uᵀ M U
    (symmetric); start_norm: () ‖s‖ of the start vector s = Eᵀ x − c (U's first row is s/‖s‖).
    Rows past a breakdown (the Krylov space is invariant) are zero."""

    solves: jax.Array
    projected: jax.Array
    start_norm: jax.Array


def solve_with_subspace(rows, cols, values, diagonal, rhs, pat: Pattern, plus, minus, weight, offset,
                        dim: int):
    """x of A x = rhs (as :func:`solve_sparse`) and the :class:`Subspace` of ``dim`` Lanczos
    steps on M = Eᵀ A⁻¹ E from s = Eᵀ x − ``offset``, from one numeric factorisation.

    E (n × K) has column k = weight_k (e_plus_k − e_minus_k) (weight 0: an unused column).
    Each Lanczos step is one solve with the kept factor (KLU's triangular solves, no new
    factorisation); the factor is freed before returning. Forward only (no gradients).
    Under ``vmap`` the members are solved one after the other (``lax.map``)."""
    n = diagonal.shape[0]
    ax = _values(pat.order, pat.real, pat.first, pat.group, _masked(rows, cols, values, n), diagonal)
    d = pat.ai.shape[0] - n - rows.shape[0]
    b = jnp.concatenate([rhs, jnp.zeros(d, rhs.dtype)])
    x, z, t, s_norm = _subspace_fn(int(dim), n)(pat.ai, pat.aj, ax, b, pat.symbolic, plus, minus, weight, offset)
    return x, Subspace(solves=z, projected=t, start_norm=s_norm)


@functools.lru_cache(maxsize=None)
def _subspace_fn(dim: int, n: int):
    """The factorise-solve-Lanczos region of :func:`solve_with_subspace` (one numeric handle,
    allocated and freed inside); batched by ``lax.map`` (the handle is per member)."""

    @jax.custom_batching.custom_vmap
    def region(ai, aj, ax, b, sym, plus, minus, weight, offset):
        sym = sym.astype(jnp.uint64)
        num = klujax.factor(ai, aj, ax.astype(jnp.float64), sym)
        n_all = b.shape[0]

        def apply_inv(r):
            r = jnp.concatenate([r, jnp.zeros(n_all - n, r.dtype)])
            return klujax.solve_with_numeric(num, r[:, None], sym)[:n, 0]

        x_all = klujax.solve_with_numeric(num, b.astype(jnp.float64)[:, None], sym)[:, 0]
        x = x_all[:n]

        def e_apply(u):
            wu = weight * u
            return jnp.zeros(n, u.dtype).at[plus].add(wu).at[minus].add(-wu)

        def et_apply(z):
            return weight * (z[plus] - z[minus])

        start = et_apply(x) - offset
        s_norm = jnp.linalg.norm(start)
        u0 = jnp.where(s_norm > 0, start / jnp.where(s_norm > 0, s_norm, 1.0), 0.0)
        k_cols = start.shape[0]

        def step(k, c):
            u_all, z_all, y_all, u = c
            z = apply_inv(e_apply(u))
            y = et_apply(z)
            u_all = u_all.at[k].set(u)
            z_all = z_all.at[k].set(z)
            y_all = y_all.at[k].set(y)
            r = y - u_all.T @ (u_all @ y)
            r = r - u_all.T @ (u_all @ r)
            beta = jnp.linalg.norm(r)
            ok = beta > 1e-12 * jnp.linalg.norm(y)
            u_next = jnp.where(ok, r / jnp.where(ok, beta, 1.0), 0.0)
            return u_all, z_all, y_all, u_next

        init = (jnp.zeros((dim, k_cols), x.dtype), jnp.zeros((dim, n), x.dtype), jnp.zeros((dim, k_cols), x.dtype),
                u0)
        u_all, z_all, y_all, _ = jax.lax.fori_loop(0, dim, step, init)
        t = u_all @ y_all.T
        t = 0.5 * (t + t.T)
        klujax.free_numeric(num, dependency=(x_all, z_all, y_all))     # kept: an effect
        return x, z_all, t, s_norm

    @region.def_vmap
    def _region_vmap(axis_size, in_batched, *args):
        bcast = lambda x, f: x if f else jnp.broadcast_to(x, (axis_size,) + x.shape)  # noqa: E731
        out = jax.lax.map(lambda a: region(*a), tuple(bcast(x, f) for x, f in zip(args, in_batched)))
        return out, (True, True, True, True)

    return region

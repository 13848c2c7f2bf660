"""The pressure solve on a padded pore network: the circuit of the moving-capacitor model.

Primkulov et al., J. Fluid Mech. 875 R4 (2019); docs/model.md §R5.4. Nodes are the pores
``0 … P−1``, one inlet node ``P`` (the port, which takes the flux Q) and one outlet node
``P+1`` (the rim, Dirichlet p = 0). A throat t joins nodes a = conns[t, 0] and
b = conns[t, 1] with conductance g_t ≥ 0 [m³/(Pa·s)] and may carry a pressure jump J_t
[Pa] (the battery and capacitor of a meniscus, oriented a → b). Its flux, a → b, is

    q_t = g_t (p_a − p_b − J_t)                                                     (1)

and mass balance at every node a other than the outlet is

    Σ_{t ∋ a} ± q_t = S_a      (+ where a is the first end of t, − where it is the second)  (2)

with S_a the net source [m³/s] (Q at the inlet; −dV_a/dt where grains move the pore
walls). In matrix form L p = S + Bᵀ(g J): L the graph Laplacian of the conductances, and a
throat a → b holding a jump J adds +gJ to a's right-hand side and −gJ to b's.

Nodes outside the solve. With the outlet as the only Dirichlet node, L restricted to the
nodes connected to the outlet (through active throats: masked in, g > 0, both ends
unmasked, not a self-loop) is symmetric positive definite. Every other node — a masked
node, a pore of a trapped or isolated component, the inlet when it is cut off — is left
out of the solve: its row and column become the identity with a zero right-hand side, so
the system stays SPD on the full padded vector and its pressure is set to
``fill_pressure`` (default 0). The returned ``solved`` mask says which nodes were solved.
An inlet not connected to the outlet (the singular case: Q has nowhere to go) sets
:data:`ERR_INLET_DISCONNECTED`; a nonzero source dropped on an unsolved node sets
:data:`ERR_DROPPED_SOURCE`. No garbage is returned in either case.

Solver. Conjugate gradients preconditioned by the diagonal of L (Jacobi; optionally the
additive two-level preconditioner D⁻¹ + R A_c⁻¹ Rᵀ over aggregates of nodes, e.g. a grid
of the cell from :func:`grid_aggregates`: 3.3 times fewer iterations at the paper
scene), matrix-free through ``segment_sum`` over the throats, in a ``lax.while_loop``
that stops when the recursive residual satisfies ‖r‖₂ ≤ rtol ‖b‖₂ (b the right-hand
side) or at an iteration cap. It is wrapped in ``lax.custom_linear_solve``, so
gradients (w.r.t. conductances, sources, jumps) come from one more solve with the same
operator (implicit differentiation), not from differentiating the iterations. A warm start
(``initial_guess``, e.g. the previous step's pressures) solves for the correction
L δ = b − L p₀ with the tolerance still relative to ‖b‖. The reported ``residual`` is the
true residual max_a |S_a + (jump terms)_a − (L p)_a| over the solved nodes [m³/s], i.e.
the largest mass-balance error of Eq. (2), recomputed after the iterations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.errors import describe_bits
from jwet.flow import direct as _direct
from jwet.flow.trapping import connected_components

# Error bits of PressureSolution.error (int32 bit field; 0 is healthy).
ERR_INLET_DISCONNECTED = 1   #: the inlet node is not connected to the outlet (singular system)
ERR_NOT_CONVERGED = 2        #: CG hit the iteration cap before the tolerance
ERR_NONFINITE = 4            #: a non-finite conductance, source, jump or result
ERR_DROPPED_SOURCE = 8       #: a nonzero source on a node outside the solve was ignored
ERR_BAD_CONDUCTANCE = 16     #: a negative conductance on an active lane (the lane was dropped)
ERR_DEGREE = 32              #: a solved node (not the inlet) has more than ``max_degree`` throats
ERR_FACTOR = 64              #: the direct solve's residual check failed (factorisation inaccurate)

ERROR_NAMES = {
    ERR_INLET_DISCONNECTED: "inlet not connected to the outlet (singular system)",
    ERR_NOT_CONVERGED: "conjugate gradients did not converge",
    ERR_NONFINITE: "non-finite input or result",
    ERR_DROPPED_SOURCE: "nonzero source on a node outside the solve (ignored)",
    ERR_BAD_CONDUCTANCE: "negative conductance (lane dropped)",
    ERR_DEGREE: "a node has more throats than the solver's max_degree (result not valid)",
    ERR_FACTOR: "the sparse direct factorisation failed its residual check (result not valid)",
}


def describe_error(code: int) -> str:
    """Human-readable list of the bits set in a solve error code ('ok' for 0)."""
    return describe_bits(code, ERROR_NAMES)


@dataclass(frozen=True)
class CircuitSpec:
    """Static node layout of the circuit: P pores, inlet node P, outlet node P+1.

    Frozen and hashable (a static argument of ``jit``). ``CircuitSpec.like(network_spec)``
    takes P from any object with ``max_pores`` (checking its inlet and outlet ids).
    """

    n_pores: int

    @property
    def inlet_node(self) -> int:
        return self.n_pores

    @property
    def outlet_node(self) -> int:
        return self.n_pores + 1

    @property
    def n_nodes(self) -> int:
        return self.n_pores + 2

    @classmethod
    def like(cls, spec) -> "CircuitSpec":
        out = cls(int(spec.max_pores))
        if (int(spec.inlet_node), int(spec.outlet_node)) != (out.inlet_node, out.outlet_node):
            raise ValueError("the network's inlet/outlet node ids are not P and P+1")
        return out


@dataclass(frozen=True)
class SolverOptions:
    """Static options of the pressure solve.

    Attributes:
      method: "direct" (sparse LU by KLU inside ``jit``, :mod:`jwet.flow.direct`), "cg"
        (the preconditioned conjugate gradients below), or "auto" (default: direct on CPU,
        CG on other backends, where no direct solver runs inside ``jit``). The options
        below apply to CG only, except that both paths report the same error bits.
      rtol: stop when ‖r‖₂ ≤ rtol ‖b‖₂ (recursive residual; b the right-hand side).
      max_iter: iteration cap (None: the number of nodes, the exact-arithmetic bound).
      n_coarse: number of aggregates of the two-level preconditioner (0: Jacobi only).
        Needs the ``aggregates`` argument of :func:`solve_pressure`.
      max_degree: K > 0 applies L by gathers from a per-node table of K neighbour slots
        (built once per solve, :func:`_gathered_laplacian`; the inlet's row, any degree,
        by one reduction), 3 times faster per product than the throat scatter on CPU;
        a solved node with more than K throats sets :data:`ERR_DEGREE`. 0: the scatter.
      subspace_dim: direct path, in the dynamics' breakpoint search: the Lanczos steps of
        the Δt model built with each solve's kept factor (:func:`solve_pressure_subspace`,
        :class:`jwet.flow.circuit.DtModel`); each is one more pair of triangular solves, no
        factorisation. 0: no model (the search's two-point prediction, as on CG). Not
        used by :func:`solve_pressure` itself.
    """

    rtol: float = 1e-12
    max_iter: int | None = None
    n_coarse: int = 0
    max_degree: int = 0
    method: str = "auto"
    subspace_dim: int = 8

    def __post_init__(self):
        if self.method not in ("auto", "direct", "cg"):
            raise ValueError(f"SolverOptions.method must be 'auto', 'direct' or 'cg', got {self.method!r}")
        if int(self.subspace_dim) < 0:
            raise ValueError(f"SolverOptions.subspace_dim must be >= 0, got {self.subspace_dim!r}")

    def resolved_method(self) -> str:
        """'direct' or 'cg': what ``method`` means on the default backend."""
        if self.method != "auto":
            return self.method
        return "direct" if jax.default_backend() == "cpu" else "cg"


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PressureSolution:
    """Result of :func:`solve_pressure` (SI units).

    Attributes:
      pressure: (n,) node pressures [Pa]; the outlet 0, unsolved nodes ``fill_pressure``.
      throat_flux: (T,) q_t = g_t (p_a − p_b − J_t) from conns[t, 0] to conns[t, 1]
        [m³/s], Eq. (1); 0 on inactive throats.
      solved: (n,) bool, the nodes in the solve (connected to the outlet; the outlet excluded).
      active_throats: (T,) bool, the throats in the operator.
      residual: () max mass-balance error over the solved nodes, Eq. (2) [m³/s].
      rhs_norm: () ‖b‖₂ of the right-hand side [m³/s] (the tolerance's reference).
      iterations: () int32 CG iterations.
      converged: () bool.
      error: () int32 bit field (:data:`ERR_INLET_DISCONNECTED`, ...).
    """

    pressure: jax.Array
    throat_flux: jax.Array
    solved: jax.Array
    active_throats: jax.Array
    residual: jax.Array
    rhs_norm: jax.Array
    iterations: jax.Array
    converged: jax.Array
    error: jax.Array

    def inlet_pressure(self, spec: CircuitSpec) -> jax.Array:
        return self.pressure[spec.inlet_node]


def _scatter(values_a, values_b, a, b, n):
    """Σ over throats of values_a into node a and values_b into node b, (n,)."""
    return jax.ops.segment_sum(jnp.concatenate([values_a, values_b]), jnp.concatenate([a, b]), num_segments=n)


def laplacian_apply(x, conns, conductance, n_nodes: int):
    """(L x)_a = Σ_{t ∋ a} g_t (x_a − x_other) for conductances g (0 on inactive lanes)."""
    a, b = conns[:, 0], conns[:, 1]
    q = conductance * (x[a] - x[b])
    return _scatter(q, -q, a, b, n_nodes)


def _gathered_laplacian(a, b, g, diag, free, hub, n_nodes: int, max_degree: int):
    """x ↦ L x on the solved nodes by gathers: (matvec, overflow).

    Each active throat a–b is two directed entries (a, b) and (b, a); the entries of the
    solved rows other than the hub (the inlet, whose row can hold every inlet throat) are
    sorted by row and put in the row's slots 0…K−1, so (L x)_i = d_i x_i − Σ_k w_ik x_c(ik)
    with no scatter in the product. The hub row is one masked reduction over the throats.
    ``overflow`` is True when some row needs more than K slots (then the product is wrong).
    """
    k = int(max_degree)
    row = jnp.concatenate([a, b])
    col = jnp.concatenate([b, a])
    w = jnp.concatenate([g, g])
    use = (w > 0) & free[row] & (row != hub)
    key = jnp.where(use, row, n_nodes)
    order = jnp.argsort(key, stable=True)
    key_s = key[order]
    rank = jnp.arange(key_s.shape[0]) - jnp.searchsorted(key_s, key_s, side="left")
    real = key_s < n_nodes
    overflow = jnp.any(real & (rank >= k))
    slot_row = jnp.where(real & (rank < k), key_s, n_nodes)          # out of range: dropped
    slot = jnp.clip(rank, 0, k - 1)
    cols = jnp.zeros((n_nodes, k), jnp.int32).at[slot_row, slot].set(col[order].astype(jnp.int32), mode="drop")
    wts = jnp.zeros((n_nodes, k), g.dtype).at[slot_row, slot].set(w[order], mode="drop")
    at_hub = (g > 0) & ((a == hub) | (b == hub))
    other = jnp.where(a == hub, b, a)

    def matvec(x):
        y = diag * x - jnp.sum(wts * x[cols], axis=1)
        y_hub = jnp.sum(jnp.where(at_hub, g * (x[hub] - x[other]), 0.0))
        return y.at[hub].set(y_hub)

    return matvec, overflow


def _pcg(matvec, b, precond, tol_ref, rtol, max_iter):
    """Preconditioned CG (``precond``: r ↦ M⁻¹r, SPD) from x = 0 until ‖r‖₂ ≤ rtol·tol_ref.

    Or until ``max_iter`` iterations.

    Returns x and (iterations, converged). Guards: a zero right-hand side returns 0 at
    once; a breakdown (p·Ap ≤ 0, impossible for the SPD operator unless round-off has
    already taken r to nothing) ends the loop without an update and is not "converged"
    unless the residual test holds.
    """
    tol = rtol * tol_ref
    x0 = jnp.zeros_like(b)
    z0 = precond(b)
    rz0 = jnp.vdot(b, z0)

    def cond(s):
        _, r, _, _, k, broke = s
        return (jnp.linalg.norm(r) > tol) & (k < max_iter) & ~broke

    def body(s):
        x, r, p, rz, k, _ = s
        ap = matvec(p)
        pap = jnp.vdot(p, ap)
        ok = pap > 0
        alpha = jnp.where(ok, rz / jnp.where(ok, pap, 1.0), 0.0)
        x = x + alpha * p
        r = r - alpha * ap
        z = precond(r)
        rz_new = jnp.vdot(r, z)
        beta = jnp.where(rz > 0, rz_new / jnp.where(rz > 0, rz, 1.0), 0.0)
        return x, r, z + beta * p, rz_new, k + 1, ~ok

    x, r, _, _, k, _ = jax.lax.while_loop(cond, body, (x0, b, z0, rz0, jnp.int32(0), jnp.bool_(False)))
    return x, (k, jnp.linalg.norm(r) <= tol)


def _two_level(dinv, g, a, b, free, aggregates, n_coarse):
    """Additive two-level preconditioner M⁻¹ = D⁻¹ + R A_c⁻¹ Rᵀ (r ↦ M⁻¹r).

    R is the piecewise-constant prolongation from ``n_coarse`` aggregates of the solved
    nodes (unsolved nodes belong to none), A_c = Rᵀ A R the coarse Laplacian, assembled
    densely from the throats (an edge inside one aggregate cancels; an edge to the outlet
    adds to its aggregate's diagonal) and factorised once by Cholesky. An aggregate with
    no solved node gets a unit diagonal. M⁻¹ is SPD, so CG stays valid; the coarse space
    carries the smooth, slowly converging error modes of the Jacobi-CG.
    """
    nc = int(n_coarse)
    agg = jnp.where(free, jnp.clip(aggregates, 0, nc - 1), nc).astype(jnp.int32)
    ia, ib = agg[a], agg[b]
    ac = jnp.zeros((nc + 1, nc + 1), g.dtype)
    ac = ac.at[ia, ia].add(g).at[ib, ib].add(g).at[ia, ib].add(-g).at[ib, ia].add(-g)[:nc, :nc]
    d = jnp.diagonal(ac)
    ac = ac + jnp.diag(jnp.where(d > 0, 0.0, 1.0))
    # The explicit inverse (once per solve) turns the per-iteration coarse solve into one
    # small dense mat-vec (faster on CPU than two triangular solves, at n_coarse ≲ 10³).
    inv = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(ac), True), jnp.eye(nc, dtype=ac.dtype))
    inv = 0.5 * (inv + inv.T)

    def precond(r):
        rc = jax.ops.segment_sum(r, agg, num_segments=nc + 1)[:nc]
        ec = inv @ rc
        return dinv * r + jnp.concatenate([ec, jnp.zeros(1, r.dtype)])[agg]

    return precond


def grid_aggregates(coords, n_side: int, extent: float):
    """(n,) aggregate ids for the two-level preconditioner: a square grid of ``n_side``² cells.

    Args:
      coords: (n, 2) node positions [m] (pores at their centres; the inlet at the cell
        centre; the outlet's value is irrelevant, it is never solved).
      n_side: cells per side (static); pass ``options.n_coarse = n_side**2``.
      extent: half-width of the square covered, centred on the origin [m] (e.g. R_out).
    """
    c = jnp.asarray(coords)
    h = 2.0 * extent / n_side
    ij = jnp.clip(jnp.floor((c + extent) / h).astype(jnp.int32), 0, n_side - 1)
    return ij[:, 0] * n_side + ij[:, 1]


def _lanes(conns, n):
    """The direct solve's off-diagonal lanes (rows, cols) of the throats: both directions."""
    conns = jnp.asarray(conns)
    a = jnp.clip(conns[:, 0], 0, n - 1)
    b = jnp.clip(conns[:, 1], 0, n - 1)
    return jnp.concatenate([a, b]), jnp.concatenate([b, a])


def direct_pattern(conns, spec: CircuitSpec) -> _direct.Pattern:
    """The direct solve's sparsity pattern of ``conns`` (:class:`jwet.flow.direct.Pattern`:
    the sort of the assembly and KLU's symbolic analysis), to pass as ``pattern`` to every
    :func:`solve_pressure` on the same ``conns`` (the conductances, masks and right-hand
    sides may change; a masked lane keeps its place with a zero value)."""
    rows, cols = _lanes(conns, spec.n_nodes)
    return _direct.pattern(rows, cols, spec.n_nodes)


@functools.partial(jax.jit, static_argnames=("spec", "options"))
def solve_pressure(conns, conductance, spec: CircuitSpec, *, throat_mask=None, node_mask=None, sources=None,
                   inlet_rate=0.0, jumps=None, initial_guess=None, fill_pressure=0.0, aggregates=None,
                   options: SolverOptions = SolverOptions(), pattern=None) -> PressureSolution:
    """Solve L p = S + Bᵀ(g J) on the nodes connected to the outlet, Eqs. (1)–(2).

    Jittable (``spec``, ``options`` static), vmappable over any array argument,
    differentiable w.r.t. ``conductance``, ``sources``, ``inlet_rate`` and ``jumps``
    (implicit differentiation through ``lax.custom_linear_solve``).

    Args:
      conns: (T, 2) int node ids (pores 0…P−1, inlet P, outlet P+1).
      conductance: (T,) g ≥ 0 [m³/(Pa·s)]; values on masked lanes are ignored.
      spec: :class:`CircuitSpec`.
      throat_mask: (T,) bool or None (all throats).
      node_mask: (n,) bool or None; masked nodes leave the solve (the outlet is always kept).
      sources: (n,) S [m³/s] or None; the outlet's entry is ignored.
      inlet_rate: Q [m³/s] added to the inlet node's source.
      jumps: (T,) J [Pa] carried by each throat a → b, or None.
      initial_guess: (n,) pressures to start from (warm start), or None.
      fill_pressure: the pressure given to unsolved nodes [Pa].
      aggregates: (n,) int aggregate id in [0, options.n_coarse) of each node, for the
        two-level preconditioner (e.g. :func:`grid_aggregates`), or None (Jacobi).
      options: :class:`SolverOptions`.
      pattern: for the direct path, :func:`direct_pattern` of the same ``conns``, kept
        from an earlier call (the sort and KLU's analysis are then not redone); None:
        built in this call. Ignored by CG.
    Returns:
      :class:`PressureSolution`.
    """
    return _solve(conns, conductance, spec, throat_mask, node_mask, sources, inlet_rate, jumps, initial_guess,
                  fill_pressure, aggregates, options, pattern)[0]


class SubspaceSpec(NamedTuple):
    """The low-rank update E of :func:`solve_pressure_subspace` (K columns, K = len(plus)):
    column k is weight_k (e_plus_k − e_minus_k) on the circuit's nodes (weight 0: unused;
    a column touching an unsolved node is dropped); ``offset`` c (K,) sets the start
    vector s = Eᵀ p − c of the Lanczos steps."""

    plus: jax.Array
    minus: jax.Array
    weight: jax.Array
    offset: jax.Array


@functools.partial(jax.jit, static_argnames=("spec", "options", "dim"))
def solve_pressure_subspace(conns, conductance, spec: CircuitSpec, subspace: SubspaceSpec, dim: int, *,
                            throat_mask=None, node_mask=None, sources=None, inlet_rate=0.0, jumps=None,
                            fill_pressure=0.0, options: SolverOptions = SolverOptions(), pattern=None):
    """:func:`solve_pressure` on the direct path (forward only), and the
    :class:`jwet.flow.direct.Subspace` of ``dim`` Lanczos steps on M = Eᵀ L⁻¹ E with the
    same factor (``dim`` more triangular solves, no new factorisation).

    What it is for: where L(s) = L + s E Eᵀ (the circuit's capacitor links, s = 1/Δt), the
    solution at any other s follows from Woodbury's identity,
    p(s) − p = −(s − s₁) L⁻¹E (I + (s − s₁)M)⁻¹ s, and the Krylov basis gives it to the
    accuracy of a Galerkin solve of the small shifted system (:mod:`jwet.flow.search`,
    docs/flow_solve.md). Returns (PressureSolution, Subspace); the solves' rows are 0 on
    the nodes outside the solve."""
    if options.resolved_method() != "direct":
        raise ValueError("solve_pressure_subspace needs the direct solver (a kept factor)")
    return _solve(conns, conductance, spec, throat_mask, node_mask, sources, inlet_rate, jumps, None,
                  fill_pressure, None, options, pattern, subspace, int(dim))


def _solve(conns, conductance, spec, throat_mask, node_mask, sources, inlet_rate, jumps, initial_guess,
           fill_pressure, aggregates, options, pattern, subspace=None, dim=0):
    """:func:`solve_pressure` (and, with ``subspace``, :func:`solve_pressure_subspace`)."""
    n = spec.n_nodes
    inlet, outlet = spec.inlet_node, spec.outlet_node
    conns = jnp.asarray(conns)
    g_in = jnp.asarray(conductance)
    dtype = jnp.result_type(g_in.dtype, jnp.float32)
    g_in = g_in.astype(dtype)
    a = jnp.clip(conns[:, 0], 0, n - 1)
    b = jnp.clip(conns[:, 1], 0, n - 1)
    valid_ids = (conns[:, 0] >= 0) & (conns[:, 0] < n) & (conns[:, 1] >= 0) & (conns[:, 1] < n)
    tmask = valid_ids & (a != b)
    if throat_mask is not None:
        tmask = tmask & throat_mask
    nmask = jnp.ones(n, bool) if node_mask is None else jnp.asarray(node_mask, bool)
    nmask = nmask.at[outlet].set(True)
    tmask = tmask & nmask[a] & nmask[b]
    finite_g = jnp.isfinite(g_in)
    bad_g = tmask & finite_g & (g_in < 0)
    active = tmask & finite_g & (g_in > 0)
    g = jnp.where(active, g_in, 0.0)

    # Nodes connected to the outlet through active throats.
    comp = connected_components(conns, n, throat_mask=active, node_mask=nmask)
    reach = (comp.labels == comp.labels[outlet]) & nmask
    free = reach.at[outlet].set(False)
    inlet_ok = free[inlet]

    src = jnp.zeros(n, dtype) if sources is None else jnp.asarray(sources, dtype)
    src = src.at[inlet].add(jnp.asarray(inlet_rate, dtype))
    jmp = jnp.zeros_like(g) if jumps is None else jnp.where(active, jnp.asarray(jumps, dtype), 0.0)
    gj = g * jmp
    rhs_full = src + _scatter(gj, -gj, a, b, n)
    rhs = jnp.where(free, rhs_full, 0.0)
    finite_in = jnp.all(jnp.isfinite(rhs)) & jnp.all(jnp.where(tmask, finite_g, True))
    rhs = jnp.where(jnp.isfinite(rhs), rhs, 0.0)
    ids = jnp.arange(n)
    dropped = jnp.any(~free & (ids != outlet) & (ids != inlet) & (src != 0))

    diag = _scatter(g, g, a, b, n)
    dinv = jnp.where(free, 1.0 / jnp.where(free & (diag > 0), diag, 1.0), 1.0)

    ab = jnp.stack([a, b], axis=1)   # in-range ids (g = 0 on lanes that were not)
    direct = options.resolved_method() == "direct"
    if options.max_degree > 0 and not direct:
        # the table carries no gradient: the operator's derivative comes from the scatter
        # form below through custom_linear_solve (the same operator)
        apply_l, overflow = _gathered_laplacian(a, b, jax.lax.stop_gradient(g), jax.lax.stop_gradient(diag),
                                                free, inlet, n, options.max_degree)
    else:
        overflow = jnp.bool_(False)

    def matvec(x):
        xf = jnp.where(free, x, 0.0)
        return jnp.where(free, laplacian_apply(xf, ab, g, n), x)

    def fast_matvec(mv):
        # the CG product: mv (what custom_linear_solve passes) or the gathered operator
        if options.max_degree == 0:
            return mv
        return lambda x: jnp.where(free, apply_l(jnp.where(free, x, 0.0)), x)

    max_iter = n if options.max_iter is None else int(options.max_iter)
    bnorm = jnp.linalg.norm(rhs)
    tol_ref = jax.lax.stop_gradient(bnorm)

    if aggregates is not None and options.n_coarse > 0 and not direct:
        precond = _two_level(jax.lax.stop_gradient(dinv), jax.lax.stop_gradient(g), a, b, free,
                             jnp.asarray(aggregates), options.n_coarse)
    else:
        dinv_c = jax.lax.stop_gradient(dinv)

        def precond(r):
            return dinv_c * r

    def solve(mv, rr):
        # Relative to the full right-hand side, also for a warm start's small correction.
        return _pcg(fast_matvec(mv), rr, precond, tol_ref, options.rtol, max_iter)

    def transpose_solve(mv, rr):
        # The cotangent right-hand side has its own scale: tolerance relative to it.
        return _pcg(fast_matvec(mv), rr, precond, jax.lax.stop_gradient(jnp.linalg.norm(rr)), options.rtol, max_iter)

    if direct:
        # The matrix of ``matvec``: L on the solved nodes, the identity on the others.
        g_sg = jax.lax.stop_gradient(g)
        both = free[a] & free[b]
        off = jnp.where(both, -g_sg, 0.0)
        d_mat = jnp.where(free, jax.lax.stop_gradient(diag), 1.0)
        rows, cols = _lanes(conns, n)
        pat = _direct.pattern(rows, cols, n) if pattern is None else pattern

        def solve(mv, rr):  # noqa: F811 (the direct path's solve)
            x = _direct.solve_sparse(rows, cols, jnp.concatenate([off, off]), d_mat, rr, pat)
            return x, (jnp.int32(0), jnp.bool_(True))

        transpose_solve = solve   # the operator is symmetric

    if initial_guess is None or direct:
        x0 = jnp.zeros(n, dtype)
    else:
        x0 = jax.lax.stop_gradient(jnp.where(free, jnp.asarray(initial_guess, dtype), 0.0))
    sub = None
    if subspace is not None:
        # forward only: one factor for the solve and the Lanczos steps
        sg = jax.lax.stop_gradient
        ok_col = free[jnp.clip(subspace.plus, 0, n - 1)] & free[jnp.clip(subspace.minus, 0, n - 1)]
        w = jnp.where(ok_col, sg(subspace.weight), 0.0)
        x, sub = _direct.solve_with_subspace(rows, cols, jnp.concatenate([off, off]), d_mat, sg(rhs), pat,
                                             jnp.clip(subspace.plus, 0, n - 1), jnp.clip(subspace.minus, 0, n - 1),
                                             w, jnp.where(ok_col, sg(subspace.offset), 0.0), dim)
        iters, conv = jnp.int32(0), jnp.bool_(True)
    else:
        delta, (iters, conv) = jax.lax.custom_linear_solve(matvec, rhs - matvec(x0), solve, transpose_solve,
                                                           has_aux=True)
        x = x0 + delta
    p = jnp.where(free, x, jnp.where(jnp.arange(n) == outlet, 0.0, jnp.asarray(fill_pressure, dtype)))
    pf = jnp.where(free | (jnp.arange(n) == outlet), p, 0.0)
    q = jnp.where(active, g * (pf[a] - pf[b] - jmp), 0.0)
    res_vec = rhs - matvec(x)
    residual = jnp.max(jnp.abs(jnp.where(free, res_vec, 0.0)))
    finite_out = jnp.all(jnp.isfinite(p)) & jnp.all(jnp.isfinite(q))
    if direct:
        # KLU pivots by magnitude, not by the SPD structure: check the result's residual
        # against the size of the terms it balances (a few hundred ulps in practice).
        scale = jnp.maximum(jnp.max(jnp.abs(jnp.where(free, rhs, 0.0))),
                            jnp.max(jnp.abs(jnp.where(free, diag * x, 0.0))))
        factor_bad = ~(residual <= 1e-9 * scale)
    else:
        factor_bad = jnp.bool_(False)

    err = (jnp.where(inlet_ok, 0, ERR_INLET_DISCONNECTED)
           | jnp.where(conv, 0, ERR_NOT_CONVERGED)
           | jnp.where(finite_in & finite_out, 0, ERR_NONFINITE)
           | jnp.where(dropped, ERR_DROPPED_SOURCE, 0)
           | jnp.where(jnp.any(bad_g), ERR_BAD_CONDUCTANCE, 0)
           | jnp.where(overflow, ERR_DEGREE, 0)
           | jnp.where(factor_bad & finite_in, ERR_FACTOR, 0)).astype(jnp.int32)
    return PressureSolution(pressure=p, throat_flux=q, solved=free, active_throats=active,
                            residual=jax.lax.stop_gradient(residual), rhs_norm=jax.lax.stop_gradient(bnorm),
                            iterations=iters, converged=conv, error=err), sub


def inlet_pressure(conns, conductance, spec: CircuitSpec, rate, *, throat_mask=None, node_mask=None,
                   options: SolverOptions = SolverOptions()):
    """Single-phase inlet pressure for an injection rate Q: p_inlet of L p = Q e_inlet [Pa].

    The viscous pressure drop across the pack (outlet at p = 0), with one fluid of the
    viscosity built into ``conductance``. Returns (p_inlet, solution); p_inlet is
    differentiable w.r.t. the conductances; check ``solution.error``.
    """
    sol = solve_pressure(conns, conductance, spec, throat_mask=throat_mask, node_mask=node_mask,
                         inlet_rate=rate, options=options)
    return sol.pressure[spec.inlet_node], sol

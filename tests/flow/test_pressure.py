"""The pressure solve of the capacitor circuit (jwet.flow.pressure, docs/model.md §R5.4).

Reference: scipy.sparse.linalg.spsolve (SuperLU, direct) on the nodes connected to the
outlet, assembled independently in flow_reference.py.

Tolerances. The solver stops at ‖r‖₂ ≤ rtol‖b‖₂ with rtol = 1e-12 (the default). The
pressure error is bounded by κ·rtol, κ the condition number of the Jacobi-scaled
Laplacian: for these networks (≤ 500 pores, conductances over two decades) κ ≲ 1e3, so
1e-9 would be the worst case; 1e-10 relative to max|p| holds with a margin of about 1e3
in practice (measured ~1e-13), and is what the brief asks. Mass balance is the residual
itself: ≤ rtol‖b‖ ~ 1e-12 Q, so 1e-10 Q is a safe bound that still detects any
mis-assembled throat (an error there is of order Q).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flow_reference import network_case, random_network, reference_solve

from jwet.flow import pressure as pr

P_RANDOM = 60
SPEC_RANDOM = pr.CircuitSpec(P_RANDOM)
Q = 1e-10  # m³/s, the order of the paper's injection rate


def solve_random(conns, g, mask, *, inlet_rate=Q, sources=None, jumps=None, node_mask=None, initial_guess=None,
                 fill_pressure=0.0, aggregates=None, options=pr.SolverOptions(), pattern=None):
    """solve_pressure on a random circuit, every optional array filled in (one jit signature)."""
    n, t = SPEC_RANDOM.n_nodes, len(g)
    fill = lambda x, shape, dtype=float: jnp.zeros(shape, dtype) if x is None else jnp.asarray(x, dtype)  # noqa: E731
    return pr.solve_pressure(jnp.asarray(conns), jnp.asarray(g), SPEC_RANDOM, throat_mask=jnp.asarray(mask),
                             node_mask=jnp.ones(n, bool) if node_mask is None else jnp.asarray(node_mask),
                             sources=fill(sources, n), jumps=fill(jumps, t), initial_guess=fill(initial_guess, n),
                             inlet_rate=jnp.asarray(inlet_rate, float), fill_pressure=jnp.asarray(fill_pressure, float),
                             aggregates=aggregates, options=options, pattern=pattern)


def net_flux_out(sol, conns, n):
    """Σ of throat fluxes leaving each node (numpy)."""
    q = np.asarray(sol.throat_flux)
    out = np.zeros(n)
    np.add.at(out, conns[:, 0], q)
    np.add.at(out, conns[:, 1], -q)
    return out


METHODS = [pr.SolverOptions(method="direct"), pr.SolverOptions(method="cg"),
           pr.SolverOptions(method="cg", max_degree=16)]


@pytest.mark.parametrize("options", METHODS, ids=["direct", "cg", "cg-gathered"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_networks_match_spsolve(seed, options):
    # Random padded circuits with garbage on masked lanes, isolated pieces, sources on
    # some pores and jumps on some throats: pressures match spsolve to 1e-10 of max|p|,
    # unsolved nodes are exactly the ones scipy finds cut off from the outlet. Every
    # solver path (the KLU direct solve; CG with the scatter and the gathered operator).
    conns, g, mask = random_network(seed)
    rng = np.random.default_rng(100 + seed)
    n = SPEC_RANDOM.n_nodes
    ref0, free = reference_solve(conns, g, mask, P_RANDOM, np.eye(n)[P_RANDOM] * Q)
    src = np.where(free & (rng.random(n) < 0.2), rng.normal(0, Q / 3, n), 0.0)
    src[P_RANDOM + 1] = 0.0
    src[P_RANDOM] = 0.0
    jumps = np.where(rng.random(len(g)) < 0.3, rng.normal(0, 40.0, len(g)), 0.0)
    s_ref = src.copy()
    s_ref[P_RANDOM] += Q
    ref, free = reference_solve(conns, g, mask, P_RANDOM, s_ref, jumps=jumps)
    sol = solve_random(conns, g, mask, sources=jnp.asarray(src), inlet_rate=Q, jumps=jnp.asarray(jumps),
                       options=options)
    p = np.asarray(sol.pressure)
    np.testing.assert_array_equal(np.asarray(sol.solved), free)
    scale = np.abs(ref[free]).max()
    assert np.abs(p[free] - ref[free]).max() <= 1e-10 * scale
    assert np.all(p[~free & (np.arange(n) != P_RANDOM + 1)] == 0.0)  # fill_pressure
    assert bool(sol.converged) and int(sol.error) == (0 if free[P_RANDOM] else pr.ERR_INLET_DISCONNECTED)
    # Mass balance, Eq. (2), at every solved node from the returned fluxes.
    bal = net_flux_out(sol, conns, n) - s_ref
    assert np.abs(bal[free]).max() <= 1e-10 * Q
    assert float(sol.residual) <= 1e-10 * Q
    assert np.all(np.asarray(sol.throat_flux)[~mask] == 0.0)


def test_two_level_preconditioner_random():
    # The two-level preconditioner with arbitrary aggregates (blocks of 8 node ids, some
    # holding unsolved nodes, some empty) is still SPD: same pressures as spsolve to 1e-10,
    # same gradient as the Jacobi solve (the preconditioner only changes the path).
    conns, g, mask = random_network(1)
    n = SPEC_RANDOM.n_nodes
    src = np.eye(n)[P_RANDOM] * Q
    ref, free = reference_solve(conns, g, mask, P_RANDOM, src)
    agg = jnp.arange(n) // 8
    opt = pr.SolverOptions(method="cg", n_coarse=10)  # aggregates 8 and 9 (ids 64…) are empty or partial
    sol = solve_random(conns, g, mask, aggregates=agg, options=opt)
    assert int(sol.error) == int(solve_random(conns, g, mask).error)
    p = np.asarray(sol.pressure)
    assert np.abs(p[free] - ref[free]).max() <= 1e-10 * np.abs(ref[free]).max()

    def pin(gg, **kw):
        return solve_random(conns, gg, mask, **kw).pressure[P_RANDOM]

    g_two = np.asarray(jax.grad(lambda gg: pin(gg, aggregates=agg, options=opt))(jnp.asarray(g)))
    g_jac = np.asarray(jax.grad(pin)(jnp.asarray(g)))
    assert np.abs(g_two - g_jac).max() <= 1e-9 * np.abs(g_jac).max()


def _max_row_degree(conns, g, mask, sol, hub):
    """The most active throats at one solved node other than the hub (the inlet)."""
    active = np.asarray(sol.active_throats)
    ends = np.asarray(conns)[active].ravel()
    free = np.asarray(sol.solved)
    counts = np.bincount(ends, minlength=len(free))
    return int(counts[free & (np.arange(len(free)) != hub)].max())


@pytest.mark.parametrize("seed", [0, 2])
def test_gathered_laplacian_matches_the_scatter(seed):
    # The gathered operator (max_degree = K) is the same L: with K the largest degree of a
    # solved non-inlet node, pressures equal the scatter solve's to 1e-12 of max|p| (both
    # stop at rtol 1e-12; only the summation order differs) and the gradient w.r.t. the
    # conductances to 1e-9 (it comes from the same custom_linear_solve). One slot too few
    # is reported (ERR_DEGREE), never silently wrong.
    conns, g, mask = random_network(seed)
    rng = np.random.default_rng(7 + seed)
    jumps = jnp.asarray(np.where(rng.random(len(g)) < 0.3, rng.normal(0, 40.0, len(g)), 0.0))
    ref = solve_random(conns, g, mask, jumps=jumps, options=pr.SolverOptions(method="cg"))
    k = _max_row_degree(conns, g, mask, ref, P_RANDOM)
    fast = solve_random(conns, g, mask, jumps=jumps, options=pr.SolverOptions(method="cg", max_degree=k))
    assert int(fast.error) == int(ref.error)
    scale = np.abs(np.asarray(ref.pressure)).max()
    assert np.abs(np.asarray(fast.pressure) - np.asarray(ref.pressure)).max() <= 1e-12 * scale
    assert float(fast.residual) <= 1e-10 * Q
    short = solve_random(conns, g, mask, jumps=jumps, options=pr.SolverOptions(method="cg", max_degree=k - 1))
    assert int(short.error) & pr.ERR_DEGREE

    def pin(gg, options):
        return solve_random(conns, gg, mask, jumps=jumps, options=options).pressure[P_RANDOM]

    g_fast = np.asarray(jax.grad(lambda gg: pin(gg, pr.SolverOptions(method="cg", max_degree=k)))(jnp.asarray(g)))
    g_ref = np.asarray(jax.grad(lambda gg: pin(gg, pr.SolverOptions(method="cg")))(jnp.asarray(g)))
    assert np.all(np.isfinite(g_fast))
    assert np.abs(g_fast - g_ref).max() <= 1e-9 * np.abs(g_ref).max()


@pytest.fixture(scope="module", params=[0.68, 0.84])
def tiny_net(request, tiny_packings):
    from jwet.network import VISCOSITY_OIL

    spec, topo, geom, g = network_case(tiny_packings[request.param], VISCOSITY_OIL)
    assert int(topo.error) == 0 and int(geom.error) == 0
    return request.param, spec, topo, g, geom


def test_tiny_network_matches_spsolve_and_conserves(tiny_net):
    # The real network of the tiny scene (oil conductances): spsolve to 1e-10, mass
    # balance to 1e-10 Q at every pore and the inlet, and all of Q leaves at the outlet.
    phi, spec, topo, g, geom = tiny_net
    cs = pr.CircuitSpec.like(spec)
    conns, mask = np.asarray(topo.throat_conns), np.asarray(topo.throat_mask)
    node_mask = np.r_[np.asarray(topo.pore_mask), True, True]
    src = np.zeros(cs.n_nodes)
    src[cs.inlet_node] = Q
    ref, free = reference_solve(conns, g, mask, cs.n_pores, src, node_mask=node_mask)
    sol = pr.solve_pressure(topo.throat_conns, jnp.asarray(g), cs, throat_mask=topo.throat_mask,
                            node_mask=jnp.asarray(node_mask), inlet_rate=Q, options=pr.SolverOptions(method="cg"))
    assert int(sol.error) == 0 and bool(sol.converged)
    np.testing.assert_array_equal(np.asarray(sol.solved), free)
    p = np.asarray(sol.pressure)
    assert np.abs(p[free] - ref[free]).max() <= 1e-10 * np.abs(ref[free]).max()
    bal = net_flux_out(sol, conns, cs.n_nodes)
    assert np.abs(bal[free] - src[free]).max() <= 1e-10 * Q
    assert abs(bal[cs.outlet_node] + Q) <= 1e-10 * Q
    # The two-level preconditioner on a 6 × 6 grid of the cell: same answer, fewer iterations.
    coords = jnp.concatenate([geom.pore_coords, jnp.zeros((2, 2))])
    two = pr.solve_pressure(topo.throat_conns, jnp.asarray(g), cs, throat_mask=topo.throat_mask,
                            node_mask=jnp.asarray(node_mask), inlet_rate=Q,
                            aggregates=pr.grid_aggregates(coords, 6, spec.outer_radius),
                            options=pr.SolverOptions(method="cg", n_coarse=36))
    assert int(two.error) == 0 and int(two.iterations) < int(sol.iterations)
    assert np.abs(np.asarray(two.pressure)[free] - ref[free]).max() <= 1e-10 * np.abs(ref[free]).max()


def test_jump_loop_hand_computed():
    # One pore joined to the outlet by two throats, one holding a battery J (oriented
    # pore → outlet), no injection. Node balance g1(p0 − J) + g2 p0 = 0 gives
    # p0 = g1 J/(g1 + g2) and a circulating flux q1 = −q2 = −g1 g2 J/(g1 + g2). Writing
    # the battery throat reversed (outlet → pore, jump −J) must give the same circuit.
    spec = pr.CircuitSpec(1)
    g1, g2, jump = 2e-12, 3e-12, 50.0
    p0 = g1 * jump / (g1 + g2)
    q = g1 * g2 * jump / (g1 + g2)
    for conns, j in (([[0, 2], [0, 2]], [jump, 0.0]), ([[2, 0], [0, 2]], [-jump, 0.0])):
        sol = pr.solve_pressure(jnp.array(conns), jnp.array([g1, g2]), spec, jumps=jnp.array(j))
        assert np.isclose(float(sol.pressure[0]), p0, rtol=1e-13, atol=0)
        sign = 1.0 if conns[0][0] == 0 else -1.0
        np.testing.assert_allclose(np.asarray(sol.throat_flux), [-sign * q, q], rtol=1e-12)
        assert int(sol.error) == pr.ERR_INLET_DISCONNECTED  # the inlet (node 1) has no throat: reported
        assert float(sol.pressure[1]) == 0.0
    # Differentiable w.r.t. the jump: d p0/d J = g1/(g1 + g2).
    dp0 = jax.grad(lambda j: pr.solve_pressure(jnp.array([[0, 2], [0, 2]]), jnp.array([g1, g2]), spec,
                                               jumps=jnp.stack([j, 0.0])).pressure[0])(jump)
    assert np.isclose(float(dp0), g1 / (g1 + g2), rtol=1e-12)
    # With injection Q through inlet —g1— pore —g2, J— outlet: p0 = J + Q/g2, p_in = p0 + Q/g1.
    sol = pr.solve_pressure(jnp.array([[1, 0], [0, 2]]), jnp.array([g1, g2]), spec, inlet_rate=Q,
                            jumps=jnp.array([0.0, jump]))
    np.testing.assert_allclose(np.asarray(sol.pressure), [jump + Q / g2, jump + Q / g2 + Q / g1, 0.0], rtol=1e-13)
    assert int(sol.error) == 0


@pytest.mark.parametrize("options", METHODS[:2], ids=["direct", "cg"])
def test_vmap_equals_sequential(options):
    # vmap over two conductance sets (and rates) equals two separate solves; the batched
    # while_loop freezes a converged member, so even the iteration counts agree. The
    # direct path factorises the members' matrices in one batched KLU call (one pattern).
    conns, g, mask = random_network(1)
    g2 = np.where(mask, g * np.random.default_rng(5).uniform(0.5, 2.0, len(g)), g)
    gs = jnp.asarray(np.stack([g, g2]))
    rates = jnp.array([Q, 2 * Q])
    batched = jax.vmap(lambda gg, qq: solve_random(conns, gg, mask, inlet_rate=qq, options=options))(gs, rates)
    for k in range(2):
        one = solve_random(conns, gs[k], mask, inlet_rate=rates[k], options=options)
        np.testing.assert_allclose(np.asarray(batched.pressure[k]), np.asarray(one.pressure), rtol=1e-13, atol=0)
        assert int(batched.iterations[k]) == int(one.iterations)
        assert int(batched.error[k]) == int(one.error)


def test_singular_inlet_cut_off_reports_error():
    # Cut every inlet throat: the system with the inlet is singular. The solve must report
    # ERR_INLET_DISCONNECTED, give the inlet fill_pressure, keep every number finite, and
    # still solve the rest (here: no source left, so all zero). A source on a pore of an
    # isolated piece is dropped and reported.
    conns, g, mask = random_network(0)
    cut = mask & (conns[:, 1] == P_RANDOM)
    sol = solve_random(conns, g, mask & ~cut, inlet_rate=Q, fill_pressure=-1.0)
    assert int(sol.error) & pr.ERR_INLET_DISCONNECTED
    assert float(sol.pressure[P_RANDOM]) == -1.0
    assert np.all(np.isfinite(np.asarray(sol.pressure))) and np.all(np.isfinite(np.asarray(sol.throat_flux)))
    assert not bool(sol.solved[P_RANDOM])
    assert np.all(np.asarray(sol.pressure)[np.asarray(sol.solved)] == 0.0)
    # Masking the inlet node itself is the same singular case.
    nm = jnp.ones(SPEC_RANDOM.n_nodes, bool).at[P_RANDOM].set(False)
    assert int(solve_random(conns, g, mask, inlet_rate=Q, node_mask=nm).error) & pr.ERR_INLET_DISCONNECTED
    # A masked pore given a source.
    nm = jnp.ones(SPEC_RANDOM.n_nodes, bool).at[7].set(False)
    src = jnp.zeros(SPEC_RANDOM.n_nodes).at[7].set(Q)
    sol = solve_random(conns, g, mask, inlet_rate=Q, node_mask=nm, sources=src)
    assert int(sol.error) & pr.ERR_DROPPED_SOURCE


def test_not_converged_and_warm_start():
    # An iteration cap of 3 sets ERR_NOT_CONVERGED; a warm start from the converged
    # solution converges in (almost) no iterations to the same pressures.
    conns, g, mask = random_network(2)
    cg = pr.SolverOptions(method="cg")
    sol = solve_random(conns, g, mask, inlet_rate=Q, options=pr.SolverOptions(max_iter=3, method="cg"))
    assert int(sol.error) & pr.ERR_NOT_CONVERGED and not bool(sol.converged)
    full = solve_random(conns, g, mask, inlet_rate=Q, options=cg)
    warm = solve_random(conns, g, mask, inlet_rate=Q, initial_guess=full.pressure, options=cg)
    assert int(warm.iterations) <= 2 and int(warm.error) == int(full.error)
    scale = float(jnp.abs(full.pressure).max())
    assert float(jnp.abs(warm.pressure - full.pressure).max()) <= 1e-10 * scale


def test_direct_vmap_over_patterns_equals_sequential():
    # Members with different lane ids (as the circuit's meniscus lanes differ between the
    # members of a θ sweep) have different KLU patterns: solved one after the other under
    # vmap, with the same pressures as separate solves (to round-off: one factorisation
    # each, the same arithmetic).
    nets = [random_network(s) for s in (0, 2)]
    conns = jnp.asarray(np.stack([c for c, _, _ in nets]))
    gs = jnp.asarray(np.stack([g for _, g, _ in nets]))
    masks = jnp.asarray(np.stack([m for _, _, m in nets]))
    opt = pr.SolverOptions(method="direct")
    batched = jax.vmap(lambda c, gg, m: solve_random(c, gg, m, options=opt))(conns, gs, masks)
    for k in range(2):
        one = solve_random(conns[k], gs[k], masks[k], options=opt)
        np.testing.assert_allclose(np.asarray(batched.pressure[k]), np.asarray(one.pressure), rtol=1e-13, atol=0)
        assert int(batched.error[k]) == int(one.error)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_direct_kept_pattern_matches_spsolve(seed):
    # The dynamics builds the direct solve's pattern (sort + KLU analysis) once per step and
    # reuses it while the values change. One pattern of the lane ids, then solves with
    # other conductances, another throat mask (lanes switched off keep their place with a
    # zero value, as pinned menisci do), jumps and sources: each equals spsolve on its own
    # matrix to 1e-10 of max|p| (the tolerance of every path, module docstring) and the
    # solve that builds its own pattern to 1e-13 (the same arithmetic; measured 0).
    conns, g, mask = random_network(seed)
    rng = np.random.default_rng(200 + seed)
    n, t = SPEC_RANDOM.n_nodes, len(g)
    pattern = jax.jit(pr.direct_pattern, static_argnums=1)(jnp.asarray(conns), SPEC_RANDOM)
    opt = pr.SolverOptions(method="direct")
    for trial in range(3):
        g2 = g * rng.uniform(0.2, 5.0, t)
        mask2 = mask & (rng.random(t) < (1.0 if trial == 0 else 0.85))
        jumps = np.where(rng.random(t) < 0.3, rng.normal(0, 40.0, t), 0.0)
        src = np.zeros(n)
        src[rng.integers(0, P_RANDOM, 3)] = rng.normal(0, Q / 3, 3)
        ref0, free0 = reference_solve(conns, g2, mask2, P_RANDOM, np.zeros(n))
        src = np.where(free0, src, 0.0)
        s_ref = src.copy()
        s_ref[P_RANDOM] += Q
        ref, free = reference_solve(conns, g2, mask2, P_RANDOM, s_ref, jumps=jumps)
        kept = solve_random(conns, g2, mask2, sources=src, jumps=jumps, options=opt, pattern=pattern)
        fresh = solve_random(conns, g2, mask2, sources=src, jumps=jumps, options=opt)
        p = np.asarray(kept.pressure)
        np.testing.assert_array_equal(np.asarray(kept.solved), free)
        scale = np.abs(ref[free]).max()
        assert np.abs(p[free] - ref[free]).max() <= 1e-10 * scale
        assert np.abs(p - np.asarray(fresh.pressure)).max() <= 1e-13 * scale
        assert int(kept.error) == int(fresh.error)


def test_direct_kept_pattern_vmap_and_gradients():
    # With a kept pattern: vmap over members that share it (one batched KLU call) equals
    # the sequential solves to round-off (1e-13: the same factorisations), and the
    # gradient w.r.t. the conductances equals central differences (step 1e-4 g: rtol 1e-6,
    # as in test_direct_gradients_match_finite_differences).
    conns, g, mask = random_network(1)
    pattern = pr.direct_pattern(jnp.asarray(conns), SPEC_RANDOM)
    opt = pr.SolverOptions(method="direct")
    gs = jnp.asarray(np.stack([g, 2.0 * g, g * np.linspace(0.5, 2.0, len(g))]))
    batched = jax.vmap(lambda gg: solve_random(conns, gg, mask, options=opt, pattern=pattern).pressure)(gs)
    for k in range(3):
        one = solve_random(conns, gs[k], mask, options=opt, pattern=pattern).pressure
        np.testing.assert_allclose(np.asarray(batched[k]), np.asarray(one), rtol=1e-13, atol=0)

    def f(gg):
        return solve_random(conns, gg, mask, options=opt, pattern=pattern).pressure[P_RANDOM]

    grad = np.asarray(jax.grad(f)(jnp.asarray(g)))
    active = np.flatnonzero(np.asarray(solve_random(conns, g, mask, options=opt).active_throats))
    for i in active[:: max(1, len(active) // 5)]:
        h = 1e-4 * g[i]
        gp, gm = g.copy(), g.copy()
        gp[i] += h
        gm[i] -= h
        fd = (float(f(jnp.asarray(gp))) - float(f(jnp.asarray(gm)))) / (2 * h)
        assert np.isclose(grad[i], fd, rtol=1e-6, atol=1e-9 * np.abs(grad).max()), (i, grad[i], fd)


def test_direct_parallel_and_padded_lanes():
    # KLU takes each (row, column) once: parallel lanes between the same two nodes sum
    # their conductances, self-loops and out-of-range ids are dropped. A chain inlet →
    # pore 0 → outlet with the pore–outlet link split into three parallel lanes (g, g, 2g)
    # and two padded lanes: p_0 = Q/(4g), p_in = p_0 + Q/g_in, exactly (to 1e-14).
    spec = pr.CircuitSpec(1)
    conns = jnp.array([[1, 0], [0, 2], [2, 0], [0, 2], [0, 0], [5, -1]])
    g_in, g = 2e-12, 1e-12
    cond = jnp.array([g_in, g, g, 2 * g, 7.0, 3.0])
    sol = pr.solve_pressure(conns, cond, spec, inlet_rate=Q, options=pr.SolverOptions(method="direct"))
    p0 = Q / (4 * g)
    np.testing.assert_allclose(np.asarray(sol.pressure), [p0, p0 + Q / g_in, 0.0], rtol=1e-14)
    assert int(sol.error) == 0


def test_direct_gradients_match_finite_differences():
    # Reverse (grad) and forward (jvp) derivatives through the direct solve, w.r.t. the
    # conductances, a source and the jumps, against central differences. Steps 1e-4 of
    # each value: truncation ~1e-8 relative, round-off ~1e-16/1e-4: rtol 1e-6.
    conns, g, mask = random_network(3, n_inlet=4, n_outlet=5)
    n, t = SPEC_RANDOM.n_nodes, len(g)
    rng = np.random.default_rng(9)
    jumps = np.where(mask & (rng.random(t) < 0.3), rng.normal(0, 40.0, t), 0.0)
    src = np.zeros(n)
    src[3] = 0.2 * Q
    opt = pr.SolverOptions(method="direct")

    def f(gg, ss, jj):
        sol = solve_random(conns, gg, mask, inlet_rate=Q, sources=ss, jumps=jj, options=opt)
        return sol.pressure[P_RANDOM] + 0.3 * sol.pressure[5]

    args = (jnp.asarray(g), jnp.asarray(src), jnp.asarray(jumps))
    grads = [np.asarray(x) for x in jax.grad(f, argnums=(0, 1, 2))(*args)]
    assert all(np.all(np.isfinite(x)) for x in grads)
    sol0 = solve_random(conns, g, mask, inlet_rate=Q, options=opt)
    active = np.flatnonzero(np.asarray(sol0.active_throats))
    checks = [(0, i) for i in active[:: max(1, len(active) // 6)]] + [(1, 3)]
    checks += [(2, i) for i in active[jumps[active] != 0][:3]]
    for which, i in checks:
        base = [np.asarray(a).copy() for a in args]
        h = 1e-4 * abs(base[which][i]) if base[which][i] != 0 else 1e-3
        plus, minus = [b.copy() for b in base], [b.copy() for b in base]
        plus[which][i] += h
        minus[which][i] -= h
        fd = (float(f(*map(jnp.asarray, plus))) - float(f(*map(jnp.asarray, minus)))) / (2 * h)
        scale = np.abs(grads[which]).max()
        assert np.isclose(grads[which][i], fd, rtol=1e-6, atol=1e-9 * scale), (which, i, grads[which][i], fd)
        # forward mode: the directional derivative along e_i
        tangents = [jnp.zeros_like(a) for a in args]
        tangents[which] = tangents[which].at[i].set(1.0)
        _, jv = jax.jvp(f, args, tuple(tangents))
        assert np.isclose(float(jv), fd, rtol=1e-6, atol=1e-9 * scale)


def test_gradient_of_inlet_pressure():
    # d p_in / d g_t against central differences (step 1e-4 g_t: truncation ~1e-8
    # relative, round-off ~1e-12/1e-4: rtol 1e-6), on active lanes; masked lanes (with
    # garbage values, NaN included) get an exact zero and nothing non-finite leaks.
    conns, g, mask = random_network(3, n_inlet=4, n_outlet=5)
    sol0 = solve_random(conns, g, mask, inlet_rate=Q)
    assert int(sol0.error) == 0

    def pin(gg):
        return solve_random(conns, gg, mask, inlet_rate=Q).pressure[P_RANDOM]

    grad = np.asarray(jax.grad(pin)(jnp.asarray(g)))
    assert np.all(np.isfinite(grad))
    assert np.all(grad[~mask] == 0.0)
    active = np.asarray(sol0.active_throats)
    lanes = np.flatnonzero(active)[:: max(1, active.sum() // 8)]
    for t in lanes:
        h = 1e-4 * g[t]
        gp, gm = g.copy(), g.copy()
        gp[t] += h
        gm[t] -= h
        fd = (float(pin(jnp.asarray(gp))) - float(pin(jnp.asarray(gm)))) / (2 * h)
        assert np.isclose(grad[t], fd, rtol=1e-6, atol=1e-9 * np.abs(grad).max())


def test_gradient_matches_adjoint_identity(tiny_net):
    # Single phase: p_in Q = Σ g_t Δp_t² (dissipation), and d p_in/d g_t = −Δp_t²/Q for
    # every throat (the adjoint of a self-adjoint circuit is p/Q). Checked on the real
    # network, to 1e-9 of the largest entry (two solves at rtol 1e-12).
    _, spec, topo, g, _ = tiny_net
    cs = pr.CircuitSpec.like(spec)

    def pin(gg):
        return pr.inlet_pressure(topo.throat_conns, gg, cs, Q, throat_mask=topo.throat_mask)[0]

    grad = np.asarray(jax.grad(pin)(jnp.asarray(g)))
    sol = pr.solve_pressure(topo.throat_conns, jnp.asarray(g), cs, throat_mask=topo.throat_mask, inlet_rate=Q)
    dp = np.where(np.asarray(sol.active_throats), np.asarray(sol.throat_flux) / np.where(g > 0, g, 1.0), 0.0)
    expect = -(dp**2) / Q
    assert np.abs(grad - expect).max() <= 1e-9 * np.abs(expect).max()
    assert np.isclose(float(sol.pressure[cs.inlet_node]) * Q, float((g * dp**2).sum()), rtol=1e-10)


GAMMA, GAP, DIAMETER = 13e-3, 330e-6, 300e-6


def test_single_phase_pressure_at_ca_half_is_capillary_sized(tiny_net):
    # docs/model.md §R3.1: at Ca* = η Q R_out/(γ h d²) = 0.5 the viscous drop across the pack
    # must be of order γ/d (43 Pa), between 0.1 and 100 γ/d, with the network's
    # conductance law for the oil (η = 0.34 Pa·s). Measured (tiny scene, DEM packings of
    # seed 7): 0.98 γ/d at φ0 = 0.68, 1.14 γ/d at φ0 = 0.84.
    from jwet.network import VISCOSITY_OIL

    phi, spec, topo, g, geom = tiny_net
    cs = pr.CircuitSpec.like(spec)
    rate = 0.5 * GAMMA * GAP * DIAMETER**2 / (VISCOSITY_OIL * spec.outer_radius)
    p_in, sol = pr.inlet_pressure(topo.throat_conns, jnp.asarray(g), cs, rate, throat_mask=topo.throat_mask)
    assert int(sol.error) == 0
    ratio = float(p_in) / (GAMMA / DIAMETER)
    print(f"phi0 = {phi}: single-phase inlet pressure at Ca* = 0.5: {ratio:.3f} gamma/d, "
          f"{int(sol.iterations)} CG iterations")
    assert 0.1 < ratio < 100.0


def _capacitor_case(seed, dt):
    """A random circuit whose first K interior lanes are capacitor links: conductance
    C_k/Δt with a jump J_k (Eq. 1 of jwet/flow/circuit.py), K = 5."""
    conns, g, mask = random_network(seed)
    rng = np.random.default_rng(300 + seed)
    inner = np.flatnonzero(mask & (conns[:, 0] < P_RANDOM) & (conns[:, 1] < P_RANDOM))[:5]
    cap = 10.0 ** rng.uniform(-16, -14, len(inner))          # [m³/Pa], RC ~ 1e-4…1e-1 s here
    jumps = np.zeros(len(g))
    jumps[inner] = rng.normal(0, 50.0, len(inner))
    g2 = g.copy()
    g2[inner] = cap / dt
    return conns, g2, mask, inner, cap, jumps


@pytest.mark.parametrize("seed", [0, 3])
def test_subspace_model_of_a_kept_factor(seed):
    # solve_pressure_subspace: the solve equals solve_pressure's (the same factor: 1e-13),
    # and the Woodbury model from its Lanczos basis predicts the solution at another Δt
    # (the capacitor conductances C/Δt changed, nothing else): p(s) = p₁ − δ‖s₁‖Zᵀ(I+δT)⁻¹e₁.
    # With as many Lanczos steps as capacitors (K = 5) the Krylov space is all of the
    # capacitor space and the model is exact (1e-9 of max|p|: round-off of the small
    # shifted solve, κ ≤ Δt₁/Δt); with 2 steps it is not (the test would see a model that
    # ignores the basis). vmap over Δt (one handle per member) equals the sequential calls.
    dt1 = 1e-2
    conns, g1, mask, inner, cap, jumps = _capacitor_case(seed, dt1)
    n, t = SPEC_RANDOM.n_nodes, len(g1)
    root = np.sqrt(cap)
    spec = pr.SubspaceSpec(plus=jnp.asarray(conns[inner, 0]), minus=jnp.asarray(conns[inner, 1]),
                           weight=jnp.asarray(root), offset=jnp.asarray(root * jumps[inner]))
    opt = pr.SolverOptions(method="direct")
    pattern = pr.direct_pattern(jnp.asarray(conns), SPEC_RANDOM)

    def sub(gg, dim):
        return pr.solve_pressure_subspace(jnp.asarray(conns), gg, SPEC_RANDOM, spec, dim, throat_mask=jnp.asarray(mask),
                                          node_mask=jnp.ones(n, bool), sources=jnp.zeros(n), jumps=jnp.asarray(jumps),
                                          inlet_rate=Q, options=opt, pattern=pattern)

    one = solve_random(conns, g1, mask, jumps=jumps, options=opt, pattern=pattern)
    for dim, exact in ((5, True), (2, False)):
        sol, basis = sub(jnp.asarray(g1), dim)
        p1 = np.asarray(sol.pressure)
        scale = np.abs(p1).max()
        assert np.abs(p1 - np.asarray(one.pressure)).max() <= 1e-13 * scale
        for dt in (0.3 * dt1, 2.5 * dt1):
            g2 = g1.copy()
            g2[inner] = cap / dt
            ref = np.asarray(solve_random(conns, g2, mask, jumps=jumps, options=opt, pattern=pattern).pressure)
            delta = 1.0 / dt - 1.0 / dt1
            y = np.linalg.solve(np.eye(dim) + delta * np.asarray(basis.projected), np.eye(dim)[0])
            pred = p1 - delta * float(basis.start_norm) * (np.asarray(basis.solves).T @ y)
            err = np.abs(pred - ref).max() / np.abs(ref - p1).max()
            assert (err <= 1e-9) if exact else (err > 1e-6), (dim, dt, err)
    gs = jnp.asarray(np.stack([g1, g1 * np.where(np.isin(np.arange(t), inner), 2.0, 1.0)]))
    sols, bases = jax.vmap(lambda gg: sub(gg, 5))(gs)
    for k in range(2):
        s_k, b_k = sub(gs[k], 5)
        np.testing.assert_allclose(np.asarray(sols.pressure[k]), np.asarray(s_k.pressure), rtol=1e-13, atol=0)
        np.testing.assert_allclose(np.asarray(bases.projected[k]), np.asarray(b_k.projected), rtol=1e-12, atol=0)

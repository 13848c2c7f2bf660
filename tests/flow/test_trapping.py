"""Connected components and trapping (jwet.flow.trapping, docs/model.md §R4.3).

Components against scipy.sparse.csgraph.connected_components (exact: integer labels);
trapping on hand-made circuits whose answer is read off the drawing, and on the tiny
scene's network against a scipy reference of the defending graph.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sps
from flow_reference import network_case, random_network
from scipy.sparse.csgraph import connected_components as sp_components

from jwet.flow import trapping as tr

D, F, I, X = tr.DEFENDING, tr.FRONT, tr.INVADED, tr.TRAPPED


def scipy_min_labels(conns, n, edge_mask, node_mask):
    """The smallest node id of each node's component (−1 on masked nodes), via scipy."""
    keep = edge_mask & node_mask[conns[:, 0]] & node_mask[conns[:, 1]]
    a, b = conns[keep, 0], conns[keep, 1]
    adj = sps.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    k, lab = sp_components(adj, directed=False)
    mins = np.full(k, n)
    np.minimum.at(mins, lab[node_mask], np.flatnonzero(node_mask))
    return np.where(node_mask, mins[lab], -1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_components_match_scipy(seed):
    # Random padded graphs (self-loop padding, masked lanes) with a few masked nodes:
    # labels equal scipy's partition, written as the smallest node id per component.
    conns, _, mask = random_network(seed, n_edges=70)
    n = 62
    node_mask = np.random.default_rng(seed).random(n) > 0.1
    comp = tr.connected_components(jnp.asarray(conns), n, throat_mask=jnp.asarray(mask),
                                   node_mask=jnp.asarray(node_mask))
    ref = scipy_min_labels(conns, n, mask, node_mask)
    np.testing.assert_array_equal(np.asarray(comp.labels), ref)
    assert int(comp.n_components) == len(set(ref[ref >= 0]))
    assert bool(comp.converged)


def test_components_hooking_takes_log_sweeps_on_a_scrambled_path():
    """A 4096-node path with randomly permuted node ids: hooking the node a label names
    (trapping.connected_components) merges trees, so the sweeps grow like log n (8
    measured); propagating the minimum along the edges, the previous scheme, needed 1571
    here (the smallest id crawls along the path). The bound 2·log2(n) = 24 fails for any
    sweep count that grows with the path length; labels checked against scipy."""
    n = 4096
    perm = np.random.default_rng(0).permutation(n)
    conns = np.stack([perm[:-1], perm[1:]], 1)
    comp = tr.connected_components(jnp.asarray(conns), n)
    assert bool(comp.converged) and int(comp.n_components) == 1
    assert int(comp.iterations) <= 2 * int(np.log2(n))
    np.testing.assert_array_equal(np.asarray(comp.labels), scipy_min_labels(conns, n, np.ones(n - 1, bool), np.ones(n, bool)))


def test_components_path_and_vmap():
    # A path 0–1–…–99 numbered backwards is the slow case of plain min-label propagation
    # (99 sweeps); pointer jumping needs O(log n). vmap over two masks equals one by one.
    n = 100
    conns = jnp.stack([jnp.arange(1, n), jnp.arange(0, n - 1)], 1)
    comp = tr.connected_components(conns, n)
    assert np.all(np.asarray(comp.labels) == 0) and int(comp.n_components) == 1
    assert int(comp.iterations) <= 20
    masks = jnp.stack([jnp.ones(n - 1, bool), jnp.ones(n - 1, bool).at[49].set(False)])
    batched = jax.vmap(lambda m: tr.connected_components(conns, n, throat_mask=m).labels)(masks)
    for k in range(2):
        np.testing.assert_array_equal(np.asarray(batched[k]),
                                      np.asarray(tr.connected_components(conns, n, throat_mask=masks[k]).labels))
    assert int(batched[1, 99]) == 50


# A hand-made circuit, P = 6 (inlet 6, outlet 7):
#
#   inlet — 0 — 1 — 2 — outlet
#               |   |
#               3   4 — 5
#
CONNS = jnp.array([[6, 0], [0, 1], [1, 2], [2, 7], [1, 3], [2, 4], [4, 5], [7, 7]])
MASK = jnp.array([True] * 7 + [False])


def trap(state, **kw):
    return np.asarray(tr.mark_trapped(jnp.asarray(state, jnp.int8), CONNS, 6, throat_mask=MASK, **kw))


def test_trapping_hand_made():
    # 0, 1 invaded: 2 and 3 are front pores. 3 touches only the invaded 1: trapped.
    # 2 reaches the outlet, 4–5 reach it through 2: not trapped.
    np.testing.assert_array_equal(trap([I, I, F, F, D, D]), [I, I, F, X, D, D])
    # 2 invaded too: 4 (front) and 5 (defending) are cut off from the outlet.
    np.testing.assert_array_equal(trap([I, I, I, X, F, D]), [I, I, I, X, X, X])
    # The rule's default: a front–front throat carries defending fluid, so with 1 and 2
    # both front pores (fed from 0) 3 keeps its path 3–1–2–outlet.
    np.testing.assert_array_equal(trap([I, F, F, D, D, D]), [I, F, F, D, D, D])
    # An explicit defending-throat set overrides it: throat 1–2 filled by invading film.
    carry = jnp.ones(8, bool).at[2].set(False)
    np.testing.assert_array_equal(trap([I, F, F, D, D, D], defending_throat=carry), [I, X, F, X, D, D])
    # Padded pores (pore_mask False) are left as they are, even when cut off.
    np.testing.assert_array_equal(trap([I, I, F, F, D, D], pore_mask=jnp.array([1, 1, 1, 0, 1, 1], bool)),
                                  [I, I, F, F, D, D])
    # Nothing invaded: nothing trapped; dtype kept.
    out = tr.mark_trapped(jnp.zeros(6, jnp.int8), CONNS, 6, throat_mask=MASK)
    assert out.dtype == jnp.int8 and np.all(np.asarray(out) == D)


def test_defending_throats_rule():
    # Throats whose two ends are defending/front pores or the outlet; never the inlet,
    # an invaded or a trapped pore, a masked or a padded (self-loop) lane.
    got = np.asarray(tr.defending_throats(jnp.array([I, F, D, X, D, D]), CONNS, 6, throat_mask=MASK))
    np.testing.assert_array_equal(got, [False, False, True, True, False, True, True, False])


def test_trapping_on_tiny_network(tiny_packings):
    # Invade a random 45 % of the pores of the tiny network (φ0 = 0.84); front pores are the
    # non-invaded neighbours of invaded pores. The trapped set must be exactly the
    # defending/front pores whose component of the defending graph (scipy) lacks the outlet.
    from jwet.network import VISCOSITY_OIL

    spec, topo, _, _ = network_case(tiny_packings[0.84], VISCOSITY_OIL)
    p = spec.max_pores
    conns = np.asarray(topo.throat_conns)
    tmask = np.asarray(topo.throat_mask)
    rng = np.random.default_rng(3)
    state = np.where(rng.random(p) < 0.45, I, D).astype(np.int8)
    a, b = conns[:, 0], conns[:, 1]
    pore_pair = tmask & (a < p) & (b < p)
    for x, y in ((a, b), (b, a)):
        hit = pore_pair & (state[np.minimum(x, p - 1)] == I) & (state[np.minimum(y, p - 1)] == D)
        state[y[hit]] = F
    new = np.asarray(tr.mark_trapped(jnp.asarray(state), topo.throat_conns, p, throat_mask=topo.throat_mask,
                                     pore_mask=topo.pore_mask))
    side = np.r_[(state == D) | (state == F), False, True]
    edge = tmask & side[a] & side[b] & (a != b)
    lab = scipy_min_labels(conns, p + 2, edge, side)
    expect_trapped = side[:p] & (lab[:p] != lab[p + 1])
    np.testing.assert_array_equal(new == X, expect_trapped)
    np.testing.assert_array_equal(new[~expect_trapped], state[~expect_trapped])
    assert expect_trapped.sum() > 0  # the case is not trivial


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_trapped_on_invasion_equals_a_replay(seed):
    # The once-for-all trapping decision (bottleneck sweeps) against the definition, replayed
    # step by step with mark_trapped: pore k, invaded at step t_k of an arbitrary order, is
    # trapped iff mark_trapped, on the state "pores with t < t_k invaded, the rest defending",
    # marks it; a pore never invaded iff mark_trapped on the final state marks it. Random
    # circuits with masked lanes, some pores left out of the order, one padded pore. Integers:
    # exact.
    conns, _, mask = random_network(seed)
    p = 60
    rng = np.random.default_rng(100 + seed)
    order = rng.permutation(p)[: 45]
    step = np.full(p, -1, np.int64)
    step[order] = np.arange(len(order))
    pmask = np.ones(p, bool)
    pmask[order[-1]] = False                 # a padded pore in the middle of the order
    got = np.asarray(tr.trapped_on_invasion(jnp.asarray(step), jnp.asarray(conns), p, throat_mask=jnp.asarray(mask),
                                            pore_mask=jnp.asarray(pmask)))
    want = np.zeros(p, bool)
    for k in range(len(order) + 1):
        state = np.where((step >= 0) & (step < k), I, D).astype(np.int8)
        out = np.asarray(tr.mark_trapped(jnp.asarray(state), jnp.asarray(conns), p, throat_mask=jnp.asarray(mask),
                                         pore_mask=jnp.asarray(pmask)))
        if k < len(order):
            want[order[k]] = out[order[k]] == X
        else:
            never = step < 0
            want[never] = out[never] == X
    want &= pmask
    assert want.any() and (~want & pmask).any()       # both outcomes occur
    np.testing.assert_array_equal(got, want)

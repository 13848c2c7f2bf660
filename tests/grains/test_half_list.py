"""The half-list step (each pair once) against the full-list step (each pair from both sides).

``dynamics.run_scan`` / ``relax_chunk`` step on the half list of the Dense neighbour list
(:func:`jwet.grains.neighbors.half_list`, :func:`jwet.grains.kernel.half_step_forces`);
``dynamics.step`` (one step, and the batched steps of jwet.grains.batch) uses the full
list (:func:`jwet.grains.kernel.step_forces`). Same law: they may differ by rounding only.

Rounding differences in a dense shaken pack do not stay at ε: the pack is chaotic and
amplifies any difference (measured: 1e-15 after 1 step, 1e-13 after 10, 1e-10 after
100). The yardstick is therefore the full-list step against itself started from a state
one rounding away (velocities × (1 + 4ε)): the half list must stay within 100× of that
spread after 120 steps, across a neighbour-list rebuild that carries the tangential
histories over (a skin of 3 µm forces rebuilds).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.params import GrainMaterial

EPS = np.finfo(float).eps


def test_half_list_holds_each_pair_once(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    idx = dyn.init_state(dem, p.positions, grains, mat).neighbors.idx
    h = nb.half_list(idx, p.n_grains)
    idx, n = np.asarray(idx), p.n_grains
    m = idx.shape[1]
    first, second = np.asarray(h.first), np.asarray(h.second)
    used = first < n
    pairs = {(int(i), int(j)) for i, row in enumerate(idx) for j in row if j < n}
    assert used.sum() == len(pairs) // 2 > 0
    assert {(int(a), int(b)) for a, b in zip(first[used], second[used])} == {(i, j) for i, j in pairs if i < j}
    # the slots of each lane hold its pair, from both sides
    fs, ss = np.asarray(h.first_slot)[used], np.asarray(h.second_slot)[used]
    np.testing.assert_array_equal(fs // m, first[used])
    np.testing.assert_array_equal(idx.ravel()[fs], second[used])
    np.testing.assert_array_equal(ss // m, second[used])
    np.testing.assert_array_equal(idx.ravel()[ss], first[used])
    lane, sign = np.asarray(h.lane), np.asarray(h.sign)
    assert np.all((lane < h.first.shape[0]) == (idx < n)) and np.all((sign != 0) == (idx < n))
    rows = np.broadcast_to(np.arange(n)[:, None], idx.shape)
    valid = idx < n
    np.testing.assert_array_equal(np.where(sign > 0, first[np.minimum(lane, len(first) - 1)],
                                           second[np.minimum(lane, len(first) - 1)])[valid], rows[valid])


def test_half_list_step_equals_full_list_step_across_a_rebuild(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), skin=3e-6,
                       n_parked=0)
    dt = dyn.default_time_step(grains, mat)
    n = p.n_grains
    rng = np.random.default_rng(3)
    load = 1e-3 * jnp.asarray(rng.standard_normal((n, 2)))
    state = dyn.init_state(dem, p.positions, grains, mat, external_force=load)
    state = state.replace(velocity=jnp.asarray(1e-2 * rng.standard_normal((n, 2))),
                          spin=jnp.asarray(50.0 * rng.standard_normal(n)))

    @functools.partial(jax.jit, static_argnames="k")
    def full(s, k):
        return jax.lax.scan(lambda c, _: (dyn.step(dem, c, grains, mat, dt, load), None), s, None, length=k)[0]

    def spread(a, b, leaf):
        u, v = getattr(a, leaf), getattr(b, leaf)
        return float(jnp.max(jnp.abs(u - v)) / jnp.max(jnp.abs(u)))

    # one step: rounding only
    one_full, one_half = full(state, 1), dyn.run_scan(dem, state, grains, mat, dt, 1, load)
    for leaf in ("velocity", "spin", "force", "torque", "pair_history", "wall_history"):
        assert spread(one_full, one_half, leaf) < 100 * EPS, leaf

    steps = 120
    ref = full(state, steps)
    nudged = full(state.replace(velocity=state.velocity * (1 + 4 * EPS)), steps)
    half = dyn.run_scan(dem, state, grains, mat, dt, steps, load)
    assert int(ref.error) == int(half.error) == 0
    assert bool(nb.was_rebuilt(state.neighbors, ref.neighbors)) and bool(nb.was_rebuilt(state.neighbors, half.neighbors))
    np.testing.assert_array_equal(np.asarray(half.neighbors.idx), np.asarray(ref.neighbors.idx))
    assert float(jnp.max(jnp.abs(ref.pair_history))) > 0 and float(jnp.max(jnp.abs(ref.wall_history))) > 0
    for leaf in ("velocity", "spin", "force", "torque", "pair_history", "wall_history"):
        yardstick = max(spread(ref, nudged, leaf), 1e3 * EPS)
        assert spread(ref, half, leaf) < 100 * yardstick, (leaf, spread(ref, half, leaf), yardstick)
    assert float(half.unbalanced_ratio) == pytest.approx(float(ref.unbalanced_ratio), rel=1e-6)

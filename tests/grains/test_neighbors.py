"""Neighbour lists: contact history across rebuilds, and overflow recovery.

A rebuild reorders the rows of the Dense list; the tangential history must follow its
pair. Two runs of the same impact, one whose list never rebuilds (large skin) and one that
rebuilds every few steps (skin of a few nanometres), must give the same trajectory: to
1e-13 relative, since nothing differs but the slot each pair sits in (the sums then add
the same numbers in a different order, a round-off of a few ulp).
"""

import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.params import GrainMaterial

from helpers import two_grain_system


def impact(skin):
    # The stick-slip impact of the LAMMPS reference: history matters throughout.
    r = [150e-6, 120e-6]
    x = [[-150.041e-6, -1.025e-8], [120.041e-6, 1.025e-8]]
    v = [[0.1, 0.025], [-0.1, -0.025]]
    dem, s, grains, mat = two_grain_system(r, x, v, material=GrainMaterial(local_damping=0.0), skin=skin)
    rebuilds = 0
    spins = []
    for _ in range(50):
        ref = s.neighbors.reference_position
        s = dyn.run_scan(dem, s, grains, mat, 2e-8, 1)
        rebuilds += int(jnp.any(s.neighbors.reference_position != ref))
        s = dyn.run_scan(dem, s, grains, mat, 2e-8, 9)
        spins.append(np.asarray(s.spin))
    return np.array(spins), rebuilds, s


def test_history_survives_rebuilds():
    still, n_still, _ = impact(skin=30e-6)
    moving, n_moving, s = impact(skin=4e-9)
    assert n_still == 0
    assert n_moving >= 20  # the list was rebuilt during the contact (sampled one step in ten)
    assert np.abs(still).max() > 10  # the contact did spin the grains
    np.testing.assert_allclose(moving, still, rtol=1e-13, atol=1e-13 * np.abs(still).max())


def test_remap_history_matches_by_index():
    old_idx = jnp.array([[2, 1, 3], [0, 3, 3]])  # N = 3 grains: 3 is padding
    old_h = jnp.array([[20.0, 10.0, 99.0], [-10.0, 99.0, 99.0]])
    new_idx = jnp.array([[1, 3, 2, 3], [3, 3, 2, 0]])
    new_h = nb.remap_history(old_idx, old_h, new_idx, 3)
    np.testing.assert_array_equal(new_h, [[10.0, 0.0, 20.0, 0.0], [0.0, 0.0, 0.0, -10.0]])


def test_overflow_is_recovered_not_truncated(tiny_packings):
    # A list allocated for a dilute configuration is far too small for the dense packing:
    # the first rebuild overflows, the step is rejected, the host re-allocates, and the
    # run then equals a run that had a big enough list from the start.
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(),
                       capacity_multiplier=1.0, n_parked=0)
    # A square lattice of spacing just under the cut-off: 4 neighbours each.
    spacing = 0.97 * dem.neighbor.cutoff
    ticks = (np.arange(16) - 7.5) * spacing
    lattice = np.stack(np.meshgrid(ticks, ticks), axis=-1).reshape(-1, 2)[: p.n_grains]
    assert np.abs(lattice).max() < dem.neighbor.half_box
    small = nb.allocate(dem.neighbor_fn, lattice, dem.neighbor)
    dense_occupancy = nb.allocate(dem.neighbor_fn, p.positions, dem.neighbor).idx.shape[1]
    assert small.idx.shape[1] < dense_occupancy

    load = -2e-3 * jnp.asarray(p.positions) / jnp.linalg.norm(p.positions, axis=1, keepdims=True) * 1e-2
    good = dyn.init_state(dem, p.positions, grains, mat, external_force=load)
    stale = good.replace(neighbors=small, pair_history=jnp.zeros(small.idx.shape))
    dt = dyn.default_time_step(grains, mat)

    s_stale, res = dyn.relax(dem, stale, grains, mat, dt, tolerance=-1.0, max_steps=400, chunk=100,
                             external_force=load)
    s_good, _ = dyn.relax(dem, good, grains, mat, dt, tolerance=-1.0, max_steps=400, chunk=100,
                          external_force=load)
    assert res.reallocations >= 1
    assert int(s_stale.error) == 0
    assert s_stale.neighbors.idx.shape[1] >= dense_occupancy
    np.testing.assert_allclose(s_stale.position, s_good.position, rtol=0, atol=1e-15)

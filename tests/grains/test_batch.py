"""Batches of scenes with different grain counts in one vmapped call.

The tiny packings at φ0 = 0.68 (180 grains) and 0.84 (222) are padded to 222 grains and
relaxed together under an inward load. Each member must equal its own unpadded sequential
relaxation: the parked grains take no part, and the batch-level rebuild decision only
reorders rows. Both differ by round-off only, but these loaded packs rearrange, and the
dynamics amplify round-off about tenfold every 100 steps (measured: 2e-19 m after 100
steps, 1e-15 m after 300, 2e-8 m after 1200; a sequential run with another neighbour
capacity diverges from itself the same way). So the comparison is made after 300 steps,
at 1e-6 of the travel (~1e-12 m); mixing members up or letting parked grains act would
differ by a good fraction of the travel.

A member that fails (here: a NaN in its load) is frozen and reported as failed; the other
member's result is unchanged.
"""

import jax.numpy as jnp
import numpy as np

from jwet.grains import batch
from jwet.grains import dynamics as dyn
from jwet.grains.state import GrainError
from jwet.params import GrainMaterial, stack

STEPS = 300


def inward_load(x, active, magnitude=2e-4):
    r = jnp.linalg.norm(x, axis=-1, keepdims=True)
    return jnp.where(active[..., None], -magnitude * x / r, 0.0)


def sequential(p, mat, dt):
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    g = p.grains()
    x = jnp.asarray(p.positions)
    load = inward_load(x, g.active)
    s = dyn.init_state(dem, x, g, mat, external_force=load)
    return dyn.relax_chunk(dem, s, g, mat, dt, STEPS, 1e-4, load)


def test_padded_batch_equals_sequential_and_reports_failures(tiny_packings):
    packs = [tiny_packings[0.68], tiny_packings[0.84]]
    mat = GrainMaterial().as_arrays()
    dem, pos, grains = batch.pad_packings(packs)
    assert pos.shape == (2, 222, 2) and int(grains.active[0].sum()) == 180
    mats = stack([mat, mat])
    load = inward_load(pos, grains.active)
    dt = min(dyn.default_time_step(p.grains(), mat) for p in packs)
    states = batch.init_batch(dem, pos, grains, mats, external_force=load)
    out = batch.batch_relax_chunk(dem, states, grains, mats, dt, STEPS, 1e-4, load)
    assert np.all(np.asarray(out.error) == 0)
    for b, p in enumerate(packs):
        ref = sequential(p, mat, dt)
        n = p.n_grains
        travel = float(jnp.abs(ref.position - p.positions).max())
        assert travel > 1e-8
        np.testing.assert_allclose(out.position[b, :n], ref.position, rtol=0, atol=1e-6 * travel)
        assert int(out.step[b]) == int(ref.step)
        # parked grains never moved
        np.testing.assert_array_equal(out.position[b, n:], pos[b, n:])

    bad_load = load.at[1, 5, 0].set(jnp.nan)
    states = batch.init_batch(dem, pos, grains, mats, external_force=load)
    out_bad, results = batch.batch_relax(dem, states, grains, mats, dt, tolerance=1e-4, max_steps=STEPS,
                                         chunk=STEPS, external_force=bad_load)
    assert results[1].outcome == dyn.RelaxOutcome.FAILED
    assert results[1].error & GrainError.NONFINITE and "non-finite" in results[1].message
    assert results[0].outcome != dyn.RelaxOutcome.FAILED
    np.testing.assert_allclose(out_bad.position[0], out.position[0], rtol=0, atol=1e-12)  # ~1e-15 m: round-off

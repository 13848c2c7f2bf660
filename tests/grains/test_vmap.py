"""vmap over material parameter sets equals sequential runs.

Two materials (G, μ differ) relax the same loaded packing in one batched call; each
member must equal its own sequential run. The batched program is compiled differently
(other fusions), so the two differ by round-off: measured 1e-16 m on positions of 1e-3 m
after ~2000 steps, 4e-12 of the travel. The test allows 1e-9 of the travel; a real
mix-up of members or parameters would differ by a sizeable fraction of it (G and μ
differ by 60 % and a factor 3). Members stop on their own convergence: the batched
while-loop freezes a finished member, so even the step counts must agree.
"""

import jax
import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.params import GrainMaterial, stack


def test_vmap_over_materials_equals_sequential(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    x = jnp.asarray(p.positions)
    load = -3e-4 * x / jnp.linalg.norm(x, axis=1, keepdims=True)
    mats = [GrainMaterial().as_arrays(), GrainMaterial(shear_modulus=80e6, friction=0.1).as_arrays()]
    dt = min(dyn.default_time_step(grains, m) for m in mats)
    states = [dyn.init_state(dem, x, grains, m, external_force=load) for m in mats]
    seq = [dyn.relax_chunk(dem, s, grains, m, dt, 3000, 1e-3, load) for s, m in zip(states, mats)]

    batched_state = jax.tree.map(lambda *a: jnp.stack(a), *states)
    batched = jax.vmap(lambda s, m: dyn.relax_chunk(dem, s, grains, m, dt, 3000, 1e-3, load))(
        batched_state, stack(mats))
    travel = max(float(jnp.abs(s.position - x).max()) for s in seq)
    assert travel > 1e-8  # the load did move grains
    for k, s in enumerate(seq):
        np.testing.assert_allclose(batched.position[k], s.position, rtol=0, atol=1e-9 * travel)
        np.testing.assert_allclose(batched.pair_history[k], s.pair_history, rtol=0,
                                   atol=1e-8 * float(jnp.abs(s.pair_history).max()))
        assert int(batched.step[k]) == int(s.step)
    assert int(seq[0].step) != int(seq[1].step)  # the two members did stop at different steps

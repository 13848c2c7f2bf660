"""Failure handling: a time step past the critical one, non-finite states, and the drivers' throw= switch."""

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains.state import GrainError
from jwet.params import GrainMaterial


def test_time_step_past_critical_is_refused(tiny_packings):
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    crit = dyn.critical_time_step(grains, mat)
    # the Rayleigh time of the smallest grain (docs/model.md §R2.3: 1.68 µs for R = 112.5 µm)
    assert 1.0e-6 < crit < 2.2e-6
    dyn.check_time_step(0.2 * crit, grains, mat)
    with pytest.raises(ValueError, match="Rayleigh time"):
        dyn.check_time_step(1.5 * crit, grains, mat)
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    state = dyn.init_state(dem, p.positions, grains, mat)
    with pytest.raises(ValueError, match="time step"):
        dyn.relax(dem, state, grains, mat, 1.5 * crit)


def test_unstable_time_step_is_detected_at_run_time(tiny_packings):
    # Forcing the check off, a step 8 times the Rayleigh time on the loaded dense pack
    # makes the stiffest contacts unstable (ω Δt > 2): the state reports it, and the host
    # driver raises with the reason instead of returning garbage.
    p = tiny_packings[0.84]
    grains = p.grains()
    mat = GrainMaterial(local_damping=0.0).as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    state = dyn.init_state(dem, p.positions, grains, mat)
    dt = 8 * dyn.critical_time_step(grains, mat)
    out = dyn.relax_chunk(dem, state, grains, mat, dt, 2000, -1.0)
    code = int(out.error)
    assert code & (GrainError.UNSTABLE_TIMESTEP | GrainError.NONFINITE | GrainError.EXCESSIVE_OVERLAP)
    assert code & GrainError.UNSTABLE_TIMESTEP  # caught at the first sign, not after blow-up
    assert int(out.step) < 2000  # the loop stopped at the error
    assert bool(jnp.all(jnp.isfinite(out.position)))
    with pytest.raises(FloatingPointError, match="stability limit"):
        dyn.run(dem, state, grains, mat, dt, 2000, check_dt=False)
    # At the default step the same run is clean.
    clean = dyn.relax_chunk(dem, state, grains, mat, dyn.default_time_step(grains, mat), 2000, -1.0)
    assert int(clean.error) == 0


def test_nonfinite_state_is_reported(tiny_packings):
    p = tiny_packings[0.68]
    grains = p.grains()
    mat = GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    state = dyn.init_state(dem, p.positions, grains, mat)
    load = jnp.zeros((p.n_grains, 2)).at[3, 0].set(jnp.nan)
    out = dyn.relax_chunk(dem, state, grains, mat, dyn.default_time_step(grains, mat), 100, -1.0, load)
    assert int(out.error) & GrainError.NONFINITE
    assert int(out.step) == 1
    assert "non-finite" in GrainError.describe(int(out.error))


# ------------------------------------------------------------------------- throw= (issue 21)
def _nan_load(p, grain=3):
    return jnp.zeros((p.n_grains, 2)).at[grain, 0].set(jnp.nan)


def test_relax_and_run_throw_or_report(tiny_packings):
    """relax: throw=False (default) returns outcome FAILED with the bits; throw=True raises
    GrainFailure, one line naming the layer, the steps and the bits. run: throw=True
    (default) raises the same way; throw=False returns the state with its bits."""
    p = tiny_packings[0.68]
    grains, mat = p.grains(), GrainMaterial().as_arrays()
    dem = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, p.n_grains, p.radii.max(), n_parked=0)
    dt = dyn.default_time_step(grains, mat)
    load = _nan_load(p)
    state = dyn.init_state(dem, p.positions, grains, mat)
    _, res = dyn.relax(dem, state, grains, mat, dt, max_steps=100, external_force=load)
    assert res.outcome == dyn.RelaxOutcome.FAILED and res.error == GrainError.NONFINITE and res.steps == 1
    with pytest.raises(dyn.GrainFailure) as info:
        dyn.relax(dem, state, grains, mat, dt, max_steps=100, external_force=load, throw=True)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg == ("grain dynamics (relax) failed after 1 steps: error bits 2 (NONFINITE): "
                   "non-finite positions, velocities or forces"), msg
    with pytest.raises(FloatingPointError, match=r"grain dynamics \(run\) failed after 1 steps: .*NONFINITE"):
        dyn.run(dem, state, grains, mat, dt, 100, external_force=load)
    out = dyn.run(dem, state, grains, mat, dt, 100, external_force=load, throw=False)
    assert int(out.error) == GrainError.NONFINITE and int(out.step) == 1


def test_batch_relax_throw_or_report(tiny_packings):
    """batch_relax of (0.68 + NaN load, 0.84): throw=False (default) reports member 0 FAILED
    while member 1 relaxes on, equal to its relaxation alone (300 steps, compared at 1e-6 of
    the travel: the tolerance of tests/grains/test_batch.py, whose docstring measures the
    round-off growth of these loaded packs); throw=True raises naming member 0."""
    from jwet.grains import batch
    from jwet.params import stack

    packs = [tiny_packings[0.68], tiny_packings[0.84]]
    mat = GrainMaterial().as_arrays()
    dem, pos, grains = batch.pad_packings(packs)
    r = jnp.linalg.norm(pos, axis=-1, keepdims=True)
    load = jnp.where(grains.active[..., None], -2e-4 * pos / r, 0.0)
    bad = load.at[0, 3, 0].set(jnp.nan)
    mats = stack([mat, mat])
    dt = min(dyn.default_time_step(p.grains(), mat) for p in packs)
    states = batch.init_batch(dem, pos, grains, mats, external_force=load)
    kw = dict(tolerance=1e-4, max_steps=300, chunk=300, external_force=bad)
    out, (failed, ok) = batch.batch_relax(dem, states, grains, mats, dt, **kw)
    assert failed.outcome == dyn.RelaxOutcome.FAILED and failed.error == GrainError.NONFINITE and failed.steps == 1
    assert ok.outcome != dyn.RelaxOutcome.FAILED and ok.error == 0

    p = packs[1]
    n = p.n_grains
    dem1 = dyn.make_dem(p.scene.inner_radius, p.scene.outer_radius, n, p.radii.max(), n_parked=0)
    g1 = p.grains()
    s1 = dyn.init_state(dem1, p.positions, g1, mat, external_force=load[1, :n])
    alone, res = dyn.relax(dem1, s1, g1, mat, dt, tolerance=1e-4, max_steps=300, chunk=300,
                           external_force=load[1, :n])
    assert (res.outcome, res.steps) == (ok.outcome, ok.steps)
    travel = float(jnp.abs(alone.position - p.positions).max())
    assert travel > 1e-8
    np.testing.assert_allclose(out.position[1, :n], alone.position, rtol=0, atol=1e-6 * travel)
    with pytest.raises(dyn.GrainFailure, match=r"^batch member 0: grain dynamics \(relax\) failed .*NONFINITE"):
        batch.batch_relax(dem, states, grains, mats, dt, throw=True, **kw)

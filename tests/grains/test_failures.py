"""Failure handling: a time step past the critical one, and non-finite states."""

import jax.numpy as jnp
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

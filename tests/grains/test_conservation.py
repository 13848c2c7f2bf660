"""Conservation laws of the grain dynamics.

* Momentum: contact forces are equal and opposite and act at one contact point, so with
  no wall touched and no damping the total linear momentum Σ m v and angular momentum
  about the centre Σ (x × m v + I ω) are conserved — exactly in velocity Verlet, up to
  round-off, with friction on. Tolerance 1e-12 of the momentum scale Σ m|v| (resp.
  Σ m|x||v|): round-off over a few thousand steps is ~1e-14 of it.
* Energy: without damping and friction the Hertz contacts are conservative, and
  velocity Verlet keeps E = kinetic + (8/15) E* √R* δ^{5/2} per contact bounded, with an
  error O((ω Δt)²). At Δt = 0.02 T_R,min that is ~1e-5 of the kinetic energy, measured
  2e-6 here; the test allows 1e-4. With friction the energy can only decrease.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains.packing import random_sequential_addition
from jwet.grains.state import Grains, bead_inertia, bead_mass
from jwet.params import GrainMaterial


def cluster(n=40, seed=3, speed=0.3):
    """Grains packed at φ ≈ 0.45 in a disk of radius 1.2 mm around (6 mm, 0), moving."""
    rng = np.random.default_rng(seed)
    radii = 150e-6 * (1 + 0.1 * np.clip(rng.standard_normal(n), -2, 2))
    area = np.sum(np.pi * radii**2) / 0.45
    rc = math.sqrt(area / np.pi)
    pos = random_sequential_addition(radii, 1e-9, rc, rng) + np.array([6e-3, 0.0])
    vel = speed * rng.standard_normal((n, 2))
    vel -= vel.mean(axis=0)
    # converge the cloud on itself so that it collides hard before reaching a wall
    vel -= 0.5 * speed * (pos - pos.mean(axis=0)) / rc
    return radii, pos, vel


def total_energy(dem, state, grains, mat):
    _, _, pairs, walls = dyn.contacts_now(dem, state, grains, mat)
    m = bead_mass(grains.radius, mat.density)
    inertia = bead_inertia(grains.radius, mat.density)
    kinetic = 0.5 * jnp.sum(m * jnp.sum(state.velocity**2, axis=1)) + 0.5 * jnp.sum(inertia * state.spin**2)
    e_star = mat.effective_young_modulus
    n = grains.radius.shape[0]
    idx = state.neighbors.idx
    rj = grains.radius[jnp.minimum(idx, n - 1)]
    rstar = grains.radius[:, None] * rj / (grains.radius[:, None] + rj)
    # Each pair appears twice in the Dense list: half the sum.
    elastic = 0.5 * jnp.sum(8 / 15 * e_star * jnp.sqrt(rstar) * pairs["overlap"] ** 2.5)
    return float(kinetic), float(elastic)


@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_momentum_conserved_without_walls(friction):
    radii, pos, vel = cluster()
    mat = GrainMaterial(friction=friction, local_damping=0.0).as_arrays()
    grains = Grains(jnp.asarray(radii), jnp.ones(len(radii), bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, len(radii), radii.max(), n_parked=0)
    state = dyn.init_state(dem, pos, grains, mat, velocity=vel)
    m = np.asarray(bead_mass(grains.radius, mat.density))
    inertia = np.asarray(bead_inertia(grains.radius, mat.density))

    def momenta(s):
        x, v, w = map(np.asarray, (s.position, s.velocity, s.spin))
        p = (m[:, None] * v).sum(axis=0)
        ang = np.sum(m * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]) + inertia * w)
        return p, ang

    p0, l0 = momenta(state)
    p_scale = np.sum(m * np.linalg.norm(vel, axis=1))
    l_scale = np.sum(m * np.linalg.norm(pos, axis=1) * np.linalg.norm(vel, axis=1))
    dt = dyn.default_time_step(grains, mat)
    collisions = 0
    s = state
    for _ in range(15):
        s = dyn.run_scan(dem, s, grains, mat, dt, 200)
        _, _, pairs, walls = dyn.contacts_now(dem, s, grains, mat)
        assert not bool(jnp.any(walls["in_contact"])), "the cluster reached a wall: test set-up is wrong"
        collisions += int(jnp.sum(pairs["in_contact"]))
        p, ang = momenta(s)
        assert np.abs(p - p0).max() < 1e-12 * p_scale
        assert abs(ang - l0) < 1e-12 * l_scale
    assert int(s.error) == 0
    assert collisions > 10  # contacts were seen at the sampled instants: the test exercised them
    if friction > 0:
        assert float(jnp.abs(s.spin).max()) > 0  # and friction did spin grains


def test_energy_conserved_without_damping_and_friction():
    radii, pos, vel = cluster(seed=5)
    mat = GrainMaterial(friction=0.0, local_damping=0.0).as_arrays()
    grains = Grains(jnp.asarray(radii), jnp.ones(len(radii), bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, len(radii), radii.max(), n_parked=0)
    state = dyn.init_state(dem, pos, grains, mat, velocity=vel)
    dt = 0.02 * dyn.critical_time_step(grains, mat)
    k0, u0 = total_energy(dem, state, grains, mat)
    e0 = k0 + u0
    s = state
    worst = 0.0
    elastic_seen = 0.0
    for _ in range(20):
        s = dyn.run_scan(dem, s, grains, mat, dt, 500)
        k, u = total_energy(dem, s, grains, mat)
        worst = max(worst, abs(k + u - e0) / e0)
        elastic_seen = max(elastic_seen, u)
    assert int(s.error) == 0
    assert elastic_seen > 1e-4 * e0  # contacts were loaded while we watched
    assert worst < 1e-4


def test_friction_only_dissipates():
    radii, pos, vel = cluster(seed=5)
    mat = GrainMaterial(friction=0.3, local_damping=0.0).as_arrays()
    grains = Grains(jnp.asarray(radii), jnp.ones(len(radii), bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, len(radii), radii.max(), n_parked=0)
    s = dyn.init_state(dem, pos, grains, mat, velocity=vel)
    dt = 0.02 * dyn.critical_time_step(grains, mat)
    e_prev = sum(total_energy(dem, s, grains, mat))
    e0 = e_prev
    for _ in range(20):
        s = dyn.run_scan(dem, s, grains, mat, dt, 500)
        e = sum(total_energy(dem, s, grains, mat))
        # the same O((ωΔt)²) integration error as above bounds any apparent rise
        assert e <= e_prev + 1e-4 * e0
        e_prev = e
    assert e_prev < e0 * (1 - 1e-3)  # and it did dissipate

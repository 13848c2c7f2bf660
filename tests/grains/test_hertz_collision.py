"""Analytic Hertz collision: contact time, peak overlap and restitution (docs/model.md §R2.5).

Head-on impact of two equal beads (R = 150 µm, ρ = 1040 kg/m³, E* = 1e8 Pa) at 0.2 m/s:
t_c = 2.868 (m*²/(R* E*² v))^{1/5} = 9.309 µs and δ_max = (15 m* v² / (16 E* √R*))^{2/5}
= 0.6326 µm. The 2.868 prefactor is itself rounded to 4 digits (the exact constant is
2.8683...), so 0.5 % is the issue's tolerance and far above the time-step error at
Δt = 2e-9 s (~4600 steps per contact). Without damping and friction the collision is
elastic: velocity Verlet is symplectic and the restitution is 1 to ~1e-9 here, checked to
the issue's 1e-6.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.grains.contact import hertz_normal_force
from jwet.params import GrainMaterial

from helpers import two_grain_system

R = 150e-6
RHO = 1040.0
E_STAR = 1e8
V = 0.2


def analytic():
    m = RHO * 4 / 3 * math.pi * R**3
    m_star, r_star = m / 2, R / 2
    t_c = 2.868 * (m_star**2 / (r_star * E_STAR**2 * V)) ** 0.2
    d_max = (15 * m_star * V**2 / (16 * E_STAR * math.sqrt(r_star))) ** 0.4
    return t_c, d_max


def test_soft_sphere_is_hertz():
    # The jax-md energy route must give the closed form F = (4/3) E* √R* δ^{3/2}
    # to round-off. jax-md works from the distance r, so 1 − r/σ cancels: the relative
    # error is ~ ε σ/δ = 1e-16 × 3e5 = 3e-11 at δ = 1e-9 m; 1e-9 bounds it with margin.
    delta = jnp.array([1e-9, 1e-7, 3e-6])
    sigma = 2 * R
    f = hertz_normal_force(sigma - delta, sigma, E_STAR, R / 2)
    closed = 4 / 3 * E_STAR * jnp.sqrt(R / 2) * delta**1.5
    np.testing.assert_allclose(f, closed, rtol=1e-9)
    assert float(hertz_normal_force(jnp.array(sigma + 1e-9), sigma, E_STAR, R / 2)) == 0.0


def test_head_on_collision_matches_hertz_theory():
    gap = 1e-8
    x0 = [[-R - gap / 2, 0.0], [R + gap / 2, 0.0]]
    v0 = [[V / 2, 0.0], [-V / 2, 0.0]]
    material = GrainMaterial(local_damping=0.0, friction=0.3)
    dem, state, grains, mat = two_grain_system([R, R], x0, v0, material=material)
    dt = 2e-9
    record = [(0, -gap, -V)]
    s = state
    for _ in range(130):
        s = dyn.run_scan(dem, s, grains, mat, dt, 50)
        sep = float(jnp.linalg.norm(s.position[1] - s.position[0]))
        record.append((int(s.step), 2 * R - sep, float(s.velocity[1, 0] - s.velocity[0, 0])))
    assert int(s.error) == 0
    steps, overlap, vrel = map(np.array, zip(*record))
    t_c, d_max = analytic()
    # Contact time from the first and last samples in contact, refined by linear
    # interpolation of the overlap through zero.
    inside = np.nonzero(overlap > 0)[0]
    i0, i1 = inside[0], inside[-1]

    def crossing(a, b):
        return steps[a] + (steps[b] - steps[a]) * (0 - overlap[a]) / (overlap[b] - overlap[a])

    contact = (crossing(i1, i1 + 1) - crossing(i0 - 1, i0)) * dt
    assert contact == pytest.approx(t_c, rel=5e-3)
    # Peak overlap sampled every 50 steps: the sampling error is (50 dt / t_c)² ~ 1e-4.
    assert overlap.max() == pytest.approx(d_max, rel=5e-3)
    # Restitution: separation speed after over approach speed.
    assert vrel[-1] / V == pytest.approx(1.0, abs=1e-6)

"""Grain stress, contact numbers and windowed packing fraction on hand-made cases."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.analysis import contacts, density, stress
from jwet.grains import dynamics as dyn
from jwet.grains.state import Grains
from jwet.params import GrainMaterial

R = 150e-6


def pressed_pair(overlap=1e-6):
    """Two equal grains along x at 6 mm from the centre, overlapping by ``overlap``."""
    mat = GrainMaterial().as_arrays()
    grains = Grains(jnp.array([R, R]), jnp.ones(2, bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, 2, R, n_parked=0)
    x = np.array([[6e-3 - R + overlap / 2, 0.0], [6e-3 + R - overlap / 2, 0.0]])
    state = dyn.init_state(dem, x, grains, mat)
    return dem, state, grains, mat


def test_pair_stress_is_the_love_weber_sum():
    # One contact along x: σ = l F_n n⊗n / V (compression positive), l = R − δ/2,
    # V = (4/3)πR³. So σ_xx = l F_n / V, σ_yy = σ_xy = 0, P = σ_xx, τ_max = σ_xx / 2.
    delta = 1e-6
    dem, state, grains, mat = pressed_pair(delta)
    _, _, pairs, walls = dyn.contacts_now(dem, state, grains, mat)
    sigma = stress.grain_stress(pairs, walls, grains.radius)
    fn = 4 / 3 * 1e8 * math.sqrt(R / 2) * delta**1.5
    expect = (R - delta / 2) * fn / (4 / 3 * math.pi * R**3)
    np.testing.assert_allclose(sigma[:, 0, 0], expect, rtol=1e-9)  # Hertz via distance: see test_hertz_collision
    np.testing.assert_allclose(sigma[:, 1, 1], 0.0, atol=1e-12 * expect)
    np.testing.assert_allclose(stress.pressure(sigma), expect, rtol=1e-9)
    np.testing.assert_allclose(stress.max_shear_stress(sigma), expect / 2, rtol=1e-9)


def test_isotropic_stress_has_no_shear():
    sigma = jnp.array([[[3.0, 0.0], [0.0, 3.0]], [[1.0, 2.0], [2.0, 1.0]]])
    np.testing.assert_allclose(stress.pressure(sigma), [6.0, 2.0])
    np.testing.assert_allclose(stress.max_shear_stress(sigma), [0.0, 2.0])
    import jax
    g = jax.grad(lambda s: stress.max_shear_stress(s).sum())(sigma)
    assert bool(jnp.all(jnp.isfinite(g)))  # finite gradient at zero shear


def test_contact_number_and_rattlers():
    # Hand-made contact graph of 5 grains: a triangle 0-1-2 with each touching a wall
    # (3 contacts each), grain 3 touching 0 only, grain 4 free. Rattlers with
    # min_contacts = 3: 3 and 4. Z with everything: (3+3+3... ) counted by hand.
    n = 5
    idx = jnp.array([[1, 2, 3], [0, 2, 5], [0, 1, 5], [0, 5, 5], [5, 5, 5]])
    in_contact = idx < n
    pairs = {"in_contact": in_contact}
    walls = {"in_contact": jnp.array([[True, False], [True, False], [False, True], [False, False], [False, False]])}
    active = jnp.ones(n, bool)
    z = contacts.contact_counts(pairs, walls)
    np.testing.assert_array_equal(z, [4, 3, 3, 1, 0])
    r = contacts.rattlers(pairs, walls, idx, active)
    np.testing.assert_array_equal(r, [False, False, False, True, True])
    assert float(contacts.mean_contact_number(pairs, walls, idx, active)) == pytest.approx(11 / 5)
    # without rattlers: grain 0 loses its contact with 3 → (3 + 3 + 3) / 3
    assert float(contacts.mean_contact_number(pairs, walls, idx, active, exclude_rattlers=True)) == pytest.approx(3.0)


def test_rattler_removal_cascades():
    # A chain 0-1-2 with 2 also touching both walls: 0 has one contact → rattler; then 1
    # has one → rattler; 2 keeps its 2 walls only → rattler at min_contacts = 3.
    n = 3
    idx = jnp.array([[1, 3], [0, 2], [1, 3]])
    pairs = {"in_contact": idx < n}
    walls = {"in_contact": jnp.array([[False, False], [False, False], [True, True]])}
    r = contacts.rattlers(pairs, walls, idx, jnp.ones(n, bool))
    np.testing.assert_array_equal(r, [True, True, True])
    r2 = contacts.rattlers(pairs, walls, idx, jnp.ones(n, bool), min_contacts=2)
    np.testing.assert_array_equal(r2, [True, True, False])  # the cascade stops at 2


def test_window_area_of_a_disk_is_exact():
    # A disk straddling the circle: its area inside plus outside is π R², and the inside
    # part agrees with a fine Monte-Carlo-free quadrature (polar grid) to 1e-6.
    d, r, rho = 1.0e-3, 2.0e-4, 1.1e-3
    inside = float(density.disk_area_inside_circle(jnp.array(d), jnp.array(r), rho))
    ys = np.linspace(-r, r, 4001)
    half = np.sqrt(np.maximum(r**2 - ys**2, 0))
    # for each chord y, the part with x² + y² ≤ ρ², x in [d − half, d + half]
    xmax = np.sqrt(np.maximum(rho**2 - ys**2, 0))
    length = np.clip(np.minimum(d + half, xmax) - (d - half), 0, None)
    quad = np.trapezoid(length, ys)
    assert inside == pytest.approx(quad, rel=1e-6)
    assert float(density.disk_area_inside_circle(jnp.array(d), jnp.array(r), 5e-3)) == pytest.approx(math.pi * r**2)
    assert float(density.disk_area_inside_circle(jnp.array(d), jnp.array(r), 0.5e-3)) == 0.0


def test_window_fraction_of_a_ring_of_disks():
    # Disks fully inside the window count fully: φ = N π R² / window area.
    n = 12
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pos = 2e-3 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    phi = density.packing_fraction_window(jnp.asarray(pos), jnp.full(n, R), 1.5e-3, 2.5e-3)
    assert float(phi) == pytest.approx(n * math.pi * R**2 / (math.pi * (2.5e-3**2 - 1.5e-3**2)), rel=1e-12)

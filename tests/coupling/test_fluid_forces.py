"""Tests of jwet.coupling.fluid_forces: the pressure of the pore fluid on the grains (docs/model.md §R6.1).

Two kinds of network: a hand-built fan (one grain with six neighbours, six pores, and two
padded pores), where the force has a closed form, and the real pipeline (the regular
triangulation, Qhull, of the fast packings of tests/network/net_packings.py in the 'tiny' scene: loose,
dense with grains pressed into both walls, and a cavity round the port).

Tolerances are round-off: the forces are sums of a dozen terms of size p h R, so errors are
a few ulps of p h d (measured ≤ 4e-16 p h d); 1e-12 p h d leaves a margin of ~10³.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "network"))

from net_packings import open_cavity, random_packing

from jwet.coupling.fluid_forces import pressure_forces
from jwet.network import (
    NetworkSpec,
    Topology,
    network_spec,
    triangulate,
)
from jwet.network.triangulate import vertex_arrays
from jwet.scene import scene_by_name

H = 330e-6          # gap of the scenes [m]
R = 150e-6          # grain radius of the hand-built fan [m]
D = 2 * R
GAMMA = 13e-3       # surface tension of the paper's fluids [N/m]


# ---------------------------------------------------------------- hand-built fan

def fan(angles=None, n_pad=2, neighbour_radii=None):
    """Grain 0 at c0 with six neighbours at distance 2R, at ``angles`` (default a regular hexagon).

    Pores (0, k, k+1), counter-clockwise, then ``n_pad`` padded pores (all vertices the
    port vertex, masked). Throats: the six spokes (0, k) between consecutive pores.
    Returns (topology, spec, positions, radii).
    """
    if angles is None:
        angles = 2 * np.pi * np.arange(6) / 6
    angles = np.asarray(angles, float)
    c0 = np.array([3e-4, -2e-4])
    pos = np.vstack([c0, c0 + 2 * R * np.column_stack([np.cos(angles), np.sin(angles)])])
    radii = np.full(7, R) if neighbour_radii is None else np.concatenate([[R], neighbour_radii])
    n_p = 6 + n_pad
    spec = NetworkSpec(n_grains=7, n_rim=32, inner_radius=1e-4, outer_radius=2e-3, gap=H, mean_diameter=D,
                       rim_radius=2.15e-3, max_pores=n_p, max_inlet_throats=1, max_outlet_throats=1,
                       max_wall_slots=1, max_bulge_slots=1)
    pv = np.full((n_p, 3), spec.port_vertex, np.int32)
    pv[:6] = [(0, 1 + k, 1 + (k + 1) % 6) for k in range(6)]
    n_t = 8
    tv = np.full((n_t, 2), -1, np.int32)
    tv[:6] = [(0, 1 + k) for k in range(6)]
    conns = np.full((n_t, 2), n_p + 1, np.int32)
    conns[:6] = [((k - 1) % 6, k) for k in range(6)]
    tmask = np.arange(n_t) < 6
    topo = Topology(
        pore_vertices=jnp.asarray(pv), pore_neighbors=jnp.full((n_p, 3), -1, jnp.int32),
        pore_mask=jnp.asarray(np.arange(n_p) < 6), pore_inlet=jnp.zeros(n_p, bool),
        pore_outlet=jnp.zeros(n_p, bool), throat_conns=jnp.asarray(conns), throat_vertices=jnp.asarray(tv),
        throat_mask=jnp.asarray(tmask), throat_inlet=jnp.zeros(n_t, bool), throat_outlet=jnp.zeros(n_t, bool),
        reference_positions=jnp.asarray(pos), reference_open_width=jnp.asarray(0.0),
        n_pores=jnp.asarray(6, jnp.int32), n_throats=jnp.asarray(6, jnp.int32), error=jnp.asarray(0, jnp.int32))
    return topo, spec, pos, radii


def forces(topo, spec, p, pos, radii, **kw):
    return np.asarray(pressure_forces(topo, None, jnp.asarray(p), spec, positions=jnp.asarray(pos),
                                      radii=jnp.asarray(radii), **kw))


def span_force(p, a, b):
    """Closed form: pressure p on the arc [a, b] of a grain of radius R: 2 p h R sin((b−a)/2), against the mid-angle."""
    m = 0.5 * (a + b)
    return -2 * p * H * R * np.sin(0.5 * (b - a)) * np.array([np.cos(m), np.sin(m)])


def test_half_of_a_grain_gives_2Rhp():
    """Pressure p on three consecutive pores of the hexagon (a half of grain 0's perimeter) gives
    |F| = 2 R h p away from the pressurised side; exact up to round-off (1e-12 relative)."""
    topo, spec, pos, radii = fan()
    p = 100.0
    for k0 in range(6):
        pp = np.zeros(spec.max_pores)
        pp[[k0, (k0 + 1) % 6, (k0 + 2) % 6]] = p
        f = forces(topo, spec, pp, pos, radii)[0]
        a = 2 * np.pi * k0 / 6
        np.testing.assert_allclose(np.linalg.norm(f), 2 * R * H * p, rtol=1e-12)
        np.testing.assert_allclose(f, span_force(p, a, a + np.pi), rtol=0, atol=1e-12 * p * H * D)


def test_span_closed_form_irregular_fan():
    """Any run of consecutive pores covering [a, b] of a grain (irregular angles, unequal neighbours):
    F = 2 p h R sin((b − a)/2) against the mid-angle; all six pores: 0. Round-off tolerance."""
    rng = np.random.default_rng(0)
    angles = np.sort(2 * np.pi * np.arange(6) / 6 + rng.uniform(-0.3, 0.3, 6))
    topo, spec, pos, radii = fan(angles, neighbour_radii=rng.uniform(0.8, 1.2, 6) * R)
    ext = np.concatenate([angles, angles + 2 * np.pi])
    p = 43.0
    for k0 in range(6):
        for m in range(1, 7):
            pp = np.zeros(spec.max_pores)
            pp[[(k0 + j) % 6 for j in range(m)]] = p
            f = forces(topo, spec, pp, pos, radii)[0]
            np.testing.assert_allclose(f, span_force(p, ext[k0], ext[k0 + m]), rtol=0, atol=1e-12 * p * H * D)


def test_padded_pores_and_ghosts_get_nothing():
    """A pressure on padded pores (all vertices the port ghost) changes nothing: exact zero difference."""
    topo, spec, pos, radii = fan()
    pp = np.zeros(spec.max_pores)
    pp[:6] = np.arange(1.0, 7.0)
    f0 = forces(topo, spec, pp, pos, radii)
    pp[6:] = 1e6
    np.testing.assert_array_equal(forces(topo, spec, pp, pos, radii), f0)


def test_gradients_finite_with_padded_pores():
    """grad w.r.t. the pore pressures and the positions is finite with padded (degenerate) pores present;
    the pressure gradient is the (linear) coefficient, exact to round-off, zero on padded pores; the
    position gradient matches central differences (step 1e-9 m, relative 1e-6: the truncation error
    of the difference is ~(1e-9/3e-4)² ≈ 1e-11, round-off ~1e-16/1e-9·|F|)."""
    rng = np.random.default_rng(1)
    topo, spec, pos, radii = fan(np.sort(2 * np.pi * np.arange(6) / 6 + rng.uniform(-0.3, 0.3, 6)))
    pp = rng.uniform(10, 100, spec.max_pores)
    w = rng.normal(size=(7, 2))

    def loss(p, x):
        return (pressure_forces(topo, None, p, spec, positions=x, radii=jnp.asarray(radii)) * w).sum()

    gp, gx = jax.grad(loss, argnums=(0, 1))(jnp.asarray(pp), jnp.asarray(pos))
    gp, gx = np.asarray(gp), np.asarray(gx)
    assert np.all(np.isfinite(gp)) and np.all(np.isfinite(gx))
    assert np.all(gp[6:] == 0.0)
    unit = np.zeros(spec.max_pores)
    for t in range(6):
        unit[:] = 0.0
        unit[t] = 1.0
        np.testing.assert_allclose(gp[t], float(loss(jnp.asarray(unit), jnp.asarray(pos))), rtol=1e-12,
                                   atol=1e-12 * H * D)
    eps = 1e-9
    for i, j in [(0, 0), (0, 1), (3, 0), (5, 1)]:
        dx = np.zeros_like(pos)
        dx[i, j] = eps
        fd = (float(loss(jnp.asarray(pp), jnp.asarray(pos + dx))) - float(loss(jnp.asarray(pp), jnp.asarray(pos - dx)))) / (2 * eps)
        np.testing.assert_allclose(gx[i, j], fd, rtol=1e-6, atol=1e-9 * np.abs(gx).max())


def test_meniscus_option_pair_forces():
    """Meniscus on the spokes (0, 1) and (0, 4): γh on each grain along the line of centres, towards
    the other grain; equal and opposite (zero net force); γ = 0 or no mask changes nothing. Round-off."""
    topo, spec, pos, radii = fan()
    pp = np.linspace(1.0, 6.0, spec.max_pores)
    base = forces(topo, spec, pp, pos, radii)
    mask = np.zeros(8, bool)
    mask[[0, 3]] = True
    mask[7] = True                                           # a padded throat: ignored
    f = forces(topo, spec, pp, pos, radii, meniscus_throats=jnp.asarray(mask), surface_tension=GAMMA) - base
    e = (pos[1:] - pos[0]) / (2 * R)
    tol = 1e-12 * GAMMA * H
    np.testing.assert_allclose(f[0], GAMMA * H * (e[0] + e[3]), atol=tol, rtol=0)
    np.testing.assert_allclose(f[1], -GAMMA * H * e[0], atol=tol, rtol=0)
    np.testing.assert_allclose(f[4], -GAMMA * H * e[3], atol=tol, rtol=0)
    np.testing.assert_allclose(f.sum(0), 0.0, atol=tol)
    np.testing.assert_allclose(np.delete(f, [0, 1, 4], axis=0), 0.0, atol=0)
    np.testing.assert_array_equal(
        forces(topo, spec, pp, pos, radii, meniscus_throats=jnp.asarray(mask), surface_tension=0.0), base)


# ---------------------------------------------------------------- real pipeline

class Case:
    """A packing and its network. No network_geometry (its jit compile, ~5 s per spec, would dominate):
    the vertex angles and pore centroids the tests need are computed here in numpy."""

    def __init__(self, scene, pos, radii):
        self.scene, self.pos, self.radii = scene, pos, radii
        self.spec = network_spec(scene, len(radii))
        self.topo = triangulate(pos, radii, self.spec)
        assert int(self.topo.error) == 0
        self.vpos, self.vrad = vertex_arrays(pos, radii, self.spec)

    def forces(self, p, **kw):
        return np.asarray(pressure_forces(self.topo, None, jnp.asarray(p), self.spec,
                                          positions=jnp.asarray(self.pos), radii=jnp.asarray(self.radii), **kw))

    def angles(self):
        """(P_active, 3) interior angle at each vertex of the active pores (arccos of the unit edges)."""
        pv, _ = self.active()
        tri = self.vpos[pv]
        e1 = np.roll(tri, -1, axis=1) - tri
        e2 = np.roll(tri, -2, axis=1) - tri
        cos = (e1 * e2).sum(-1) / np.linalg.norm(e1, axis=-1) / np.linalg.norm(e2, axis=-1)
        return np.arccos(np.clip(cos, -1.0, 1.0))

    def active(self):
        m = np.asarray(self.topo.pore_mask)
        return np.asarray(self.topo.pore_vertices)[m], m

    def wall_grains(self):
        """Grains that are a vertex of a pore with a ghost vertex (the wall pores)."""
        pv, _ = self.active()
        n = self.spec.n_grains
        ghost = (pv >= n).any(1)
        return np.unique(pv[ghost][pv[ghost] < n])


@pytest.fixture(scope="module")
def cases():
    tiny = scene_by_name("tiny")
    loose = Case(tiny, *random_packing(tiny, 0.68, seed=1))
    dense = Case(tiny, *random_packing(tiny, 0.84, seed=2))
    cavity = Case(tiny, open_cavity(loose.pos, loose.radii, tiny, 1.1e-3), loose.radii)
    return {"loose": loose, "dense": dense, "cavity": cavity}


@pytest.mark.parametrize("name", ["loose", "dense", "cavity"])
def test_wall_pores_close_every_fan(cases, name):
    """The pores round each grain, wall pores (with a ghost vertex) included, cover its whole perimeter:
    the interior vertex angles sum to 2π at every grain, to round-off (1e-12 rad). This is why wall
    grains need no closing arc."""
    c = cases[name]
    pv, _ = c.active()
    ang = c.angles()
    n = c.spec.n_grains
    total = np.bincount(pv.ravel(), weights=ang.ravel(), minlength=c.spec.n_vertices)[:n]
    np.testing.assert_allclose(total, 2 * np.pi, atol=1e-12)
    assert len(c.wall_grains()) > 0


@pytest.mark.parametrize("name", ["loose", "dense", "cavity"])
def test_uniform_pressure_gives_no_force(cases, name):
    """Uniform p0 on every pore: zero force on every grain, wall grains (incl. those pressed into the
    rim and the port in 'dense') too, to 1e-12 p0 h d (round-off; measured ~1e-16)."""
    c = cases[name]
    p0 = 43.0
    f = c.forces(np.full(c.spec.max_pores, p0))
    scale = p0 * c.spec.gap * c.spec.mean_diameter
    assert np.abs(f).max() < 1e-12 * scale
    assert np.abs(f[c.wall_grains()]).max() < 1e-12 * scale
    # A field that is not uniform does push (the test can fail): a radial gradient p ∝ |x_T|.
    xt = c.vpos[np.asarray(c.topo.pore_vertices)].mean(1)          # triangle centroids
    fr = c.forces(p0 * np.sqrt((xt**2).sum(1)) / c.spec.outer_radius)
    assert np.abs(fr).max() > 1e-3 * scale


@pytest.mark.parametrize("name", ["loose", "cavity"])
def test_span_closed_form_on_real_fans(cases, name):
    """On real triangulations (random fans, wall grains included): pressure p on a run of consecutive
    pores of a grain covering [a, b] gives 2 p h R sin((b − a)/2) against the mid-angle. Round-off."""
    c = cases[name]
    pv, m = c.active()
    idx = np.flatnonzero(m)
    rng = np.random.default_rng(3)
    n = c.spec.n_grains
    grains = np.concatenate([rng.choice(n, 6, replace=False), c.wall_grains()[:3]])
    pos, vpos = c.pos, c.vpos
    p = 100.0
    for g in grains:
        rows, slot = np.nonzero(pv == g)
        nxt = pv[rows, (slot + 1) % 3]
        a = np.arctan2(*(vpos[nxt] - pos[g])[:, ::-1].T)          # direction of ê₁ of each pore
        order = np.argsort(a)
        a = a[order]
        pores = idx[rows[order]]
        k = len(pores)
        for start in range(k):
            for mm in (1, k // 2, k - 1):
                sel = [(start + j) % k for j in range(mm)]
                pp = np.zeros(c.spec.max_pores)
                pp[pores[sel]] = p
                lo = a[start]
                hi = a[(start + mm) % k] + (2 * np.pi if start + mm >= k else 0.0)
                f = c.forces(pp)[g]
                want = span_force(p, lo, hi) * c.radii[g] / R
                np.testing.assert_allclose(f, want, rtol=0, atol=1e-12 * p * H * c.spec.mean_diameter)


def test_pore_momentum_balance(cases):
    """Net force on all grains, checked against an independent computation. The void of a pore at
    uniform pressure has a closed boundary (the grain arcs and the open parts of the three edges,
    the throats), so ∮ n = 0: the force on the grains of pore t equals minus the pressure force on its
    throat sections, p_t h Σ_e n_e (R_i + R_j) (n_e the outward normal of edge e, ghosts R = 0). Summed over
    all pores, for random pressures on the dense pack (walls and overlaps), to 1e-12 of Σ|terms|."""
    c = cases["dense"]
    pv, m = c.active()
    rng = np.random.default_rng(4)
    pp = np.where(np.asarray(c.topo.pore_mask), rng.uniform(-50, 100, c.spec.max_pores), 0.0)
    vpos, vrad = c.vpos, c.vrad
    want = np.zeros(2)
    size = 0.0
    for pore, tri in zip(np.flatnonzero(m), pv):
        for k in range(3):
            i, j = tri[k], tri[(k + 1) % 3]
            d = vpos[j] - vpos[i]
            n_out = np.array([d[1], -d[0]]) / np.linalg.norm(d)     # right of a counter-clockwise edge
            term = pp[pore] * c.spec.gap * (vrad[i] + vrad[j]) * n_out
            want += term
            size += np.abs(term).sum()
    got = c.forces(pp).sum(0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * size)
    assert np.abs(want).max() > 1e-6 * size      # not a trivial 0 = 0


def test_jit_vmap_matches_sequential(cases):
    """vmap over two pressure fields (and the flow layer's node vector, P + 2) equals two separate calls
    (identical operations: 1e-15 relative)."""
    c = cases["loose"]
    rng = np.random.default_rng(5)
    ps = jnp.asarray(rng.uniform(0, 100, (2, c.spec.max_pores)))

    def one(p):
        return pressure_forces(c.topo, None, p, c.spec, positions=jnp.asarray(c.pos), radii=jnp.asarray(c.radii))

    batched = np.asarray(jax.jit(jax.vmap(one))(ps))
    seq = np.stack([c.forces(ps[0]), c.forces(ps[1])])
    scale = np.abs(seq).max()
    np.testing.assert_allclose(batched, seq, rtol=0, atol=1e-15 * scale)
    nodes = jnp.concatenate([ps[0], jnp.array([1e5, 0.0])])
    np.testing.assert_allclose(c.forces(nodes), seq[0], rtol=0, atol=1e-15 * scale)

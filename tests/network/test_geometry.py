"""Pore and throat geometry: exact void areas, hand cases, jit/vmap/grad behaviour."""

import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from net_reference import analytic_void_area, quadrature_void_area

from jwet.network import network_geometry, network_spec, triangulate, triangulate_jax
from jwet.network.triangulate import vertex_arrays


def _compile_fast(fn, *args):
    """jit-compile ``fn`` for ``args`` with LLVM optimisation off: a third of the compile
    time on 2 cores, the same arithmetic up to rounding (these tests check values, not speed)."""
    return jax.jit(fn).lower(*args).compile(compiler_options={"xla_backend_optimization_level": 0})


def test_void_areas_sum_to_the_analytic_void_area(case):
    # Σ_T A_T = A_cell − Σ|D_i ∩ annulus| + Σ|D_i ∩ D_j| (geometry.py, Eq. 2), at φ0 = 0.68,
    # at 0.84 with overlaps and grains pressed into both walls, and with a cavity several
    # grains wide round the port. The issue asks 1e-9; the computation is exact up to
    # round-off (measured ~1e-15), so a wrong term (a missed lens, a wall part, the port
    # counted as void) shows up at 1e-6 or more.
    assert int(case.geom.error) == 0
    a = float(case.geom.pore_area.sum())
    ref = analytic_void_area(case.pos, case.radii, case.scene)
    assert abs(a - ref) <= 1e-9 * ref
    assert float(case.geom.pore_volume.sum()) == pytest.approx(case.scene.gap * ref, rel=1e-9)
    # The cell part of the pores tiles the annulus itself.
    assert float(case.geom.pore_cell_area.sum()) == pytest.approx(case.scene.cell_area, rel=1e-12)


@pytest.mark.parametrize("which", ["dense", "cavity"])
def test_pore_void_areas_against_quadrature(request, which):
    # Each pore's void area against an independent 1-D adaptive quadrature of the exact
    # void length inside its triangle (no assumption on where grains sit, net_reference).
    # These configurations hold grains bulging across opposite edges (up to 0.66 R² in
    # the cavity case), overlapping pairs and grains pressed into both walls. The
    # quadrature converges to ~1e-13 of a pore's cell area; 1e-9 leaves room for it and
    # fails on any misplaced correction (a misassigned wall lens was 1e-3 to 2e-2).
    c = request.getfixturevalue(which)
    vpos, _ = vertex_arrays(c.pos, c.radii, c.spec)
    pv = np.asarray(c.topo.pore_vertices)
    area = np.asarray(c.geom.pore_area)
    cell = np.asarray(c.geom.pore_cell_area)
    # All pores with a ghost vertex (walls, port, cavity), every pore next to an
    # overlapping pair or a grain bulging across an edge, and every fifth other pore.
    from jwet.network import circles as cg

    tri = jnp.asarray(vpos[pv])
    rad = jnp.asarray(np.concatenate([c.radii, np.zeros(c.spec.n_rim + 1)])[pv])
    e1, e2 = jnp.roll(tri, -1, 1) - tri, jnp.roll(tri, -2, 1) - tri
    bulge = np.asarray(0.5 * cg.signed_angle(e1, e2) * rad**2 - cg.disk_wedge(e1, e2, rad)[0]) > 0
    w = np.asarray(c.geom.throat_width)
    conns = np.asarray(c.topo.throat_conns)
    tight = np.zeros(len(pv), bool)
    tight[conns[(w < 0) & np.asarray(c.topo.throat_mask) & (conns[:, 1] < c.spec.max_pores)].ravel()] = True
    nb = np.asarray(c.topo.pore_neighbors)
    bulged = np.zeros(len(pv), bool)
    bulged[bulge.any(1)] = True
    bulged[nb[bulge & (nb >= 0)]] = True
    pick = (pv >= c.spec.n_grains).any(1) | tight | bulged | (np.arange(len(pv)) % 5 == 0)
    assert bulge.any() and tight.any()      # the cases the formula corrects are present
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        err = [abs(area[i] - quadrature_void_area(vpos[pv[i]], c.pos, c.radii, c.scene)) / cell[i]
               for i in np.flatnonzero(pick & np.asarray(c.topo.pore_mask))]
    assert max(err) < 1e-9


def test_a_bulge_passing_through_a_sliver_pore():
    # A moving pack (the small II run, θ 90°, φ0 0.77, at coupling step 258) made a
    # sliver pore (vertex angles 0.20, 2.83, 0.10 rad) through which the neighbouring
    # grain's bulge passes into the pore beyond. Giving that whole bulge to the sliver,
    # as Eq. (1) reads, made its area −1.3e-9 m² (quadrature: +2.1e-9) and the next pore's
    # 3.4e-9 m² too large; the negative volume then leaked 3.8e-4 of the injected volume
    # out of the ledger at the re-triangulation. The bulge is followed into the second pore
    # (_bulge_destinations). Same 1e-9 of the cell area as the quadrature test above; the
    # whole network's void still sums to Eq. (2).
    from jwet.network.triangulate import Topology
    from jwet.scene import scene_by_name

    data = np.load(Path(__file__).parents[1] / "data" / "sliver_pore_network.npz")
    topo = Topology(**{k.split(".", 1)[1]: jnp.asarray(data[k]) for k in data.files if k.startswith("topology.")})
    pos, radii = data["positions"], data["radii"]
    scene = scene_by_name("small")
    spec = network_spec(scene, len(radii))
    geom = network_geometry(topo, pos, radii, spec)
    assert int(geom.error) == 0
    area = np.asarray(geom.pore_area)
    cell = np.asarray(geom.pore_cell_area)
    pv = np.asarray(topo.pore_vertices)
    mask = np.asarray(topo.pore_mask)
    assert area[mask].min() > 0
    sliver = 257
    assert np.asarray(geom.pore_angles)[sliver].max() > 2.8
    vpos, _ = vertex_arrays(pos, radii, spec)
    for p in [sliver, *np.asarray(topo.pore_neighbors)[sliver]]:
        ref = quadrature_void_area(vpos[pv[p]], pos, radii, scene)
        assert abs(area[p] - ref) < 1e-9 * cell[p], p
    ref_total = analytic_void_area(pos, radii, scene)
    assert abs(area[mask].sum() - ref_total) < 1e-12 * ref_total


#: Hand configurations sit here, off the axes and clear of the port, so that no three of
#: their points are collinear with the port vertex at the origin.
OFFSET = np.array([1.0e-3, 0.8e-3])


def test_lane_overflow_is_reported(dense):
    # The geometry evaluates the wall formulas on fixed-size lists of lanes; with room for
    # a single rim slot (the dense packing has dozens of grains pressed into the rim) the
    # overflow must be flagged, and the areas then miss the rim lenses.
    from jwet.network import spec as sp

    tight = sp.NetworkSpec(**{**dense.spec.__dict__, "max_wall_slots": 1})
    geom = network_geometry(dense.topo, dense.pos, dense.radii, tight)
    assert int(geom.error) & sp.ERR_LANE_CAPACITY
    assert float(geom.pore_area.sum()) < float(dense.geom.pore_area.sum())


def _hand_network(tiny, pos, radii):
    pos, radii = np.asarray(pos, float) + OFFSET, np.asarray(radii, float)
    spec = network_spec(tiny, len(radii))
    topo = triangulate(pos, radii, spec)
    assert int(topo.error) == 0
    return spec, topo, network_geometry(topo, pos, radii, spec)


def _pore_with(topo, vertices):
    pv = np.sort(np.asarray(topo.pore_vertices), axis=1)
    hit = np.flatnonzero((pv == np.sort(vertices)).all(1))
    assert hit.size == 1
    return int(hit[0])


def _throat_between(topo, u, v):
    tv = np.sort(np.asarray(topo.throat_vertices), axis=1)
    hit = np.flatnonzero((tv == sorted((u, v))).all(1))
    assert hit.size == 1
    return int(hit[0])


def test_hand_rhombus(tiny):
    # Four equal grains (R = 150 µm) on two equilateral triangles of side a = 400 µm that
    # share the edge 1–2, 1.3 to 2.2 mm from the centre. By hand: each pore's void is
    # √3/4 a² − 3 (π/3) R²/2, the shared throat is a − 2R = 100 µm wide, its length the
    # distance between the two centroids, a/√3; the throat from grain 0 to the port
    # vertex is |c_0| − R − R_in wide. Exact formulas: compared to 1e-12.
    a, r = 400e-6, 150e-6
    x0 = 0.5e-3
    h = a * math.sqrt(3) / 2
    pos = [[x0 - h, 0.0], [x0, a / 2], [x0, -a / 2], [x0 + h, 0.0]]
    spec, topo, geom = _hand_network(tiny, pos, [r] * 4)
    void = math.sqrt(3) / 4 * a**2 - math.pi * r**2 / 2
    for tri in ([0, 1, 2], [1, 2, 3]):
        i = _pore_with(topo, tri)
        assert float(geom.pore_area[i]) == pytest.approx(void, rel=1e-12)
        assert float(geom.pore_volume[i]) == pytest.approx(void * tiny.gap, rel=1e-12)
        assert np.asarray(geom.pore_angles[i]) == pytest.approx([math.pi / 3] * 3, rel=1e-12)
    t = _throat_between(topo, 1, 2)
    assert float(geom.throat_width[t]) == pytest.approx(a - 2 * r, rel=1e-12)
    assert float(geom.throat_length[t]) == pytest.approx(a / math.sqrt(3), rel=1e-12)
    t = _throat_between(topo, 0, spec.port_vertex)
    assert float(geom.throat_width[t]) == pytest.approx(np.linalg.norm(np.add(pos[0], OFFSET)) - r - tiny.inner_radius, rel=1e-12)
    # The port circle and the rim circle are void-bounded all round: their arcs inside the
    # pores add up to the full circumferences.
    assert float(geom.pore_port_arc.sum()) == pytest.approx(2 * math.pi * tiny.inner_radius, rel=1e-12)
    assert float(geom.pore_rim_arc.sum()) == pytest.approx(2 * math.pi * tiny.outer_radius, rel=1e-12)
    inlet_w = np.asarray(geom.throat_width)[np.asarray(topo.throat_inlet)]
    assert inlet_w.sum() == pytest.approx(2 * math.pi * tiny.inner_radius, rel=1e-12)


def test_hand_overlap_and_bulge(tiny):
    # (i) Two grains overlapping by δ: the throat width is −δ and each of the two pores of
    # their edge gets back half the lens. (ii) A grain v whose centre sits y0 < R above
    # the edge a–b of its triangle bulges across it: the circular segment
    # R² acos(y0/R) − y0 √(R² − y0²) moves from the triangle below to the triangle (a, b, v).
    # All by hand, to 1e-12.
    r = 150e-6
    x0 = 0.3e-3
    y0 = 120e-6
    half = 300e-6
    # Grain 3 far enough below (0.8 mm) for (0, 1, 2) and (0, 1, 3) to be Delaunay.
    pos = [[x0 - half, 0.0], [x0 + half, 0.0], [x0, y0], [x0, -800e-6]]
    spec, topo, geom = _hand_network(tiny, pos, [r] * 4)
    above = _pore_with(topo, [0, 1, 2])
    below = _pore_with(topo, [0, 1, 3])
    seg = r * r * math.acos(y0 / r) - y0 * math.sqrt(r * r - y0 * y0)

    def tri_area(p, q, s):
        p, q, s = map(np.asarray, (p, q, s))
        return 0.5 * abs((q - p)[0] * (s - p)[1] - (q - p)[1] * (s - p)[0])

    def angle(at, p, q):
        u, v = np.subtract(p, at), np.subtract(q, at)
        return math.acos(u @ v / np.linalg.norm(u) / np.linalg.norm(v))

    def sectors(i, j, k):
        return 0.5 * r * r * (angle(pos[i], pos[j], pos[k]) + angle(pos[j], pos[k], pos[i]) + angle(pos[k], pos[i], pos[j]))

    assert float(geom.pore_area[above]) == pytest.approx(tri_area(pos[0], pos[1], pos[2]) - sectors(0, 1, 2) + seg, rel=1e-12)
    assert float(geom.pore_area[below]) == pytest.approx(tri_area(pos[0], pos[1], pos[3]) - sectors(0, 1, 3) - seg, rel=1e-12)

    delta = 10e-6
    d = 2 * r - delta
    pos = [[x0, 0.0], [x0 + d, 0.0], [x0 + d / 2, 500e-6], [x0 + d / 2, -800e-6]]
    spec, topo, geom = _hand_network(tiny, pos, [r] * 4)
    t = _throat_between(topo, 0, 1)
    assert float(geom.throat_width[t]) == pytest.approx(-delta, rel=1e-12)
    c1 = d / (2 * r)
    lens = 2 * r * r * math.acos(c1) - 0.5 * d * math.sqrt(4 * r * r - d * d)
    pa, pb = np.asarray(topo.throat_conns[t])
    # Grain 2 is far enough for the pore (0, 1, 2) to be a plain triangle minus sectors.
    i = _pore_with(topo, [0, 1, 2])
    assert i in (pa, pb)
    assert float(geom.pore_area[i]) == pytest.approx(tri_area(pos[0], pos[1], pos[2]) - sectors(0, 1, 2) + lens / 2, rel=1e-12)


def test_vertex_angles_close_round_every_grain(case):
    # The pores round a grain tile its full angle, 2π (all grains are interior vertices):
    # the premise of the exact sum. Round-off level.
    pv = np.asarray(case.topo.pore_vertices)
    ang = np.asarray(case.geom.pore_angles)
    total = np.bincount(pv.ravel(), weights=ang.ravel(), minlength=case.spec.n_vertices)
    assert np.abs(total[: case.spec.n_grains] - 2 * math.pi).max() < 1e-12


def test_vmap_equals_sequential(dense):
    # A batch of three configurations (the dense packing and two displaced copies),
    # triangulated through the pure_callback and measured, under jit(vmap), against the
    # host triangulation and the (jitted) geometry of each member on its own. Topologies
    # must agree exactly; geometry to 1e-12 of each field's scale (vmap may fuse
    # differently; measured ~1e-16).
    rng = np.random.default_rng(0)
    batch = np.stack([dense.pos] + [dense.pos + rng.normal(0, 2e-6, dense.pos.shape) for _ in range(2)])
    radii = jnp.asarray(dense.radii)

    def both(p):
        topo = triangulate_jax(p, radii, dense.spec)
        return topo, network_geometry(topo, p, radii, dense.spec)

    topo_b, geom_b = _compile_fast(jax.vmap(both), jnp.asarray(batch))(jnp.asarray(batch))
    for k in range(3):
        topo_k = triangulate(batch[k], dense.radii, dense.spec)
        geom_k = network_geometry(topo_k, batch[k], dense.radii, dense.spec)
        for x, y in zip(jax.tree.leaves(topo_k), jax.tree.leaves(jax.tree.map(lambda z: z[k], topo_b))):
            assert np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(geom_k), jax.tree.leaves(jax.tree.map(lambda z: z[k], geom_b))):
            x, y = np.asarray(x, float), np.asarray(y, float)
            assert np.abs(x - y).max() <= 1e-12 * max(np.abs(x).max(), 1e-300)


def test_gradients_are_finite_and_right(dense):
    # Reverse-mode gradients through every geometric quantity, on a network with touching
    # and overlapping grains, ghost vertices (radius 0, one at the origin) and padded
    # throats: all finite. One compilation: the scalar is the total void area plus 1e-15
    # times everything else (a NaN or inf anywhere still poisons the gradient, while the
    # rest shifts it by < 1e-11 m, far below the check below). The gradient of the total
    # void area is that of the analytic void area (only overlaps change it): compared with
    # central differences of the independent reference for the grains with the largest
    # gradients (step 1e-9 m; truncation and round-off ~1e-6 of the gradient).
    from jwet.network import throat_conductance

    spec, topo = dense.spec, dense.topo
    radii = jnp.asarray(dense.radii)

    def scalar(p):
        g = network_geometry(topo, p, radii, spec)
        c = throat_conductance(topo, g, spec, 0.34)
        rest = (1e3 * g.pore_coords.sum() + g.throat_width.sum() + g.throat_length.sum() + 1e-9 * c.sum()
                + g.pore_port_arc.sum() + g.pore_rim_arc.sum() + g.pore_angles.sum() * 1e-4)
        return g.pore_area.sum() + 1e-15 * rest

    g_void = np.asarray(_compile_fast(jax.grad(scalar), jnp.asarray(dense.pos))(jnp.asarray(dense.pos)))
    assert np.isfinite(g_void).all()
    idx = np.argsort(-np.abs(g_void).max(1))[:3]
    step = 1e-9
    for i in idx:
        for ax in range(2):
            p1, p2 = dense.pos.copy(), dense.pos.copy()
            p1[i, ax] += step
            p2[i, ax] -= step
            fd = (analytic_void_area(p1, dense.radii, dense.scene) - analytic_void_area(p2, dense.radii, dense.scene)) / (2 * step)
            assert g_void[i, ax] == pytest.approx(fd, rel=1e-5, abs=1e-6 * np.abs(g_void).max())

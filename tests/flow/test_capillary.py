"""Capillary thresholds of the Cieplak–Robbins events (jwet.flow.capillary, docs/model.md §R4–R5).

Burst against the closed form and the table of docs/capillary.md, “Equations” (docs/model.md §R4.2); touch and overlap
against an independent brute-force geometry (numpy, below): the arc is built from its
definition (centre o at distances s_v from both disk centres, the meniscus circle cut by the
two disks, the piece facing the defending pore kept), sampled densely, and the first
curvature at which it enters the third disk, or crosses the other arc, inside the pore
triangle is found by a scan and a bisection on that predicate.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.flow import capillary as cap

SQ3 = np.sqrt(3.0)
LATTICE = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, SQ3 / 2]])  # a = 1

_pore_jit = jax.jit(cap.pore_threshold)


def pore_jit(tri, rads, th, men):
    """pore_threshold, jitted, with one dtype signature (each new one costs a compile)."""
    return _pore_jit(np.asarray(tri, np.float64), np.asarray(rads, np.float64),
                     np.asarray(th, np.float64), np.asarray(men, bool))


# --------------------------------------------------------------------------------------
# independent brute-force geometry


def _circles_meet(c1, r1, c2, r2):
    dv = c2 - c1
    d = np.hypot(*dv)
    e = dv / d
    n = np.array([-e[1], e[0]])
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    h2 = r1 * r1 - a * a
    if h2 < 0:
        return None
    h = np.sqrt(h2)
    return c1 + a * e + h * n, c1 + a * e - h * n


def _s(r, rv, th):
    return np.sqrt(r * r + rv * rv - 2 * r * rv * np.cos(th))


def _exists(d, ri, rj, kap, th):
    r = 1.0 / kap
    si, sj = _s(r, ri, th), _s(r, rj, th)
    return si + sj >= d and abs(si - sj) <= d


def brute_limits(d, ri, rj, th, iters=200):
    """(κ_min, κ_burst) by bisection on the existence of the centre o (s_i + s_j ≥ d)."""
    out = []
    for sgn in (-1.0, 1.0):
        lo, hi = 1e-9, 1e9
        for _ in range(iters):
            m = np.sqrt(lo * hi)
            lo, hi = (m, hi) if _exists(d, ri, rj, sgn * m, th) else (lo, m)
        out.append(sgn * lo)
    return out[0], out[1]


def brute_arc(ci, ri, cj, rj, side, kap, th, npts=4001):
    """Points of the meniscus arc i–j at curvature κ (from disk i to disk j), its centre, |r|.

    o: intersection of |o − c_v| = s_v on the invading side of the chord for κ > 0 (the
    arc bulges into the defending pore, towards ``side``), on the defending side for κ < 0.
    The circle minus the two disks leaves two pieces joining disk i to disk j; the meniscus
    is the one nearer the defending side for κ > 0, nearer the invading side for κ < 0.
    """
    r = 1.0 / kap
    res = _circles_meet(ci, _s(r, ri, th), cj, _s(r, rj, th))
    if res is None:
        return None
    e = (cj - ci) / np.hypot(*(cj - ci))
    n = np.array([-e[1], e[0]])
    if np.dot(side - ci, n) < 0:
        n = -n
    o = res[0] if np.dot(res[0] - ci, n) * kap < 0 else res[1]
    ar = abs(r)
    cuts = []
    for cv, rv, lab in ((ci, ri, 0), (cj, rj, 1)):
        q = _circles_meet(o, ar, cv, rv)
        if q is None:
            return None
        cuts += [(np.arctan2(p[1] - o[1], p[0] - o[0]) % (2 * np.pi), lab) for p in q]
    cuts.sort()
    best = None
    for m in range(4):
        a0, l0 = cuts[m]
        a1, l1 = cuts[(m + 1) % 4]
        if l0 == l1:
            continue
        span = (a1 - a0) % (2 * np.pi)
        q = o + ar * np.array([np.cos(a0 + span / 2), np.sin(a0 + span / 2)])
        if np.hypot(*(q - ci)) < ri or np.hypot(*(q - cj)) < rj:
            continue
        y = np.dot(q - ci, n)
        if best is None or ((y > best[0]) == (kap > 0)):
            ts = a0 + span * np.linspace(0, 1, npts)
            pts = o + ar * np.stack([np.cos(ts), np.sin(ts)], -1)
            best = (y, pts[::-1] if l0 == 1 else pts)
    return None if best is None else (best[1], o, ar)


def _in_tri(p, a, b, c):
    def cr(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    s = np.sign(cr(b - a, c - a))
    return (s * cr(b - a, p - a) >= 0) & (s * cr(c - b, p - b) >= 0) & (s * cr(a - c, p - c) >= 0)


def brute_touches(tri, rads, m, kap, th, in_pore=True):
    """Does the arc of throat m (vertices m+1, m+2) enter disk m (inside the triangle)?"""
    i, j = (m + 1) % 3, (m + 2) % 3
    a = brute_arc(tri[i], rads[i], tri[j], rads[j], tri[m], kap, th)
    if a is None:
        return False
    pts = a[0]
    hit = np.hypot(*(pts - tri[m]).T) < rads[m]
    if in_pore:
        hit &= _in_tri(pts, *tri)
    return bool(np.any(hit))


def brute_overlaps(tri, rads, q, kap, th, in_pore=True):
    """Do the arcs of the two throats sharing vertex q cross (inside the triangle)?

    Crossings of circle 1 along the samples of arc 2 (sign changes of |x − o₁| − r),
    kept where the crossing lies on arc 1 (within two sample spacings of its samples).
    """
    i, k = (q + 1) % 3, (q + 2) % 3
    a1 = brute_arc(tri[i], rads[i], tri[q], rads[q], tri[k], kap, th)
    a2 = brute_arc(tri[q], rads[q], tri[k], rads[k], tri[i], kap, th)
    if a1 is None or a2 is None:
        return False
    p1, o1, r1 = a1
    p2 = a2[0]
    f = np.hypot(*(p2 - o1).T) - r1
    idx = np.nonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0]
    if idx.size == 0:
        return False
    w = f[idx] / (f[idx] - f[idx + 1])
    x = p2[idx] + w[:, None] * (p2[idx + 1] - p2[idx])
    spacing = np.max(np.hypot(*np.diff(p1, axis=0).T))
    near = np.array([np.min(np.hypot(*(p1 - xx).T)) for xx in x]) < 2 * spacing
    if in_pore:
        near &= _in_tri(x, *tri)
    return bool(np.any(near))


def brute_first(pred, lo, hi, n=400, iters=45):
    """First κ in [lo, hi] where ``pred`` holds: a scan of n points, then bisection."""
    ks = np.linspace(lo, hi, n)
    ks = ks[ks != 0]
    prev = None
    for k in ks:
        if pred(k):
            if prev is None:
                return k
            a, b = prev, k
            for _ in range(iters):
                m = 0.5 * (a + b) or 1e-12
                a, b = (a, m) if pred(m) else (m, b)
            return b
        prev = k
    return np.inf


def brute_pore(tri, rads, th_deg, men):
    """(κ_t, kind, throat) of a pore: min over burst, touch and overlap, all brute force."""
    th = np.radians(th_deg)
    lims = [brute_limits(np.hypot(*(tri[(m + 1) % 3] - tri[(m + 2) % 3])),
                         rads[(m + 1) % 3], rads[(m + 2) % 3], th) for m in range(3)]
    shrink = 1 - 1e-9  # stay strictly inside the family, where the arc exists
    res = []
    for m in range(3):
        if men[m]:
            lo, hi = lims[m]
            res.append((hi, cap.BURST, m))
            res.append((brute_first(lambda k: brute_touches(tri, rads, m, k, th),
                                    lo * shrink, hi * shrink), cap.TOUCH, m))
    for q in range(3):
        a, b = (q + 2) % 3, (q + 1) % 3
        if men[a] and men[b]:
            lo, hi = max(lims[a][0], lims[b][0]), min(lims[a][1], lims[b][1])
            res.append((brute_first(lambda k: brute_overlaps(tri, rads, q, k, th),
                                    lo * shrink, hi * shrink), cap.OVERLAP, a))
    return min(res)


def random_pore(rng):
    """A perturbed lattice triangle, open throats (w > 0.003), no grain crossing an edge."""
    while True:
        tri = LATTICE + rng.normal(0, 0.2, (3, 2))
        rads = rng.uniform(0.1, 0.5, 3)
        ok = True
        for m in range(3):
            i, j = (m + 1) % 3, (m + 2) % 3
            e = tri[j] - tri[i]
            if np.hypot(*e) - rads[i] - rads[j] < 0.003:
                ok = False
            cr = e[0] * (tri[m] - tri[i])[1] - e[1] * (tri[m] - tri[i])[0]
            if abs(cr) / np.hypot(*e) < 1.05 * rads[m]:
                ok = False
        if ok:
            return tri, rads


# --------------------------------------------------------------------------------------
# burst


TABLE = {  # κ_burst·w/2 for R = 1 (docs/capillary.md, “Equations”; docs/model.md §R4.2)
    0.2: [1.000, 0.879, 0.561, 0.218, 0.085, 0.054],
    1.0: [1.000, 0.912, 0.690, 0.447, 0.290, 0.219],
}
TABLE_THETA = [180.0, 150.0, 120.0, 90.0, 60.0, 30.0]


@pytest.mark.parametrize("w", sorted(TABLE))
def test_burst_table(w):
    th = np.array(TABLE_THETA)
    got = np.asarray(cap.burst_curvature(2.0 + w, 1.0, 1.0, th)) * w / 2
    np.testing.assert_array_equal(np.round(got, 3), TABLE[w])
    closed = np.asarray(cap.burst_curvature_equal(w, 1.0, th)) * w / 2
    np.testing.assert_allclose(got, closed, rtol=1e-13)
    assert got[0] == pytest.approx(1.0, rel=1e-14)  # θ = 180°: the classical 2/w


def test_unequal_burst_reduces_to_equal():
    rng = np.random.default_rng(3)
    R = rng.uniform(0.1, 2.0, 200)
    w = R * 10 ** rng.uniform(-3, 0.5, 200)
    th = rng.uniform(0.0, 180.0, 200)
    got = cap.burst_curvature(2 * R + w, R, R, th)
    np.testing.assert_allclose(got, cap.burst_curvature_equal(w, R, th), rtol=1e-12)
    # closed form r = R cos θ + √(d²/4 − R² sin² θ), written out here
    t = np.radians(th)
    r = R * np.cos(t) + np.sqrt((R + w / 2) ** 2 - (R * np.sin(t)) ** 2)
    np.testing.assert_allclose(got, 1 / r, rtol=1e-12)


def test_unequal_burst_by_direct_construction():
    """Just below κ_burst (and above κ_min) a centre o with |o − c_v| = s_v exists; just
    beyond, it does not: circles of radii s_i, s_j about centres d apart must meet."""
    rng = np.random.default_rng(4)
    for _ in range(200):
        ri, rj = rng.uniform(0.05, 2.0, 2)
        d = ri + rj + rng.uniform(1e-3, 2.0)
        th = rng.uniform(1.0, 179.0)
        kb = float(cap.burst_curvature(d, ri, rj, th))
        km = float(cap.receding_curvature(d, ri, rj, th))
        assert km < 0 < kb
        t = np.radians(th)
        eps = 1e-7
        assert _exists(d, ri, rj, kb * (1 - eps), t) and not _exists(d, ri, rj, kb * (1 + eps), t)
        assert _exists(d, ri, rj, km * (1 - eps), t) and not _exists(d, ri, rj, km * (1 + eps), t)
        # and the symmetric roles of i and j
        assert float(cap.burst_curvature(d, rj, ri, th)) == pytest.approx(kb, rel=1e-12)


# --------------------------------------------------------------------------------------
# arc geometry and conventions


def test_arc_matches_construction_and_contact_angle():
    """Contact points against the brute-force construction, and the angle at the contact
    line measured through the invading fluid (outside the grain, on the concave side of the
    arc for κ > 0, convex for κ < 0) equals θ."""
    rng = np.random.default_rng(5)
    for _ in range(12):
        ci, cj = np.array([0.0, 0.0]), np.array([rng.uniform(1.0, 1.6), rng.uniform(-0.2, 0.2)])
        ri, rj = rng.uniform(0.2, 0.45, 2)
        side = np.array([0.5, 2.0])
        th = rng.uniform(10, 170)
        km, kb = brute_limits(np.hypot(*cj), ri, rj, np.radians(th))
        for kap in (km * 0.7, km * 0.1, kb * 0.1, kb * 0.95):
            pts, o, ar = brute_arc(ci, ri, cj, rj, side, kap, np.radians(th))
            g = cap.meniscus_arc(ci, ri, cj, rj, side, kap, th)
            assert bool(g.exists)
            np.testing.assert_allclose(g.contact_i, pts[0], atol=1e-12)
            np.testing.assert_allclose(g.contact_j, pts[-1], atol=1e-12)
            np.testing.assert_allclose(g.contact_i + g.normal_i / kap, o, atol=1e-9 / abs(kap))
            assert np.sign(float(g.turn)) == np.sign(kap) and abs(float(g.turn)) < np.pi
            # wedge of invading fluid at p_i, by sampling a small circle around it
            p = np.asarray(g.contact_i)
            phis = np.linspace(0, 2 * np.pi, 200001)[:-1]
            ring = p + 1e-6 * np.stack([np.cos(phis), np.sin(phis)], -1)
            outside_grain = np.hypot(*(ring - ci).T) > ri
            concave = np.hypot(*(ring - o).T) < ar
            invader = outside_grain & (concave if kap > 0 else ~concave)
            wedge = np.degrees(invader.mean() * 2 * np.pi)
            assert wedge == pytest.approx(th, abs=0.01)


def test_segment_area_and_capacitor():
    """Segment area against the shoelace area of the sampled arc and its chord; at θ = 180°
    the burst arc is a semicircle of radius w/2, so v_c = h π w²/8."""
    ci, cj, side = np.array([0.0, 0.0]), np.array([1.3, 0.1]), np.array([0.6, 1.5])
    ri, rj, th = 0.35, 0.5, 65.0
    km, kb = brute_limits(np.hypot(*cj), ri, rj, np.radians(th))
    for kap in (km * 0.8, -1e-3, 1e-3, kb * 0.5, kb * 0.999):
        pts = brute_arc(ci, ri, cj, rj, side, kap, np.radians(th), npts=20001)[0]
        x, y = pts[:, 0], pts[:, 1]
        shoelace = 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        # orientation: positive when the arc bulges to the defending side (κ > 0)
        e = (cj - ci) / np.hypot(*(cj - ci))
        sgn = -np.sign(e[0] * (side - ci)[1] - e[1] * (side - ci)[0])
        got = float(cap.segment_area(ci, ri, cj, rj, side, kap, th))
        assert got == pytest.approx(sgn * shoelace, rel=1e-6, abs=1e-12)
    # regular through the flat arc (the brute force loses digits to the far centre there)
    flat = [float(cap.segment_area(ci, ri, cj, rj, side, k, th)) for k in (-1e-9, 0.0, 1e-9)]
    assert flat[1] == 0.0 and flat[0] < 0 < flat[2]
    assert flat[2] == pytest.approx(-flat[0], rel=1e-5)
    w, R, h = 0.2, 1.0, 0.33
    tri = np.array([[0.0, 0.0], [2 + w, 0.0], [1 + w / 2, 3.0]])  # throat 2: vertices 0, 1
    kb = float(cap.burst_curvature(2 + w, R, R, 180.0))
    v = cap.capacitor_volume(tri, np.array([R, R, 0.5]), 180.0, np.array([False, False, True]),
                             kb, h)
    # 1e-7: at κ_burst the centre's height H = √(H²) turns the round-off of H² into ~1e-8
    assert float(v) == pytest.approx(h * np.pi * w**2 / 8, rel=1e-7)


#: Pore 38 of the tiny DEM pack at φ0 = 0.68 (seed 7), SI units, gap h = 330 µm: at 46° its
#: set {throat 1} bursts at κ = 4040 1/m. The jitted capacitor volume there once came out
#: 3.98e-13 m³ instead of 9.33e-12 m³ (a guard value of √ leaking at H² ≈ 0: docs/capillary.md,
#: "Compile-path independence").
PORE_38 = (np.array([[0.0009159263691590231, 0.00017911065111502335],
                     [0.0013859756862837187, 0.0002833441562520011],
                     [0.0009497984148217593, 0.0005369558733851459]]),
           np.array([0.00014522070037730966, 0.00015242441388728348, 0.00015015682117057634]), 46.0, 330e-6)


def test_capacitor_volume_at_burst_compile_paths():
    """v_c of PORE_38 at its burst curvature and 1 ulp either side: the same from eager code,
    a jit returning v_c alone (the program that leaked), a batch of 8 and a vmap over θ, to
    1e-12 relative (rounding of different fusions; at κ_burst ∂v/∂κ is infinite, so this also
    checks that the arc is taken at the end of its family exactly); and equal to h × the
    shoelace area of the brute-force arc at κ_b(1 − 1e-10): 1e-4, the √(1e-10) ≈ 1e-5 of the
    square-root approach to the burst plus the sampling of the arc (20001 points, ~1e-8)."""
    tri, rads, th, h = PORE_38
    men = np.array([False, True, False])
    kb = float(cap.burst_curvature(np.hypot(*(tri[0] - tri[2])), rads[2], rads[0], th))
    one = jax.jit(cap.capacitor_volume)
    many = jax.jit(cap.capacitor_volume)
    over_theta = jax.jit(jax.vmap(lambda t, k: cap.capacitor_volume(tri, rads, t, men, k, h), in_axes=(0, None)))
    for k in (kb, np.nextafter(kb, 0.0), np.nextafter(kb, np.inf)):
        ref = float(cap.capacitor_volume(tri, rads, th, men, k, h))
        got = [float(one(tri, rads, th, men, k, h)),
               *np.asarray(many(np.broadcast_to(tri, (8, 3, 2)), np.broadcast_to(rads, (8, 3)), th,
                                np.broadcast_to(men, (8, 3)), k, h)),
               float(over_theta(np.array([th, 120.0]), k)[0])]
        np.testing.assert_allclose(got, ref, rtol=1e-12)
    pts = brute_arc(tri[2], rads[2], tri[0], rads[0], tri[1], kb * (1 - 1e-10), np.radians(th), npts=20001)[0]
    x, y = pts[:, 0], pts[:, 1]
    shoelace = abs(0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    assert ref == pytest.approx(h * shoelace, rel=1e-4)


# --------------------------------------------------------------------------------------
# the false overlap of docs/capillary.md, the “inside the defending pore” rule


def test_regular_lattice_false_overlap():
    """R/a = 0.3, θ = 170°: two arcs sharing a disk would 'overlap' behind it already at
    the receding limit κ_min = −1.26/a; inside the pore they never meet, and the pore bursts
    at 4.95/a (the closed form gives 4.9545; docs/model.md §R4.2)."""
    R, th = 0.3, 170.0
    rads = np.full(3, R)
    kb = float(cap.burst_curvature(1.0, R, R, th))
    km = float(cap.receding_curvature(1.0, R, R, th))
    t = np.radians(th)
    r_b = R * np.cos(t) + np.sqrt(0.25 - (R * np.sin(t)) ** 2)
    assert kb == pytest.approx(1 / r_b, rel=1e-14)
    assert kb == pytest.approx(4.9545, abs=1e-4) and km == pytest.approx(-1.2615, abs=1e-4)
    c0, c1, c2 = LATTICE
    # without the rule: the far-side meeting at the lower end of the family
    assert float(cap.overlap_curvature(c1, R, c0, R, c2, R, th, in_pore_only=False)) == \
        pytest.approx(km, rel=1e-12)
    assert not brute_overlaps(LATTICE, rads, 0, km * (1 - 1e-9), t)
    assert brute_overlaps(LATTICE, rads, 0, km * (1 - 1e-9), t, in_pore=False)
    # with it: no overlap and no touch before κ_burst, the top of the family: the pore bursts
    for men in ([True, True, False], [True, True, True]):
        out = pore_jit(LATTICE, rads, th, np.array(men))
        assert int(out.kind) == cap.BURST
        assert float(out.kappa) == pytest.approx(kb, rel=1e-14)


# --------------------------------------------------------------------------------------
# touch and overlap against brute force

# Tolerance: the brute force samples each arc at 4001 points; a touch is seen once a
# sample enters the disk, which delays it by the sagitta of one sample step (~1e-8 of the
# lattice spacing here), i.e. ~1e-7 in κ·a; crossings are accepted within two sample
# spacings of the other arc, which advances an overlap at a contact-point meeting by up
# to ~2e-5 in κ·a. 1e-4 covers both with margin.
ATOL = 1e-4


@pytest.mark.parametrize("th", [30.0, 60.0, 90.0, 120.0])
def test_lattice_overlap(th):
    """Regular lattice, R/a = 0.3, menisci in the two throats at vertex 0: the pore is
    invaded by their overlap, against brute force; at θ = 60° the flat arcs' contact points
    (β = 90° − θ = 30° each) meet on the shared disk: κ = 0."""
    R = 0.3
    out = pore_jit(LATTICE, np.full(3, R), th, [False, True, True])
    t = np.radians(th)
    km, kb = brute_limits(1.0, R, R, t)
    want = brute_first(lambda k: brute_overlaps(LATTICE, np.full(3, R), 0, k, t),
                       km * (1 - 1e-9), kb * (1 - 1e-9))
    assert int(out.kind) == cap.OVERLAP and {int(out.throat), int(out.other)} == {1, 2}
    assert float(out.kappa) == pytest.approx(want, abs=ATOL)
    if th == 60.0:
        assert abs(float(out.kappa)) < 1e-12


TOUCH_CASES = [
    # (triangle, radii, θ): third disk close above the throat (dense packing)
    (np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.5]]), np.array([0.3, 0.3, 0.3]), 150.0),
    (np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.62]]), np.array([0.3, 0.3, 0.3]), 100.0),
    (np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.62]]), np.array([0.3, 0.3, 0.3]), 30.0),
    (np.array([[0.0, 0.0], [1.1, 0.05], [0.35, 0.55]]), np.array([0.25, 0.4, 0.22]), 70.0),
    # strong imbibition, the third disk nestled between the two: negative touch curvature
    (np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.58]]), np.array([0.4, 0.4, 0.25]), 15.0),
]


@pytest.mark.parametrize("case", range(len(TOUCH_CASES)))
def test_touch_brute_force(case):
    """A meniscus in throat 2 (vertices 0, 1) touches disk 2 before it bursts."""
    tri, rads, th = TOUCH_CASES[case]
    t = np.radians(th)
    km, kb = brute_limits(np.hypot(*(tri[1] - tri[0])), rads[0], rads[1], t)
    want = brute_first(lambda k: brute_touches(tri, rads, 2, k, t), km * (1 - 1e-9),
                       kb * (1 - 1e-9))
    assert want < kb, "the case should touch"
    out = pore_jit(tri, rads, th, [False, False, True])
    assert int(out.kind) == cap.TOUCH and int(out.throat) == 2
    assert float(out.kappa) == pytest.approx(want, abs=ATOL)
    if case == len(TOUCH_CASES) - 1:
        assert float(out.kappa) < 0


#: Pore 196 of the tiny DEM pack at φ0 = 0.68 (seed 7), in units of 100 µm: at 46° the arc of
#: throat 0 touches disk 0 at κ ≈ −0.43 (1/(100 µm)), well above the receding limit
#: κ_min ≈ −0.78. Differently compiled tables once returned κ_min here (docs/capillary.md,
#: "Compile-path independence").
PORE_196 = (np.array([[6.46829608, -3.62294274], [6.37589077, -0.91628455], [3.93692391, -4.86320564]]),
            np.array([1.47516535, 1.22121012, 1.24419056]), 46.0)


def test_touch_near_receding_limit_brute_force():
    """The touch of PORE_196 against the brute force, and not at κ_min; the same value from a
    scalar call and from batches of 8 and 200 copies (vectorised code rounds differently;
    the search must not depend on it): 1e-12 relative, the rounding of different fusions
    of the same arithmetic (a different branch moves κ by ≳ 0.4)."""
    tri, rads, th = PORE_196
    t = np.radians(th)
    km, kb = brute_limits(np.hypot(*(tri[2] - tri[1])), rads[1], rads[2], t)
    want = brute_first(lambda k: brute_touches(tri, rads, 0, k, t), km * (1 - 1e-9), kb * (1 - 1e-9))
    men = [True, False, False]
    out = pore_jit(tri, rads, th, men)
    assert int(out.kind) == cap.TOUCH and int(out.throat) == 0
    assert float(out.kappa) == pytest.approx(want, abs=ATOL)
    assert float(out.kappa) > 0.9 * km + 0.1 * kb
    for n in (8, 200):
        many = pore_jit(np.broadcast_to(tri, (n, 3, 2)), np.broadcast_to(rads, (n, 3)), np.full(n, th),
                        np.broadcast_to(men, (n, 3)))
        np.testing.assert_allclose(np.asarray(many.kappa), float(out.kappa), rtol=1e-12)


def test_pore_events_serve_every_meniscus_set():
    """select_threshold(pore_events(pore), set) = pore_threshold(pore, set) for all 8 sets of
    random pores (the events do not depend on the set; the tables evaluate them once per
    pore). 1e-12 relative: the same search compiled in two programs; kinds exactly."""
    tri, rads, th, _ = _batch(8, 5)
    ev = jax.jit(cap.pore_events)(tri, rads, th)
    bits = np.array([[(s >> m) & 1 for m in range(3)] for s in range(8)], bool)
    sel = jax.jit(cap.select_threshold)(cap.PoreEvents(*(e[:, None] for e in ev)),
                                        np.broadcast_to(bits, (len(th), 8, 3)))
    for s in range(8):
        one = pore_jit(tri, rads, th, np.broadcast_to(bits[s], (len(th), 3)))
        np.testing.assert_allclose(np.asarray(sel.kappa)[:, s], np.asarray(one.kappa), rtol=1e-12)
        for f in ("kind", "throat", "other"):
            np.testing.assert_array_equal(np.asarray(getattr(sel, f))[:, s], np.asarray(getattr(one, f)))
    assert np.all(np.isposinf(np.asarray(sel.kappa)[:, 0]))


def test_pore_threshold_brute_force():
    """Random polydisperse pores and menisci: κ_t and the kind of event against brute force."""
    rng = np.random.default_rng(11)
    kinds = set()
    for _ in range(10):
        tri, rads = random_pore(rng)
        th = rng.uniform(5, 179.9)
        men = rng.random(3) < 0.7
        men[rng.integers(3)] = True
        out = pore_jit(tri, rads, th, men)
        want, kind, throat = brute_pore(tri, rads, th, men)
        assert float(out.kappa) == pytest.approx(want, abs=ATOL * max(1.0, abs(want)))
        assert int(out.kind) == kind and int(out.throat) == throat
        kinds.add(kind)
    assert kinds == {cap.BURST, cap.TOUCH, cap.OVERLAP}


# --------------------------------------------------------------------------------------
# vectorisation, masking, gradients


def _batch(n, seed):
    rng = np.random.default_rng(seed)
    tri, rads = zip(*[random_pore(rng) for _ in range(n)])
    th = rng.uniform(10, 175, n)
    men = rng.random((n, 3)) < 0.6
    return np.array(tri), np.array(rads), th, men


def test_vmap_equals_loop_and_masked_lanes():
    tri, rads, th, men = _batch(6, 21)
    men[2] = False  # a pore with no meniscus
    tri[3], rads[3], men[3] = 0.0, 0.0, False  # a padding lane: all zeros
    out = pore_jit(tri, rads, th, men)
    for b in range(len(th)):
        one = pore_jit(tri[b], rads[b], th[b], men[b])
        # same branch, same value up to the rounding of vectorised code
        assert float(out.kappa[b]) == pytest.approx(float(one.kappa), rel=1e-12)
        for f in ("kind", "throat", "other"):
            assert np.asarray(getattr(out, f))[b] == np.asarray(getattr(one, f))
    for b in (2, 3):
        assert np.isposinf(out.kappa[b]) and int(out.kind[b]) == cap.NONE
        assert int(out.throat[b]) == -1 and int(out.other[b]) == -1


def test_gradients_finite_on_masked_lanes_and_match_fd():
    """Gradients of κ_t w.r.t. positions, radii and θ: finite everywhere, zero on a pore
    with no meniscus and on a padding pore (all zeros), and equal to central differences
    on a burst, a touch and an overlap pore (the touch and overlap derivatives are
    implicit: dκ = −(∂f/∂p)/(∂f/∂κ) of the onset function)."""
    tri, rads, th, men = _batch(6, 21)
    men[2] = False
    tri[3], rads[3], men[3] = 0.0, 0.0, False
    # one pore of each kind of event, none at a tie between two events
    tri[4], rads[4], th[4], men[4] = LATTICE, np.full(3, 0.3), 170.0, [True, False, False]
    tri[5], rads[5], th[5], men[5] = TOUCH_CASES[3][0], TOUCH_CASES[3][1], 70.0, [0, 0, 1]
    tri[1], rads[1], th[1], men[1] = LATTICE, np.full(3, 0.3), 80.0, [True, True, False]
    out = pore_jit(tri, rads, th, men)
    assert list(np.asarray(out.kind)[[4, 5, 1]]) == [cap.BURST, cap.TOUCH, cap.OVERLAP]

    def kappa(tri, rads, th, men):
        k = cap.pore_threshold(tri, rads, th, men).kappa
        return jnp.where(jnp.isfinite(k), k, 0.0)

    grad = jax.jit(jax.grad(kappa, argnums=(0, 1, 2)))
    eps = 1e-6
    for b in range(len(th)):
        g = [np.asarray(x) for x in grad(tri[b], rads[b], th[b], men[b])]
        for x in g:
            assert np.all(np.isfinite(x))
            if b in (2, 3):
                assert np.all(x == 0.0)
        if b not in (4, 5, 1):
            continue
        for arg, idx in ((0, (1, 0)), (0, (2, 1)), (1, (0,)), (1, (2,)), (2, ())):
            xp = [np.array(x) for x in (tri[b], rads[b], th[b])]
            xm = [np.array(x) for x in (tri[b], rads[b], th[b])]
            xp[arg][idx] += eps
            xm[arg][idx] -= eps
            fd = (float(pore_jit(*xp, men[b]).kappa)
                  - float(pore_jit(*xm, men[b]).kappa)) / (2 * eps)
            assert g[arg][idx] == pytest.approx(fd, rel=1e-5, abs=1e-6), (b, arg, idx)


# --------------------------------------------------------------------------------------
# pressures and the pore body


def test_pressures():
    gamma, h = 13e-3, 330e-6
    for th in (46.0, 90.0, 140.0):
        c = np.cos(np.radians(th))
        assert float(cap.battery_pressure(gamma, th, h)) == pytest.approx(-2 * gamma * c / h)
        assert float(cap.pressure_jump(0.0, gamma, th, h)) == \
            pytest.approx(float(cap.battery_pressure(gamma, th, h)), abs=1e-12)
        assert float(cap.entry_pressure(1e4, gamma, th, h)) == \
            pytest.approx(gamma * (1e4 - 2 * c / h), abs=1e-9)
        assert float(cap.body_pressure(50e-6, gamma, th, h)) == \
            pytest.approx(-gamma * c * (1 / 50e-6 + 2 / h), abs=1e-9)
    assert float(cap.battery_pressure(gamma, 90.0, h)) == pytest.approx(0.0, abs=1e-12)
    # drainage: the flat meniscus already costs pressure, imbibition it pulls
    p_drain = float(cap.battery_pressure(gamma, 140.0, h))
    assert p_drain > 0 > float(cap.battery_pressure(gamma, 46.0, h))


def test_inscribed_radius():
    R = 0.3
    rho = float(cap.inscribed_radius(LATTICE, np.full(3, R)))
    assert rho == pytest.approx(1 / SQ3 - R, rel=1e-13)  # circumradius a/√3 minus R
    rng = np.random.default_rng(8)
    for _ in range(20):
        tri, rads = random_pore(rng)
        rho = float(cap.inscribed_radius(tri, rads))
        # a centre x with |x − c_v| = ρ + R_v for v = 1, 2 (two circles) must also be at
        # ρ + R_3 from the third
        assert rho > 0
        pts = _circles_meet(tri[0], rho + rads[0], tri[1], rho + rads[1])
        gap = min(abs(np.hypot(*(x - tri[2])) - rho - rads[2]) for x in pts)
        assert gap < 1e-9

"""Pattern measures on synthetic patterns of known dimension and shape."""

import heapq
import math

import numpy as np
import pytest

from jwet.analysis import patterns as pa
from jwet.flow.trapping import DEFENDING, FRONT, INVADED, TRAPPED

R_OUT = 13.25e-3
R_IN = 0.5e-3
SPACING = 0.15e-3  # pore spacing of the paper's packs (about two pores per grain of d = 0.3 mm)


def hex_points(half_width, spacing, jitter, seed=0):
    """A jittered triangular lattice covering [−w, w]², and the area of its tiles."""
    rng = np.random.default_rng(seed)
    xs = np.arange(-half_width - spacing, half_width + spacing, spacing)
    ys = np.arange(-half_width - spacing, half_width + spacing, spacing * math.sqrt(3) / 2)
    pts = np.array([(x + (spacing / 2 if k % 2 else 0.0), y)
                    for k, y in enumerate(ys) for x in xs])
    pts += jitter * spacing * rng.uniform(-1, 1, pts.shape)
    return pts, np.full(len(pts), spacing**2 * math.sqrt(3) / 2)


@pytest.fixture(scope="module")
def lattice():
    return hex_points(R_OUT, SPACING, jitter=0.2)


def invasion_percolation(n, seed):
    """Invasion percolation (no trapping) on an n × n site lattice, from the centre to the edge."""
    rng = np.random.default_rng(seed)
    threshold = rng.random((n, n))
    invaded = np.zeros((n, n), bool)
    seen = np.zeros((n, n), bool)
    c = n // 2
    heap = [(0.0, c, c)]
    seen[c, c] = True
    while heap:
        _, i, j = heapq.heappop(heap)
        invaded[i, j] = True
        if i in (0, n - 1) or j in (0, n - 1):
            break
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if not seen[a, b]:
                seen[a, b] = True
                heapq.heappush(heap, (threshold[a, b], a, b))
    return np.argwhere(invaded).astype(float)


def test_filled_disk_is_two_dimensional_and_compact(lattice):
    # A compact invaded disk of radius R_out (88 pore spacings, the paper's cell). Box counting
    # of a *finite* disk is biased low by the outline boxes, N(ε) ≈ π(R/ε)² + O(R/ε): over the
    # default range [2 s, L/8] the measured D is 1.90–1.93 (tile areas, void-like areas, or
    # centres alike), so 0.1 covers the bias with a margin of ≈ 0.03.
    pts, area = lattice
    mask = np.hypot(*pts.T) < R_OUT
    for areas in (area, 0.3 * area, None):  # tiles, void areas at porosity 0.3, centres only
        d, sizes, counts = pa.box_counting_dimension(pts, areas, mask)
        assert abs(d - 2.0) < 0.1, (d, sizes, counts)
        assert len(sizes) >= 5 and np.all(np.diff(counts) <= 0)
    stats = pa.front_roughness(pts, area, mask & (np.hypot(*pts.T) > R_IN), R_IN, R_OUT)
    # Compactness: the tiles fill the disk; r_max exceeds R by one pore radius, so
    # compactness ≈ (R/(R + r_eq))² ≈ 0.99 (measured 0.99); a circular front has cv ≈ 0
    # (measured 6e-4, the lattice's staircase).
    assert stats.compactness > 0.9
    assert stats.front_cv < 0.01
    assert stats.rim_fraction == pytest.approx(1.0, abs=2 * SPACING / R_OUT)


def test_straight_line_is_one_dimensional():
    # 1001 points on a segment, axis-aligned and oblique: D is 1 up to the staircase of the
    # raster and the partial boxes at the ends (measured 0.98–1.00); 0.15 is the brief's
    # tolerance, a factor 7 above the deviation seen.
    x = np.linspace(0.0, 10e-3, 1001)
    for slope in (0.0, 0.3, 1.0):
        pts = np.c_[x, slope * x]
        keep = np.ones(len(x), bool)
        for areas in (None, np.full(len(x), (10e-6) ** 2)):
            d, _, _ = pa.box_counting_dimension(pts, areas, keep)
            assert abs(d - 1.0) < 0.15, (slope, d)


def test_sierpinski_gasket():
    # Pascal's triangle mod 2 on a 256² lattice: the Sierpinski gasket, D = log 3 / log 2 =
    # 1.585. √2-spaced boxes and rotations sample its lacunarity (N(ε) oscillates about the
    # power law): measured 1.55–1.65, so 0.1.
    n = 256
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    mask = ((i & j) == 0).ravel()
    pts = np.c_[i.ravel(), j.ravel()].astype(float) * 20e-6
    area = np.full(n * n, (20e-6) ** 2)
    for angle in (0.0, 0.4):
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        d, _, _ = pa.box_counting_dimension(pts @ rot.T, area, mask)
        assert abs(d - math.log(3) / math.log(2)) < 0.1, (angle, d)


def test_invasion_percolation_cluster_is_fractal():
    # The capillary-fingering pattern of a rigid medium (regime III) is an invasion-
    # percolation cluster, D → 91/48 ≈ 1.90 for large clusters; stopped at breakthrough on a
    # 129–257 lattice the finite-size dimension reads 1.6–1.75 (4 seeds each measured).
    # The brief's window 1.5 < D < 1.9 separates it from lines and compact disks.
    for n, seed in ((129, 0), (257, 1)):
        pts = invasion_percolation(n, seed)
        keep = np.ones(len(pts), bool)
        d, _, _ = pa.box_counting_dimension(pts, np.ones(len(pts)), keep)
        assert 1.5 < d < 1.9, (n, seed, d)
        stats = pa.front_roughness(pts - n // 2, np.ones(len(pts)), keep, 0.5, n / 2)
        assert stats.compactness < 0.5  # a ramified cluster fills little of its disk


def test_fingers_are_rough_and_not_compact(lattice):
    # Three straight fingers 4 spacings wide from the port to the rim: a thin pattern with
    # an angular front (most sectors stay at R_in).
    pts, area = lattice
    r = np.hypot(*pts.T)
    mask = (r > R_IN) & (r < R_OUT)
    finger = np.zeros(len(pts), bool)
    for phi in (0.0, 2.1, 4.2):
        along = pts @ np.array([math.cos(phi), math.sin(phi)])
        across = pts @ np.array([-math.sin(phi), math.cos(phi)])
        finger |= (along > 0) & (np.abs(across) < 2 * SPACING)
    stats = pa.front_roughness(pts, area, mask & finger, R_IN, R_OUT)
    assert stats.compactness < 0.1
    assert stats.front_cv > 1.0
    assert stats.rim_fraction > 0.98


def test_front_roughness_empty_and_errors(lattice):
    pts, area = lattice
    stats = pa.front_roughness(pts, area, np.zeros(len(pts), bool), R_IN, R_OUT)
    assert stats.r_max == R_IN and stats.compactness == pytest.approx(1.0)
    assert stats.front_cv == 0.0
    with pytest.raises(ValueError, match="areas"):
        pa.front_roughness(pts, None, np.ones(len(pts), bool), R_IN, R_OUT)
    with pytest.raises(ValueError, match="r_in < r_out"):
        pa.front_roughness(pts, area, np.ones(len(pts), bool), R_OUT, R_IN)


def test_box_counting_errors(lattice):
    pts, area = lattice
    with pytest.raises(ValueError, match="at least 2 pores"):
        pa.box_counting_dimension(pts, area, np.arange(len(pts)) == 0)
    with pytest.raises(ValueError, match="box sizes"):  # 5 pores: no range between 2 s and L/8
        pa.box_counting_dimension(pts, area, np.arange(len(pts)) < 5)
    with pytest.raises(ValueError, match="power of two"):
        pa.box_counting_dimension(pts, area, np.ones(len(pts), bool), grid=500)
    with pytest.raises(ValueError, match=r"mask must be"):
        pa.box_counting_dimension(pts, area, np.ones(3, bool))


def test_trapped_fraction():
    state = np.array([INVADED] * 6 + [TRAPPED] * 2 + [FRONT] * 3 + [DEFENDING] * 5)
    assert pa.trapped_fraction(state) == pytest.approx(2 / 8)
    valid = np.ones(len(state), bool)
    valid[6] = False  # a padded slot is not counted
    assert pa.trapped_fraction(state, valid) == pytest.approx(1 / 7)
    batch = np.stack([state, np.full(len(state), DEFENDING)])
    out = pa.trapped_fraction(batch)
    assert out[0] == pytest.approx(0.25) and math.isnan(out[1])  # nothing invaded: NaN


@pytest.mark.parametrize("half_width", [2, 4])
def test_finger_width_of_straight_fingers(lattice, half_width):
    """Three radial fingers of width 2·half_width pore spacings: the measured width is
    that width to 10 % (measured 1.4 % and 0.5 %; the tiles of a jittered lattice along a
    finger's edge are in or out by their centres, up to ±half a spacing per edge)."""
    pts, area = lattice
    r = np.hypot(*pts.T)
    finger = np.zeros(len(pts), bool)
    for phi in (0.0, 2.1, 4.2):
        along = pts @ np.array([math.cos(phi), math.sin(phi)])
        across = pts @ np.array([-math.sin(phi), math.cos(phi)])
        finger |= (along > 0) & (np.abs(across) < half_width * SPACING)
    mask = (r > R_IN) & (r < R_OUT) & finger
    w = pa.finger_width(pts, area, mask, R_IN)
    assert w == pytest.approx(2 * half_width * SPACING, rel=0.1)


def test_finger_width_of_a_compact_pattern_is_its_circumference(lattice):
    """A filled disk has no gap in any ring: each ring is one finger as wide as the ring,
    so the width is the median ring circumference, far above any finger (here > 20 mm,
    the 5 d threshold of the classifier being 1.5 mm)."""
    pts, area = lattice
    r = np.hypot(*pts.T)
    w = pa.finger_width(pts, area, (r > R_IN) & (r < 8e-3), R_IN)
    assert w > 20e-3


def test_finger_width_short_pattern_and_errors(lattice):
    pts, area = lattice
    r = np.hypot(*pts.T)
    assert math.isnan(pa.finger_width(pts, area, (r > R_IN) & (r < 1.2e-3), R_IN))
    assert math.isnan(pa.finger_width(pts, area, np.zeros(len(pts), bool), R_IN))
    with pytest.raises(ValueError, match="areas"):
        pa.finger_width(pts, None, r < 5e-3, R_IN)

"""Independent references for the network tests (numpy/scipy; no jwet.network code).

* :func:`analytic_void_area`: A_cell − Σ |D_i ∩ annulus| + Σ_{i<j} |D_i ∩ D_j|, with the
  circle–circle intersection written as two circular segments (not jwet's arccos form).
* :func:`quadrature_void_area`: the void area inside one triangle by 1-D adaptive
  quadrature over x of the exact length of {y : (x, y) ∈ T ∩ annulus, outside every disk}.
  No assumption on how grains sit in the triangle: the check for the per-pore formula.
* :func:`regularity_margin`: the brute-force empty-power-circle test of a triangulation.
* :func:`inlet_pressure`: single-phase steady flow on a network (scipy sparse solve).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spl
from scipy.integrate import quad
from scipy.spatial import cKDTree


def disk_intersection(d, r1, r2):
    """|D1 ∩ D2| for centre distance d (arrays), as the sum of two circular segments.

    With the half chord c = √((−d+r1+r2)(d+r1−r2)(d−r1+r2)(d+r1+r2)) / (2d) and the
    distances h1 = (d² + r1² − r2²)/(2d), h2 = d − h1 from the centres to the chord, each
    segment is r² atan2(c, h) − h c (atan2 stays accurate where arccos(h/r) does not: a
    grain barely touching the rim cuts a segment of 1e-6 of the rim's radius).
    """
    d, r1, r2 = np.broadcast_arrays(np.asarray(d, float), np.asarray(r1, float), np.asarray(r2, float))
    out = np.zeros(d.shape)
    contained = d <= np.abs(r1 - r2)
    out[contained] = math.pi * np.minimum(r1, r2)[contained] ** 2
    part = (d < r1 + r2) & ~contained
    dd, a, b = d[part], r1[part], r2[part]
    c = np.sqrt((-dd + a + b) * (dd + a - b) * (dd - a + b) * (dd + a + b)) / (2 * dd)
    h1 = (dd * dd + a * a - b * b) / (2 * dd)
    h2 = dd - h1
    out[part] = a * a * np.arctan2(c, h1) - h1 * c + b * b * np.arctan2(c, h2) - h2 * c
    return out


def analytic_void_area(pos, radii, scene):
    """Exact void area of the cell (no point in three grains assumed)."""
    rc = np.sqrt((pos**2).sum(1))
    in_cell = disk_intersection(rc, radii, scene.outer_radius) - disk_intersection(rc, radii, scene.inner_radius)
    pairs = cKDTree(pos).query_pairs(2 * radii.max(), output_type="ndarray")
    lens = disk_intersection(np.sqrt(((pos[pairs[:, 0]] - pos[pairs[:, 1]]) ** 2).sum(1)),
                             radii[pairs[:, 0]], radii[pairs[:, 1]]).sum() if len(pairs) else 0.0
    return scene.cell_area - in_cell.sum() + lens


def quadrature_void_area(tri, pos, radii, scene, *, epsrel=1e-11):
    """Void area of the triangle ``tri`` (3, 2) within the annulus, outside all disks."""
    xs = tri[:, 0]
    x0, x1 = xs.min(), xs.max()
    lo_b, hi_b = tri.min(0), tri.max(0)
    near = np.flatnonzero((pos[:, 0] + radii > lo_b[0]) & (pos[:, 0] - radii < hi_b[0])
                          & (pos[:, 1] + radii > lo_b[1]) & (pos[:, 1] - radii < hi_b[1]))
    cx, cy, rr = pos[near, 0], pos[near, 1], radii[near]
    edges = [(tri[k], tri[(k + 1) % 3]) for k in range(3)]
    r_in, r_out = scene.inner_radius, scene.outer_radius

    def length(x):
        ys = []
        for a, b in edges:
            if (a[0] - x) * (b[0] - x) <= 0 and a[0] != b[0]:
                ys.append(a[1] + (x - a[0]) * (b[1] - a[1]) / (b[0] - a[0]))
        if len(ys) < 2 or abs(x) >= r_out:
            return 0.0
        s_out = math.sqrt(r_out * r_out - x * x)
        lo, hi = max(min(ys), -s_out), min(max(ys), s_out)
        if hi <= lo:
            return 0.0
        cuts = []
        if abs(x) < r_in:
            s = math.sqrt(r_in * r_in - x * x)
            cuts.append((-s, s))
        m = np.abs(cx - x) < rr
        s = np.sqrt(rr[m] ** 2 - (cx[m] - x) ** 2)
        cuts += list(zip(cy[m] - s, cy[m] + s))
        covered, cur_lo, cur_hi = 0.0, None, None
        for a, b in sorted((max(a, lo), min(b, hi)) for a, b in cuts if b > lo and a < hi):
            if cur_hi is None or a > cur_hi:
                if cur_hi is not None:
                    covered += cur_hi - cur_lo
                cur_lo, cur_hi = a, b
            else:
                cur_hi = max(cur_hi, b)
        if cur_hi is not None:
            covered += cur_hi - cur_lo
        return (hi - lo) - covered

    # Break points where the integrand is not smooth: vertices, tangent points, and the
    # crossings of every pair of circles and of every circle with an edge.
    circ = [(0.0, 0.0, r_in), (0.0, 0.0, r_out)] + list(zip(cx, cy, rr))
    extra = []
    for i, (xa, ya, ra) in enumerate(circ):
        for a, b in edges:
            d = b - a
            f = a - (xa, ya)
            qa, qb, qc = d @ d, 2 * f @ d, f @ f - ra * ra
            disc = qb * qb - 4 * qa * qc
            if disc > 0:
                for t in ((-qb - math.sqrt(disc)) / (2 * qa), (-qb + math.sqrt(disc)) / (2 * qa)):
                    if 0 <= t <= 1:
                        extra.append(a[0] + t * d[0])
        for xb, yb, rb in circ[i + 1:]:
            dd = math.hypot(xb - xa, yb - ya)
            if abs(ra - rb) < dd < ra + rb:
                l = (dd * dd + ra * ra - rb * rb) / (2 * dd)
                hh = math.sqrt(max(ra * ra - l * l, 0.0))
                mx = xa + l * (xb - xa) / dd
                extra += [mx + hh * (yb - ya) / dd, mx - hh * (yb - ya) / dd]
    brk = np.concatenate([xs, cx - rr, cx + rr, [-r_in, r_in, -r_out, r_out], extra])
    brk = np.unique(brk[(brk > x0) & (brk < x1)])
    grid = np.concatenate([[x0], brk, [x1]])
    total = 0.0
    for a, b in zip(grid[:-1], grid[1:]):
        if b > a:
            total += quad(length, a, b, epsabs=0.0, epsrel=epsrel, limit=200)[0]
    return total


def regularity_margin(points, weights, simplices):
    """min over triangles and non-vertex points of the power w.r.t. the orthogonal circle.

    The triangulation is the regular one when every value is ≥ 0 (empty power circles).
    Returns the minimum, in units of the points' coordinates squared.
    """
    p = points[simplices]
    w = weights[simplices]
    a = 2 * (p[:, 1:] - p[:, :1])                                           # (F, 2, 2)
    b = ((p[:, 1:] ** 2).sum(-1) - w[:, 1:]) - ((p[:, :1] ** 2).sum(-1) - w[:, :1])
    o = np.linalg.solve(a, b[..., None])[..., 0]
    rho2 = ((p[:, 0] - o) ** 2).sum(-1) - w[:, 0]
    worst = np.inf
    for s in range(0, len(simplices), 256):
        pw = ((points[None, :, :] - o[s:s + 256, None, :]) ** 2).sum(-1) - weights[None, :] - rho2[s:s + 256, None]
        rows = np.arange(pw.shape[0])[:, None]
        pw[rows, simplices[s:s + 256]] = np.inf
        worst = min(worst, pw.min())
    return worst


def inlet_pressure(conns, conductance, n_pores, inlet, outlet, rate):
    """Pressure at the inlet node for a steady rate into it and p = 0 at the outlet node."""
    n = n_pores + 2
    g = np.asarray(conductance)
    c = np.asarray(conns)
    lap = sps.coo_matrix((np.r_[-g, -g], (np.r_[c[:, 0], c[:, 1]], np.r_[c[:, 1], c[:, 0]])), shape=(n, n)).tocsr()
    lap = lap + sps.diags(-np.asarray(lap.sum(1)).ravel())
    free = np.ones(n, bool)
    free[outlet] = False
    rhs = np.zeros(n)
    rhs[inlet] = rate
    # Pores not connected to anything (padding) get a unit diagonal so the system stays regular.
    a = lap[free][:, free].tolil()
    diag = a.diagonal()
    for i in np.flatnonzero(diag == 0):
        a[i, i] = 1.0
    p = spl.spsolve(a.tocsc(), rhs[free])
    full = np.zeros(n)
    full[free] = p
    return full[inlet], full

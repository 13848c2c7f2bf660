"""Test packings for the network layer: random polydisperse disks in the annulus.

No DEM (fast): the grain law and random sequential addition of jwet.grains.packing of shrunk disks, then
growth in stages to the target φ with geometric overlap removal (each overlapping pair,
and each grain pressed into a wall, is pushed apart along the line of centres; Jacobi
sweeps). Loose targets end without overlaps; near random close packing (φ ≈ 0.84) the
removal stalls and leaves small overlaps, which is the "dense case with small overlaps"
the geometry tests need. Also: opening a cavity round the port.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from jwet.grains import packing


def draw_radii(scene, phi, rng, *, equal=False):
    """N radii from the scene's law (jwet.grains.packing.draw_radii), or all equal, at φ exactly."""
    if not equal:
        return packing.draw_radii(scene, phi, rng)
    r = np.full(scene.grain_count(phi), 0.5 * scene.mean_diameter)
    return r * math.sqrt(phi * scene.cell_area / (math.pi * (r * r).sum()))


def rsa(radii, r_in, r_out, rng):
    """Random sequential addition in r_in < |x| < r_out, largest first (no overlaps)."""
    return packing.random_sequential_addition(radii, r_in, r_out, rng)


def relax(pos, radii, r_in, r_out, *, iters=2000, tol=1e-4, factor=0.6):
    """Push overlapping grains (and grains pressed into the walls) apart until max overlap < tol·R."""
    pos = pos.copy()
    rmax = radii.max()
    for _ in range(iters):
        pairs = cKDTree(pos).query_pairs(2.0 * rmax, output_type="ndarray")
        disp = np.zeros_like(pos)
        worst = 0.0
        if len(pairs):
            i, j = pairs[:, 0], pairs[:, 1]
            dv = pos[j] - pos[i]
            dist = np.sqrt((dv * dv).sum(1))
            ov = radii[i] + radii[j] - dist
            m = ov > 0
            if m.any():
                n = dv[m] / dist[m, None]
                push = 0.5 * factor * ov[m, None] * n
                np.add.at(disp, i[m], -push)
                np.add.at(disp, j[m], push)
                worst = max(worst, (ov[m] / np.minimum(radii[i[m]], radii[j[m]])).max())
        rr = np.sqrt((pos * pos).sum(1))
        u = pos / rr[:, None]
        ov_out = rr + radii - r_out
        ov_in = r_in + radii - rr
        disp -= np.where(ov_out > 0, factor * ov_out, 0.0)[:, None] * u
        disp += np.where(ov_in > 0, factor * ov_in, 0.0)[:, None] * u
        worst = max(worst, (np.maximum(ov_out, ov_in) / radii).max())
        if worst < tol:
            break
        pos += disp
    return pos


def random_packing(scene, phi, seed=0, *, equal=False, phi_start=0.45, stages=12, tol=1e-4):
    """Positions (N, 2) and radii (N,) at packing fraction φ (Σ π R² / A_cell, exact)."""
    rng = np.random.default_rng(seed)
    radii = draw_radii(scene, phi, rng, equal=equal)
    r_in, r_out = scene.inner_radius, scene.outer_radius
    s0 = math.sqrt(min(phi_start, phi) / phi)
    pos = rsa(s0 * radii, r_in, r_out, rng)
    for s in np.linspace(s0, 1.0, stages + 1)[1:]:
        pos = relax(pos, s * radii, r_in, r_out, iters=300, tol=tol)
    pos = relax(pos, radii, r_in, r_out, iters=3000, tol=tol)
    return pos, radii


def open_cavity(pos, radii, scene, cavity_radius, *, iters=4000):
    """Push every grain out radially to open an empty cavity of radius ``cavity_radius``.

    r → R_c + (r − R_in)(R_out − R_c)/(R_out − R_in) squeezes the annulus into
    [R_c, R_out] (the packing fraction of the remaining ring rises by
    (R_out² − R_in²)/(R_out² − R_c²)); the overlaps this makes are relaxed with a temporary
    wall at R_c. All grains are kept, so the network has the same size as before.
    """
    rr = np.sqrt((pos * pos).sum(1))
    r_in, r_out = scene.inner_radius, scene.outer_radius
    new = cavity_radius + (rr - r_in) * (r_out - cavity_radius) / (r_out - r_in)
    p = pos * (new / rr)[:, None]
    return relax(p, radii, cavity_radius, r_out, iters=iters, tol=1e-4)


def max_overlap(pos, radii):
    """Largest pairwise overlap over the smaller radius (0 when none)."""
    pairs = cKDTree(pos).query_pairs(2.0 * radii.max(), output_type="ndarray")
    if not len(pairs):
        return 0.0
    i, j = pairs[:, 0], pairs[:, 1]
    ov = radii[i] + radii[j] - np.sqrt(((pos[i] - pos[j]) ** 2).sum(1))
    return float(max(0.0, (ov / np.minimum(radii[i], radii[j])).max()))


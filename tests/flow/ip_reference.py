"""Independent invasion percolation with trapping, for the tests of jwet.flow.quasistatic.

Wilkinson & Willemsen, J. Phys. A 16, 3365 (1983): the invading fluid enters, one pore at a
time, through the front throat of lowest threshold; a defending cluster cut off from the
outlet is trapped. Written without jwet.flow: pure Python/numpy, a heapq priority queue over
(threshold, pore) entries, trapping by breadth-first search from the outlet after every
invasion, and burst curvatures found by bisection of the arc-existence condition

    G(κ) = Σ_v √(1 − 2κR_v cos θ + κ²R_v²) − κ d,   G(0) = 2 > 0,

(κ s_v with s_v = √(r² + R_v² − 2rR_v cos θ), r = 1/κ: the arc exists while s_i + s_j ≥ d),
κ_burst its first positive root (+inf when G stays positive: touching grains in drainage).

It mirrors the *choices* of jwet.flow.quasistatic (so that the orders can be compared):
inlet pores enter at κ_in = 1/R_in; a pore–pore throat between two grains whose in-plane gap
w is below its floor aperture w_floor (touching grains, w ≤ 0, included) is the slot of width
w_floor between the plates, and a meniscus meeting its walls at θ has the Young–Laplace
curvature κ_floor = −2 cos θ / w_floor (docs/model.md §R4.4): touching throats enter at
κ_floor, open ones narrower than the floor at min(κ_burst, κ_floor). w_floor is the slot-flow
width of the pair's mean radius R̄, found here by quadrature of its definition,
(1/h³) ∫ width(z)³ dz over the gap, width(z) = 2R̄ in the layers above and below a bead that
fits the gap (|z| ≥ R̄) and the lens 2R̄ − 2√(R̄² − z²) between the two beads elsewhere (beads
larger than the gap, 2R̄ > h, are lens over the whole gap) — not the closed forms (2)/(2b) of
jwet.network.conductance. Ties go to the lowest pore id.
"""

from __future__ import annotations

import heapq
from collections import deque

import numpy as np


def burst_bisection(d, r_i, r_j, theta_deg, iters=200):
    """κ_burst [1/m] by bisection of G(κ) (module docstring), vectorised over throats."""
    d, r_i, r_j = (np.asarray(x, float) for x in (d, r_i, r_j))
    c = np.cos(np.deg2rad(theta_deg))

    def g(k):
        return (np.sqrt(np.maximum(1 - 2 * k * r_i * c + (k * r_i) ** 2, 0.0))
                + np.sqrt(np.maximum(1 - 2 * k * r_j * c + (k * r_j) ** 2, 0.0)) - k * d)

    hi = np.full(d.shape, 1.0 / np.maximum(d, 1e-300))
    for _ in range(80):                       # bracket: G(hi) < 0, up to κd = 2^80
        grow = g(hi) >= 0
        if not grow.any():
            break
        hi = np.where(grow, 2 * hi, hi)
    never = g(hi) >= 0
    lo = np.zeros_like(hi)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = g(mid) >= 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    return np.where(never, np.inf, hi)


def floor_aperture(r, h):
    """Slot-flow width [m] of the opening round two touching beads of radius r between plates
    a gap h apart, (1/h³) ∫_{−h/2}^{h/2} width(z)³ dz by quadrature (module docstring)."""
    from scipy.integrate import quad

    def w3(z):
        return (2 * r - 2 * np.sqrt(max(r * r - z * z, 0.0))) ** 3 if abs(z) < r else (2 * r) ** 3

    return quad(w3, -h / 2, h / 2, points=[-r, r] if r < h / 2 else None, epsabs=0, epsrel=1e-12,
                limit=200)[0] / h**3


def floor_curvature(w_floor, theta_deg):
    """κ_floor = −2 cos θ / w_floor [1/m]: Young–Laplace in a slot of width w_floor."""
    return -2.0 * np.cos(np.deg2rad(theta_deg)) / w_floor


def network_thresholds(spec, topology, geometry, positions, radii, theta_deg):
    """Pore–pore throats (a, b), their thresholds κ (burst, or the floor law of the module
    docstring) and the boundary pores."""
    from jwet.network.spec import ghost_positions

    pos = np.vstack([np.asarray(positions), ghost_positions(spec)])
    rad = np.concatenate([np.asarray(radii), np.zeros(spec.n_rim + 1)])
    conns = np.asarray(topology.throat_conns)
    tv = np.asarray(topology.throat_vertices)
    mask = np.asarray(topology.throat_mask)
    p, h = spec.max_pores, float(spec.gap)
    pp = mask & (conns[:, 0] < p) & (conns[:, 1] < p)
    a, b = conns[pp, 0], conns[pp, 1]
    u, v = tv[pp, 0], tv[pp, 1]
    d = np.linalg.norm(pos[u] - pos[v], axis=1)
    kappa = burst_bisection(d, rad[u], rad[v], theta_deg)
    grains = (u < spec.n_grains) & (v < spec.n_grains)
    width = np.asarray(geometry.throat_width)[pp]
    wf = np.array([floor_aperture(0.5 * (rad[x] + rad[y]), h) if g else 0.0 for x, y, g in zip(u, v, grains)])
    floor = grains & (width < wf)
    kf = floor_curvature(np.where(floor, wf, 1.0), theta_deg)
    kappa = np.where(floor & (width <= 0), kf, np.where(floor, np.minimum(kappa, kf), kappa))
    inlet = np.flatnonzero(np.asarray(topology.pore_inlet) & np.asarray(topology.pore_mask))
    outlet = np.asarray(topology.pore_outlet) & np.asarray(topology.pore_mask)
    return a, b, kappa, inlet, outlet


def invasion_percolation(n_pores, a, b, kappa, inlet, outlet, inlet_kappa, trapping=True,
                         stop_at_breakthrough=True):
    """Invasion percolation with trapping to breakthrough.

    Args:
      n_pores: P.
      a, b, kappa: pore–pore throats and their thresholds [1/m].
      inlet: ids of the pores attached to the inlet (entered at ``inlet_kappa``).
      outlet: (P,) bool, pores attached to the outlet.
    Returns:
      dict: order (list of pores), kappa (list), trapped (set), status ("breakthrough" or
      "no front"), n_breakthrough (invasions up to the first outlet pore, −1: none).
    """
    nbrs = [[] for _ in range(n_pores)]
    for x, y, k in zip(a.tolist(), b.tolist(), kappa.tolist()):
        nbrs[x].append((y, k))
        nbrs[y].append((x, k))
    invaded = np.zeros(n_pores, bool)
    trapped = np.zeros(n_pores, bool)
    heap = [(inlet_kappa, int(t)) for t in inlet]
    heapq.heapify(heap)
    order, ks = [], []
    status = "no front"
    n_breakthrough = -1

    def update_trapping():
        # defending pores reachable from the outlet through defending pores
        seen = np.zeros(n_pores, bool)
        q = deque(int(t) for t in np.flatnonzero(outlet & ~invaded & ~trapped))
        seen[list(q)] = True
        while q:
            t = q.popleft()
            for s, _ in nbrs[t]:
                if not seen[s] and not invaded[s] and not trapped[s]:
                    seen[s] = True
                    q.append(s)
        trapped[~invaded & ~seen] = True

    if trapping:
        update_trapping()
    while heap:
        k, t = heapq.heappop(heap)
        if invaded[t] or trapped[t] or not np.isfinite(k):
            continue
        invaded[t] = True
        order.append(t)
        ks.append(k)
        if outlet[t] and status != "breakthrough":
            status = "breakthrough"
            n_breakthrough = len(order)
            if stop_at_breakthrough:
                break
        for s, ks_ in nbrs[t]:
            if not invaded[s] and not trapped[s]:
                heapq.heappush(heap, (ks_, s))
        if trapping:
            update_trapping()
    if not stop_at_breakthrough:
        status = "no front"
    return {"order": order, "kappa": ks, "trapped": set(np.flatnonzero(trapped).tolist()),
            "status": status, "n_breakthrough": n_breakthrough}

"""Carry per-pore fields from an old network to a new one, conserving the invaded volume.

At a re-triangulation both networks are evaluated at the *same* grain positions: the old
topology's geometry (updated to these positions) holds the flow state, the new one
replaces it. Both partition the same void space, so Σ_i V_i^old = Σ_j V_j^new.

Scheme (host, numpy):

1. **Overlaps.** ω_ij = |T_i ∩ T_j|, the area common to old triangle i and new triangle j
   (exact polygon clipping, :mod:`.overlap`). A triangle present in both networks (same
   three vertices) overlaps only itself.
2. **Clusters.** The connected components of the overlap graph: a kept triangle is a
   cluster of its own; an edge flip gives a cluster of two old and two new triangles; a
   larger rearrangement a larger one. Old and new triangles of a cluster cover the same
   region of the plane.
3. **Provisional transfer.** The invaded volume W = s V. A new pore takes the
   area-weighted mean invaded fraction of the old pores it overlaps,

       W_j = V_j^new Σ_i s_i ω_ij / Σ_i ω_ij,                                    (1)

   so 0 ≤ W_j ≤ V_j^new and a kept pore keeps its fraction.
4. **Exact conservation per cluster.** The residual r_k = Σ_{i∈k} W_i^old − Σ_{j∈k} W_j
   (area fractions are not void fractions, and a kept pore's volume can change with its
   neighbour through the bulge correction of :mod:`.geometry`) is put back into the
   same cluster: r_k > 0 is shared in proportion to the free volume V_j − W_j, r_k < 0 is
   taken in proportion to W_j. Only if a cluster lacks room does the remainder go to the
   partly filled pores of the whole network, then to the ``receivers`` (the caller's
   choice: the coupled model passes the new network's front pores), and only then to any
   pore with room. A cluster of fully invaded pores has no room, and its round-off
   residual (a kept invaded pore's volume changes through the bulge correction) leaves it
   at every re-triangulation: spread over every pore with room, it made every pore of the
   network hold ~1e-31 m³ and so count as a front (11 917 of 13 238 pores after 128 steps
   of the paper-scene drainage run), which also made the table refresh recompute every
   pore.

The result conserves Σ s V to round-off (≈1e-16 relative), keeps 0 ≤ s ≤ 1, leaves
pores untouched by the rearrangement unchanged, keeps a fully invaded (or fully
defending) region so, and moves fluid no further than the cluster it sits in.
:func:`remap_intensive` carries an intensive field (a pressure) with the
area-weighted mean (1).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from jwet.network import spec as sp
from jwet.network.overlap import triangle_overlap_areas
from jwet.network.triangulate import vertex_arrays


@dataclass(frozen=True)
class TransferPlan:
    """Sparse overlap plan from an old to a new network (host, numpy).

    Attributes:
      old, new: (K,) pore ids of the overlapping pairs.
      weight: (K,) overlap areas ω_ij [m²] (for a kept triangle its area).
      cluster_old: (P_old,) cluster label of each old pore (−1: padded).
      cluster_new: (P_new,) cluster label of each new pore (−1: padded).
      n_clusters: number of clusters.
      n_kept: number of triangles common to both networks.
      coverage_error: max over new changed triangles of |Σ_i ω_ij − |T_j|| / |T_j|
        (0 up to round-off when the two triangulations tile the same polygon).
    """

    old: np.ndarray
    new: np.ndarray
    weight: np.ndarray
    cluster_old: np.ndarray
    cluster_new: np.ndarray
    n_clusters: int
    n_kept: int
    coverage_error: float


def _keys(vertices, mask, n_vertices):
    v = np.sort(np.asarray(vertices, dtype=np.int64), axis=1)
    key = (v[:, 0] * n_vertices + v[:, 1]) * n_vertices + v[:, 2]
    return np.where(np.asarray(mask), key, -1)


def _candidate_pairs(ta, tb, chunk=2048):
    """Pairs (a, b) whose bounding boxes overlap."""
    lo_a, hi_a = ta.min(1), ta.max(1)
    lo_b, hi_b = tb.min(1), tb.max(1)
    order = np.argsort(lo_b[:, 0])
    lo_b_sorted = lo_b[order, 0]
    ia, ib = [], []
    for s in range(0, len(ta), chunk):
        la, ha = lo_a[s:s + chunk], hi_a[s:s + chunk]
        # b candidates with lo_b.x ≤ hi_a.x (sorted sweep), then the full box test.
        stop = np.searchsorted(lo_b_sorted, ha[:, 0], side="right")
        for r, e in enumerate(stop):
            cand = order[:e]
            ok = ((hi_b[cand, 0] >= la[r, 0]) & (hi_b[cand, 1] >= la[r, 1]) & (lo_b[cand, 1] <= ha[r, 1]))
            ib.append(cand[ok])
            ia.append(np.full(ok.sum(), s + r))
    if not ia:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(ia), np.concatenate(ib)


def transfer_plan(old, new, positions, radii, spec: sp.NetworkSpec) -> TransferPlan:
    """The overlap plan between two topologies of the same grains at ``positions``.

    Raises ValueError if an old pore is inverted at ``positions`` (its state is then not
    defined; remap where the old topology was still valid).
    """
    pos, _ = vertex_arrays(np.asarray(positions, dtype=np.float64), np.asarray(radii, dtype=np.float64), spec)
    nv = spec.n_vertices
    ko = _keys(old.pore_vertices, old.pore_mask, nv)
    kn = _keys(new.pore_vertices, new.pore_mask, nv)
    p_old, p_new = len(ko), len(kn)
    valid_o, valid_n = ko >= 0, kn >= 0
    _, io, jn = np.intersect1d(np.where(valid_o, ko, -2), np.where(valid_n, kn, -3), return_indices=True)
    kept_o = np.zeros(p_old, bool)
    kept_o[io] = True
    kept_n = np.zeros(p_new, bool)
    kept_n[jn] = True
    co = np.flatnonzero(valid_o & ~kept_o)
    cn = np.flatnonzero(valid_n & ~kept_n)
    tri_o = pos[np.asarray(old.pore_vertices)]
    tri_n = pos[np.asarray(new.pore_vertices)]
    f1, f2 = tri_o[:, 1] - tri_o[:, 0], tri_o[:, 2] - tri_o[:, 0]
    if np.any(valid_o & (f1[:, 0] * f2[:, 1] - f1[:, 1] * f2[:, 0] <= 0)):
        raise ValueError("the old topology has inverted pores at these positions: remap at the last "
                         "positions where it was valid (see jwet.network.trigger)")
    e1, e2 = tri_n[:, 1] - tri_n[:, 0], tri_n[:, 2] - tri_n[:, 0]
    area_n = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    area_kept = area_n[jn]

    a, b = _candidate_pairs(tri_o[co], tri_n[cn])
    w = triangle_overlap_areas(tri_o[co][a], tri_n[cn][b]) if len(a) else np.zeros(0)
    tiny = 1e-12 * (np.median(area_n[valid_n]) if valid_n.any() else 1.0)
    keep = w > tiny
    a, b, w = co[a[keep]], cn[b[keep]], w[keep]

    coverage_error = 0.0
    if len(cn):
        cover = np.bincount(b, weights=w, minlength=p_new)[cn]
        coverage_error = float(np.max(np.abs(cover - area_n[cn]) / np.maximum(area_n[cn], tiny)))

    # Clusters: kept pairs are singletons; changed triangles join through their overlaps.
    n_kept = len(io)
    cluster_old = -np.ones(p_old, np.int64)
    cluster_new = -np.ones(p_new, np.int64)
    cluster_old[io] = np.arange(n_kept)
    cluster_new[jn] = np.arange(n_kept)
    n_c = len(co) + len(cn)
    if n_c:
        loc_o = -np.ones(p_old, np.int64)
        loc_o[co] = np.arange(len(co))
        loc_n = -np.ones(p_new, np.int64)
        loc_n[cn] = len(co) + np.arange(len(cn))
        g = coo_matrix((np.ones(len(a)), (loc_o[a], loc_n[b])), shape=(n_c, n_c))
        n_comp, lab = connected_components(g, directed=False)
        cluster_old[co] = n_kept + lab[: len(co)]
        cluster_new[cn] = n_kept + lab[len(co):]
    else:
        n_comp = 0
    return TransferPlan(
        old=np.concatenate([io, a]).astype(np.int64),
        new=np.concatenate([jn, b]).astype(np.int64),
        weight=np.concatenate([area_kept, w]),
        cluster_old=cluster_old,
        cluster_new=cluster_new,
        n_clusters=int(n_kept + n_comp),
        n_kept=int(n_kept),
        coverage_error=coverage_error,
    )


def remap_intensive(plan: TransferPlan, field_old, n_new: int) -> np.ndarray:
    """Area-weighted mean of an old per-pore field over each new pore, Eq. (1)."""
    f = np.asarray(field_old, dtype=np.float64)
    num = np.bincount(plan.new, weights=plan.weight * f[plan.old], minlength=n_new)
    den = np.bincount(plan.new, weights=plan.weight, minlength=n_new)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def _spread(add, room, where):
    """Share ``add`` ≥ 0 among the pores ``where`` in proportion to ``room``; returns (delta, leftover)."""
    r = np.where(where, room, 0.0)
    tot = r.sum()
    if add <= 0 or tot <= 0:
        return np.zeros_like(room), add
    put = min(add, tot)
    return put * r / tot, add - put


def remap_invaded_fraction(plan: TransferPlan, fraction_old, volume_old, volume_new, receivers=None):
    """New invaded fractions s_j that conserve Σ s V exactly (module docstring, steps 3–4).

    Args:
      plan: :func:`transfer_plan` of the two networks.
      fraction_old: (P_old,) invaded fraction s_i ∈ [0, 1] (0 on padded pores).
      volume_old: (P_old,) pore volumes of the *old* topology at the current positions.
      volume_new: (P_new,) pore volumes of the new topology at the same positions.
      receivers: optional (P_new,) bool, the pores that take volume that left its cluster
        when no partly filled pore has room (before any pore with room does).
    Returns:
      (fraction_new, info): (P_new,) fractions, and a dict with the invaded volumes before
      and after, the volume that had to leave its cluster, and any that found no room.
    """
    s_old = np.asarray(fraction_old, dtype=np.float64)
    v_old = np.maximum(np.asarray(volume_old, dtype=np.float64), 0.0)
    v_new = np.maximum(np.asarray(volume_new, dtype=np.float64), 0.0)
    n_new = len(v_new)
    w_old = np.where(plan.cluster_old >= 0, s_old * v_old, 0.0)
    s_mean = remap_intensive(plan, s_old, n_new)
    valid_new = plan.cluster_new >= 0
    w_new = np.where(valid_new, np.clip(s_mean, 0.0, 1.0) * v_new, 0.0)

    nc = plan.n_clusters
    c_old = np.bincount(plan.cluster_old[plan.cluster_old >= 0], weights=w_old[plan.cluster_old >= 0], minlength=nc)
    cid = np.where(valid_new, plan.cluster_new, 0)
    c_new = np.bincount(cid, weights=np.where(valid_new, w_new, 0.0), minlength=nc)
    room = np.where(valid_new, v_new - w_new, 0.0)
    c_room = np.bincount(cid, weights=room, minlength=nc)
    resid = c_old - c_new
    # Deficit (resid > 0): fill the cluster's free volume; surplus: drain in proportion to W.
    put = np.minimum(np.maximum(resid, 0.0), c_room)
    gain = np.where(valid_new & (c_room[cid] > 0), put[cid] * room / np.where(c_room[cid] > 0, c_room[cid], 1.0), 0.0)
    drain = np.where(resid < 0, resid / np.where(c_new > 0, c_new, 1.0), 0.0)
    w_new = w_new + gain + np.where(valid_new, drain[cid] * w_new, 0.0)
    left = float(np.maximum(resid, 0.0).sum() - put.sum())
    moved_far = left
    if left > 0:
        room = np.where(valid_new, v_new - w_new, 0.0)
        partly = valid_new & (w_new > 0) & (room > 0)
        d, left = _spread(left, room, partly)
        w_new = w_new + d
        room = room - d
        if receivers is not None:
            d, left = _spread(left, room, valid_new & np.asarray(receivers, bool) & (room > 0))
            w_new = w_new + d
            room = room - d
        d, left = _spread(left, room, valid_new & (room > 0))
        w_new = w_new + d
    # A pore without void (a rim triangle covered by a grain pressed into the wall) holds
    # no fluid; it takes the mean fraction of what it overlaps, so uniform fields stay so.
    frac = np.where(valid_new, np.where(v_new > 0, w_new / np.where(v_new > 0, v_new, 1.0), s_mean), 0.0)
    info = dict(invaded_old=float(w_old.sum()), invaded_new=float((frac * v_new).sum()),
                left_cluster=moved_far, unplaced=float(left))
    return np.clip(frac, 0.0, 1.0), info


def remap_jax(old, new, positions, radii, fraction_old, volume_old, volume_new, spec: sp.NetworkSpec):
    """:func:`transfer_plan` + :func:`remap_invaded_fraction` through ``jax.pure_callback``.

    Callable inside ``jit`` (host computation; ``vmap`` runs it once per member).
    Returns the (P,) new invaded fractions.
    """
    def host(old_v, old_m, new_v, new_m, p, r, s, vo, vn):
        class _T:  # the two fields transfer_plan reads
            def __init__(self, v, m):
                self.pore_vertices, self.pore_mask = np.asarray(v), np.asarray(m)

        plan = transfer_plan(_T(old_v, old_m), _T(new_v, new_m), p, r, spec)
        return remap_invaded_fraction(plan, s, vo, vn)[0]

    shape = jax.ShapeDtypeStruct((spec.max_pores,), jnp.float64)
    return jax.pure_callback(host, shape, old.pore_vertices, old.pore_mask, new.pore_vertices, new.pore_mask,
                             positions, radii, fraction_old, volume_old, volume_new, vmap_method="sequential")

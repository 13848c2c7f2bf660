"""Areas of intersection of triangle pairs (host, numpy, vectorised over the pairs).

Sutherland–Hodgman clipping (Sutherland & Hodgman, Comm. ACM 17, 1974): triangle A is
clipped successively by the three closed half-planes of triangle B (both counter-
clockwise); the area of the convex polygon left is the shoelace sum. Points on a clip
line count as inside, so triangles that share an edge or a vertex (the normal case when
two triangulations of the same points are compared) give exact zero or full overlaps.
"""

from __future__ import annotations

import numpy as np

_MAX = 9  # a triangle clipped by three half-planes has at most 6 vertices


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def triangle_overlap_areas(ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """|A_k ∩ B_k| for K pairs of counter-clockwise triangles ``ta``, ``tb`` of shape (K, 3, 2)."""
    ta = np.asarray(ta, dtype=np.float64)
    tb = np.asarray(tb, dtype=np.float64)
    k = len(ta)
    poly = np.zeros((k, _MAX, 2))
    poly[:, :3] = ta
    n = np.full(k, 3)
    rows = np.arange(k)
    for e in range(3):
        c0 = tb[:, e]
        c1 = tb[:, (e + 1) % 3]
        edge = c1 - c0
        side = _cross(edge[:, None, :], poly - c0[:, None, :])          # (K, MAX), ≥ 0 inside
        out = np.zeros_like(poly)
        m = np.zeros(k, dtype=np.int64)
        for i in range(_MAX - 3):
            valid = i < n
            prev = np.where(i == 0, n - 1, i - 1)
            cur_p, prev_p = poly[:, i], poly[rows, prev]
            s_cur, s_prev = side[:, i], side[rows, prev]
            cur_in, prev_in = s_cur >= 0, s_prev >= 0
            cross_edge = valid & (cur_in != prev_in)
            denom = np.where(cross_edge, s_prev - s_cur, 1.0)
            t = np.where(cross_edge, s_prev / denom, 0.0)
            x = prev_p + t[:, None] * (cur_p - prev_p)
            out[rows[cross_edge], m[cross_edge]] = x[cross_edge]
            m = m + cross_edge
            keep = valid & cur_in
            out[rows[keep], m[keep]] = cur_p[keep]
            m = m + keep
        poly, n = out, m
    nxt = np.roll(poly, -1, axis=1)
    # Close each polygon: the edge from vertex n−1 back to vertex 0.
    last = poly[rows, np.maximum(n - 1, 0)]
    idx = np.arange(_MAX)[None, :]
    terms = np.where(idx < n[:, None] - 1, _cross(poly, nxt), 0.0)
    area = 0.5 * (terms.sum(1) + np.where(n > 0, _cross(last, poly[:, 0]), 0.0))
    return np.where(n >= 3, np.maximum(area, 0.0), 0.0)

"""The regular (weighted Delaunay) triangulation, on the host, through the lifting map.

For points p_i with weights w_i (w = R² for a disk of radius R) the regular triangulation
is the dual of the power diagram (radical tessellation): a triangle belongs to it when no
other weighted point has negative power with respect to the triangle's orthogonal
circle. It is the projection of the lower convex hull of the lifted points

    (x_i, y_i, x_i² + y_i² − w_i)                                           (Edelsbrunner 2001,
                                                                             "Geometry and Topology
                                                                             for Mesh Generation", §2)

computed here with Qhull (``scipy.spatial.ConvexHull``). With equal weights it is the
Delaunay triangulation. A point whose lift lies above the lower hull has an empty power
cell and is not a vertex ("hidden"); disks that do not overlap are never hidden.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError


class TriangulationError(RuntimeError):
    """Qhull could not triangulate the lifted points."""


def lifted(points: np.ndarray, weights: np.ndarray, scale: float) -> np.ndarray:
    """Lift (x, y) → (x, y, x² + y² − w), in units of ``scale`` for Qhull's conditioning."""
    p = np.asarray(points, dtype=np.float64) / scale
    z = (p * p).sum(1) - np.asarray(weights, dtype=np.float64) / scale**2
    return np.column_stack([p, z])


def regular_triangulation(points: np.ndarray, weights: np.ndarray, *, scale: float | None = None):
    """Triangles of the regular triangulation of weighted points in the plane.

    Args:
      points: (V, 2) coordinates.
      weights: (V,) weights (R² for disks; 0 for plain points).
      scale: length unit for the lifting (default: the largest |p|).
    Returns:
      simplices: (F, 3) int vertex ids, counter-clockwise.
      neighbors: (F, 3) int, the triangle across the edge opposite vertex k, −1 on the
        hull boundary.
      hidden: sorted ids of the points that are not vertices.
    Raises:
      TriangulationError: when Qhull fails.
    """
    points = np.asarray(points, dtype=np.float64)
    if scale is None:
        scale = float(np.abs(points).max()) or 1.0
    try:
        hull = ConvexHull(lifted(points, weights, scale))
    except QhullError as exc:  # pragma: no cover - depends on degenerate input
        raise TriangulationError(str(exc)) from exc
    lower = hull.equations[:, 2] < 0.0
    index = -np.ones(len(hull.simplices), dtype=np.int64)
    index[lower] = np.arange(lower.sum())
    simp = hull.simplices[lower].astype(np.int64)
    nb = index[hull.neighbors[lower]]
    # Counter-clockwise order in the plane: swap vertices 1 and 2 (and their opposite
    # neighbours) where the projected orientation is negative.
    p = points[simp]
    orient = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    flip = orient < 0
    simp[flip] = simp[flip][:, [0, 2, 1]]
    nb[flip] = nb[flip][:, [0, 2, 1]]
    used = np.zeros(len(points), dtype=bool)
    used[simp.ravel()] = True
    return simp, nb, np.flatnonzero(~used)

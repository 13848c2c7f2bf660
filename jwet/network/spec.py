"""Static layout of a pore network: vertex numbering, ghost vertices, array capacities.

The network of N grains is the regular triangulation of V = N + 1 + M vertices:

* ``0 … N−1``   the grain centres (weight R²);
* ``N``         the *port vertex*, a ghost at the cell centre (weight 0);
* ``N+1 … N+M`` the *rim ring*, M ghosts on a circle of radius ρ_rim > R_out (weight 0).

The ring is the convex hull of all vertices and its polygon contains the whole disk
R ≤ R_out, so the triangles tile a region that contains the cell and every bit of void
space of the annulus lies in a triangle (docs/network.md, “Vertices, pores and throats”). Euler's formula for a
triangulation of V points with M on the hull fixes the sizes exactly:

    pores (triangles)        F = 2V − M − 2 = 2N + M
    pore–pore throats        E_int = 3V − 2M − 3 = 3N + M

as long as every grain is a vertex (a grain hidden by an overlapping neighbour is an
error, reported). Only the boundary throats vary in number: one inlet throat per pore
that meets the port circle, one outlet throat per pore that meets the rim circle. Their
capacities carry a margin (see :func:`network_spec`); exceeding them is reported in the
error code, never silent.

Node numbering for the flow layer: pores ``0 … P−1`` (P = ``max_pores``), the inlet node
(the port) ``P``, the outlet node (the rim, p = 0) ``P + 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jwet.errors import describe_bits
from jwet.scene import Scene

# Error bits of Topology.error and Geometry.error (an int32 bit field; 0 is healthy).
ERR_PORE_CAPACITY = 1        #: more triangles than max_pores
ERR_THROAT_CAPACITY = 2      #: more throats than max_throats (boundary throats overflowed)
ERR_HIDDEN_GRAIN = 4         #: a grain is not a vertex of the regular triangulation
ERR_GRAIN_OUTSIDE = 8        #: a grain centre lies in the port or beyond the rim
ERR_QHULL = 16               #: Qhull failed or returned degenerate (zero-area) triangles
ERR_INVERTED = 32            #: a pore triangle has non-positive orientation (geometry)
ERR_LANE_CAPACITY = 64       #: more wall or bulge lanes than the geometry's fixed lists hold

ERROR_NAMES = {
    ERR_PORE_CAPACITY: "pore capacity exceeded",
    ERR_THROAT_CAPACITY: "throat capacity exceeded",
    ERR_HIDDEN_GRAIN: "a grain is hidden (not a vertex of the regular triangulation)",
    ERR_GRAIN_OUTSIDE: "a grain centre lies in the port or beyond the rim",
    ERR_QHULL: "qhull failure or degenerate triangle",
    ERR_INVERTED: "an inverted (negatively oriented) pore",
    ERR_LANE_CAPACITY: "wall/bulge lane capacity exceeded (geometry incomplete)",
}


def describe_error(code: int) -> str:
    """Human-readable list of the bits set in an error code ('ok' for 0)."""
    return describe_bits(code, ERROR_NAMES)


@dataclass(frozen=True)
class NetworkSpec:
    """Static sizes and boundary layout of the pore network of one scene and grain count.

    Frozen and hashable: pass it as a static argument to ``jax.jit``.

    Attributes:
      n_grains: N.
      n_rim: M, the number of ghost vertices on the rim ring.
      inner_radius, outer_radius, gap: R_in, R_out, h of the scene [m].
      mean_diameter: d of the scene [m] (the length scale of tolerances).
      rim_radius: ρ_rim, the radius of the ghost ring [m].
      max_pores: P = 2N + M (exact).
      max_inlet_throats: capacity for pore–port throats.
      max_outlet_throats: capacity for pore–rim throats.
      max_wall_slots: capacity for (pore, grain) slots of grains pressed into the rim.
      max_bulge_slots: capacity for (pore, vertex) slots whose grain reaches across the
        line of the opposite edge.
    """

    n_grains: int
    n_rim: int
    inner_radius: float
    outer_radius: float
    gap: float
    mean_diameter: float
    rim_radius: float
    max_pores: int
    max_inlet_throats: int
    max_outlet_throats: int
    max_wall_slots: int
    max_bulge_slots: int

    @property
    def n_vertices(self) -> int:
        return self.n_grains + 1 + self.n_rim

    @property
    def port_vertex(self) -> int:
        """Vertex id of the ghost at the cell centre."""
        return self.n_grains

    @property
    def n_interior_throats(self) -> int:
        """3N + M pore–pore throats (exact when no grain is hidden)."""
        return 3 * self.n_grains + self.n_rim

    @property
    def max_throats(self) -> int:
        return self.n_interior_throats + self.max_inlet_throats + self.max_outlet_throats

    @property
    def inlet_node(self) -> int:
        """Node id of the port (one inlet node) in ``throat_conns``."""
        return self.max_pores

    @property
    def outlet_node(self) -> int:
        """Node id of the rim (the outlet, p = 0) in ``throat_conns``."""
        return self.max_pores + 1

    @property
    def n_nodes(self) -> int:
        """Pores plus the inlet and the outlet node."""
        return self.max_pores + 2


def network_spec(scene: Scene, n_grains: int, *, boundary_margin: float = 1.5) -> NetworkSpec:
    """The static network layout for ``n_grains`` grains in ``scene``.

    Ghost ring: M = max(32, ⌈2π R_out / d⌉) vertices (about one per grain along the rim)
    at ρ_rim = R_out + d/2, so that the ring polygon (apothem ρ_rim cos(π/M)) contains
    the disk R_out with a margin and no grain, even one pressed into the rim wall, can
    cover a ghost.

    Boundary capacities: a pore meets the port circle only where its triangle reaches
    into the port; the pores round a cavity grown to radius R are at most the grains
    that can line its perimeter, 2πR/d_min. The capacities take the largest cavity the
    cell holds (R = R_out) times ``boundary_margin``:

        max_inlet_throats  = ⌈margin · 2π R_out / d_min⌉
        max_outlet_throats = M + ⌈margin · 2π R_out / d_min⌉

    (each hull edge of the ring has one rim pore, plus one per grain pair seen by a
    ghost). An overflow sets :data:`ERR_THROAT_CAPACITY`.

    The geometry evaluates its costly circle formulas only where they matter, in
    fixed-size lists (an overflow sets :data:`ERR_LANE_CAPACITY`): pores beyond the rim
    (the outlet pores, ``max_outlet_throats``), pores reaching into the port
    (``max_inlet_throats``), (pore, grain) slots of grains pressed into the rim,
    ``max_wall_slots`` = 10 ⌈2π R_out / d_min⌉ (one ring of grains along the rim, a grain
    in about 6 to 8 pores), and (pore, vertex) slots whose grain
    reaches across the line of its opposite edge, ``max_bulge_slots`` = P/2 (measured: 1
    slot in 500 pores at φ0 = 0.84, a few in a cavity).
    """
    if n_grains < 1:
        raise ValueError("need at least one grain")
    d = scene.mean_diameter
    m = max(32, math.ceil(2.0 * math.pi * scene.outer_radius / d))
    rim_radius = scene.outer_radius + 0.5 * d
    apothem = rim_radius * math.cos(math.pi / m)
    if apothem <= scene.outer_radius + 0.25 * d:
        raise ValueError("ghost ring too coarse to contain the rim circle")  # cannot happen for R_out ≥ 4d
    perim = math.ceil(boundary_margin * 2.0 * math.pi * scene.outer_radius / scene.min_diameter)
    return NetworkSpec(
        n_grains=int(n_grains),
        n_rim=int(m),
        inner_radius=float(scene.inner_radius),
        outer_radius=float(scene.outer_radius),
        gap=float(scene.gap),
        mean_diameter=float(d),
        rim_radius=float(rim_radius),
        max_pores=2 * int(n_grains) + int(m),
        max_inlet_throats=int(perim),
        max_outlet_throats=int(m + perim),
        max_wall_slots=int(10 * math.ceil(2.0 * math.pi * scene.outer_radius / scene.min_diameter)),
        max_bulge_slots=max(64, (2 * int(n_grains) + int(m)) // 2),
    )


def ghost_positions(spec: NetworkSpec):
    """(1 + M, 2) positions of the ghost vertices: the port vertex (the cell centre) and the rim ring.

    A numpy array (float64); the ring starts at angle π/M so that no ghost lies on an axis.
    """
    import numpy as np

    k = np.arange(spec.n_rim, dtype=np.float64)
    ang = (2.0 * k + 1.0) * np.pi / spec.n_rim
    ring = spec.rim_radius * np.column_stack([np.cos(ang), np.sin(ang)])
    return np.vstack([np.zeros((1, 2)), ring])

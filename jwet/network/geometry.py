"""Pore and throat geometry on a fixed topology, in pure JAX (jit, vmap, grad).

Pore void area (docs/network.md, “Geometry on a fixed topology”). For a pore triangle T with vertices v (grain radii R_v,
ghosts R = 0) and interior angles α_v,

    A_T = |T ∩ annulus| − Σ_v α_v R_v²/2 + Σ_v b_{v,T} − Σ_{e ⊂ ∂T} b_{opp(e)}
          + Σ_{e ⊂ ∂T} ℓ_e/2 + Σ_v c_{v,T}                                        (1)

* |T ∩ annulus| = |T ∩ D(R_out)| − |T ∩ D(R_in)|, exact circle–triangle intersections
  (:func:`jwet.network.circles.disk_triangle`); it clips the pores with a ghost vertex
  to the cell, so the port and the strip beyond the rim are not void.
* α_v R_v²/2, the sector of grain v in T.
* b_{v,T} = α_v R_v²/2 − |D_v ∩ T| ≥ 0, the part of that sector beyond the edge of T
  opposite v (a grain that bulges across the opposite edge): it is added back to T and
  taken from the neighbour pore across that edge, where it lies ("corrected where a
  grain crosses the opposite edge").
* ℓ_e = |D_i ∩ D_j|, the lens of two overlapping grains joined by the edge e; it is
  symmetric about the line of centres, so each of the two pores of e holds half and the
  sectors subtracted it twice.
* c_{v,T} = |D_v ∖ annulus|, the part of a grain pressed into the port wall or the rim,
  which lies outside the cell but was subtracted with the sector; it goes back where it
  lies. At the rim, the exact part of the grain beyond the rim within each wedge at v
  (:func:`jwet.network.circles.rim_lens_in_wedge`). At the port, the lens of grain and port
  disk is symmetric about the line from the cell centre to the grain, which is the
  grain's edge to the port vertex: half to each pore of that edge (a grain pressed into
  the port without such an edge, not seen in practice, gives it all to the pore whose
  wedge at v contains the direction of the port).

Every correction moves area between pores or cancels a double count, so the areas sum to
the exact void area of the cell

    Σ_T A_T = π(R_out² − R_in²) − Σ_i |D_i ∩ annulus| + Σ_{i<j} |D_i ∩ D_j|        (2)

for any valid triangulation (each grain a vertex with its full angle 2π around it),
assuming no point lies in three grains and every overlapping pair is an edge (true for
overlaps below ~0.27 R; overlapping disks are always joined in the regular
triangulation). Per pore, (1) is the exact void area inside T as long as a bulge stays
within the neighbour triangle and a lens within the two triangles of its edge (the tests
check the pores at walls, overlaps and bulges, and a sample of the others, of dense,
cavity and DEM packings against quadrature to 1e-9). Pore volume V_T = h A_T.

Cost: the circle formulas (transcendental functions) run only where they can matter, on
fixed-size lists gathered with ``jnp.nonzero(size=…)``: pores reaching beyond the rim or
into the port, slots of grains pressed into the rim, slots whose grain reaches across the
line of its opposite edge (capacities in :func:`jwet.network.spec.network_spec`; an
overflow sets ``ERR_LANE_CAPACITY``). Every other pore is a plain triangle minus sectors.

Throats. Pore–pore: the in-plane width

    w = |c_i − c_j| − R_i − R_j − (part of the edge in the port) − (part beyond the rim)  (3)

(= |c_i − c_j| − R_i − R_j between two grains; negative where grains overlap), and the
length L = |x_a − x_b| between the centres of the two pores. The pore centre x_T is the
centroid of T ∩ annulus (the triangle's centroid for an interior pore). Inlet and outlet
throats: the width is the length of the port (rim) circle inside the pore, the length
the distance from the pore centre to that circle.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jwet.network import circles as cg
from jwet.network import spec as sp
from jwet.network.triangulate import Topology, vertex_arrays


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Geometry:
    """Geometry of the pores and throats of a network at one grain configuration.

    All arrays are zero on padded lanes. SI units.

    Attributes:
      pore_area: (P,) void area A_T, Eq. (1) [m²].
      pore_volume: (P,) void volume h A_T [m³].
      pore_cell_area: (P,) |T ∩ annulus| (void plus grains) [m²].
      pore_coords: (P, 2) pore centre x_T, the centroid of T ∩ annulus [m].
      pore_signed_area: (P,) signed area of the triangle (≤ 0: inverted) [m²].
      pore_angles: (P, 3) interior angle at each vertex [rad].
      pore_port_arc: (P,) length of the port circle inside the pore [m].
      pore_rim_arc: (P,) length of the rim circle inside the pore [m].
      throat_width: (T,) in-plane width w, Eq. (3) [m]; the wall arc for inlet and
        outlet throats.
      throat_length: (T,) throat length L [m].
      error: () int32 bits: :data:`jwet.network.spec.ERR_INVERTED` if an active pore is
        inverted, :data:`jwet.network.spec.ERR_LANE_CAPACITY` if more pores or grains
        touched a wall (or bulged) than the fixed-size lists of the spec hold.
    """

    pore_area: jax.Array
    pore_volume: jax.Array
    pore_cell_area: jax.Array
    pore_coords: jax.Array
    pore_signed_area: jax.Array
    pore_angles: jax.Array
    pore_port_arc: jax.Array
    pore_rim_arc: jax.Array
    throat_width: jax.Array
    throat_length: jax.Array
    error: jax.Array


def _compact(flag, size):
    """The first ``size`` indices where the flat mask ``flag`` holds, their validity, and overflow.

    Lets the costly circle formulas run on the few lanes that need them (pores at the
    walls, grains bulging across an edge) in fixed-size arrays; unused slots point at
    index 0 and are masked.
    """
    count = flag.sum()
    idx = jnp.nonzero(flag, size=size, fill_value=0)[0]
    return idx, jnp.arange(size) < count, count > size


def _origin_distance(tri):
    """Distance from the cell centre to each triangle (P, 3, 2); 0 when the centre is inside."""
    a = tri
    d = jnp.roll(tri, -1, axis=1) - a
    dd = cg.dot(d, d)
    t = jnp.clip(-cg.dot(a, d) / jnp.where(dd > 0, dd, 1.0), 0.0, 1.0)
    closest = a + t[..., None] * d
    dist = cg.safe_norm(closest).min(axis=1)
    inside = (cg.cross(a, a + d) >= 0).all(axis=1)
    return jnp.where(inside, 0.0, dist)


def _wedge_contains(e1, e2, u):
    """Direction u lies in the half-open wedge [e1, e2) (counter-clockwise, angle < π).

    Both sides use the same expression e × u, so the wedges round a vertex (where one
    wedge's e2 is the next one's e1) partition the directions exactly, whatever the
    rounding (fused multiply-adds included).
    """
    return (cg.cross(e1, u) >= 0) & (cg.cross(e2, u) < 0)


def _bulge_destinations(idx, valid, moved, tri, pv, nb, pos, r, n_p):
    """Where the bulges b_{v,T} of Eq. (1) lie: (P,) the bulge area each pore holds.

    A bulge crosses the edge of T opposite v into the neighbour N. The part |D_v ∩ N| is
    N's; what is left (b − |D_v ∩ N|: the disk passes through N, as through a sliver pore
    with an obtuse vertex) goes to the pores across N's two other edges, split by the
    disk's area in each (exact when the disk reaches them only through N). Giving all of b
    to N, as Eq. (1) reads, once made a sliver pore's area negative (−1.3e-9 m² against
    2.1e-9 m² by quadrature) and its neighbour's too large by the same 3.4e-9 m². A bulge
    that passes a second pore is not followed further.
    """
    t, k = idx // 3, idx % 3
    b = moved.ravel()[idx]
    n1 = nb[t, k]
    live = valid & (n1 >= 0) & (b > 0)
    n1c = jnp.where(live, n1, 0)
    centre = pos[pv[t, k]]
    rad_v = r[t, k]
    in_n1 = jnp.minimum(cg.disk_triangle(tri[n1c], centre, rad_v)[0], b)
    rest = jnp.where(live, b - in_n1, 0.0)
    # N's exit edges are those opposite the vertices it shares with T; across the edge
    # opposite N's vertex j lies nb[N, j]. The rest is split by the disk's area in each.
    shared = (pv[n1c][:, :, None] == pv[t][:, None, :]).any(-1)                 # (L, 3)
    n2 = nb[n1c]
    onward_ok = live[:, None] & shared & (n2 >= 0)
    n2c = jnp.where(onward_ok, n2, 0)
    in_n2 = cg.disk_triangle(tri[n2c], centre[:, None, :], jnp.broadcast_to(rad_v[:, None], n2c.shape))[0]
    weight = jnp.where(onward_ok, jnp.maximum(in_n2, 0.0), 0.0)
    total = weight.sum(1)
    onward = rest > 0
    share = jnp.where((onward & (total > 0))[:, None], rest[:, None] * weight / jnp.where(total > 0, total, 1.0)[:, None], 0.0)
    keep = jnp.where(live, b - share.sum(1), 0.0)
    holder = jnp.concatenate([jnp.where(live, n1, n_p), jnp.where(share > 0, n2, n_p).ravel()])
    area = jnp.concatenate([keep, share.ravel()])
    return jax.ops.segment_sum(area, holder, num_segments=n_p + 1)[:n_p]


@functools.partial(jax.jit, static_argnames=("spec",))
def network_geometry(topology: Topology, positions, radii, spec: sp.NetworkSpec) -> Geometry:
    """Pore and throat geometry, Eqs. (1)–(3), for grains at ``positions`` on ``topology``.

    Pure JAX, jitted (``spec`` static); vmap over positions (and topologies); grad.
    """
    n_p = spec.max_pores
    pos, rad = vertex_arrays(jnp.asarray(positions), jnp.asarray(radii), spec)
    pmask = topology.pore_mask
    pv = topology.pore_vertices
    tri = pos[pv]                                       # (P, 3, 2)
    r = rad[pv]                                         # (P, 3)
    e1 = jnp.roll(tri, -1, axis=1) - tri                # vertex k → k+1
    e2 = jnp.roll(tri, -2, axis=1) - tri                # vertex k → k+2
    alpha = cg.signed_angle(e1, e2)
    signed_area = 0.5 * cg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroid = tri.mean(axis=1)

    # |T ∩ annulus| and its first moment. Only pores reaching beyond the rim or into the
    # port need the circle–triangle formula; they are gathered into fixed-size lists.
    lanes_ok = True
    a_out, th_out, m_out = signed_area, jnp.zeros(n_p, tri.dtype), signed_area[:, None] * centroid
    beyond = pmask & (cg.dot(tri, tri) > spec.outer_radius**2).any(axis=1)    # else T ⊂ D(R_out)
    idx, valid, over = _compact(beyond, spec.max_outlet_throats)
    a_w, th_w, m_w = cg.disk_triangle(tri[idx], jnp.zeros((len(idx), 2), tri.dtype),
                                      jnp.full(len(idx), spec.outer_radius, tri.dtype))
    # Scatter differences with add (unused slots point at pore 0, maybe a listed pore too).
    a_out = a_out.at[idx].add(jnp.where(valid, a_w - a_out[idx], 0.0))
    th_out = th_out.at[idx].add(jnp.where(valid, th_w, 0.0))
    m_out = m_out.at[idx].add(jnp.where(valid[:, None], m_w - m_out[idx], 0.0))
    lanes_ok = lanes_ok & ~over
    near_port = pmask & (_origin_distance(tri) < spec.inner_radius)
    idx, valid, over = _compact(near_port, spec.max_inlet_throats)
    a_w, th_w, m_w = cg.disk_triangle(tri[idx], jnp.zeros((len(idx), 2), tri.dtype),
                                      jnp.full(len(idx), spec.inner_radius, tri.dtype))
    zero = jnp.zeros(n_p, tri.dtype)
    a_in = zero.at[idx].add(jnp.where(valid, a_w, 0.0))
    th_in = zero.at[idx].add(jnp.where(valid, th_w, 0.0))
    m_in = jnp.zeros((n_p, 2), tri.dtype).at[idx].add(jnp.where(valid[:, None], m_w, 0.0))
    lanes_ok = lanes_ok & ~over
    cell = a_out - a_in
    has_cell = cell > 0
    coords = jnp.where(has_cell[:, None], (m_out - m_in) / jnp.where(has_cell, cell, 1.0)[:, None], centroid)

    # Grain sectors, and the parts of them beyond the opposite edge (moved to the neighbour).
    # Only a vertex closer to the line of its opposite edge than its radius can bulge.
    sector = 0.5 * alpha * r * r
    opp = e2 - e1
    close = (pmask[:, None] & (r > 0)
             & (cg.cross(e1, e2) ** 2 < (r * r) * cg.dot(opp, opp)))
    flat = close.ravel()
    idx, valid, over = _compact(flat, spec.max_bulge_slots)
    a_vt, _, _ = cg.disk_wedge(e1.reshape(-1, 2)[idx], e2.reshape(-1, 2)[idx], r.ravel()[idx])
    bulge = jnp.zeros(flat.shape, tri.dtype).at[idx].add(
        jnp.where(valid, sector.ravel()[idx] - a_vt, 0.0)).reshape(sector.shape)
    lanes_ok = lanes_ok & ~over
    nb = topology.pore_neighbors
    moved = jnp.where((nb >= 0) & pmask[:, None], bulge, 0.0)
    incoming = _bulge_destinations(idx, valid, moved, tri, pv, nb, pos, r, n_p)
    void = cell - sector.sum(1) + moved.sum(1) - incoming

    # Lenses of overlapping grains: half to each pore of their edge.
    tv = topology.throat_vertices
    tvc = jnp.clip(tv, 0, spec.n_vertices - 1)
    conns = topology.throat_conns
    grain_edge = topology.throat_mask & (tv >= 0).all(1) & (tv < spec.n_grains).all(1)
    pa, pb = pos[tvc[:, 0]], pos[tvc[:, 1]]
    dist = cg.safe_norm(pa - pb)
    lens = jnp.where(grain_edge, cg.lens_area(dist, rad[tvc[:, 0]], rad[tvc[:, 1]]), 0.0)
    half = jnp.concatenate([0.5 * lens, 0.5 * lens])
    ids = jnp.where(jnp.concatenate([grain_edge, grain_edge]), conns.T.ravel(), n_p)
    void = void + jax.ops.segment_sum(half, ids, num_segments=n_p + 2)[:n_p]

    # Grains pressed into a wall: give back the part outside the cell. Rim: the exact part
    # of the grain beyond the rim inside each wedge. Port: the lens of grain and port disk
    # is symmetric about the line from the centre to the grain, which is the grain's edge
    # to the port vertex when it has one: half to each pore of that edge; otherwise all of
    # it to the pore whose wedge holds the direction of the port.
    n_g = spec.n_grains
    g_pos = pos[:n_g]
    g_rad = rad[:n_g]
    g_r = cg.safe_norm(g_pos)
    in_part = cg.lens_area(g_r, g_rad, jnp.full_like(g_rad, spec.inner_radius))
    port_edge = topology.throat_mask & (((tv[:, 0] == spec.port_vertex) & (tv[:, 1] >= 0) & (tv[:, 1] < n_g))
                                        | ((tv[:, 1] == spec.port_vertex) & (tv[:, 0] >= 0) & (tv[:, 0] < n_g)))
    edge_grain = jnp.where(port_edge, jnp.where(tv[:, 0] == spec.port_vertex, tv[:, 1], tv[:, 0]), 0)
    half_port = jnp.where(port_edge, 0.5 * in_part[edge_grain], 0.0)
    ids = jnp.where(jnp.concatenate([port_edge, port_edge]), conns.T.ravel(), n_p)
    void = void + jax.ops.segment_sum(jnp.concatenate([half_port, half_port]), ids, num_segments=n_p + 2)[:n_p]
    has_port_edge = jax.ops.segment_sum(port_edge.astype(jnp.int32), edge_grain, num_segments=n_g) > 0
    in_part = jnp.where(has_port_edge, 0.0, in_part)
    is_grain = pv < n_g
    gid = jnp.where(is_grain, pv, 0)
    radial = g_pos / jnp.where(g_r > 0, g_r, 1.0)[:, None]
    u = radial[gid]
    pressed = (is_grain & pmask[:, None] & (g_r[gid] + r > spec.outer_radius)).ravel()
    idx, valid, over = _compact(pressed, spec.max_wall_slots)
    lanes_ok = lanes_ok & ~over
    part = cg.rim_lens_in_wedge(tri.reshape(-1, 2)[idx], r.ravel()[idx], e1.reshape(-1, 2)[idx],
                                alpha.ravel()[idx], spec.outer_radius)
    rim_part = jnp.zeros(pressed.shape, tri.dtype).at[idx].add(jnp.where(valid, part, 0.0)).reshape(r.shape)
    wall = rim_part + jnp.where(_wedge_contains(e1, e2, -u), in_part[gid], 0.0)
    void = void + jnp.where(is_grain, wall, 0.0).sum(1)

    # Throats.
    walls = jnp.array([spec.outer_radius, spec.inner_radius], dtype=tri.dtype)
    seg = cg.segment_length_inside(pa[None], pb[None], walls[:, None])       # (rim, port)
    n_int_len = dist - rad[tvc[:, 0]] - rad[tvc[:, 1]] - seg[1] - (dist - seg[0])
    port_arc = spec.inner_radius * th_in
    rim_arc = spec.outer_radius * th_out
    p0 = jnp.clip(conns[:, 0], 0, n_p - 1)
    p1 = jnp.clip(conns[:, 1], 0, n_p - 1)
    x0 = coords[p0]
    x0_r = cg.safe_norm(x0)
    width = jnp.where(topology.throat_inlet, port_arc[p0],
                      jnp.where(topology.throat_outlet, rim_arc[p0], n_int_len))
    length = jnp.where(topology.throat_inlet, jnp.abs(x0_r - spec.inner_radius),
                       jnp.where(topology.throat_outlet, jnp.abs(spec.outer_radius - x0_r),
                                 cg.safe_norm(x0 - coords[p1])))
    tmask = topology.throat_mask

    error = (jnp.where(jnp.any(pmask & (signed_area <= 0)), sp.ERR_INVERTED, 0)
             | jnp.where(lanes_ok, 0, sp.ERR_LANE_CAPACITY)).astype(jnp.int32)
    z = lambda x: jnp.where(pmask if x.ndim == 1 else pmask[:, None], x, 0.0)  # noqa: E731
    return Geometry(
        pore_area=z(void),
        pore_volume=z(spec.gap * void),
        pore_cell_area=z(cell),
        pore_coords=z(coords),
        pore_signed_area=z(signed_area),
        pore_angles=z(alpha),
        pore_port_arc=z(port_arc),
        pore_rim_arc=z(rim_arc),
        throat_width=jnp.where(tmask, width, 0.0),
        throat_length=jnp.where(tmask, length, 0.0),
        error=error,
    )

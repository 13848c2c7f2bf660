"""Exact plane geometry of disks, triangles and segments, in pure JAX.

The pore network needs a handful of closed-form areas and lengths: the part of a disk
inside a triangle, the part of the port or rim circle inside a pore, the lens of two
overlapping disks, the part of a segment inside a circle. All of them reduce to one
primitive, the intersection of a disk centred at the origin with the triangle
(0, a, b) (:func:`disk_wedge`): a triangle with vertices P0, P1, P2 meets the disk D(c, r)
in

    |D ∩ T| = Σ_k disk_wedge(P_k − c, P_{k+1} − c, r),                    (1)

a sum of signed pieces, exact for any position of the disk (the signed triangles
(c, P_k, P_{k+1}) add up to T whatever side of T the centre c lies on). The same sum
gives the length of the circle inside T and the first moment of D ∩ T.

Every function takes arrays of any leading shape, works under ``jit``, ``vmap`` and
``grad``, and is guarded so that degenerate lanes (padded pores, zero-radius ghost
vertices, an edge through the centre) give finite values and finite gradients.
"""

from __future__ import annotations

import jax.numpy as jnp


def cross(a, b):
    """z-component of the cross product of 2-vectors (last axis)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def safe_sqrt(x):
    """√x for x > 0, 0 otherwise, with a finite (zero) gradient at and below 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def safe_norm(v):
    """|v| over the last axis, with a zero gradient at v = 0 instead of NaN."""
    return safe_sqrt(dot(v, v))


def signed_angle(u, v):
    """Signed angle from u to v in (−π, π]: atan2(u × v, u · v); 0 when u or v is 0."""
    c = cross(u, v)
    d = dot(u, v)
    ok = (c != 0) | (d != 0)
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, c, 0.0), jnp.where(ok, d, 1.0)), 0.0)


def _unit(v):
    n = safe_norm(v)
    ok = n > 0
    return jnp.where(ok[..., None], v / jnp.where(ok, n, 1.0)[..., None], 0.0)


def _segment_roots(a, b, r):
    """Clamped parameters t1 ≤ t2 in [0, 1] where a + t (b − a) crosses the circle |x| = r.

    Where the line misses the circle (or the segment lies outside it) t1 = t2, so the
    chord a + t1 d → a + t2 d has zero length.
    """
    d = b - a
    dd = dot(d, d)
    ad = dot(a, d)
    disc = ad * ad - dd * (dot(a, a) - r * r)
    dd_safe = jnp.where(dd > 0, dd, 1.0)
    sq = safe_sqrt(disc)
    t1 = jnp.clip((-ad - sq) / dd_safe, 0.0, 1.0)
    t2 = jnp.clip((-ad + sq) / dd_safe, 0.0, 1.0)
    t2 = jnp.maximum(t1, t2)
    return t1, t2, d


def disk_wedge(a, b, r):
    """The disk D(0, r) intersected with the triangle (0, a, b): area, arc angle, moment.

    With p1, p2 the ends of the part of segment ab inside the disk (clamped to the
    segment; p1 = p2 when there is none),

        area   = r²/2 (∠(a, p1) + ∠(p2, b)) + (p1 × p2)/2
        arc    = ∠(a, p1) + ∠(p2, b)           (angle of the circle inside the triangle)
        moment = r³/3 [û_y]^{p1}_{a} ... (sector moments) + (p1 × p2)/6 (p1 + p2)

    all signed by the orientation of (0, a, b). The circle of radius r is inside the
    triangle exactly on the two sectors, which is why the arc length is r·arc.

    Args:
      a, b: (..., 2) vertices relative to the disk centre.
      r: (...) radius (0 allowed).
    Returns:
      (area, arc_angle, moment) with shapes (...), (...), (..., 2).
    """
    t1, t2, d = _segment_roots(a, b, r)
    p1 = a + t1[..., None] * d
    p2 = a + t2[..., None] * d
    th1 = signed_angle(a, p1)
    th2 = signed_angle(p2, b)
    tri = 0.5 * cross(p1, p2)
    area = 0.5 * r * r * (th1 + th2) + tri
    # First moment of a sector from unit vector u to v (signed sweep): r³/3 (v_y − u_y, u_x − v_x).
    ua, u1, u2, ub = _unit(a), _unit(p1), _unit(p2), _unit(b)

    def sector_moment(u, v):
        return jnp.stack([v[..., 1] - u[..., 1], u[..., 0] - v[..., 0]], axis=-1)

    r3 = (r**3 / 3.0)[..., None]
    moment = r3 * (sector_moment(ua, u1) + sector_moment(u2, ub)) + (tri / 3.0)[..., None] * (p1 + p2)
    return area, th1 + th2, moment


def disk_triangle(tri, center, r):
    """|D(center, r) ∩ T|, the angle of the circle inside T, and the first moment of D ∩ T.

    Eq. (1) of the module docstring. ``tri`` (..., 3, 2) counter-clockwise vertices;
    ``center`` broadcastable to (..., 2); ``r`` to (...). The moment is about the origin
    of the coordinates (not about ``center``).
    """
    rel = tri - center[..., None, :]
    a = rel
    b = jnp.roll(rel, -1, axis=-2)
    area, arc, mom = disk_wedge(a, b, r[..., None])
    area = area.sum(-1)
    arc = arc.sum(-1)
    mom = mom.sum(-2) + area[..., None] * center
    return area, arc, mom


def segment_length_inside(a, b, r):
    """Length of the segment ab inside the circle |x| ≤ r (centre at the origin)."""
    t1, t2, d = _segment_roots(a, b, r)
    return (t2 - t1) * safe_norm(d)


def lens_area(dist, r1, r2):
    """Area of the intersection of two disks with centres ``dist`` apart.

    Zero when they do not overlap, π min(r)² when one contains the other, otherwise
    (e.g. Weisstein, "Circle-Circle Intersection", MathWorld)

        A = r1² θ1 + r2² θ2 − ½ √((−d + r1 + r2)(d + r1 − r2)(d − r1 + r2)(d + r1 + r2)),
        cos θ1 = (d² + r1² − r2²)/(2 d r1),  cos θ2 = (d² + r2² − r1²)/(2 d r2).
    """
    overlap = (dist < r1 + r2) & (r1 > 0) & (r2 > 0)
    contained = dist <= jnp.abs(r1 - r2)
    partial = overlap & ~contained
    d = jnp.where(partial, dist, 1.0)
    s1 = jnp.where(partial, r1, 1.0)
    s2 = jnp.where(partial, r2, 1.0)
    c1 = jnp.clip((d * d + s1 * s1 - s2 * s2) / (2.0 * d * s1), -1.0, 1.0)
    c2 = jnp.clip((d * d + s2 * s2 - s1 * s1) / (2.0 * d * s2), -1.0, 1.0)
    inner1 = jnp.abs(c1) < 1.0
    inner2 = jnp.abs(c2) < 1.0
    th1 = jnp.where(inner1, jnp.arccos(jnp.where(inner1, c1, 0.0)), jnp.where(c1 >= 1.0, 0.0, jnp.pi))
    th2 = jnp.where(inner2, jnp.arccos(jnp.where(inner2, c2, 0.0)), jnp.where(c2 >= 1.0, 0.0, jnp.pi))
    k = (-d + s1 + s2) * (d + s1 - s2) * (d - s1 + s2) * (d + s1 + s2)
    area = s1 * s1 * th1 + s2 * s2 * th2 - 0.5 * safe_sqrt(k)
    rmin = jnp.minimum(r1, r2)
    return jnp.where(partial, area, jnp.where(overlap & contained, jnp.pi * rmin * rmin, 0.0))


def _rotate(u, angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * u[..., 0] - s * u[..., 1], s * u[..., 0] + c * u[..., 1]], axis=-1)


def rim_lens_in_wedge(center, r, e1, alpha, big_r):
    """Area of the part of D(center, r) outside D(0, big_r) within the wedge at ``center``.

    The wedge spans the directions from ``e1`` counter-clockwise through ``alpha`` (< π);
    ``center`` lies inside D(0, big_r). In polar coordinates (s, β) about the centre, β
    measured from the outward radial direction û, the rim is at
    s(β) = −ρ cos β + √(R² − ρ² sin² β) (ρ = |center|, R = big_r) and the lens
    D(center, r) ∖ D(0, R) is {s(β) < s < r, |β| < ψ}, cos ψ = (R² − ρ² − r²)/(2ρr). Over
    the directions [a, b] = [β1, β1 + α] ∩ [−ψ, ψ] its area is

        r²(b − a)/2 − [ ½ (P_a − c) × (P_b − c) + ½ R² (θ − sin θ) ],           (1)

    the sector of the grain minus the part of the big disk seen from c between the two
    rays (the triangle c P_a P_b plus the circular segment of the big disk over the chord
    P_a P_b, θ the angle P_a, P_b subtend at the origin), P = c + s(β) û(β). The wedges
    round a grain partition its directions, so their parts add up to the whole lens
    π r² − |D(c, r) ∩ D(0, R)|.
    """
    rho = safe_norm(center)
    u = _unit(center)
    over = (rho + r > big_r) & (r > 0) & (rho > 0)
    rho_s = jnp.where(over, rho, 0.5 * big_r)
    r_s = jnp.where(over, r, 0.25 * big_r)
    cpsi = jnp.clip((big_r**2 - rho_s**2 - r_s**2) / (2.0 * rho_s * r_s), -1.0, 1.0)
    interior = jnp.abs(cpsi) < 1.0
    psi = jnp.where(interior, jnp.arccos(jnp.where(interior, cpsi, 0.0)), jnp.where(cpsi >= 1.0, 0.0, jnp.pi))
    beta1 = signed_angle(u, e1)

    def s_of(beta):
        return -rho_s * jnp.cos(beta) + safe_sqrt(big_r**2 - (rho_s * jnp.sin(beta)) ** 2)

    def part(a, b):
        ok = over & (b > a)
        a = jnp.where(ok, a, 0.0)
        b = jnp.where(ok, b, 0.0)
        pa = center + s_of(a)[..., None] * _rotate(u, a)
        pb = center + s_of(b)[..., None] * _rotate(u, b)
        theta = signed_angle(pa, pb)
        cone = 0.5 * cross(pa - center, pb - center) + 0.5 * big_r**2 * (theta - jnp.sin(theta))
        return jnp.where(ok, 0.5 * r_s**2 * (b - a) - cone, 0.0)

    # The wedge [β1, β1 + α] ⊂ (−π, 2π) meets [−ψ, ψ] directly or after a turn of −2π.
    shift = jnp.array([0.0, -2.0 * jnp.pi]).reshape((2,) + (1,) * jnp.ndim(beta1))
    lo = jnp.maximum(beta1 + shift, -psi)
    hi = jnp.minimum(beta1 + alpha + shift, psi)
    return part(lo, hi).sum(0)

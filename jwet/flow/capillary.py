"""Capillary thresholds of the Cieplak–Robbins events, as pure JAX functions.

A meniscus between two disks i, j (centres c_v, radii R_v, centre distance d) is a circular
arc of signed curvature κ = 1/r meeting both disks at the contact angle θ, measured through
the invading fluid. κ > 0 when the arc bulges into the defending pore. Its circle's centre o
lies at

    s_v(r) = |o − c_v| = √(r² + R_v² − 2 r R_v cos θ)                                  (1)

from c_v (law of cosines in the triangle c_v, contact point, o; the same formula holds for
r < 0). θ = 180° gives s_v = r + R_v, tangency, and the classical burst radius w/2.

Events (Cieplak & Robbins, PRL 60, 2042 (1988); PRB 41, 11508 (1990)):

* burst: the arc has no solution beyond s_i + s_j = d. Writing u = s_i, u − v = (u² − v²)/d
  (linear in r) turns s_i + s_j = d into a quadratic, exact for unequal disks:

      A − 2Bκ + Cκ² = 0,   A = 1 − b²,  B = R_i cos θ + a₀ b,  C = R_i² − a₀²,
      a₀ = (d² + R_i² − R_j²)/(2d),  b = −(R_i − R_j) cos θ / d,                         (2)
      κ_burst = A / (B + √(B² − AC)),   κ_min = A / (B − √(B² − AC)) < 0
  (computed as the stable pair A/q, q/C, q = B + sign(B)√(B² − AC), C = −a/(4d²): _family).

  For equal disks r_burst = R cos θ + √(d²/4 − R² sin² θ). The arc family lives on
  κ_min ≤ κ ≤ κ_burst; κ_min is its receding limit (the arc bulging back into the invaded
  pore until it snaps).
* touch: the growing arc first meets the third disk k of the pore, at a tangency
  |o − c_k| = |r + R_k| (external for κ > 0, internal for κ < 0) on the arc.
* overlap: two arcs sharing disk j, at the same κ (same pressure), first meet: at a
  tangency of their circles, |o₁ − o₂| = 2|r|, or, for θ < 90°, where their contact points
  on disk j meet.

A touch or overlap counts only if its point lies inside the defending pore, here the closed
triangle of the three centres (docs/capillary.md, the “inside the defending pore” rule). Without that rule, near θ = 180° the arcs of a
regular lattice (R/a = 0.3, θ = 170°) "overlap" behind their shared disk already at the
receding limit κ_min = −1.26/a, instead of bursting at 4.95/a. With it, a further onset is
the meeting point (or the arc's entry into disk k) crossing a triangle edge into the pore.

Touch and overlap are found as the first κ of the family, κ_min ≤ κ ≤ κ_burst, at which an
exact predicate ("a meeting point on the arc(s), inside the triangle") holds: a grid in κ
whose end points sit END_OFFSET of the range inside the family (the arc is degenerate at its
ends, H = 0, and the predicate there depends on the rounding of the compiled code:
docs/capillary.md, "Compile-path independence"), a bisection on the predicate, then one
Newton step on the smooth onset function that vanishes there (tangency, contact points
meeting, edge crossing). The events of a pore do not depend on its meniscus set:
:func:`pore_events` evaluates them once, :func:`select_threshold` masks them per set. The search is not
differentiated: a custom JVP gives the implicit derivative dκ = −(∂f/∂p · dp)/(∂f/∂κ).

Pressure jump across a meniscus, invading minus defending (Primkulov et al., J. Fluid Mech.
875, R4 (2019)): Δp = γ(κ − 2 cos θ / h), with the out-of-plane "battery" P₀ = −2γ cos θ / h
and the entry pressure P_e = γ(κ_t − 2 cos θ / h).

Arc representation. Every function works from the contact angles β of the arc's ends,
measured at c_v from the direction to the other disk towards the defending side:

    β_v = atan2(sin θ, κR_v − cos θ) − atan2(H, N_v),
    N_v = κ(d² + R_v² − R_w²) − 2 cos θ (R_v − R_w),  H² = 4d²(1 − 2κR_v cos θ + κ²R_v²) − N_v²,

which is regular through κ = 0 (flat arc): no centre at infinity. H = 2d|κ|·(distance of o
from the chord) vanishes at κ_min and κ_burst. The arc's unit tangent τ at the i end, its
normal N towards the centre (o = p + N/κ) and its turning angle Φ = β_i + β_j + 2θ − π follow;
Φ has the sign of κ and |Φ| < π on the whole family (minor arcs).

Conventions: SI units; θ in degrees at the API boundary (through the invading fluid);
curvatures in 1/m; all inputs arrays (broadcasting); float64 expected (tests enable x64).
Infinite curvature (``jnp.inf``) means "never": no event of that kind before burst, or no
meniscus on a masked lane. Gradients are finite everywhere (guarded sqrt, atan2, divisions).
Valid for open throats, w = d − R_i − R_j > 0; for touching or overlapping grains the
results are finite or +inf but not physical (the network layer gives those throats a floor).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

#: Event kinds returned by :func:`pore_threshold`.
NONE, BURST, TOUCH, OVERLAP = -1, 0, 1, 2
KIND_NAMES = {NONE: "none", BURST: "burst", TOUCH: "touch", OVERLAP: "overlap"}

#: Points of the touch/overlap search grid in κ: half uniform in asinh(κℓ) (ℓ the mean
#: radius of the pore's grains), half Chebyshev on [κ_lo, κ_hi] (dense at both ends); a
#: meeting that starts and ends within one cell can be missed.
ONSET_GRID = 96
#: Bisection steps in the first cell where a meeting appears (2⁻⁴⁰ of a cell), then one
#: Newton step on the onset function, which squares that error.
BISECTION_STEPS = 40
#: The first and last points of the search sit this fraction of the range inside the family
#: [κ_min, κ_burst]; a meeting found at the first one is reported at κ_min (an error of at
#: most END_OFFSET of the range).
END_OFFSET = 1e-9
#: Chebyshev–Lobatto points on [0, 1] of the second half of the grid (host constants: the
#: same numbers in every compilation).
_CHEB = 0.5 * (1.0 - np.cos(np.linspace(0.0, np.pi, ONSET_GRID - ONSET_GRID // 2)))
#: The search range is clipped to |κ|ℓ ≤ KAPPA_CAP (touching grains give κ_min = −∞).
KAPPA_CAP = 1e6
#: Tolerances of the geometric predicates, relative: on the arc (to the squared chord),
#: barycentric coordinate inside the triangle, existence of the arc (H² relative to 4d²).
ARC_TOL = 1e-9
TRIANGLE_TOL = 1e-9
#: An arc within this fraction of |κ_burst| (|κ_min|) of an end of its family is taken at
#: that end, H = 0 (:func:`_height2`); 1e-11 is 10⁵ ulps, and 1/100 of END_OFFSET.
END_SNAP = 1e-11


# --------------------------------------------------------------------------------------
# guarded primitives (double-where: the unused branch never sees a bad argument)


#: Smallest positive normal float64: the inner guard of :func:`_sqrt`.
_TINY = float(np.finfo(np.float64).tiny)


def _sqrt(x):
    """√x for x > 0, else 0, with finite gradients everywhere.

    Not the double-``where`` √(where(x > 0, x, 1)): XLA may copy the predicate x > 0 into
    two fusions that round x differently (contracted multiply-adds), and where the two
    copies disagree (x within round-off of 0: the degenerate arcs at κ_burst, H² ≈ 0) the
    guard value leaked through as √1 = 1 m (docs/capillary.md, "Compile-path independence").
    The inner guard max(x, tiny) leaks at most √tiny ≈ 1e-154.
    """
    return jnp.where(x > 0, jnp.sqrt(jnp.maximum(x, _TINY)), 0.0)


def _div(a, b, fill=0.0):
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), fill)


def _atan2(y, x):
    ok = (x != 0) | (y != 0)
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _trig(theta_deg):
    t = jnp.deg2rad(theta_deg)
    return jnp.cos(t), jnp.sin(t), t


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


# --------------------------------------------------------------------------------------
# single throat: burst and the arc family


class _Family(NamedTuple):
    """The arc family of a throat: its ends and the factors of H² (:func:`_height2`)."""

    kb: jax.Array  # κ_burst (+inf: none)
    km: jax.Array  # κ_min (−inf: none)
    a: jax.Array   # (d + R_i + R_j)(d + R_i − R_j)(d − R_i + R_j)(d − R_i − R_j) = −4d²C
    q: jax.Array   # B + sign(B) √(B² − AC): the roots of (2) are A/q and q/C
    r_aq: jax.Array  # A/q
    ok: jax.Array  # B² − AC ≥ 0


def _family(d, r_i, r_j, c) -> _Family:
    """The roots of eq. (2), κ_burst and κ_min, computed without cancellation.

    C = R_i² − a₀² = −a/(4d²) with a the product of the four factors above (exact in w =
    d − R_i − R_j, which the difference R_i² − a₀² loses for nearly touching grains), and
    the roots as A/q and q/C with q = B + sign(B)√(B² − AC) (the textbook stable pair: the
    root A/(B − √…) of a nearly touching throat, κ_min → −∞, cancelled to 1e-8 relative).
    """
    d2 = d * d
    a0 = _div(d2 + r_i * r_i - r_j * r_j, 2.0 * d)
    b = -_div((r_i - r_j) * c, d)
    A = 1.0 - b * b
    B = r_i * c + a0 * b
    a = (d + r_i + r_j) * (d + r_i - r_j) * (d - r_i + r_j) * (d - r_i - r_j)
    C = -_div(a, 4.0 * d2)
    disc = B * B - A * C
    sq = _sqrt(disc)
    ok = disc >= 0
    pos = B >= 0
    q = B + jnp.where(pos, sq, -sq)
    r_aq = _div(A, q, jnp.inf)   # A/q: κ_burst when B ≥ 0, κ_min when B < 0
    r_qc = _div(q, C, jnp.inf)   # q/C: the other one
    # which roots exist: the signs of B ± √(B² − AC), as in A/(B ± √…) of eq. (2)
    kb = jnp.where(ok & (B + sq > 0), jnp.where(pos, r_aq, r_qc), jnp.inf)
    km = jnp.where(ok & (B - sq < 0), jnp.where(pos, r_qc, r_aq), -jnp.inf)
    return _Family(kb, km, a, q, r_aq, ok)


def _burst_pair(d, r_i, r_j, c):
    """(κ_burst, κ_min) of eq. (2); +inf / −inf where there is no such root."""
    fam = _family(d, r_i, r_j, c)
    return fam.kb, fam.km


def burst_curvature(d, r_i, r_j, theta_deg):
    """Burst (Haines-jump) curvature κ_burst [1/m] of the meniscus between two disks.

    Largest κ at which an arc meeting both disks at θ exists, s_i(r) + s_j(r) = d with
    s_v = √(r² + R_v² − 2rR_v cos θ): the exact quadratic (2) of the module docstring,
    κ_burst = A / (B + √(B² − AC)), for unequal disks (Cieplak & Robbins, PRB 41, 1990).
    Equal disks: 1/κ_burst = R cos θ + √(d²/4 − R² sin² θ); θ = 180° gives 2/w.

    Args:
      d: centre distance |c_i − c_j| [m].
      r_i, r_j: disk radii [m].
      theta_deg: contact angle through the invading fluid [degrees].
    Returns:
      κ_burst [1/m]; +inf where no arc ever exists (touching grains in drainage).
    """
    c, _, _ = _trig(_f(theta_deg))
    return _burst_pair(_f(d), _f(r_i), _f(r_j), c)[0]


def receding_curvature(d, r_i, r_j, theta_deg):
    """κ_min < 0 [1/m]: the other root of (2), the receding limit of the arc family.

    The arc exists for κ_min ≤ κ ≤ κ_burst; at κ_min it bulges furthest back into the
    invaded pore, with its centre on the chord. −inf for touching grains in imbibition.
    """
    c, _, _ = _trig(_f(theta_deg))
    return _burst_pair(_f(d), _f(r_i), _f(r_j), c)[1]


def burst_curvature_equal(w, radius, theta_deg):
    """Closed form for equal disks: κ_burst = 1/(R cos θ + √((w/2 + R)² − R² sin² θ)).

    docs/capillary.md, “Equations”; θ = 180° gives the classical 2/w. w = d − 2R is the throat width.
    """
    c, s, _ = _trig(_f(theta_deg))
    w, radius = _f(w), _f(radius)
    half_d = 0.5 * w + radius
    return 1.0 / (radius * c + jnp.sqrt(half_d**2 - (radius * s) ** 2))


class _Frame(NamedTuple):
    d: jax.Array
    e: jax.Array  # unit vector c_i -> c_j
    n: jax.Array  # unit normal towards the defending side
    ok: jax.Array


def _frame(ci, cj, side):
    dv = cj - ci
    d2 = _dot(dv, dv)
    d = _sqrt(d2)
    e = dv / jnp.where(d2 > 0, d, 1.0)[..., None]
    perp = jnp.stack([-e[..., 1], e[..., 0]], axis=-1)
    sgn = jnp.where(_dot(side - ci, perp) < 0, -1.0, 1.0)
    return _Frame(d, e, perp * sgn[..., None], d2 > 0)


class _Arc(NamedTuple):
    bi: jax.Array  # contact angle position on disk i
    bj: jax.Array  # on disk j
    pi: jax.Array  # contact point on disk i
    pj: jax.Array  # contact point on disk j
    tau: jax.Array  # unit tangent at p_i, pointing along the arc
    nrm: jax.Array  # unit normal at p_i towards the centre for κ > 0: o = p_i + nrm/κ
    phi: jax.Array  # turning angle from p_i to p_j, sign of κ
    h2: jax.Array  # H² ≥ 0 where the arc exists
    hand: jax.Array  # e × n = ±1: +1 when n is e turned anticlockwise


def _height2(d, kap, fam: _Family, nu_i, si2):
    """H² = 4d²S_i² − N_i², factored for open throats: H² = (A/q − κ)(aκ + 4d²q).

    H² is 4d² times the quadratic (2) in κ, whose roots are the ends of the family (H = 0:
    the centre on the line of centres): H² = −a(κ − A/q)(κ − q/C) = (A/q − κ)(aκ + 4d²q)
    (:func:`_family`). The direct difference cancels to round-off near the ends, and √H²
    turns that ε into √ε: 1e-8 relative wobbles of the arc at κ_burst that depended on the
    compilation; the product is accurate to a few ulps of each factor, and stays regular
    for nearly touching grains (no division by a). Within ``END_SNAP`` (relative) of an end,
    H = 0 exactly: a threshold κ_t = κ_burst recomputed in another program lands ±1 ulp off
    that program's end, where √(a·ulp·range) would again be ~1e-8 of the arc's scale.
    Touching grains (a ≤ 0) keep the direct form.
    """
    direct = 4.0 * d * d * si2 - nu_i * nu_i
    fact = (fam.r_aq - kap) * (fam.a * kap + 4.0 * d * d * fam.q)
    usable = (fam.a > 0) & fam.ok & jnp.isfinite(fam.r_aq)
    kb, km = fam.kb, fam.km
    at_end = (jnp.abs(kb - kap) <= END_SNAP * jnp.abs(kb)) | (jnp.abs(kap - km) <= END_SNAP * jnp.abs(km))
    return jnp.where(usable, jnp.where(at_end, 0.0, fact), direct)


def _arc(ci, ri, cj, rj, fr: _Frame, kap, c, s, theta, fam: _Family | None = None):
    """The meniscus arc at curvature κ, regular through κ = 0 (see the module docstring).

    β = A − B with cos A = (κR − cos θ)/S, sin A = sin θ/S, cos B = N/(2dS), sin B = H/(2dS),
    S² = 1 − 2κR cos θ + κ²R²: cos β and sin β are algebraic (no atan2 on the hot path).
    ``fam``: the throat's :func:`_family`, computed when None.
    """
    d = fr.d
    if fam is None:
        fam = _family(d, ri, rj, c)
    nu_i = kap * (d * d + ri * ri - rj * rj) - 2.0 * c * (ri - rj)
    nu_j = kap * (d * d + rj * rj - ri * ri) - 2.0 * c * (rj - ri)
    si2 = 1.0 - 2.0 * kap * ri * c + (kap * ri) ** 2
    sj2 = 1.0 - 2.0 * kap * rj * c + (kap * rj) ** 2
    h2 = _height2(d, kap, fam, nu_i, si2)
    hh = _sqrt(h2)

    def cos_sin(kr, nu, s2):
        den = 2.0 * d * s2
        den = jnp.where(den > 0, den, 1.0)
        x = (kr - c) * nu + s * hh
        y = s * nu - (kr - c) * hh
        # renormalise: H is clipped at the ends of the family
        nrm = _sqrt(x * x + y * y)
        nrm = jnp.where(nrm > 0, nrm, den)
        return x / nrm, y / nrm

    cbi, sbi = cos_sin(kap * ri, nu_i, si2)
    cbj, sbj = cos_sin(kap * rj, nu_j, sj2)
    e, n = fr.e, fr.n
    pi = ci + ri * (cbi * e + sbi * n)
    pj = cj + rj * (-cbj * e + sbj * n)
    # tangent at polar angle β_i − π/2 + θ, normal at β_i − π + θ (in the (e, n) frame)
    cbt = cbi * c - sbi * s
    sbt = sbi * c + cbi * s
    tau = sbt * e - cbt * n
    nrm = -cbt * e - sbt * n
    bi = _atan2(sbi, cbi)
    bj = _atan2(sbj, cbj)
    phi = bi + bj + 2.0 * theta - jnp.pi
    # β_i, β_j ∈ (−π, π]: at the branch cut a rounding-level sign of sin β flips one of them
    # by 2π (seen as capacitor volumes that changed with the compilation). The turning angle
    # has the sign of κ and |Φ| < 2π: wrap it there.
    two_pi = 2.0 * jnp.pi
    phi = jnp.where((kap > 0) & (phi <= 0), phi + two_pi, jnp.where((kap > 0) & (phi > two_pi), phi - two_pi, phi))
    phi = jnp.where((kap < 0) & (phi >= 0), phi - two_pi, jnp.where((kap < 0) & (phi < -two_pi), phi + two_pi, phi))
    return _Arc(bi, bj, pi, pj, tau, nrm, phi, h2, _cross(e, n))


def _on_arc(arc: _Arc, kap, t, tol=ARC_TOL):
    """Is the point t of the arc's circle on the arc itself (between its contact points)?

    The arc is minor (|Φ| < π), so a point of its circle is on it iff it lies on the arc's
    side of the chord p_i p_j and projects onto the chord (which decides at κ = 0). The arc
    turns towards N_i, to the right of τ_i in the (e, n) frame, so it lies on the left of
    p_i → p_j in that frame for κ > 0, on the right for κ < 0 (mirrored in the plane when
    the frame is left-handed).
    """
    ch = arc.pj - arc.pi
    l2 = _dot(ch, ch)
    rel = t - arc.pi
    pr = _dot(rel, ch)
    side = jnp.sign(kap) * arc.hand * _cross(ch, rel) >= -tol * l2
    return side & (pr >= -tol * l2) & (pr <= (1.0 + tol) * l2)


def _in_triangle(t, a, b, c, tol=TRIANGLE_TOL):
    """Closed-triangle test by barycentric coordinates, either orientation."""
    area = _cross(b - a, c - a)
    la = _div(_cross(b - t, c - t), area)
    lb = _div(_cross(c - t, a - t), area)
    lc = _div(_cross(a - t, b - t), area)
    return (area != 0) & (la >= -tol) & (lb >= -tol) & (lc >= -tol)


class ArcGeometry(NamedTuple):
    """A meniscus arc: contact points, tangent and normal at the i end, turning angle."""

    contact_i: jax.Array
    contact_j: jax.Array
    tangent_i: jax.Array
    normal_i: jax.Array
    turn: jax.Array
    exists: jax.Array


def _segment_area(arc: _Arc):
    """Signed area between the arc and its chord p_i p_j: L²(Φ − sin Φ)/(8 sin²(Φ/2))."""
    ch = arc.pj - arc.pi
    l2 = _dot(ch, ch)
    phi = arc.phi
    small = jnp.abs(phi) < 1e-3
    ps = jnp.where(small, 1.0, phi)
    exact = (ps - jnp.sin(ps)) / (8.0 * jnp.sin(0.5 * ps) ** 2)
    series = phi / 12.0 * (1.0 + phi * phi / 30.0)
    return l2 * jnp.where(small, series, exact)


def _arc_core(ci, ri, cj, rj, side, kap, tdeg):
    c, s, th = _trig(tdeg)
    fr = _frame(ci, cj, side)
    arc = _arc(ci, ri, cj, rj, fr, kap, c, s, th)
    exists = fr.ok & (arc.h2 >= -ARC_TOL * 4.0 * fr.d**2)
    return arc, exists


_SIG_ARC = "(2),(),(2),(),(2),(),()"


def meniscus_arc(c_i, r_i, c_j, r_j, c_side, kappa, theta_deg):
    """The meniscus arc between disks i and j at signed curvature κ.

    Contact points p_v = c_v + R_v(±cos β_v e + sin β_v n) with β_v of the module docstring
    (e from c_i to c_j, n towards ``c_side``, a point of the defending pore such as the
    third vertex). The arc leaves p_i along ``tangent_i`` and bends towards ``normal_i``
    (for κ > 0; its centre is p_i + normal_i/κ) through ``turn`` = Φ radians to p_j.
    ``exists`` is False outside κ_min ≤ κ ≤ κ_burst (the geometry is then meaningless).
    """

    def core(*args):
        arc, ex = _arc_core(*args)
        return arc.pi, arc.pj, arc.tau, arc.nrm, arc.phi, ex

    fn = jnp.vectorize(core, signature=_SIG_ARC + "->(2),(2),(2),(2),(),()")
    return ArcGeometry(*fn(_f(c_i), _f(r_i), _f(c_j), _f(r_j), _f(c_side), _f(kappa),
                           _f(theta_deg)))


def segment_area(c_i, r_i, c_j, r_j, c_side, kappa, theta_deg):
    """Area [m²] between the meniscus arc at κ and its chord (the segment p_i p_j).

    A = L²(Φ − sin Φ) / (8 sin²(Φ/2)) = r²(Φ − sin Φ)/2, L = |p_j − p_i|, Φ the turning
    angle; signed like κ (positive when the arc bulges into the defending pore); regular
    at κ = 0 (A → L²Φ/12).
    """
    fn = jnp.vectorize(lambda *a: _segment_area(_arc_core(*a)[0]), signature=_SIG_ARC + "->()")
    return fn(_f(c_i), _f(r_i), _f(c_j), _f(r_j), _f(c_side), _f(kappa), _f(theta_deg))


# --------------------------------------------------------------------------------------
# touch and overlap: first onset of a valid meeting in the arc family


def _perp(v):
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def _line_meets_arc_circle(g, rho, arc: _Arc, kap):
    """The two points of the line q·g = ρ on the arc's circle (regular in κ), and whether
    they exist. q = q₀ + t ĝ⊥ turns the circle into a t² κ + b t + c = 0."""
    g2 = _dot(g, g)
    gs = jnp.where(g2 > 0, g2, 1.0)
    q0 = (rho / gs) * g
    u = _perp(g) / _sqrt(gs)
    dq = q0 - arc.pi
    b = 2.0 * kap * _dot(dq, u) - 2.0 * _dot(u, arc.nrm)
    c0 = kap * _dot(dq, dq) - 2.0 * _dot(dq, arc.nrm)
    disc = b * b - 4.0 * kap * c0
    sq = _sqrt(disc)
    qq = -0.5 * (b + jnp.where(b >= 0, sq, -sq))
    big = 1e30
    t1 = _div(qq, kap, big)
    t2 = _div(c0, qq, big)
    ok = (g2 > 0) & (disc >= 0)
    return q0 + t1 * u, q0 + t2 * u, ok


def _barycentric(t, a, b, c):
    area = _cross(b - a, c - a)
    return jnp.stack([_div(_cross(b - t, c - t), area), _div(_cross(c - t, a - t), area),
                      _div(_cross(a - t, b - t), area)], axis=-1)


def _search_range(lo, hi, ell):
    lo = jnp.maximum(lo, -KAPPA_CAP / ell)
    hi = jnp.minimum(hi, KAPPA_CAP / ell)
    return lo, hi


def _onset_search(valid, mech, lo, hi, ell, ok):
    """Smallest κ in [lo, hi] at which ``valid`` (a meeting inside the pore) holds.

    A grid of ``ONSET_GRID`` curvatures finds the first cell where ``valid`` turns on (or
    it holds at ``lo`` already: then κ = lo); a bisection on the predicate narrows it; of
    the smooth onset functions ``mech`` (tangency, contact points meeting, meeting point
    crossing a triangle edge, ...) whose root is nearest (smallest Newton step) is the
    mechanism, and that Newton step polishes the value. Runs on constants (no derivative).
    Returns (κ, index of the mechanism, at the lower end?, slope ∂f/∂κ).
    """
    lo = jnp.where(ok, lo, -1.0 / ell)
    hi = jnp.where(ok, hi, 1.0 / ell)
    # two grids: uniform in asinh(κℓ) (resolves κ ≈ 0 when the range is wide, as for
    # narrow throats) and Chebyshev (clustered at both ends, where drainage events crowd
    # against the burst and strong-imbibition events against the receding limit)
    u = jnp.linspace(jnp.arcsinh(lo * ell), jnp.arcsinh(hi * ell), ONSET_GRID // 2)
    # the ends, moved END_OFFSET of the range inwards (at κ_min and κ_burst the arc is
    # degenerate, H² = 0 to round-off: docs/capillary.md, "Compile-path independence"),
    # then the interior points of both grids (no near-copies of the ends)
    eps = END_OFFSET * (hi - lo)
    lo_in, hi_in = lo + eps, hi - eps
    inner = jnp.clip(jnp.concatenate([jnp.sinh(u[1:-1]) / ell, lo + (hi - lo) * _CHEB[1:-1]]), lo_in, hi_in)
    grid = jnp.concatenate([lo_in[None], inner, hi_in[None]])
    v = jax.vmap(valid)(grid)
    pre = v[0]
    # the first cell where the meeting appears, in the sorted union of the points: it ends
    # at the smallest point where it holds (it holds at none below) and starts at the
    # largest point below that one; no sort needed
    b = jnp.min(jnp.where(v[1:], grid[1:], jnp.inf))
    has = jnp.isfinite(b)
    b = jnp.where(has, b, hi)
    a = jnp.max(jnp.where(grid < b, grid, lo_in))

    def body(_, st):
        a, b = st
        m = 0.5 * (a + b)
        vm = valid(m)
        return jnp.where(vm, a, m), jnp.where(vm, m, b)

    a, b = jax.lax.fori_loop(0, BISECTION_STEPS, body, (a, b))
    res, slope = jax.jvp(mech, (b,), (jnp.ones_like(b),))
    # the mechanism: the onset function whose own root is nearest (smallest Newton step)
    steps = jnp.abs(_div(res, slope, jnp.inf))
    which = jnp.argmin(jnp.where(jnp.isfinite(steps), steps, jnp.inf))
    step = _div(res[which], slope[which])
    tol = 1e-6 * (jnp.abs(b) + 1.0 / ell)
    k_new = jnp.where(jnp.abs(step) <= tol, b - step, b)
    out = jnp.where(pre, lo, jnp.where(has, k_new, jnp.inf))
    return jnp.where(ok, out, jnp.inf), which, pre & ok, slope[which]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _onset(builder, in_pore_only, *params):
    """First onset κ of the event that ``builder`` describes, with an implicit derivative.

    ``builder(*params, in_pore_only)`` returns (valid, mech, lo, hi, ell, ok). The search
    is not differentiated; the tangent is that of the implicit function f_w(κ; p) = 0 of
    the onset mechanism w, dκ = −(∂f_w/∂p · dp)/(∂f_w/∂κ), or that of lo (the lower end of
    the family) where the meeting exists from the start.
    """
    valid, mech, lo, hi, ell, ok = builder(*params, in_pore_only)
    return _onset_search(valid, mech, lo, hi, ell, ok)[0]


@_onset.defjvp
def _onset_jvp(builder, in_pore_only, primals, tangents):
    valid, mech, lo, hi, ell, ok = builder(*primals, in_pore_only)
    kap, which, pre, slope = _onset_search(valid, mech, lo, hi, ell, ok)
    fin = jnp.isfinite(kap)
    ks = jnp.where(fin, kap, 0.0)
    _, dlo = jax.jvp(lambda *p: builder(*p, in_pore_only)[2], primals, tangents)
    _, df = jax.jvp(lambda *p: builder(*p, in_pore_only)[1](ks)[which], primals, tangents)
    dk = jnp.where(pre, dlo, jnp.where(fin, -_div(df, slope), 0.0))
    return kap, dk


def _touch_core(ci, ri, cj, rj, ck, rk, c, s, th, in_pore_only=True):
    """First κ at which the arc i–j (bulging towards k) meets disk k inside the pore."""
    return _onset(_touch_fns, in_pore_only, ci, ri, cj, rj, ck, rk, c, s, th)


def _touch_fns(ci, ri, cj, rj, ck, rk, c, s, th, in_pore_only):
    fr = _frame(ci, cj, ck)
    fam = _family(fr.d, ri, rj, c)
    kb, km = fam.kb, fam.km
    ell = (ri + rj + rk) / 3.0
    ell = jnp.where(ell > 0, ell, 1.0)
    lo, hi = _search_range(km, kb, ell)
    ok = fr.ok & (lo < hi) & (_cross(cj - ci, ck - ci) != 0) & (rk > 0)

    def geometry(kap):
        arc = _arc(ci, ri, cj, rj, fr, kap, c, s, th, fam)
        m = kap * (arc.pi - ck) + arc.nrm  # κ(o − c_k)
        mn = _sqrt(_dot(m, m))
        ms = jnp.where(mn > 0, mn, 1.0)
        # closest point of the arc's circle to c_k: c_k + ((|m| − 1)/κ) m/|m|
        dk = arc.pi - ck
        shift = (kap * _dot(dk, dk) + 2.0 * _dot(dk, arc.nrm)) / (ms + 1.0)
        y = ck + shift * m / ms
        # the circle meets disk k's rim on the radical line q·m = ρ
        rho = -0.5 * (kap * (_dot(ck, ck) - _dot(arc.pi, arc.pi) - rk * rk)
                      - 2.0 * _dot(arc.pi, arc.nrm))
        foot = ck + (rho - _dot(ck, m)) / (ms * ms) * m
        off = rk * rk - _dot(foot - ck, foot - ck)
        t = _sqrt(off)
        w = _perp(m) / ms
        return arc, m, mn, y, foot + t * w, foot - t * w, (off >= 0) & (mn > 0)

    def inside(t):
        return _in_triangle(t, ci, cj, ck) if in_pore_only else jnp.bool_(True)

    def valid(kap):
        arc, m, mn, y, xp, xm, meet = geometry(kap)
        tol = 1e-12
        vy = _on_arc(arc, kap, y, tol) & (_dot(y - ck, y - ck) < rk * rk) & inside(y)
        vx = meet & ((_on_arc(arc, kap, xp, tol) & inside(xp))
                     | (_on_arc(arc, kap, xm, tol) & inside(xm)))
        return vy | vx

    def mech(kap):
        arc, m, mn, y, xp, xm, _ = geometry(kap)
        tang = _dot(m, m) - (1.0 + kap * rk) ** 2
        if not in_pore_only:
            return tang[None]
        bary = jnp.concatenate([_barycentric(z, ci, cj, ck) for z in (y, xp, xm)])
        return jnp.concatenate([tang[None], bary])

    return valid, mech, lo, hi, ell, ok


def touch_curvature(c_i, r_i, c_j, r_j, c_k, r_k, theta_deg, in_pore_only=True):
    """Touch curvature [1/m]: the arc between disks i, j first meets the third disk k.

    The arc bulges towards k (k is the third vertex of the defending pore). Onset at the
    tangency |o − c_k| = |r + R_k| (external for κ > 0, internal for κ < 0), regular form
    |κ(p_i − c_k) + N_i|² = (1 + κR_k)², where the touch point lies on the arc and inside the
    triangle c_i c_j c_k; or where the arc's intersection with disk k enters the triangle
    (touches outside the pore do not count unless ``in_pore_only`` is False, a
    diagnostic); searched over κ_min ≤ κ ≤ κ_burst (Cieplak & Robbins, PRB 41, 1990).

    Returns the smallest such κ, or +inf where the arc bursts before it touches.
    """
    fn = jnp.vectorize(lambda a, ra, b, rb, k, rkk, tdeg: _touch_core(
        a, ra, b, rb, k, rkk, *_trig(tdeg), in_pore_only=in_pore_only),
        signature="(2),(),(2),(),(2),(),()->()")
    return fn(_f(c_i), _f(r_i), _f(c_j), _f(r_j), _f(c_k), _f(r_k), _f(theta_deg))


def _overlap_core(ci, ri, cj, rj, ck, rk, c, s, th, in_pore_only=True):
    """First κ at which the arcs i–j and j–k (shared disk j, pore ijk) meet in the pore."""
    return _onset(_overlap_fns, in_pore_only, ci, ri, cj, rj, ck, rk, c, s, th)


def _overlap_fns(ci, ri, cj, rj, ck, rk, c, s, th, in_pore_only):
    f1 = _frame(ci, cj, ck)
    f2 = _frame(cj, ck, ci)
    fam1 = _family(f1.d, ri, rj, c)
    fam2 = _family(f2.d, rj, rk, c)
    kb1, km1, kb2, km2 = fam1.kb, fam1.km, fam2.kb, fam2.km
    ell = (ri + rj + rk) / 3.0
    ell = jnp.where(ell > 0, ell, 1.0)
    lo, hi = _search_range(jnp.maximum(km1, km2), jnp.minimum(kb1, kb2), ell)
    ok = f1.ok & f2.ok & (lo < hi) & (_cross(cj - ci, ck - ci) != 0)
    uj = ci - cj
    vj = ck - cj
    ang_j = _atan2(jnp.abs(_cross(uj, vj)), _dot(uj, vj))

    def geometry(kap):
        a1 = _arc(ci, ri, cj, rj, f1, kap, c, s, th, fam1)
        a2 = _arc(cj, rj, ck, rk, f2, kap, c, s, th, fam2)
        m = kap * (a1.pi - a2.pi) + a1.nrm - a2.nrm  # κ(o₁ − o₂)
        # equal circles meet on their radical line q·m = ρ
        rho = 0.5 * (kap * (_dot(a1.pi, a1.pi) - _dot(a2.pi, a2.pi))) \
            + _dot(a1.pi, a1.nrm) - _dot(a2.pi, a2.nrm)
        xp, xm, meet = _line_meets_arc_circle(m, rho, a1, kap)
        return a1, a2, m, xp, xm, meet

    def inside(t):
        return _in_triangle(t, ci, cj, ck) if in_pore_only else jnp.bool_(True)

    def valid(kap):
        a1, a2, m, xp, xm, meet = geometry(kap)
        tol = 1e-12

        def good(x):
            return _on_arc(a1, kap, x, tol) & _on_arc(a2, kap, x, tol) & inside(x)

        return meet & (good(xp) | good(xm))

    def mech(kap):
        a1, a2, m, xp, xm, _ = geometry(kap)
        tang = 0.25 * _dot(m, m) - 1.0
        coinc = a1.bj + a2.bi - ang_j
        if not in_pore_only:
            return jnp.stack([tang, coinc])
        bary = jnp.concatenate([_barycentric(z, ci, cj, ck) for z in (xp, xm)])
        return jnp.concatenate([jnp.stack([tang, coinc]), bary])

    return valid, mech, lo, hi, ell, ok


def overlap_curvature(c_i, r_i, c_j, r_j, c_k, r_k, theta_deg, in_pore_only=True):
    """Overlap curvature [1/m]: the arcs i–j and j–k, which share disk j and bulge into the
    pore (triangle) ijk at the same curvature (same pressure), first meet inside the pore.

    Onsets: tangency of the two circles, |κ(o₁ − o₂)| = 2; the meeting of the two contact
    points on disk j (θ < 90°), β_j⁽¹⁾ + β_j⁽²⁾ = ∠(c_i − c_j, c_k − c_j); a meeting point
    entering the triangle across an edge; or arcs that already meet at the lower end of
    the common family, max κ_min. Only meeting points inside the triangle count unless
    ``in_pore_only`` is False (a diagnostic: near θ = 180° it exposes the false overlap
    behind disk j at κ_min). A far end of one arc reaching the other disk is a touch, not
    counted here (:func:`pore_threshold` takes both). Cieplak & Robbins, PRL 60 (1988).

    Returns the smallest κ, or +inf where the arcs burst first.
    """
    fn = jnp.vectorize(lambda a, ra, b, rb, k, rkk, tdeg: _overlap_core(
        a, ra, b, rb, k, rkk, *_trig(tdeg), in_pore_only=in_pore_only),
        signature="(2),(),(2),(),(2),(),()->()")
    return fn(_f(c_i), _f(r_i), _f(c_j), _f(r_j), _f(c_k), _f(r_k), _f(theta_deg))


# --------------------------------------------------------------------------------------
# pore level


class PoreThreshold(NamedTuple):
    """Threshold of a front pore.

    kappa: critical in-plane curvature κ_t [1/m] (+inf: no meniscus).
    kind: ``BURST``, ``TOUCH``, ``OVERLAP`` or ``NONE`` (int32).
    throat: the throat of the event (0..2, the index of its opposite vertex), −1 for none.
    other: the second throat of an overlap, −1 otherwise.
    """

    kappa: jax.Array
    kind: jax.Array
    throat: jax.Array
    other: jax.Array


#: Pores per block of :func:`pore_events`: the blocks are evaluated one after the other
#: (``lax.map``), each vectorised, so that the onset search's intermediate arrays (block ×
#: 94 grid points per event) stay in the CPU caches; one block of all pores streamed every
#: intermediate through memory (measured side by side: 1.03× faster at 2048 paper-scene
#: rows, 1.19× at 8192, 1.3–1.4× on 3600 rows of six angles; values bit for bit).
EVENT_BLOCK = 256


#: A harmless pore (equilateral, R/a = 0.3) substituted on fully masked lanes, so that
#: padded pores (e.g. all-zero coordinates) produce no NaN, nor NaN gradients.
_SAFE_CENTRES = ((0.0, 0.0), (1.0, 0.0), (0.5, 0.8660254037844386))
_SAFE_RADII = (0.3, 0.3, 0.3)


#: Order of the nine candidate events of a pore: bursts of throats 0..2, touches of their arcs
#: on the third disk, overlaps around shared vertices 0..2 (arcs of throats q+2 and q+1).
_PAIR_A = (2, 0, 1)
_PAIR_B = (1, 2, 0)


class PoreEvents(NamedTuple):
    """Onset curvatures [1/m] of every candidate event of a pore, (..., 3) each.

    They do not depend on which throats hold menisci (each arc bulges into this pore
    whatever its neighbours do), so a pore's 8 meniscus sets share one evaluation and
    :func:`select_threshold` only masks and takes the minimum.

    burst: κ_burst of throat m. touch: the arc of throat m meets disk m. overlap: the arcs
    of throats q+2 and q+1, which share vertex q, meet (+inf: never before burst).
    """

    burst: jax.Array
    touch: jax.Array
    overlap: jax.Array


def _events_core(cen, rad, tdeg):
    c, s, th = _trig(tdeg)
    ii = jnp.array([1, 2, 0])
    jj = jnp.array([2, 0, 1])
    mm = jnp.arange(3)

    def throat_events(ci, ri, cj, rj, ck, rk):
        d = _sqrt(_dot(cj - ci, cj - ci))
        kb = _burst_pair(d, ri, rj, c)[0]
        return kb, _touch_core(ci, ri, cj, rj, ck, rk, c, s, th)

    # one copy of each event's graph, mapped over the three throats / shared vertices
    kb, kt = jax.lax.map(lambda a: throat_events(*a),
                         (cen[ii], rad[ii], cen[jj], rad[jj], cen[mm], rad[mm]))
    # overlap around shared vertex q: arcs of throats q+2 (vertices q+1, q), q+1 (q, q+2)
    ko = jax.lax.map(lambda a: _overlap_core(*a, c, s, th),
                     (cen[ii], rad[ii], cen[mm], rad[mm], cen[jj], rad[jj]))
    return kb, kt, ko


def _safe_pore(cen, rad, tdeg, use):
    """The pore itself where ``use``, else the harmless equilateral pore at 90°."""
    cen = jnp.where(use, cen, jnp.asarray(_SAFE_CENTRES, cen.dtype))
    rad = jnp.where(use, rad, jnp.asarray(_SAFE_RADII, rad.dtype))
    return cen, rad, jnp.where(use, tdeg, 90.0)


def _select_core(kb, kt, ko, men):
    """κ_t = min over the events of the meniscus set ``men``; ties go to the first of the
    order burst 0..2, touch 0..2, overlap 0..2 (argmin)."""
    any_men = jnp.any(men)
    pair_a, pair_b = jnp.array(_PAIR_A), jnp.array(_PAIR_B)
    kb = jnp.where(men, kb, jnp.inf)
    kt = jnp.where(men, kt, jnp.inf)
    ko = jnp.where(men[pair_a] & men[pair_b], ko, jnp.inf)
    allk = jnp.concatenate([kb, kt, ko])
    w = jnp.argmin(allk)
    kap = allk[w]
    found = any_men & (kap < jnp.inf)
    kinds = jnp.array([BURST] * 3 + [TOUCH] * 3 + [OVERLAP] * 3, jnp.int32)
    throat = jnp.concatenate([jnp.arange(3), jnp.arange(3), pair_a]).astype(jnp.int32)
    other = jnp.concatenate([-jnp.ones(6, jnp.int32), pair_b.astype(jnp.int32)])
    neg = jnp.int32(-1)
    return (jnp.where(any_men, kap, jnp.inf),
            jnp.where(found, kinds[w], jnp.int32(NONE)),
            jnp.where(found, throat[w], neg),
            jnp.where(found, other[w], neg))


def _pore_core(cen, rad, tdeg, men):
    cen, rad, tdeg = _safe_pore(cen, rad, tdeg, jnp.any(men))
    return _select_core(*_events_core(cen, rad, tdeg), men)


def pore_events(centres, radii, theta_deg, use=True):
    """Every candidate event of front pores: :class:`PoreEvents`, shapes (..., 3).

    Args:
      centres: (..., 3, 2) grain centres [m]; radii: (..., 3) [m]; theta_deg: (...) [deg].
      use: (...) bool; where False the pore is replaced by a harmless one (padded or fully
        closed pores: finite values and zero gradients, never NaN), whose events are
        meaningless and must be masked by the caller.
    """

    def core(cen, rad, tdeg, u):
        return _events_core(*_safe_pore(cen, rad, tdeg, u))

    cen, rad, tdeg, u = _f(centres), _f(radii), _f(theta_deg), jnp.asarray(use, bool)
    shape = jnp.broadcast_shapes(cen.shape[:-2], rad.shape[:-1], tdeg.shape, u.shape)
    cen = jnp.broadcast_to(cen, shape + (3, 2)).reshape(-1, 3, 2)
    rad = jnp.broadcast_to(rad, shape + (3,)).reshape(-1, 3)
    tdeg = jnp.broadcast_to(tdeg, shape).reshape(-1)
    u = jnp.broadcast_to(u, shape).reshape(-1)
    n = cen.shape[0]
    block = min(EVENT_BLOCK, max(n, 1))
    k = -(-n // block)
    pad = k * block - n
    # padded lanes are unused pores (the harmless stand-in), cut off again below
    blocks = (jnp.pad(cen, ((0, pad), (0, 0), (0, 0))).reshape(k, block, 3, 2),
              jnp.pad(rad, ((0, pad), (0, 0))).reshape(k, block, 3),
              jnp.pad(tdeg, (0, pad)).reshape(k, block), jnp.pad(u, (0, pad)).reshape(k, block))
    out = jax.lax.map(lambda a: jax.vmap(core)(*a), blocks)
    return PoreEvents(*(e.reshape(k * block, 3)[:n].reshape(shape + (3,)) for e in out))


def select_threshold(events: PoreEvents, meniscus) -> PoreThreshold:
    """κ_t of the meniscus sets ``meniscus`` (..., 3) from the pore's :class:`PoreEvents`
    (broadcast against (..., 3)): the minimum over the events the set allows, as
    :func:`pore_threshold` (which is ``select_threshold(pore_events(...), meniscus)``)."""
    fn = jnp.vectorize(_select_core, signature="(3),(3),(3),(3)->(),(),(),()")
    return PoreThreshold(*fn(events.burst, events.touch, events.overlap, jnp.asarray(meniscus, bool)))


def pore_threshold(centres, radii, theta_deg, meniscus):
    """Critical in-plane curvature κ_t of front pores (docs/model.md §R5.1), vectorised.

    κ_t = min over the events that would invade the pore: burst through each throat
    holding a meniscus, touch of that arc on the triangle's third disk, overlap of two
    meniscus arcs that share a disk. Throat m joins vertices m+1 and m+2 (mod 3); its
    third disk is vertex m. All arcs bulge into this pore.

    Args:
      centres: (..., 3, 2) grain centres of the pore triangle [m].
      radii: (..., 3) grain radii [m].
      theta_deg: (...) contact angle through the invading fluid [degrees].
      meniscus: (..., 3) bool, throat m holds a meniscus from an invaded neighbour.
    Returns:
      :class:`PoreThreshold` with arrays of shape (...). Pores with no meniscus give
      κ = +inf, kind ``NONE``; their gradients are zero (not NaN).
    """
    fn = jnp.vectorize(_pore_core, signature="(3,2),(3),(),(3)->(),(),(),()")
    out = fn(_f(centres), _f(radii), _f(theta_deg), jnp.asarray(meniscus, bool))
    return PoreThreshold(*out)


def capacitor_volume(centres, radii, theta_deg, meniscus, kappa, h):
    """v_c = h × Σ (area between each meniscus arc at κ and its chord) [m³] (docs/model.md §R5.2).

    Every meniscus of the pore is at the same curvature κ (one pressure); pass κ = κ_t for
    the volume at threshold. Signed like κ; clipping to a range of the pore volume is the
    caller's choice. Shapes as :func:`pore_threshold`; κ and h broadcast to (...).
    """

    def core(cen, rad, tdeg, men, kap, hh):
        tot = 0.0
        for m in range(3):
            i, j = (m + 1) % 3, (m + 2) % 3
            arc, _ = _arc_core(cen[i], rad[i], cen[j], rad[j], cen[m],
                               jnp.where(men[m] & jnp.isfinite(kap), kap, 0.0), tdeg)
            tot = tot + jnp.where(men[m], _segment_area(arc), 0.0)
        return hh * tot

    fn = jnp.vectorize(core, signature="(3,2),(3),(),(3),(),()->()")
    return fn(_f(centres), _f(radii), _f(theta_deg), jnp.asarray(meniscus, bool), _f(kappa),
              _f(h))


def inscribed_radius(centres, radii):
    """Radius [m] of the circle tangent to all three grains from outside (Apollonius).

    |x − c_v| = ρ + R_v, v = 1..3: differences of the squared equations are linear in
    (x, ρ), so x = x₀ + ρ x₁, and the first equation becomes a quadratic in ρ; the root
    taken is the smallest positive one whose centre lies inside the triangle, else the
    smallest positive one (obtuse pores: the circle then pokes through an edge into the
    neighbouring pore, and the largest circle inside the triangle is smaller). 0 where
    no such circle exists.
    """

    def core(cen, rad):
        c1, c2, c3 = cen[0], cen[1], cen[2]
        r1, r2, r3 = rad[0], rad[1], rad[2]
        # 2x·(c_v − c_1) + 2ρ(R_v − R_1) = |c_v|² − |c_1|² − (R_v² − R_1²), v = 2, 3
        m = 2.0 * jnp.stack([c2 - c1, c3 - c1])
        rhs0 = jnp.stack([_dot(c2, c2) - _dot(c1, c1) - (r2 * r2 - r1 * r1),
                          _dot(c3, c3) - _dot(c1, c1) - (r3 * r3 - r1 * r1)])
        rhs1 = -2.0 * jnp.stack([r2 - r1, r3 - r1])
        det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
        ok = det != 0
        dd = jnp.where(ok, det, 1.0)
        inv = jnp.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / dd
        x0 = inv @ rhs0
        x1 = inv @ rhs1
        # |x0 + ρx1 − c1|² = (ρ + R1)²
        y = x0 - c1
        qa = _dot(x1, x1) - 1.0
        qb = 2.0 * (_dot(y, x1) - r1)
        qc = _dot(y, y) - r1 * r1
        disc = qb * qb - 4.0 * qa * qc
        sq = _sqrt(disc)
        qq = -0.5 * (qb + jnp.where(qb >= 0, sq, -sq))
        roots = jnp.stack([_div(qq, qa, -1.0), _div(qc, qq, -1.0)])
        inside = jax.vmap(lambda r: _in_triangle(x0 + r * x1, c1, c2, c3))(roots)
        pos = ok & (disc >= 0) & (roots > 0)
        best_in = jnp.min(jnp.where(pos & inside, roots, jnp.inf))
        best = jnp.where(jnp.isfinite(best_in), best_in, jnp.min(jnp.where(pos, roots, jnp.inf)))
        return jnp.where(jnp.isfinite(best), best, 0.0)

    fn = jnp.vectorize(core, signature="(3,2),(3)->()")
    return fn(_f(centres), _f(radii))


# --------------------------------------------------------------------------------------
# pressures (Primkulov et al., JFM 875 R4, 2019; docs/model.md §R4–R5)


def pressure_jump(kappa, gamma, theta_deg, h):
    """Δp = γ(κ − 2 cos θ / h) [Pa], invading minus defending, across a meniscus of
    in-plane curvature κ in a Hele-Shaw gap h (out-of-plane curvature −2 cos θ / h)."""
    c, _, _ = _trig(_f(theta_deg))
    return _f(gamma) * (_f(kappa) - 2.0 * c / _f(h))


def battery_pressure(gamma, theta_deg, h):
    """P₀ = −2γ cos θ / h [Pa]: the out-of-plane jump, the jump of a flat in-plane arc."""
    c, _, _ = _trig(_f(theta_deg))
    return -2.0 * _f(gamma) * c / _f(h)


def entry_pressure(kappa_t, gamma, theta_deg, h):
    """P_e = γ(κ_t − 2 cos θ / h) [Pa], the entry pressure of a pore of threshold κ_t."""
    return pressure_jump(kappa_t, gamma, theta_deg, h)


def body_pressure(r_ins, gamma, theta_deg, h):
    """P_b = −γ cos θ (1/r_ins + 2/h) [Pa]: the θ-consistent pore-body (filling) pressure
    of a pore whose largest inscribed circle has radius r_ins (docs/model.md §R5.2)."""
    c, _, _ = _trig(_f(theta_deg))
    return -_f(gamma) * c * (1.0 / _f(r_ins) + 2.0 / _f(h))

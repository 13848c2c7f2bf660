"""Entry pressure of one throat, and the Young–Laplace law of throats between touching grains.

A throat is the opening between two grains of a pore triangle. Its entry pressure is the
pressure jump of :func:`jwet.flow.capillary.pressure_jump` at the largest in-plane curvature
κ_t a meniscus in it can take (docs/model.md §R4.1, §R4.4):

    P_e = γ (κ_t − 2 cos θ / h).                                                    (1)

* Open throat (in-plane gap w ≥ w_floor, or a ghost vertex): κ_t = κ_burst of the two
  disks (:func:`jwet.flow.capillary.burst_curvature`, Cieplak & Robbins 1990).
* Floor throat: a pore–pore throat between two grains with w < w_floor (touching grains,
  w ≤ 0, included). The conductance gives it the floor aperture w_floor of the opening above
  and below the contact (jwet.network.conductance, Eq. (2)): hydraulically it is a slot of
  width w_floor between the plates, and capillarily the same slot, whose meniscus meets its
  walls at θ. Young–Laplace in a slot of width w (walls parallel, so a single curvature,
  no burst maximum) gives the in-plane curvature

      κ_floor = −2 cos θ / w_floor,                                                 (2)

  and (1) adds the out-of-plane term as for every throat: P_e = −2γ cos θ (1/w_floor + 1/h),
  which scales with −cos θ: positive in drainage (θ > 90°; at θ = 180° the classical 2/w),
  zero at 90°, negative in imbibition (spontaneous imbibition of the contact). An open arc
  narrower than the floor (0 < w < w_floor) keeps its touch and overlap events but is never
  harder to pass than the slot: κ_t = min(κ_burst, κ_floor). ``floor_width = 0`` seals a
  touching throat (κ_t = +inf) and drops the floor of a nearly touching one.

The inlet curvature 1/R_in of the port (jwet.flow.quasistatic) is a property of the pores on
the port, not of a throat: it is not folded in here. The per-pore thresholds of the
quasi-static and moving-capacitor models (events "burst") are the minimum of κ_t over the
throats that hold menisci, and the inlet curvature.

Conventions as in :mod:`jwet.flow.capillary` (SI, θ in degrees through the invading fluid).
"""

from __future__ import annotations

import jax.numpy as jnp

from jwet.flow import capillary as cap


def floor_curvature(floor_width, theta_deg):
    """κ_floor = −2 cos θ / w_floor [1/m], Eq. (2); +inf where w_floor ≤ 0 (sealed)."""
    wf = jnp.asarray(floor_width, jnp.result_type(float))
    c = jnp.cos(jnp.deg2rad(jnp.asarray(theta_deg, wf.dtype)))
    ok = wf > 0
    return jnp.where(ok, -2.0 * c / jnp.where(ok, wf, 1.0), jnp.inf)


def is_floor_throat(width, floor_width, closed):
    """A throat between two grains whose in-plane gap is below its floor aperture
    (``closed``: touching or overlapping grains; ``floor_width`` > 0 only between grains)."""
    wf = jnp.asarray(floor_width)
    return jnp.asarray(closed, bool) | ((wf > 0) & (jnp.asarray(width) < wf))


def throat_curvature(d, r_i, r_j, floor_width, theta_deg, closed):
    """κ_t [1/m] of one throat (module docstring): κ_burst, κ_floor, or their minimum.

    Args:
      d: centre distance of the two vertices [m].
      r_i, r_j: their radii [m] (0 for ghost vertices).
      floor_width: w_floor of the pair [m] (0 where the throat is not between two grains,
        or sealed).
      theta_deg: contact angle through the invading fluid [degrees].
      closed: bool, the grains touch or overlap (w ≤ 0).
    """
    d, r_i, r_j = (jnp.asarray(x, jnp.result_type(float)) for x in (d, r_i, r_j))
    closed = jnp.asarray(closed, bool)
    kb = jnp.where(closed, jnp.inf, cap.burst_curvature(d, r_i, r_j, theta_deg))
    floor = is_floor_throat(d - r_i - r_j, floor_width, closed)
    kf = floor_curvature(floor_width, theta_deg)
    return jnp.where(floor, jnp.minimum(kb, kf), kb)


def throat_entry_pressure(d, r_i, r_j, floor_width, theta_deg, gamma, h, closed):
    """P_e [Pa] of one throat, Eq. (1) with :func:`throat_curvature`; +inf where sealed."""
    k = throat_curvature(d, r_i, r_j, floor_width, theta_deg, closed)
    fin = jnp.isfinite(k)
    return jnp.where(fin, cap.entry_pressure(jnp.where(fin, k, 0.0), gamma, theta_deg, h), jnp.inf)


def pore_throat_curvature(net, theta_deg):
    """(P, 3) κ_t of throat m of every pore of an :class:`~jwet.flow.quasistatic.InvasionNetwork`
    (throat m joins vertices m+1 and m+2); +inf where the pore has no neighbour there."""
    i, j = jnp.array([1, 2, 0]), jnp.array([2, 0, 1])
    d = jnp.linalg.norm(net.centres[:, j] - net.centres[:, i], axis=-1)
    k = throat_curvature(d, net.radii[:, i], net.radii[:, j], net.floor_width, theta_deg, net.closed)
    return jnp.where(net.neighbors >= 0, k, jnp.inf)

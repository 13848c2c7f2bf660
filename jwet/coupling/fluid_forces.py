"""Forces of the pore fluid on the grains (docs/model.md §R6.1; Meng et al., Phys. Rev. Research 2, 022012 (2020)).

Pressure. A pore t (a triangle of the regular triangulation, :mod:`jwet.network.triangulate`)
with pressure p_t wets the arc of each grain v inside it: the arc of the circle of
radius R_v within the wedge of the vertex angle α_v between the unit edge directions
ê₁ (v → next vertex) and ê₂ (v → the one after, counter-clockwise). Over the gap h the
fluid pushes on that arc with

    F_{v,t} = −p_t h R_v ∫_arc n̂ dθ = p_t h R_v J(ê₂ − ê₁),       |F_{v,t}| = p_t h 2R_v sin(α_v/2)   (1)

(J the rotation by +90°), directed along the bisector of α_v from the pore into the grain:
it pushes the grain out of the pore. The force on grain i is the sum over the pores it
belongs to,

    F_i = Σ_{t ∋ i} F_{i,t}.                                                              (2)

The chord form J(ê₂ − ê₁) is the bisector form 2 sin(α/2) b̂ without the angle and without
dividing by |ê₁ + ê₂| = 2 cos(α/2) (ill-conditioned for a flat triangle); it is why
:attr:`Geometry.pore_angles` is not read. Round a grain the pores form a closed fan, the ê₂
of one pore is the ê₁ of the next (the same edge vector, the same floats), so a uniform
pressure gives Σ_t J(ê₂ − ê₁) = 0 up to round-off: no net force. Pressure p on the pores
covering the angular span [a, b] of a grain gives 2 p h R sin((b − a)/2) against the
mid-angle direction, 2 R h p for a half.

Torque: pressure acts along the normal of a circle, through its centre: no torque. The
function returns forces only.

Grains at the walls. Every grain is an interior vertex of the triangulation (the ghost
ring is the convex hull, :mod:`jwet.network.spec`), so its pores, those with a ghost
vertex (the port vertex, rim ring) included, close the full 2π round it (checked in the
tests: the vertex angles sum to 2π at every grain of loose, dense and cavity packings
to 1e-12). Nothing is missing: the arc of a grain that faces the port or the rim lies in a
wall pore, and the fluid of that pore does fill the gap between grain and wall, so it
gets that pore's pressure. A uniform pressure therefore gives zero force on wall grains
too. The one approximation is a grain *pressed into* a wall (a soft-contact overlap δ with
the rim or port circle): the arc beyond the wall is counted as wetted. Leaving it out would
add p h 2R sin β towards the wall (cos β = 1 − δ/R for a flat wall, e.g. 0.28 R h p at
δ = 1 % R, 0.09 R h p at δ = 1e-3 R). This is the same convention as between two
overlapping grains (each wedge's arc is wetted, the lens included, and a grain crossing the
opposite edge of its pore has its bulge counted in that pore): the rigid-contact limit
δ → 0 is exact, and what the overlap adds is the wall's (or the partner's) elastic force,
which the contact law gives.

Ghost vertices (ids ≥ N: the port vertex, the rim ring; radius 0) get nothing, and nor do
padded pores (``topology.pore_mask`` False).

Meniscus tension. Where the invading fluid meets the defending one, the interface
spanning a throat pulls each grain it touches with γh (one contact line across the gap),
along the interface. γh = 13e-3 N/m × 330 µm = 4.3e-6 N; the pressure force on a
grain, p h d, is 43 Pa × 330 µm × 300 µm = 4.3e-6 N at p = γ/d = 43 Pa: the two are the
same (p h d = γh exactly at p = γ/d). The tension can thus be left out only where the
pressures are well above γ/d (P*_inj = P_inj/(γ/d) ≫ 1, viscous drainage, regime I,
where it is smaller by 1/P*), not in the capillary regimes (III, IV, and the frictional
fingers of regime II). It is an option here (``meniscus_throats``, ``surface_tension``),
off by default: with a flat meniscus along the throat, the tension on each of its two
grains is γh along the edge, towards the other one (a pair force: the meniscus pulls the
grains together, zero net force on the pack); on a throat between a grain and a ghost
vertex (grain to port or rim wall) the grain is pulled along its edge towards the ghost.
The approximation is the direction: a curved meniscus meets the grain at the contact angle,
tilting the pull by up to the meniscus' half-opening angle; the magnitude γh is exact for
an interface that crosses the whole gap. Pore pressures that jump across the meniscus
(by the capillary entry pressure) already carry the Laplace pressure, so the two add.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jwet.network import circles as cg
from jwet.network import spec as sp
from jwet.network.triangulate import Topology, grain_ids, vertex_arrays


def _unit(v):
    """v/|v| over the last axis; 0 (with a finite gradient) where v = 0 (padded lanes)."""
    n = cg.safe_norm(v)
    ok = n > 0
    return jnp.where(ok[..., None], v / jnp.where(ok, n, 1.0)[..., None], 0.0)


def _rot90(v):
    """J v, the rotation by +90° (counter-clockwise) over the last axis."""
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


@functools.partial(jax.jit, static_argnames=("spec", "n_grains"))
def pressure_forces(topology: Topology, geometry, pore_pressure, spec: sp.NetworkSpec, n_grains=None, *,
                    positions, radii, meniscus_throats=None, surface_tension=0.0):
    """Force of the pore fluid on each grain, Eqs. (1)–(2) of the module docstring [N].

    Pure JAX, jitted (``spec``, ``n_grains`` static); vmap over ``pore_pressure`` (and the
    positions); differentiable in the pressures and the positions (finite gradients on
    padded pores). No torque: pressure on a circle is radial.

    Args:
      topology: the :class:`Topology` (``pore_vertices``, ``pore_mask``; ``throat_vertices``
        for the meniscus option).
      geometry: the :class:`jwet.network.Geometry` of the same configuration, or None. Not
        read: Eq. (1) needs the unit edge directions only, not the angles.
      pore_pressure: (P,) pore pressures [Pa], or (P + 2,) node pressures of the flow layer
        (pores, then the inlet and the outlet node; the last two are ignored).
      spec: the :class:`NetworkSpec`.
      n_grains: the number of rows of the result, default ``spec.n_grains``; vertices with
        ids ≥ n_grains get nothing.
      positions: (N, 2) grain centres [m] (the configuration the forces act at; pass
        ``topology.reference_positions`` for the one triangulated).
      radii: (N,) grain radii [m].
      meniscus_throats: optional (T,) bool, the throats that carry a meniscus (between an
        invaded and a defended pore); padded throats are ignored.
      surface_tension: γ [N/m] for the meniscus force γh per contact line (0: off).
    Returns:
      (n_grains, 2) forces [N].
    """
    n = spec.n_grains if n_grains is None else int(n_grains)
    pos, rad = vertex_arrays(jnp.asarray(positions), jnp.asarray(radii), spec)
    pmask = topology.pore_mask
    pv = topology.pore_vertices
    p = jnp.asarray(pore_pressure)
    if p.shape[-1] == spec.n_nodes:
        p = p[..., :spec.max_pores]
    p = jnp.where(pmask, p, 0.0)

    tri = pos[pv]                                           # (P, 3, 2)
    u1 = _unit(jnp.roll(tri, -1, axis=1) - tri)             # v → k+1
    u2 = _unit(jnp.roll(tri, -2, axis=1) - tri)             # v → k+2
    f = (spec.gap * p)[:, None, None] * rad[pv][..., None] * _rot90(u2 - u1)
    gid = grain_ids(pv, spec)
    ids = jnp.where(pmask[:, None] & (gid >= 0) & (gid < n), gid, n)
    force = jax.ops.segment_sum(f.reshape(-1, 2), ids.ravel(), num_segments=n + 1)[:n]

    if meniscus_throats is not None:
        tv = topology.throat_vertices
        on = meniscus_throats & topology.throat_mask & (tv >= 0).all(1)
        tvc = jnp.clip(tv, 0, spec.n_vertices - 1)
        e = _unit(pos[tvc[:, 1]] - pos[tvc[:, 0]])           # vertex 0 → vertex 1
        pull = (surface_tension * spec.gap) * jnp.where(on[:, None], e, 0.0)
        g = grain_ids(tvc, spec)
        ids = jnp.where(on[:, None] & (g >= 0) & (g < n) & (tv >= 0), g, n)
        force = force + jax.ops.segment_sum(jnp.concatenate([pull, -pull]),
                                            jnp.concatenate([ids[:, 0], ids[:, 1]]), num_segments=n + 1)[:n]
    return force

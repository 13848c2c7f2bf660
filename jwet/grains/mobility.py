"""Mobility of beads in the viscous defending fluid: drag, and overdamped advance over flow time.

**Drag law.** A bead of radius R translating between the two plates of the Hele-Shaw cell
(gap h, half-gap l = h/2, clearance ε = l − R to each plate) shears the thin films between
it and the plates. For a sphere translating parallel to one wall at clearance ε ≪ R, the
lubrication result of Goldman, Cox & Brenner, Chem. Eng. Sci. 22, 637 (1967) is
F = 6πηR [(8/15) ln(R/ε) + 0.9588]. Superposing the two walls' increments over the
unbounded Stokes drag::

    ξ = 6π η R K_t,    K_t = 1 + 2 [(8/15) ln(R/ε) − 0.0412],   ε = max(h/2 − R, ε_min)

(K_t = 3.37 for the paper's mean bead, R = 150 µm in h = 330 µm). The superposition is
an estimate (the exact two-wall drag: Ganatos, Pfeffer & Weinbaum, J. Fluid Mech. 99, 755
(1980)); Faxén's far-field series gives 2.27 at R/l = 0.91, where it is no longer valid.
Beads larger than the gap allow (2R ≥ h − 2ε_min) get the floor ε_min = 0.01 R (surface
roughness). Rotation about the gap normal (the disks' spin) has no log singularity:
ζ = 8π η R³ K_r, K_r = 1 + 2 (ζ(3) − 1) (R/l)³, which is 1 far from the plates and
ζ(3) = 1.202 per touching plate (Jeffery, Proc. London Math. Soc. 14, 327 (1915)).
The drag acts on the bead's velocity relative to the plates: the film shear against the
plates dominates; the pore fluid's push is already in the pore-pressure loads.

**Stokes number.** The inertial relaxation time of the mean bead is τ = m/ξ = 4.5 µs
(m = 1.47e-8 kg, ξ = 3.2e-3 N s/m with η = 0.34 Pa s), against a flow time per pore
invasion V_pore/Q ≈ 0.1 s at the paper's Q: St = τ/Δt_flow ~ 1e-4. Inertia is
negligible, so the grains are overdamped: ξ ẋ = F(x) (contact + pore-pressure + wall).

**Integration over the flow time.** Backward Euler over the flow time Δt of one flow
advance, in sub-steps of length h::

    ξ (x − x₀)/h = F_n(x) + F_t(x₀) + F_ext,     ζ (θ − θ₀)/h = T_t(x₀) + T_ext

L-stable, so the stiff contact modes (ξ/k ~ µs) land on their equilibrium while a free
grain moves exactly F h/ξ per sub-step (F Δt/ξ in all, for any sub-step count). Where
grains touch, the solution is a contact-force balance with the drag ξ(x − x₀)/h as one
more force. The Hertz normal forces F_n are implicit; friction is explicit: the tangential
forces and torques F_t, T_t of the anchor x₀ (its Mindlin histories, clipped to μF_n(x₀))
are held constant over the sub-step, and at its end each history takes one increment from
the relative tangential displacement of the contact points over it (the incremental law
with v_t Δt = Δs_t), clipped to μF_n(x). With friction held, the Jacobian
J = ξ/h − ∂F_n/∂x is that of a potential (symmetric), and each sub-step is solved by
Newton's method, matrix-free through ``jax.linearize`` of the force evaluation, GMRES with
a Jacobi preconditioner ξ/h + Σ_c k_n (k_n/(ξ/h) reaches 1e4 to 1e6). (Two earlier forms
failed on the loose tiny pack: the tangential force clipped to the cone μF_n(x) of the
Newton iterate made the iteration diverge into EXCESSIVE_OVERLAP at the second sub-step;
an implicit Coulomb law made it chatter between stick and slip, the stick window μF_n/k_t
being ~0.1 µm wide. The explicit lag converges at first order in h, tested.)

**Move limiter.** A Newton move is scaled per grain so that no pair closes by more than
its gap plus max(δ, ``min_move``) (δ its overlap) in one iteration, on the pair's relative
approach (Δx_i − Δx_j)·n_ij, and no grain moves more than half the neighbour-list skin
(:func:`approach_scale`): a contact is entered where the next linearization sees it, a
touching one (Hertz stiffness ~√δ) at most doubles its overlap, and grains drifting
together are not slowed. (The earlier limit, half the gap to the nearest untouched
neighbour, held the grains of a loose pack, nm apart, to ``min_move`` per iteration.)

**Sub-steps** (:func:`substep_count`, :func:`advance`). The sub-step h₀ = Δt/n with n the
smallest count such that no grain drifts more than ``max_drift`` (default 0.1 of the
smallest radius, a third of the skin) under its load alone: max_i |F_ext,i| h₀/ξ_i ≤
max_drift. This bounds the contacts a sub-step can enter and the lag of the explicit
friction. A sub-step whose Newton solve needs more than ``SUBSTEP_ITERATIONS`` is taken
again from its anchor at half its length (at most ``MAX_HALVINGS`` times; it grows back by
2 per accepted sub-step). On the tiny scene's loose pack (θ = 120°, φ0 = 0.77) a flow
advance drifts grains up to 1.8 d: 47 sub-steps of ~15 Newton iterations each.

The residual ratio Σ|R| / Σ(|F_ext| + |ξ Δx/h| + Σ_c(F_n + |F_t|)) ends a sub-step below
the tolerance; an accepted sub-step with an overlap above half a radius is EXCESSIVE_OVERLAP
(the check is on the accepted state, not on Newton iterates); the iteration cap over all
sub-steps is a guard (outcome CAPPED, reported to the host).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.grains import dynamics as dyn
from jwet.grains import neighbors as nb
from jwet.grains.contact import safe_norm
from jwet.grains.state import GrainError, Grains, GrainState

#: ζ(3): torque factor of a sphere spinning about the normal of a wall it touches (Jeffery 1915).
ZETA3 = 1.2020569031595942
#: Smallest clearance to a plate, as a fraction of R (roughness; beads at least as large as the gap).
MIN_CLEARANCE = 0.01
#: Deepest entry into a new contact per Newton iteration, as a fraction of the smallest grain
#: radius (Hertz overlaps under the scene's loads are nm to µm: :func:`approach_scale`).
DEFAULT_MIN_MOVE = 1e-3
#: Relative tolerance of the GMRES solve inside a Newton iteration, and its Krylov size.
LINEAR_TOLERANCE = 1e-4
KRYLOV = 40
#: Largest drift of a grain under its load per sub-step, as a fraction of the smallest radius
#: (module docstring, "Sub-steps").
MAX_DRIFT = 0.1
#: Newton iterations after which a sub-step is taken again at half its length, and the most halvings.
SUBSTEP_ITERATIONS = 60
MAX_HALVINGS = 6
LINEAR_RESTARTS = 4


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Mobility:
    """Drag coefficients of every grain (vmappable arrays).

    Attributes:
      translational: (N,) ξ [N s/m] (force per velocity relative to the plates).
      rotational: (N,) ζ [N m s] (torque per spin about the gap normal).
    """

    translational: jax.Array
    rotational: jax.Array


def wall_factors(radius, gap):
    """(K_t, K_r): the two-plate corrections of translation and spin drag (module docstring)."""
    radius = jnp.asarray(radius)
    half = 0.5 * gap
    eps = jnp.maximum(half - radius, MIN_CLEARANCE * radius)
    k_t = 1.0 + 2.0 * ((8.0 / 15.0) * jnp.log(radius / eps) - 0.0412)
    k_t = jnp.maximum(k_t, 1.0)
    k_r = 1.0 + 2.0 * (ZETA3 - 1.0) * jnp.minimum(radius / half, 1.0) ** 3
    return k_t, k_r


def bead_mobility(radius, gap, viscosity) -> Mobility:
    """ξ = 6πηR K_t and ζ = 8πηR³ K_r of beads of ``radius`` in a gap ``gap`` of fluid ``viscosity``."""
    radius = jnp.asarray(radius)
    k_t, k_r = wall_factors(radius, gap)
    return Mobility(translational=6.0 * math.pi * viscosity * radius * k_t,
                    rotational=8.0 * math.pi * viscosity * radius**3 * k_r)


def stokes_number(radius, gap, viscosity, density, flow_time) -> float:
    """St = (m/ξ) / Δt_flow: the bead's inertial relaxation time over the flow time it covers."""
    m = density * (4.0 / 3.0) * math.pi * radius**3
    xi = float(bead_mobility(radius, gap, viscosity).translational)
    return m / xi / flow_time


# --------------------------------------------------------------------------- Newton iteration
def residual(dem: dyn.DEM, position, angle, anchor_x, anchor_a, friction: "Friction", neighbors, grains: Grains,
             material, mob: Mobility, inv_h, external_force=None, external_torque=None):
    """R = F_n(x) + F_t(x₀) + F_ext − ξ(x − x₀)/h and its spin rows (pure).

    F_n: the Hertz normal forces at x (the contact law with no tangential history);
    F_t(x₀): the anchor's tangential forces and torques (``friction``), held over the sub-step.
    Returns ``(res_f, res_t, drag, pairs, walls)``; zero rows for inactive grains.
    """
    zero = jnp.zeros_like(position)
    force, torque, pairs, walls = dyn.evaluate(dem, position, zero, jnp.zeros_like(angle),
                                               jnp.zeros(neighbors.idx.shape, position.dtype),
                                               jnp.zeros((position.shape[0], 2), position.dtype), neighbors, grains,
                                               material, 0.0, external_force, external_torque)
    drag = mob.translational[:, None] * inv_h * (position - anchor_x)
    act = grains.active
    res_f = jnp.where(act[:, None], force + friction.force - drag, 0.0)
    res_t = jnp.where(act, torque + friction.torque - mob.rotational * inv_h * (angle - anchor_a), 0.0)
    return res_f, res_t, drag, pairs, walls


class Friction(NamedTuple):
    """The tangential (Mindlin–Coulomb) forces of a sub-step's anchor, held over the sub-step.

    Attributes:
      force: (N, 2) Σ_c F_t t on each grain [N]; torque: (N,) Σ_c lever × F_t [N m];
      total: Σ_c |F_t| over the contacts (both halves of a pair) [N], for the residual ratio.
    """

    force: jax.Array
    torque: jax.Array
    total: jax.Array


def anchor_friction(dem: dyn.DEM, state: GrainState, grains: Grains, material) -> Friction:
    """The tangential forces of the contacts at ``state`` (its histories, not advanced)."""
    zero = jnp.zeros_like(state.position)
    f1, t1, pairs, walls = dyn.evaluate(dem, state.position, zero, jnp.zeros_like(state.angle), state.pair_history,
                                        state.wall_history, state.neighbors, grains, material, 0.0)
    f0, t0, _, _ = dyn.evaluate(dem, state.position, zero, jnp.zeros_like(state.angle),
                                jnp.zeros_like(state.pair_history), jnp.zeros_like(state.wall_history),
                                state.neighbors, grains, material, 0.0)
    total = jnp.sum(jnp.where(pairs["in_contact"], jnp.abs(pairs["history"]), 0.0)) + jnp.sum(
        jnp.where(walls["in_contact"], jnp.abs(walls["history"]), 0.0))
    return Friction(force=f1 - f0, torque=t1 - t0, total=total)


def residual_ratio(res_f, res_t, drag, external_force, pairs, walls, grains: Grains, friction_total=0.0):
    """Σ|R| / Σ(|F_ext| + |ξΔx/h| + Σ_c(F_n + |F_t|)) over the active grains (0 where nothing pushes)."""
    act = grains.active
    r = grains.radius
    num = jnp.sum(jnp.where(act, safe_norm(res_f) + jnp.abs(res_t) / r, 0.0))
    ext = 0.0 if external_force is None else jnp.sum(jnp.where(act, safe_norm(external_force), 0.0))
    den = ext + jnp.sum(jnp.where(act, safe_norm(drag), 0.0)) + friction_total + jnp.sum(
        jnp.where(pairs["in_contact"], pairs["normal_force"], 0.0)) + jnp.sum(
        jnp.where(walls["in_contact"], walls["normal_force"], 0.0))
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), jnp.where(num > 0, jnp.inf, 0.0))


def approach_scale(dem: dyn.DEM, position, dx, neighbors, grains: Grains, min_move):
    """(N,) factor ≤ 1 on each grain's Newton move: no pair or wall closes by more than
    its gap plus max(δ, ``min_move``) in one iteration (δ its present overlap), and no
    grain moves more than half the neighbour-list skin.

    A pair's closing is its relative approach a_ij = (Δx_i − Δx_j)·n_ij (n_ij from i to j),
    so grains that drift together are not slowed; a contact is entered at most ``min_move``
    deep, where the next linearization sees it, and a touching one (whose Hertz stiffness
    ~√δ is small) can at most double its overlap per iteration.
    """
    n = dem.n_grains
    idx = neighbors.idx
    j = jnp.minimum(idx, n - 1)
    valid = (idx < n) & grains.active[:, None] & grains.active[j]
    rel = position[j] - position[:, None, :]
    r = safe_norm(rel)
    unit = rel / jnp.where(r > 0, r, 1.0)[..., None]
    sep = r - grains.radius[:, None] - grains.radius[j]
    approach = jnp.sum((dx[:, None, :] - dx[j]) * unit, axis=-1)
    room = jnp.maximum(sep, 0.0) + jnp.maximum(-sep, min_move)
    pair = jnp.where(valid & (approach > room), room / jnp.where(approach > 0, approach, 1.0), 1.0)
    dist = safe_norm(position)
    radial = jnp.sum(dx * position, axis=-1) / jnp.where(dist > 0, dist, 1.0)
    s_in = dist - grains.radius - dem.inner_radius
    s_out = dem.outer_radius - dist - grains.radius
    room_in = jnp.maximum(s_in, 0.0) + jnp.maximum(-s_in, min_move)
    room_out = jnp.maximum(s_out, 0.0) + jnp.maximum(-s_out, min_move)
    w_in = jnp.where(-radial > room_in, room_in / jnp.where(radial < 0, -radial, 1.0), 1.0)
    w_out = jnp.where(radial > room_out, room_out / jnp.where(radial > 0, radial, 1.0), 1.0)
    size = safe_norm(dx)
    skin = jnp.where(size > 0.5 * dem.neighbor.skin, 0.5 * dem.neighbor.skin / jnp.where(size > 0, size, 1.0), 1.0)
    scale = jnp.minimum(jnp.minimum(jnp.min(pair, axis=1, initial=1.0), skin), jnp.minimum(w_in, w_out))
    return jnp.where(grains.active, scale, 1.0)


def newton_iteration(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, anchor_x, anchor_a,
                     friction: Friction, inv_h, min_move, external_force=None, external_torque=None) -> GrainState:
    """One Newton iteration of the backward-Euler sub-step (pure).

    During the solve ``state.pair_history``/``wall_history`` hold the anchor's histories
    (carried over neighbour-list rebuilds, for the sub-step's end); ``state.unbalanced_ratio``
    the residual ratio.
    """
    nbrs = state.neighbors
    act = grains.active

    def res(xa):
        rf, rt, _, _, _ = residual(dem, xa[0], xa[1], anchor_x, anchor_a, friction, nbrs, grains, material, mob, inv_h,
                                   external_force, external_torque)
        return rf, rt

    xa = (state.position, state.angle)
    (rf, rt), lin = jax.linearize(res, xa)
    _, _, _, pairs, walls = residual(dem, state.position, state.angle, anchor_x, anchor_a, friction, nbrs, grains,
                                     material, mob, inv_h, external_force, external_torque)
    kc = jnp.where(pairs["in_contact"], pairs["stiffness_n"], 0.0)
    kw = jnp.where(walls["in_contact"], walls["stiffness_n"], 0.0)
    p_x = mob.translational * inv_h + jnp.sum(kc, axis=1) + jnp.sum(kw, axis=1)
    p_a = mob.rotational * inv_h

    def jac(v):                       # J v = −∂R/∂(x, θ) · v
        a, b = lin(v)
        return (-a, -b)

    def precond(v):
        return (v[0] / p_x[:, None], v[1] / p_a)

    # the right-hand side scaled to a unit preconditioned size (jax's GMRES treats a Krylov
    # vector below machine epsilon in absolute terms as zero: a 1e-16 m Newton step near the
    # equilibrium would be lost), and the solution scaled back (the system is linear)
    pr = precond((rf, rt))
    size = jnp.maximum(jnp.max(jnp.abs(pr[0]), initial=0.0), jnp.max(jnp.abs(pr[1] * grains.radius), initial=0.0))
    scale = jnp.where(size > 0, 1.0 / jnp.where(size > 0, size, 1.0), 1.0)
    d, _ = jax.scipy.sparse.linalg.gmres(jac, (rf * scale, rt * scale), tol=LINEAR_TOLERANCE, restart=KRYLOV,
                                         maxiter=LINEAR_RESTARTS, M=precond)
    d = (d[0] / scale, d[1] / scale)
    # a Krylov breakdown (residual at round-off) falls back to the Jacobi step
    solved = jnp.all(jnp.isfinite(d[0])) & jnp.all(jnp.isfinite(d[1]))
    jacobi = pr
    dx = jnp.where(act[:, None], jnp.where(solved, d[0], jacobi[0]), 0.0)
    da = jnp.where(act, jnp.where(solved, d[1], jacobi[1]), 0.0)
    dx = dx * approach_scale(dem, state.position, dx, nbrs, grains, min_move)[:, None]
    finite = jnp.all(jnp.isfinite(dx)) & jnp.all(jnp.isfinite(da))
    dx = jnp.where(finite, dx, 0.0)
    da = jnp.where(finite, da, 0.0)
    position = state.position + dx
    angle = state.angle + da
    new_nbrs = nb.update(nbrs, position, dem.neighbor)
    hist0 = jax.lax.cond(nb.was_rebuilt(nbrs, new_nbrs),
                         lambda h: nb.remap_history(nbrs.idx, h, new_nbrs.idx, dem.n_grains), lambda h: h,
                         state.pair_history)
    rf, rt, drag, pairs, walls = residual(dem, position, angle, anchor_x, anchor_a, friction, new_nbrs, grains,
                                          material, mob, inv_h, external_force, external_torque)
    err = jnp.where(finite & jnp.all(jnp.isfinite(rf)), 0, int(GrainError.NONFINITE)).astype(jnp.int32)
    new = state.replace(position=position, angle=angle, pair_history=hist0, neighbors=new_nbrs,
                        unbalanced_ratio=residual_ratio(rf, rt, drag, external_force, pairs, walls, grains,
                                                        friction.total),
                        error=state.error | err, step=state.step + 1)
    rejected = state.replace(error=state.error | int(GrainError.NEIGHBOR_OVERFLOW))
    return jax.lax.cond(new_nbrs.did_buffer_overflow.astype(bool), lambda: rejected, lambda: new)


def _ratio_now(dem, state, grains, material, mob, anchor_x, anchor_a, friction, inv_h, external_force,
               external_torque):
    rf, rt, drag, pairs, walls = residual(dem, state.position, state.angle, anchor_x, anchor_a, friction,
                                          state.neighbors, grains, material, mob, inv_h, external_force,
                                          external_torque)
    return residual_ratio(rf, rt, drag, external_force, pairs, walls, grains, friction.total)


@functools.partial(jax.jit, static_argnames=("dem",))
def solve_chunk(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, anchor_x, anchor_a,
                friction: Friction, sub_time, min_move, max_steps, tolerance, external_force=None,
                external_torque=None) -> GrainState:
    """Jitted: at most ``max_steps`` Newton iterations of one backward-Euler sub-step of
    length ``sub_time`` from the anchor (x₀, θ₀) with its tangential forces ``friction``,
    stopping below ``tolerance`` or on an error."""
    inv_h = 1.0 / sub_time
    state = state.replace(unbalanced_ratio=_ratio_now(dem, state, grains, material, mob, anchor_x, anchor_a, friction,
                                                      inv_h, external_force, external_torque))
    start = state.step

    def cond(s):
        return ((s.step - start) < max_steps) & (s.error == 0) & ~(s.unbalanced_ratio < tolerance)

    def body(s):
        return newton_iteration(dem, s, grains, material, mob, anchor_x, anchor_a, friction, inv_h, min_move,
                                external_force, external_torque)

    return jax.lax.while_loop(cond, body, state)


@functools.partial(jax.jit, static_argnames=("dem",))
def _begin(dem: dyn.DEM, state: GrainState, grains: Grains, material) -> Friction:
    return anchor_friction(dem, state, grains, material)


def overlap_error(dem: dyn.DEM, pairs, walls, neighbors, grains: Grains):
    """EXCESSIVE_OVERLAP where an accepted state has a pair or wall overlap above half the
    smaller radius (the Hertz law is meaningless there), else 0."""
    rmin_pair = jnp.minimum(grains.radius[:, None], grains.radius[jnp.minimum(neighbors.idx, dem.n_grains - 1)])
    too_deep = jnp.any(pairs["in_contact"] & (pairs["overlap"] > 0.5 * rmin_pair)) | jnp.any(
        walls["in_contact"] & (walls["overlap"] > 0.5 * grains.radius[:, None]))
    return jnp.where(too_deep, int(GrainError.EXCESSIVE_OVERLAP), 0).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("dem",))
def _end(dem: dyn.DEM, state: GrainState, grains: Grains, material, anchor_x, anchor_a, sub_time,
         external_force=None, external_torque=None):
    """Close a sub-step: the advanced Mindlin histories (the incremental law with the sub-step's
    relative tangential displacement, clipped to μF_n(x)), velocities (x − x₀)/h, the forces,
    and the overlap check of the accepted state."""
    force, torque, pairs, walls = dyn.evaluate(dem, state.position, state.position - anchor_x, state.angle - anchor_a,
                                               state.pair_history, state.wall_history, state.neighbors, grains,
                                               material, 1.0, external_force, external_torque)
    return state.replace(velocity=(state.position - anchor_x) / sub_time, spin=(state.angle - anchor_a) / sub_time,
                         force=force, torque=torque, pair_history=pairs["history"], wall_history=walls["history"],
                         error=state.error | overlap_error(dem, pairs, walls, state.neighbors, grains))


def _min_move(grains: Grains):
    r = np.where(np.asarray(grains.active), np.asarray(grains.radius), np.inf)
    m = DEFAULT_MIN_MOVE * r.min(axis=-1)
    return np.where(np.isfinite(m), m, 1e-9)


def substep_count(grains: Grains, mob: Mobility, flow_time: float, external_force, max_drift: float,
                  substeps: int = 1) -> int:
    """Sub-steps of one advance: at least ``substeps``, and enough that no grain drifts more
    than ``max_drift`` [m] per sub-step under its load alone, max_i |F_ext,i| h / ξ_i ≤ max_drift."""
    if external_force is None:
        return substeps
    act = np.asarray(grains.active)
    drift = np.linalg.norm(np.asarray(external_force), axis=-1) * flow_time / np.asarray(mob.translational)
    worst = float(np.max(np.where(act, drift, 0.0), initial=0.0))
    return max(substeps, int(math.ceil(worst / max_drift)))


def advance(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, flow_time: float, *,
            substeps: int = 1, tolerance: float = 1e-3, max_steps: int = 200, chunk: int = 50,
            min_move: float | None = None, max_drift: float | None = None, substep_iterations: int = SUBSTEP_ITERATIONS,
            max_halvings: int = MAX_HALVINGS, external_force=None, external_torque=None):
    """Host driver: the overdamped grains over ``flow_time`` [s] under constant loads.

    Backward-Euler sub-steps of length h₀ = flow_time/n, n from :func:`substep_count` (at
    least ``substeps``; no grain drifts more than ``max_drift`` per sub-step under its
    load, default ``MAX_DRIFT`` of the smallest radius), every one solved to ``tolerance``.
    A sub-step whose Newton solve has not converged after ``substep_iterations`` iterations
    is taken again from its anchor at half the length (at most ``max_halvings`` times; the
    length grows back by 2 after each accepted sub-step, up to h₀). ``max_steps`` Newton
    iterations in all (rejected ones included) is the guard (outcome CAPPED). Returns
    ``(state, RelaxResult)``; ``steps`` counts the iterations. A non-positive ``flow_time``
    leaves the grains where they are (CONVERGED, 0 steps).
    """
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    if not flow_time > 0:
        return state, dyn.RelaxResult(dyn.RelaxOutcome.CONVERGED, 0, 0.0, 0, 0)
    min_move = float(_min_move(grains)) if min_move is None else float(min_move)
    max_drift = MAX_DRIFT * float(_min_move(grains)) / DEFAULT_MIN_MOVE if max_drift is None else float(max_drift)
    n_sub = substep_count(grains, mob, float(flow_time), external_force, max_drift, substeps)
    h0 = float(flow_time) / n_sub
    remaining, level = float(flow_time), 0
    total, realloc = 0, 0
    result = None
    while remaining > 1e-12 * float(flow_time):
        if total >= max_steps:                        # the guard: flow time left, no iterations
            result = dyn.RelaxResult(dyn.RelaxOutcome.CAPPED, 0, float(state.unbalanced_ratio), 0, 0)
            break
        h = min(h0 / 2**level, remaining)
        anchor = state
        friction = _begin(dem, state, grains, material)

        def step_chunk(s, budget, ax=anchor.position, aa=anchor.angle, fr=friction, h=h):
            return solve_chunk(dem, s, grains, material, mob, ax, aa, fr, h, min_move, budget, tolerance,
                               external_force, external_torque)

        budget = max(max_steps - total, 1)
        retry = level < max_halvings and budget > substep_iterations
        state, result = _drive(dem, state, step_chunk, tolerance, min(budget, substep_iterations) if retry else budget,
                               chunk)
        total += result.steps
        realloc += result.reallocations
        if result.outcome == dyn.RelaxOutcome.CAPPED and retry:
            state, level = anchor, level + 1          # the same interval again, in halves
            continue
        state = _end(dem, state, grains, material, anchor.position, anchor.angle, h, external_force, external_torque)
        if result.outcome == dyn.RelaxOutcome.CONVERGED and int(state.error):
            result = dyn.RelaxResult(dyn.RelaxOutcome.FAILED, result.steps, result.unbalanced_ratio,
                                     int(state.error), 0)
        if result.outcome != dyn.RelaxOutcome.CONVERGED:
            break
        remaining -= h
        level = max(level - 1, 0)
    return state, dyn.RelaxResult(result.outcome, total, result.unbalanced_ratio, result.error, realloc)


def _drive(dem, state, advance_fn, tolerance, max_steps, chunk):
    """Chunks with overflow recovery (as :func:`jwet.grains.dynamics.drive_chunks`; zero
    iterations when the anchor already balances)."""
    steps, realloc = 0, 0
    while True:
        before = int(state.step)
        state = advance_fn(state, min(chunk, max_steps - steps))
        steps += int(state.step) - before
        code = int(state.error)
        if code & GrainError.NEIGHBOR_OVERFLOW:
            state = dyn.recover_overflow(dem, state)
            realloc += 1
            code = int(state.error)
            if not code and steps < max_steps:
                continue
        ratio = float(state.unbalanced_ratio)
        if code:
            return state, dyn.RelaxResult(dyn.RelaxOutcome.FAILED, steps, ratio, code, realloc)
        if ratio < tolerance:
            return state, dyn.RelaxResult(dyn.RelaxOutcome.CONVERGED, steps, ratio, 0, realloc)
        if steps >= max_steps:
            return state, dyn.RelaxResult(dyn.RelaxOutcome.CAPPED, steps, ratio, 0, realloc)

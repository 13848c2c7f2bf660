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
advance (in ``n_sub`` equal sub-steps of length h = Δt/n_sub)::

    ξ (x − x₀)/h = F_c(x) + F_ext,     ζ (θ − θ₀)/h = T_c(x) + T_ext

L-stable, so the stiff contact modes (ξ/k ~ µs) land on their equilibrium while a free
grain moves exactly F h/ξ per sub-step (F Δt/ξ in all, for any n_sub). Where grains touch,
the solution is a contact-force balance with the drag ξ(x − x₀)/h as one more force.
Friction is explicit within a sub-step: the tangential force of each contact is the
anchor's Mindlin history (clipped to the current Coulomb cone μF_n(x)), and at the end of
the sub-step the history takes one increment, from the relative tangential displacement
of the contact points over it (the incremental law with v_t Δt = Δs_t), clipped. (An
implicit Coulomb law made the Newton iteration chatter between stick and slip: the stick
window μF_n/k_t is ~0.1 µm wide; refining the sub-steps converges the lag.) With the
tangential forces fixed, each sub-step is solved by Newton's method: J d = R with
J = ξ/h − ∂F/∂x (and the spin rows), matrix-free through ``jax.linearize`` of the force
evaluation, GMRES with a Jacobi preconditioner ξ/h + Σ_c (k_n + k_t) (the stiffness ratio
k/(ξ/h) reaches 1e4 to 1e6, which dynamic relaxation with scaled masses did not get
through in thousands of iterations). Each grain's Newton move is limited to
half its gap to the nearest neighbour or wall it does not touch yet (at least
``min_move``; at most half the neighbour-list skin), so a contact is entered in steps
that see it, never jumped into deeply.

The residual ratio Σ|R| / Σ(|F_ext| + |ξ Δx/h| + Σ_c|F_c|) ends a sub-step below the
tolerance; the iteration cap is a guard (outcome CAPPED, reported to the host).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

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
#: Smallest move limit of a Newton iteration, as a fraction of the smallest grain radius
#: (Hertz overlaps under the scene's loads are nm to µm; a grain closes a gap by halves
#: down to this, then enters the contact).
DEFAULT_MIN_MOVE = 1e-3
#: Relative tolerance of the GMRES solve inside a Newton iteration, and its Krylov size.
LINEAR_TOLERANCE = 1e-4
KRYLOV = 40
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
def residual(dem: dyn.DEM, position, angle, anchor_x, anchor_a, pair_history, wall_history, neighbors,
             grains: Grains, material, mob: Mobility, inv_h, external_force=None, external_torque=None):
    """R = F(x, θ) − ξ(x − x₀)/h and its spin rows, tangential forces from the anchor's history (pure).

    Returns ``(res_f, res_t, drag, pairs, walls)``; zero rows for inactive grains.
    """
    zero = jnp.zeros_like(position)
    force, torque, pairs, walls = dyn.evaluate(dem, position, zero, jnp.zeros_like(angle), pair_history,
                                               wall_history, neighbors, grains, material, 0.0, external_force,
                                               external_torque)
    drag = mob.translational[:, None] * inv_h * (position - anchor_x)
    act = grains.active
    res_f = jnp.where(act[:, None], force - drag, 0.0)
    res_t = jnp.where(act, torque - mob.rotational * inv_h * (angle - anchor_a), 0.0)
    return res_f, res_t, drag, pairs, walls


def residual_ratio(res_f, res_t, drag, external_force, pairs, walls, grains: Grains):
    """Σ|R| / Σ(|F_ext| + |ξΔx/h| + Σ_c|F_c|) over the active grains (0 where nothing pushes)."""
    act = grains.active
    r = grains.radius
    num = jnp.sum(jnp.where(act, safe_norm(res_f) + jnp.abs(res_t) / r, 0.0))
    ext = 0.0 if external_force is None else jnp.sum(jnp.where(act, safe_norm(external_force), 0.0))
    den = ext + jnp.sum(jnp.where(act, safe_norm(drag), 0.0)) + jnp.sum(
        jnp.where(pairs["in_contact"], pairs["normal_force"] + jnp.abs(pairs["history"]), 0.0)) + jnp.sum(
        jnp.where(walls["in_contact"], walls["normal_force"] + jnp.abs(walls["history"]), 0.0))
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), jnp.where(num > 0, jnp.inf, 0.0))


def _free_gap(dem: dyn.DEM, position, neighbors, grains: Grains):
    """(N,) surface gap to the nearest neighbour or wall not yet touched (inf if none in the list)."""
    n = dem.n_grains
    idx = neighbors.idx
    j = jnp.minimum(idx, n - 1)
    valid = (idx < n) & grains.active[:, None] & grains.active[j]
    r = safe_norm(position[j] - position[:, None, :])
    gap = r - grains.radius[:, None] - grains.radius[j]
    gap = jnp.where(valid & (gap > 0), gap, jnp.inf)
    dist = safe_norm(position)
    g_in = dist - grains.radius - dem.inner_radius
    g_out = dem.outer_radius - dist - grains.radius
    g_w = jnp.minimum(jnp.where(g_in > 0, g_in, jnp.inf), jnp.where(g_out > 0, g_out, jnp.inf))
    return jnp.minimum(jnp.min(gap, axis=1, initial=jnp.inf), g_w)


def newton_iteration(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, anchor_x, anchor_a,
                     inv_h, min_move, external_force=None, external_torque=None) -> GrainState:
    """One Newton iteration of the backward-Euler sub-step (pure).

    During the solve ``state.pair_history``/``wall_history`` hold the anchor's histories
    (carried over neighbour-list rebuilds); ``state.unbalanced_ratio`` the residual ratio.
    """
    hist0, whist0, nbrs = state.pair_history, state.wall_history, state.neighbors
    act = grains.active

    def res(xa):
        rf, rt, _, _, _ = residual(dem, xa[0], xa[1], anchor_x, anchor_a, hist0, whist0, nbrs, grains, material,
                                   mob, inv_h, external_force, external_torque)
        return rf, rt

    xa = (state.position, state.angle)
    (rf, rt), lin = jax.linearize(res, xa)
    _, _, _, pairs, walls = residual(dem, state.position, state.angle, anchor_x, anchor_a, hist0, whist0, nbrs, grains,
                                     material, mob, inv_h, external_force, external_torque)
    kc = jnp.where(pairs["in_contact"], pairs["stiffness_n"] + pairs["stiffness_t"], 0.0)
    kw = jnp.where(walls["in_contact"], walls["stiffness_n"] + walls["stiffness_t"], 0.0)
    ktr = jnp.where(pairs["in_contact"], pairs["stiffness_t"] * pairs["lever"] ** 2, 0.0)
    ktw = jnp.where(walls["in_contact"], walls["stiffness_t"] * walls["lever"] ** 2, 0.0)
    p_x = mob.translational * inv_h + jnp.sum(kc, axis=1) + jnp.sum(kw, axis=1)
    p_a = mob.rotational * inv_h + jnp.sum(ktr, axis=1) + jnp.sum(ktw, axis=1)

    def jac(v):                       # J v = −∂R/∂(x, θ) · v
        a, b = lin(v)
        return (-a, -b)

    def precond(v):
        return (v[0] / p_x[:, None], v[1] / p_a)

    d, _ = jax.scipy.sparse.linalg.gmres(jac, (rf, rt), tol=LINEAR_TOLERANCE, restart=KRYLOV,
                                         maxiter=LINEAR_RESTARTS, M=precond)
    # a Krylov breakdown (residual at round-off) falls back to the Jacobi step
    solved = jnp.all(jnp.isfinite(d[0])) & jnp.all(jnp.isfinite(d[1]))
    jacobi = precond((rf, rt))
    dx = jnp.where(act[:, None], jnp.where(solved, d[0], jacobi[0]), 0.0)
    da = jnp.where(act, jnp.where(solved, d[1], jacobi[1]), 0.0)
    allowed = jnp.clip(0.5 * _free_gap(dem, state.position, nbrs, grains), min_move, 0.5 * dem.neighbor.skin)
    size = safe_norm(dx)
    dx = dx * jnp.where(size > allowed, allowed / jnp.where(size > 0, size, 1.0), 1.0)[:, None]
    da = jnp.clip(da, -allowed / grains.radius, allowed / grains.radius)
    finite = jnp.all(jnp.isfinite(dx)) & jnp.all(jnp.isfinite(da))
    dx = jnp.where(finite, dx, 0.0)
    da = jnp.where(finite, da, 0.0)
    position = state.position + dx
    angle = state.angle + da
    new_nbrs = nb.update(nbrs, position, dem.neighbor)
    hist0 = jax.lax.cond(nb.was_rebuilt(nbrs, new_nbrs),
                         lambda h: nb.remap_history(nbrs.idx, h, new_nbrs.idx, dem.n_grains), lambda h: h, hist0)
    rf, rt, drag, pairs, walls = residual(dem, position, angle, anchor_x, anchor_a, hist0, whist0, new_nbrs, grains,
                                          material, mob, inv_h, external_force, external_torque)
    err = jnp.where(finite & jnp.all(jnp.isfinite(rf)), 0, int(GrainError.NONFINITE))
    rmin_pair = jnp.minimum(grains.radius[:, None], grains.radius[jnp.minimum(new_nbrs.idx, dem.n_grains - 1)])
    too_deep = jnp.any(pairs["overlap"] > 0.5 * rmin_pair) | jnp.any(walls["overlap"] > 0.5 * grains.radius[:, None])
    err = (err | jnp.where(too_deep, int(GrainError.EXCESSIVE_OVERLAP), 0)).astype(jnp.int32)
    new = state.replace(position=position, angle=angle, pair_history=hist0, neighbors=new_nbrs,
                        unbalanced_ratio=residual_ratio(rf, rt, drag, external_force, pairs, walls, grains),
                        error=state.error | err, step=state.step + 1)
    rejected = state.replace(error=state.error | int(GrainError.NEIGHBOR_OVERFLOW))
    return jax.lax.cond(new_nbrs.did_buffer_overflow.astype(bool), lambda: rejected, lambda: new)


def _ratio_now(dem, state, grains, material, mob, anchor_x, anchor_a, inv_h, external_force, external_torque):
    rf, rt, drag, pairs, walls = residual(dem, state.position, state.angle, anchor_x, anchor_a, state.pair_history,
                                          state.wall_history, state.neighbors, grains, material, mob, inv_h,
                                          external_force, external_torque)
    return residual_ratio(rf, rt, drag, external_force, pairs, walls, grains)


@functools.partial(jax.jit, static_argnames=("dem",))
def solve_chunk(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, anchor_x, anchor_a,
                sub_time, min_move, max_steps, tolerance, external_force=None, external_torque=None) -> GrainState:
    """Jitted: at most ``max_steps`` Newton iterations of one backward-Euler sub-step of
    length ``sub_time`` from the anchor (x₀, θ₀), stopping below ``tolerance`` or on an error."""
    inv_h = 1.0 / sub_time
    state = state.replace(unbalanced_ratio=_ratio_now(dem, state, grains, material, mob, anchor_x, anchor_a, inv_h,
                                                      external_force, external_torque))
    start = state.step

    def cond(s):
        return ((s.step - start) < max_steps) & (s.error == 0) & ~(s.unbalanced_ratio < tolerance)

    def body(s):
        return newton_iteration(dem, s, grains, material, mob, anchor_x, anchor_a, inv_h, min_move, external_force,
                                external_torque)

    return jax.lax.while_loop(cond, body, state)


@functools.partial(jax.jit, static_argnames=("dem",))
def _end(dem: dyn.DEM, state: GrainState, grains: Grains, material, anchor_x, anchor_a, sub_time,
         external_force=None, external_torque=None):
    """Close a sub-step: the advanced Mindlin histories, velocities (x − x₀)/h, the forces."""
    force, torque, pairs, walls = dyn.evaluate(dem, state.position, state.position - anchor_x, state.angle - anchor_a,
                                               state.pair_history, state.wall_history, state.neighbors, grains,
                                               material, 1.0, external_force, external_torque)
    return state.replace(velocity=(state.position - anchor_x) / sub_time, spin=(state.angle - anchor_a) / sub_time,
                         force=force, torque=torque, pair_history=pairs["history"], wall_history=walls["history"])


def _min_move(grains: Grains):
    r = np.where(np.asarray(grains.active), np.asarray(grains.radius), np.inf)
    m = DEFAULT_MIN_MOVE * r.min(axis=-1)
    return np.where(np.isfinite(m), m, 1e-9)


def advance(dem: dyn.DEM, state: GrainState, grains: Grains, material, mob: Mobility, flow_time: float, *,
            substeps: int = 1, tolerance: float = 1e-3, max_steps: int = 200, chunk: int = 50,
            min_move: float | None = None, external_force=None, external_torque=None):
    """Host driver: the overdamped grains over ``flow_time`` [s] under constant loads.

    ``substeps`` backward-Euler steps of flow_time/substeps each, every one solved to
    ``tolerance``; ``max_steps`` Newton iterations in all is the guard (outcome CAPPED).
    Returns ``(state, RelaxResult)``; ``steps`` counts the iterations of all sub-steps.
    A non-positive ``flow_time`` leaves the grains where they are (CONVERGED, 0 steps).
    """
    if substeps < 1:
        raise ValueError("substeps must be >= 1")
    if not flow_time > 0:
        return state, dyn.RelaxResult(dyn.RelaxOutcome.CONVERGED, 0, 0.0, 0, 0)
    min_move = float(_min_move(grains)) if min_move is None else float(min_move)
    h = float(flow_time) / substeps
    total, realloc = 0, 0
    result = None
    for _ in range(substeps):
        anchor_x, anchor_a = state.position, state.angle

        def step_chunk(s, budget, ax=anchor_x, aa=anchor_a):
            return solve_chunk(dem, s, grains, material, mob, ax, aa, h, min_move, budget, tolerance,
                               external_force, external_torque)

        state, result = _drive(dem, state, step_chunk, tolerance, max(max_steps - total, 1), chunk)
        total += result.steps
        realloc += result.reallocations
        state = _end(dem, state, grains, material, anchor_x, anchor_a, h, external_force, external_torque)
        if result.outcome != dyn.RelaxOutcome.CONVERGED:
            break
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

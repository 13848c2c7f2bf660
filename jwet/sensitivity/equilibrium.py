"""The relaxed grain equilibrium as a root of the force balance, with an implicit derivative.

A relaxed pack (the output of :func:`jwet.grains.dynamics.relax`) is a state where the
force and torque on every grain vanish. Its derivative with respect to the parameters p
(G, ν, μ, the loads, the radii) is not taken by unrolling the thousands of damped steps
that found it, but from the implicit function theorem on the force balance::

    r(q*(p), p) = 0   ⇒   ∂r/∂q · dq*/dp = −∂r/∂p                                    (1)

with q = (x_i, φ_i) the centres and rotations and r = (F_i, T_i/R̄) the unbalanced force
and torque (torque divided by the mean radius, so both rows are forces). ∂r/∂q is the
(negative) contact stiffness: one linear solve per tangent, dense (``lstsq``, the
minimum-norm solution, which leaves rattlers and other floppy modes at zero motion) for
small packs or matrix-free GMRES on jvps of r (``jax.jvp``) for larger ones.

**What the derivative is of.** Frictional tangential forces are path-dependent: the
stored Mindlin history depends on how the pack was loaded. The derivative here is that of
the *incremental* equilibrium about a relaxed reference state q_ref, at fixed contact set
and fixed stick/slip status (the "frozen-history" model):

* the contacts are those in contact at q_ref (no contact opens or closes);
* a sticking contact keeps its stored tangential force F_t,ref and responds to further
  tangential motion with the Mindlin stiffness (the incremental law of
  :mod:`jwet.grains.contact`, F_t ← F_t − k_t Δu):

      F_t(q) = F_t,ref − k_t(δ) Δu,
      Δu = (Δx_i − Δx_j)·t + R_i Δφ_i + R_j Δφ_j        (Δ: from q_ref; t = ẑ × n)

* a sliding contact (|F_t,ref| ≥ (1 − ``slip_tol``) μ F_n,ref) stays on the Coulomb cone,
  F_t = s μ F_n(q) with the sign s it had;
* normal forces are Hertz, F_n = (4/3) E* √R* δ^{3/2}, walls as in :mod:`jwet.grains.walls`.

This is the equilibrium jwet's own DEM reaches when it relaxes *again* from q_ref after a
small change of p (Cundall-damped Verlet carries the stored histories and clips at the
cone, exactly as above to first order); the tests check it against that unrolled DEM run
and against central finite differences of this root. It is not the derivative of the
whole loading history (re-packing at another G would store other histories), and it
is one-sided where a sliding contact would unload (stick) for one sign of dp: the stick/
slip status is frozen, as is the contact set. At μ = 0 (no history) the equilibrium is an
energy minimum and the derivative is the ordinary one.

The root itself is polished by Newton's method on r from the DEM state (whose
unbalanced-force ratio is ~1e-4, not zero), and ``jax.lax.custom_root`` differentiates it
through (1): forward mode (``jax.jvp``, ``jax.jacfwd``) and reverse mode (``jax.grad``)
both work, and everything is jittable and vmappable over parameter sets.

References: the implicit function theorem for equilibria of granular packings (e.g.
Tighe, van Eerd & Vlugt, PRL 100, 238001 (2008) for the stiffness matrix of a pack);
Blondel et al., "Efficient and modular implicit differentiation", NeurIPS 2022.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.analysis import density as an_density
from jwet.analysis import stress as an_stress
from jwet.grains import dynamics as dyn
from jwet.grains.contact import hertz_normal_force, mindlin_stiffness, safe_norm
from jwet.params import GrainMaterial

#: A contact slides when its stored |F_t| is within this fraction of μ F_n.
SLIP_TOL = 1e-6


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Reference:
    """The frozen discrete structure of a relaxed state (arrays; no parameter in it).

    Attributes:
      position: (N, 2) centres of the reference state [m].
      neighbor_idx: (N, M) Dense neighbour indices (N marks an empty slot).
      pair_contact: (N, M) bool, the pairs in contact at the reference.
      pair_history: (N, M) stored tangential forces F_t,ref [N].
      pair_sliding: (N, M) bool, the pairs on the Coulomb cone.
      pair_sign: (N, M) ±1, the sign of F_t,ref.
      wall_contact, wall_history, wall_sliding, wall_sign: (N, 2), the same for the port
        (column 0) and rim (column 1) walls.
      active: (N,) bool.
      inner_radius, outer_radius: () the walls [m].
    """

    position: jax.Array
    neighbor_idx: jax.Array
    pair_contact: jax.Array
    pair_history: jax.Array
    pair_sliding: jax.Array
    pair_sign: jax.Array
    wall_contact: jax.Array
    wall_history: jax.Array
    wall_sliding: jax.Array
    wall_sign: jax.Array
    active: jax.Array
    inner_radius: jax.Array
    outer_radius: jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class EquilibriumParams:
    """The differentiable parameters of an equilibrium (a pytree; stack it for vmap).

    Attributes:
      material: :class:`jwet.params.GrainMaterial` (G, ν, μ used; ρ and damping do not
        enter a static equilibrium).
      external_force: (N, 2) the load on each grain [N] (e.g. fluid forces).
      radius: (N,) grain radii [m].
    """

    material: GrainMaterial
    external_force: jax.Array
    radius: jax.Array


class Contacts(NamedTuple):
    """Contact quantities at a configuration, in the layout of ``dynamics.evaluate``'s
    dicts (enough for :func:`jwet.analysis.stress.grain_stress`)."""

    pairs: dict
    walls: dict


def reference_from_state(dem: dyn.DEM, state, grains, material, external_force=None,
                         slip_tol: float = SLIP_TOL) -> Reference:
    """Freeze the contact set and stick/slip status of a (relaxed) DEM state (host)."""
    _, _, pairs, walls = dyn.evaluate(dem, state.position, state.velocity, state.spin, state.pair_history,
                                      state.wall_history, state.neighbors, grains, material, 0.0,
                                      external_force)
    mu = float(np.asarray(material.friction))

    def status(d):
        ft, fn, c = d["history"], d["normal_force"], d["in_contact"]
        sliding = c & (mu > 0) & (jnp.abs(ft) >= (1.0 - slip_tol) * mu * fn) & (fn > 0)
        return sliding, jnp.where(ft < 0, -1.0, 1.0).astype(ft.dtype)

    ps, psg = status(pairs)
    ws, wsg = status(walls)
    f = state.position.dtype
    return Reference(position=state.position, neighbor_idx=state.neighbors.idx, pair_contact=pairs["in_contact"],
                     pair_history=pairs["history"], pair_sliding=ps, pair_sign=psg, wall_contact=walls["in_contact"],
                     wall_history=walls["history"], wall_sliding=ws, wall_sign=wsg, active=grains.active,
                     inner_radius=jnp.asarray(dem.inner_radius, f), outer_radius=jnp.asarray(dem.outer_radius, f))


def params_from(material: GrainMaterial, grains, external_force=None) -> EquilibriumParams:
    """:class:`EquilibriumParams` of a material, the grains' radii and a load (None: zero)."""
    r = jnp.asarray(grains.radius)
    load = jnp.zeros((r.shape[0], 2), r.dtype) if external_force is None else jnp.asarray(external_force, r.dtype)
    return EquilibriumParams(material=material, external_force=load, radius=r)


# ------------------------------------------------------------------------------ forces
def _tangential(contact, history, sliding, sign, fn, k_t, du, mu):
    ft = jnp.where(sliding, sign * mu * fn, history - k_t * du)
    return jnp.where(contact, ft, 0.0)


def contacts(q, ref: Reference, params: EquilibriumParams, self_only: bool = False) -> Contacts:
    """The frozen-history contact forces at q = (x (N, 2), φ (N,)) (module docstring).

    ``self_only``: the neighbours' coordinates enter through ``stop_gradient``, so that the
    derivative of row i is ∂r_i/∂q_i alone (the diagonal blocks, :func:`diagonal_blocks`);
    the forces themselves are unchanged."""
    x, phi = q
    mat = params.material
    e_star, g_star, mu = mat.effective_young_modulus, mat.effective_shear_modulus, mat.friction
    radius = params.radius
    n = x.shape[0]
    idx = ref.neighbor_idx
    j = jnp.minimum(idx, n - 1)
    dx_ref = x - ref.position                       # Δx from the reference
    dphi = phi
    # the neighbour side of each pair (held fixed under differentiation when self_only)
    x_nb, dx_nb, dphi_nb = ((jax.lax.stop_gradient(x), jax.lax.stop_gradient(dx_ref), jax.lax.stop_gradient(dphi))
                            if self_only else (x, dx_ref, dphi))

    # --- pairs (each row i carries the force on i, as the Dense list of the dynamics)
    c = ref.pair_contact
    d = x_nb[j] - x[:, None, :]
    r = safe_norm(d)
    ri, rj = radius[:, None], radius[j]
    sigma = ri + rj
    overlap = jnp.where(c, sigma - r, 0.0)
    safe_r = jnp.where(c & (r > 0), r, 1.0)
    normal = jnp.where(c[..., None], d / safe_r[..., None], 0.0)
    tangent = jnp.stack([-normal[..., 1], normal[..., 0]], axis=-1)
    reduced = ri * rj / sigma
    fn = jnp.where(c, hertz_normal_force(jnp.where(c, r, sigma), sigma, e_star, reduced), 0.0)
    k_t = mindlin_stiffness(g_star, reduced, overlap)
    du = (jnp.sum((dx_ref[:, None, :] - dx_nb[j]) * tangent, axis=-1) + dphi[:, None] * ri + dphi_nb[j] * rj)
    ft = _tangential(c, ref.pair_history, ref.pair_sliding, ref.pair_sign, fn, k_t, du, mu)
    lever = jnp.where(c, ri - 0.5 * overlap, 0.0)
    pairs = dict(force=-fn[..., None] * normal + ft[..., None] * tangent, torque=lever * ft, normal_force=fn,
                 history=ft, normal=normal, overlap=overlap, in_contact=c, lever=lever)

    # --- walls: port (convex) and rim (concave), as jwet.grains.walls
    cw = ref.wall_contact
    dist = safe_norm(x)
    radial = x / jnp.where(dist > 0, dist, 1.0)[:, None]
    r_in, r_out = ref.inner_radius, ref.outer_radius
    overlap_w = jnp.where(cw, jnp.stack([r_in + radius - dist, dist + radius - r_out], axis=1), 0.0)
    normal_w = jnp.where(cw[..., None], jnp.stack([-radial, radial], axis=1), 0.0)
    tangent_w = jnp.stack([-normal_w[..., 1], normal_w[..., 0]], axis=-1)
    reduced_w = jnp.stack([radius * r_in / (r_in + radius), radius * r_out / (r_out - radius)], axis=1)
    sig_w = 2.0 * radius[:, None] + jnp.zeros_like(overlap_w)
    fn_w = jnp.where(cw, hertz_normal_force(sig_w - jnp.where(cw, overlap_w, 0.0), sig_w, e_star, reduced_w), 0.0)
    k_tw = mindlin_stiffness(g_star, reduced_w, overlap_w)
    du_w = jnp.sum(dx_ref[:, None, :] * tangent_w, axis=-1) + (dphi * radius)[:, None]
    ft_w = _tangential(cw, ref.wall_history, ref.wall_sliding, ref.wall_sign, fn_w, k_tw, du_w, mu)
    lever_w = jnp.where(cw, radius[:, None] - 0.5 * overlap_w, 0.0)
    walls = dict(force=-fn_w[..., None] * normal_w + ft_w[..., None] * tangent_w, torque=lever_w * ft_w,
                 normal_force=fn_w, history=ft_w, normal=normal_w, overlap=overlap_w, in_contact=cw, lever=lever_w)
    return Contacts(pairs, walls)


def force_balance(q, ref: Reference, params: EquilibriumParams, self_only: bool = False):
    """r(q, p) = (F_i, T_i / R̄): the unbalanced force (N, 2) and scaled torque (N,) [N]
    (``self_only``: as :func:`contacts`)."""
    pairs, walls = contacts(q, ref, params, self_only)
    force = pairs["force"].sum(axis=1) + walls["force"].sum(axis=1) + params.external_force
    torque = pairs["torque"].sum(axis=1) + walls["torque"].sum(axis=1)
    act = ref.active
    r_bar = jnp.sum(jnp.where(act, params.radius, 0.0)) / jnp.maximum(jnp.sum(act), 1)
    return jnp.where(act[:, None], force, 0.0), jnp.where(act, torque / r_bar, 0.0)


# ------------------------------------------------------------------------------ root
def _flat(q):
    x, phi = q
    return jnp.concatenate([x.ravel(), phi])


def _unflat(z, n):
    return z[: 2 * n].reshape(n, 2), z[2 * n:]


def _lstsq(a, b):
    """Minimum-norm solution of a z = b (rattlers and floppy modes get zero motion)."""
    scale = jnp.max(jnp.abs(a))
    scale = jnp.where(scale > 0, scale, 1.0)
    z, *_ = jnp.linalg.lstsq(a / scale, b / scale, rcond=1e-12)
    return z


#: GMRES of the matrix-free solves: relative tolerance, Krylov size, restarts.
GMRES_TOL, GMRES_RESTART, GMRES_MAXITER = 1e-12, 200, 20
#: Tikhonov shift of the unpreconditioned GMRES solves, relative to the first diagonal entry.
SHIFT = 1e-10
#: Tikhonov shift of the block-Jacobi preconditioned solves, relative to the largest diagonal
#: entry. The shift biases the solution by ~shift/λ along the soft modes: on the small scene
#: dq*/dμ differed from the dense minimum-norm solve by 6.6e-5, 6.6e-7, 6.6e-9 at 1e-10, 1e-12,
#: 1e-14 (linear in the shift). Preconditioned GMRES does not need it to converge; it only keeps
#: the exactly singular blocks (rattlers: zero stiffness) invertible.
SHIFT_PRECONDITIONED = 1e-14
#: Regularisation of each 3 × 3 block of the block-Jacobi preconditioner, relative to its
#: largest entry (a grain on one contact has a near-singular block: rolling about it).
BLOCK_REG = 1e-8
PRECONDITIONERS = ("block_jacobi", "none")


def diagonal_blocks(z, ref: Reference, params: EquilibriumParams):
    """(N, 3, 3) diagonal blocks ∂r_i/∂q_i of the force-balance Jacobian at the flat state z.

    Rows and columns (x, y, φ) of grain i: the Hertz normal stiffness k_n n nᵀ, the
    geometric term (F_n / r)(1 − n nᵀ), the Mindlin k_t and the lever couplings of every
    contact of i, walls included, exactly as :func:`force_balance` has them (sticking
    contacts: k_t t tᵀ; sliding ones: the μ k_n coupling of the cone). Computed by three
    jvps of :func:`force_balance` with the neighbours' coordinates held fixed
    (``self_only``): each moves every grain by the same unit step e_k and reads column k of
    every block at once, O(N) work for the whole block diagonal."""
    n = ref.position.shape[0]

    def rows(zz):
        fx, ft = force_balance(_unflat(zz, n), ref, params, self_only=True)
        return jnp.concatenate([fx, ft[:, None]], axis=1)

    def column(e):
        v = _flat((jnp.broadcast_to(e[:2], (n, 2)), jnp.broadcast_to(e[2], (n,))))
        return jax.jvp(rows, (z,), (v,))[1]

    cols = jax.vmap(column)(jnp.eye(3, dtype=z.dtype))     # (3, N, 3): cols[k, i] = ∂r_i/∂q_i e_k
    return jnp.transpose(cols, (1, 2, 0))


def _block_jacobi(blocks, shift):
    """The preconditioner M ≈ (J − shift)⁻¹ from the diagonal blocks J_ii: flat vectors in,
    flat vectors out. Each block is regularised by ``BLOCK_REG`` of its largest entry."""
    n = blocks.shape[0]
    eye = jnp.eye(3, dtype=blocks.dtype)
    reg = BLOCK_REG * jnp.max(jnp.abs(blocks), axis=(1, 2))
    inv = jnp.linalg.inv(blocks - (shift + reg)[:, None, None] * eye)    # J_ii − shift = −(K_ii + shift)

    def apply(v):
        x, phi = _unflat(v, n)
        w = jnp.einsum("nij,nj->ni", inv, jnp.concatenate([x, phi[:, None]], axis=1))
        return _flat((w[:, :2], w[:, 2]))
    return apply


def _krylov(g, y, blocks=None):
    """GMRES on A z = y, A = g − shift, g the linear map dq ↦ ∂r/∂q dq (flat), matrix-free.

    ``blocks`` None: unpreconditioned (restarted, 'batched'), shift 1e-10 × the first
    diagonal entry. Otherwise right-preconditioned by block Jacobi (:func:`diagonal_blocks`,
    :func:`_block_jacobi`): GMRES on A M w = y, z = M w, so that its residual and stopping
    test are those of the unpreconditioned system (JAX's own ``M=`` is a left
    preconditioner: it stops on ‖M r‖, and with the near-singular blocks of grains on one
    contact, ‖M‖ ~ 1e8 / k, the true residual stayed at 3e-8 on the mini pack);
    shift ``SHIFT_PRECONDITIONED`` × the largest diagonal entry; 'incremental' Givens QR, so a restart stops
    as soon as the residual is below the tolerance."""
    restart = min(GMRES_RESTART, y.shape[0])
    if blocks is None:
        diag = jax.vmap(lambda e: jnp.dot(e, g(e)))(jnp.eye(y.shape[0], dtype=y.dtype)[:1])
        shift = SHIFT * jnp.abs(diag[0]) + 1e-300
        z, _ = jax.scipy.sparse.linalg.gmres(lambda v: g(v) - shift * v, y, tol=GMRES_TOL, atol=0.0,
                                             restart=restart, maxiter=GMRES_MAXITER)
        return z
    shift = SHIFT_PRECONDITIONED * jnp.max(jnp.abs(jnp.diagonal(blocks, axis1=1, axis2=2))) + 1e-300
    m = _block_jacobi(blocks, shift)

    def am(w):
        v = m(w)
        return g(v) - shift * v

    w, _ = jax.scipy.sparse.linalg.gmres(am, y, tol=GMRES_TOL, atol=0.0, restart=restart, maxiter=GMRES_MAXITER,
                                         solve_method="incremental")
    return m(w)


def _tangent_solver(method: str, blocks=None):
    if method == "dense":
        def solve(g, y):
            # g: the linear map dq ↦ ∂r/∂q dq (flat); materialise it column by column
            jac = jax.jacfwd(g)(jnp.zeros_like(y))
            return _lstsq(jac, y)
    elif method == "gmres":
        # matrix-free: GMRES on jvps of r; the Tikhonov shift keeps rattlers solvable
        # (their motion is then ~0)
        def solve(g, y):
            return _krylov(g, y, blocks)
    else:
        raise ValueError(f"tangent solver must be 'dense' or 'gmres', got {method!r}")
    return solve


def equilibrium(ref: Reference, params: EquilibriumParams, *, newton_steps: int = 12, solver: str = "dense",
                newton_solver: str = "dense", preconditioner: str = "block_jacobi"):
    """q*(p) = (x*, φ*), the root of :func:`force_balance` nearest the reference state.

    Newton's method from q_ref, ``newton_steps`` iterations (quadratic convergence: 4–6
    suffice from a DEM state at ratio 1e-4), each step's linear solve ``newton_solver``:
    "dense" (the Jacobian materialised, minimum-norm ``lstsq``: O(n³) time, O(n²) memory in
    n = 3N unknowns) or "gmres" (Newton–Krylov: GMRES on jvps of r with a small Tikhonov
    shift, O(n) memory per Krylov vector; from a DEM state at ratio 1e-7 it needs ~6 steps
    where dense Newton needs 4); the derivative through
    ``jax.lax.custom_root`` with ``solver`` "dense" or "gmres" for the tangent solve of
    Eq. (1). ``preconditioner`` of the GMRES solves: "block_jacobi" (the inverse 3 × 3
    diagonal blocks of the stiffness, :func:`diagonal_blocks`: at the current iterate in
    Newton, at q_ref in the tangent solve, held out of the derivative) or "none". Pure and
    jittable; vmap over stacked ``params``. With ``solver="gmres"`` only forward mode works
    (reverse mode would transpose JAX's gmres inside custom_root, not implemented in jax
    0.10.1); "dense" supports both. The Newton solver does not enter the derivative
    (``custom_root`` differentiates the root, not the iterations).
    """
    if preconditioner not in PRECONDITIONERS:
        raise ValueError(f"preconditioner must be one of {PRECONDITIONERS}, got {preconditioner!r}")
    n = ref.position.shape[0]
    z0 = _flat((ref.position, jnp.zeros(n, ref.position.dtype)))
    precondition = preconditioner == "block_jacobi"
    p_fixed = jax.lax.stop_gradient(params)          # the preconditioner carries no derivative

    def f(z):
        fx, ft = force_balance(_unflat(z, n), ref, params)
        return jnp.concatenate([fx.ravel(), ft])

    if newton_solver == "dense":
        def newton(fun, z0):
            def body(_, z):
                jac = jax.jacfwd(fun)(z)
                return z - _lstsq(jac, fun(z))
            return jax.lax.fori_loop(0, newton_steps, body, z0)
    elif newton_solver == "gmres":
        def newton(fun, z0):
            def body(_, z):
                blocks = diagonal_blocks(z, ref, p_fixed) if precondition else None
                return z - _krylov(lambda v: jax.jvp(fun, (z,), (v,))[1], fun(z), blocks)
            return jax.lax.fori_loop(0, newton_steps, body, z0)
    else:
        raise ValueError(f"newton_solver must be 'dense' or 'gmres', got {newton_solver!r}")

    ref_blocks = diagonal_blocks(z0, ref, p_fixed) if (precondition and solver == "gmres") else None
    z = jax.lax.custom_root(f, z0, newton, _tangent_solver(solver, ref_blocks))
    return _unflat(z, n)


def residual_ratio(q, ref: Reference, params: EquilibriumParams):
    """mean |r_i| / mean |F_c|: the unbalanced-force ratio of q (as the DEM's)."""
    fx, _ = force_balance(q, ref, params)
    pairs, walls = contacts(q, ref, params)
    return dyn.unbalanced_force_ratio(fx, pairs, walls, ref.active)


# ------------------------------------------------------------------------------ outcomes
class PackMeasures(NamedTuple):
    """Measures of an equilibrium: φ in a radial window, mean P and τ_max [Pa]."""

    phi: jax.Array
    pressure: jax.Array
    tau_max: jax.Array


def pack_measures(q, ref: Reference, params: EquilibriumParams, window) -> PackMeasures:
    """φ in ``window`` = (r_1, r_2) (exact areas, :mod:`jwet.analysis.density`), and the
    means over the active grains of P = tr σ and τ_max of the Love–Weber stress
    (:mod:`jwet.analysis.stress`), as ``jwet.coupling.simulate.measures``."""
    x, _ = q
    pairs, walls = contacts(q, ref, params)
    sigma = an_stress.grain_stress(pairs, walls, params.radius, ref.active)
    p = an_stress.region_mean(an_stress.pressure(sigma), ref.active)
    tau = an_stress.region_mean(an_stress.max_shear_stress(sigma), ref.active)
    phi = an_density.packing_fraction_window(x, params.radius, window[0], window[1], ref.active)
    return PackMeasures(phi=phi, pressure=p, tau_max=tau)


def relaxed_measures(ref: Reference, params: EquilibriumParams, window, **kwargs) -> PackMeasures:
    """The measures of the equilibrium q*(p): differentiable in p by Eq. (1)."""
    return pack_measures(equilibrium(ref, params, **kwargs), ref, params, window)

"""Calibration of the shear modulus G and the friction μ together, from the creep of a loaded pack.

**Why this observable.** In the incremental equilibrium of :mod:`jwet.sensitivity.equilibrium`
μ enters the force balance only through the contacts on the Coulomb cone, F_t = s μ F_n(q),
so ∂r/∂μ = s F_n t on those contacts and zero elsewhere. A loaded pack whose contacts all
stick does not feel μ at all (dq*/dμ = 0 exactly), and one with a few contacts on the cone
moves φ, P and τ_max by elasticities of 1e-7 to 2e-3 in μ (docs/sensitivity.md, §4.1):
from φ(t) or P(t), μ is not identifiable next to G. The frictional signal used here is the
*creep* of a sheared pack when its friction drops: the pack is relaxed by jwet's DEM under
a radial + azimuthal (shear) load at μ_relax; at the lower friction μ (e.g. a lubricating
liquid reaching the contacts) every contact with |F_t,ref| ≥ μ_slide F_n,ref slides and
sheds its tangential force down to μ F_n; the pack re-balances by elastic motion through
the sticking contacts. The observables are

    u(G, μ) = x*(G, μ) − x_ref       (the grains' displacement field, 2N values [m])
    P(G, μ)                          (the mean Love–Weber pressure [Pa])

μ moves u through the sliding contacts alone (∂r/∂μ = s F_n t there, so du/dμ = −K⁻¹ s F_n t
summed over them: linear in μ at a fixed status); G moves u through the Hertz and Mindlin
stiffnesses, which scale with G at fixed overlap (a stiffer pack at the same overlaps
pushes harder on the rigid walls and re-balances by elastic motion), and moves P with
elasticity ≈ 1 (the jammed pack's overlaps are set by the confinement), while P hardly
feels μ. The pair (P, u) therefore separates G (P) from μ (u, given G): the Jacobian of the
scaled residuals in (ln G, ln μ) has rows far from parallel. Measured on the mini pack (93 grains,
195 contacts, μ_relax = 0.1, μ_slide = μ* = 0.09: 24 contacts slide; G* = 50 MPa): P has
elasticities (0.992, 0.0105) and ‖u‖ (6.0, −22.4) in (G, μ); the Jacobian's singular values
are 27.4 and 12.8, condition number 2.1 (:func:`jacobian_conditioning`; the test checks < 10).
φ, P or τ_max alone would not do: their elasticities in μ are 1e-2 at most here, and 1e-7
to 2e-3 with the 4 sliding contacts of a pack relaxed at its own μ.

The status (which contacts slide, ``Reference.pair_sliding``) is frozen at μ_slide and
does not change with the iterate (the differentiable model of the equilibrium module); the
synthetic observation is made by the same model at the hidden (G*, μ*), so the recovered
values are exact up to the optimiser's tolerance.

Residuals and loss (both blocks dimensionless and of equal weight)::

    r_P = P / P_obs − 1,    r_u = (u − u_obs) / ‖u_obs‖,    L = r_P² + ‖r_u‖²

in the log-parameters v = (ln(G / G_0), ln(μ / μ_0)) from the start (G_0, μ_0). The
optimiser is optax's L-BFGS with its zoom line search (``optax.lbfgs``): the loss is a
two-parameter least-squares problem whose Hessian eigenvalues differ by the squared ratio
of the two blocks' sensitivities, where plain gradient steps crawl along the flat
direction; L-BFGS's curvature pairs rescale it. The loss and its gradient come from the
implicit derivative of the root (reverse mode, dense tangent solve).

References: Nocedal & Wright, Numerical Optimization, 2nd ed. (2006), §7.2 (L-BFGS) and
§3.5 (the strong-Wolfe zoom line search); Radjai & Dubois, Discrete-element modeling of
granular materials (2011), ch. 8 (the sliding fraction and creep of frictional packings).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jwet.sensitivity import equilibrium as eq


class CreepObservation(NamedTuple):
    """The observables of one equilibrium: mean pressure [Pa] and displacement field (N, 2) [m]."""

    pressure: jax.Array
    displacement: jax.Array


def _params(prm: eq.EquilibriumParams, g, mu) -> eq.EquilibriumParams:
    return eq.EquilibriumParams(prm.material.replace(shear_modulus=g, friction=mu), prm.external_force, prm.radius)


def creep(ref: eq.Reference, prm: eq.EquilibriumParams, g, mu, window, **kwargs) -> CreepObservation:
    """(P, u) of the equilibrium at shear modulus ``g`` and friction ``mu`` (differentiable);
    ``kwargs`` go to :func:`jwet.sensitivity.equilibrium.equilibrium`."""
    p = _params(prm, g, mu)
    q = eq.equilibrium(ref, p, **kwargs)
    m = eq.pack_measures(q, ref, p, window)
    u = jnp.where(ref.active[:, None], q[0] - ref.position, 0.0)
    return CreepObservation(pressure=m.pressure, displacement=u)


def residuals(obs: CreepObservation, target: CreepObservation):
    """The scaled residual vector (r_P, r_u) (module docstring)."""
    r_p = obs.pressure / target.pressure - 1.0
    r_u = (obs.displacement - target.displacement).ravel() / jnp.linalg.norm(target.displacement)
    return jnp.concatenate([r_p[None], r_u])


def loss(v, ref, prm, target: CreepObservation, start, window, **kwargs):
    """L(v) = ‖residuals‖², v = (ln(G/G_0), ln(μ/μ_0)), ``start`` = (G_0, μ_0)."""
    g, mu = start[0] * jnp.exp(v[0]), start[1] * jnp.exp(v[1])
    r = residuals(creep(ref, prm, g, mu, window, **kwargs), target)
    return jnp.sum(r * r)


def jacobian_conditioning(ref, prm, g, mu, window, target: CreepObservation | None = None, **kwargs):
    """Singular values and condition number of ∂(r_P, r_u)/∂(ln G, ln μ) at (g, mu), and the
    elasticities of P and of ‖u‖ in (G, μ) (host floats). ``target``: the observation the
    residuals are scaled by (default: the one at (g, mu))."""
    if target is None:
        target = jax.jit(lambda: creep(ref, prm, g, mu, window, **kwargs))()

    def r(v):
        return residuals(creep(ref, prm, g * jnp.exp(v[0]), mu * jnp.exp(v[1]), window, **kwargs), target)

    jac = np.asarray(jax.jit(jax.jacfwd(r))(jnp.zeros(2)))
    s = np.linalg.svd(jac, compute_uv=False)
    u_norm = float(jnp.linalg.norm(target.displacement))
    return dict(singular_values=s.tolist(), condition_number=float(s[0] / s[-1]),
                elasticity_pressure=jac[0].tolist(),
                elasticity_displacement_norm=(jac[1:].T @ (np.asarray(target.displacement).ravel() / u_norm)).tolist())


@dataclass
class MaterialCalibration:
    """History of a (G, μ) calibration (host floats), one entry per optimiser iteration."""

    shear_modulus: list = field(default_factory=list)
    friction: list = field(default_factory=list)
    loss: list = field(default_factory=list)
    grad_norm: list = field(default_factory=list)
    iterations: int = 0

    @property
    def final(self):
        return self.shear_modulus[-1], self.friction[-1]


def calibrate_material(ref, prm, target: CreepObservation, start, window, *, iterations: int = 30,
                       gtol: float = 1e-12, rtol_loss: float = 1e-16,
                       optimizer: optax.GradientTransformationExtraArgs | None = None, progress=None,
                       **kwargs) -> MaterialCalibration:
    """Fit (G, μ) to ``target`` from ``start`` = (G_0, μ_0) with optax (default L-BFGS).

    One jitted optimiser step: ``optax.value_and_grad_from_state`` (the line search's last
    value and gradient are reused) and the update with the loss as ``value_fn``. Stops after
    ``iterations``, when the loss gradient in v falls below ``gtol``, or when the loss falls
    below ``rtol_loss`` × its starting value (1e-16: parameters to ~1e-8 relative when the
    model fits exactly, as with a synthetic observation; past it the line search works at
    round-off and costs up to its 20 trial evaluations per iteration).
    """
    optimizer = optax.lbfgs() if optimizer is None else optimizer
    start = jnp.asarray(start, dtype=jnp.float64)

    def value_fn(v):
        return loss(v, ref, prm, target, start, window, **kwargs)

    value_and_grad = optax.value_and_grad_from_state(value_fn)

    @jax.jit
    def step(v, state):
        value, grad = value_and_grad(v, state=state)
        updates, state = optimizer.update(grad, state, v, value=value, grad=grad, value_fn=value_fn)
        return optax.apply_updates(v, updates), state, value, grad

    v = jnp.zeros(2, dtype=jnp.float64)
    state = optimizer.init(v)
    out = MaterialCalibration()
    for _ in range(iterations):
        g, mu = (float(x) for x in start * jnp.exp(v))
        v_new, state, value, grad = step(v, state)
        out.shear_modulus.append(g)
        out.friction.append(mu)
        out.loss.append(float(value))
        out.grad_norm.append(float(jnp.linalg.norm(grad)))
        out.iterations += 1
        if progress is not None:
            progress(g, mu, float(value))
        v = v_new
        if out.grad_norm[-1] < gtol or out.loss[-1] < rtol_loss * out.loss[0]:
            break
    g, mu = (float(x) for x in start * jnp.exp(v))
    out.shear_modulus.append(g)
    out.friction.append(mu)
    out.loss.append(float(jax.jit(value_fn)(v)))
    return out

"""Calibration of θ from an injection-pressure signal P_inj(t), with optax.

Loss over sample times t_j of an observed signal (made by jwet at a hidden θ)::

    L(θ) = mean_j ((P_inj(t_j; θ) − P_obs,j) / P_scale)²

P_inj(t; θ) is the event-window replay of :mod:`jwet.sensitivity.events`: at each
iteration the event sequence is recorded afresh at the current θ by a forward run (host),
and dL/dθ is the forward-mode derivative along that sequence (which pore invades next
carries no gradient: a change of sequence between iterations moves the loss by a jump
that the next iteration simply sees). The window has a fixed number of steps (one
compilation); samples past its end at the current θ are left out of the mean.

θ is optimised in a scaled variable u = θ/θ_scale so that one optimiser step size suits
it; any optax gradient transformation can be passed (default SGD at rate 0.3: the loss
is near c (θ − θ*)² with 2c·1e4 ≈ 2.6 in u, so the step contracts the error by ~0.2;
Adam's momentum overshoots on this one-parameter least-squares problem).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jwet.flow import interface as fi
from jwet.sensitivity import events as evs


@dataclass
class CalibrationResult:
    """History of a calibration (host floats): θ, loss and dL/dθ per iteration."""

    theta: list = field(default_factory=list)
    loss: list = field(default_factory=list)
    grad: list = field(default_factory=list)
    samples_used: list = field(default_factory=list)

    @property
    def final(self) -> float:
        return self.theta[-1]


@functools.partial(jax.jit, static_argnames=("options",))
def _loss_jvp(net, w: evs.WindowArrays, p_base, u, theta_scale, times, observed, valid, scale, options):
    """(L, dL/du) by one forward-mode jvp (the flow's while-loops have no reverse rule)."""
    def loss(uu):
        pred = evs.signal_at(net, w, p_base.at[0].set(uu * theta_scale), times, options)
        r = jnp.where(valid, (pred - observed) / scale, 0.0)
        return jnp.sum(r * r) / jnp.maximum(jnp.sum(valid), 1)
    return jax.jvp(loss, (u,), (jnp.ones_like(u),))


def observe(net, fluid: fi.FluidProperties, n_steps: int, n_samples: int):
    """A synthetic observation: P_inj at ``n_samples`` times spread over the first
    ``n_steps`` steps of a run at ``fluid`` (times [s], pressures [Pa])."""
    w = evs.record_window(net, fluid, n_steps, allow_simultaneous=True)
    times = np.linspace(w.times[0], w.times[-1], n_samples + 2)[1:-1]
    valid = np.ones(n_samples, bool)
    p = np.asarray(evs.signal_at(net, evs.window_arrays(w), evs.fluid_vector(fluid), times, w.options))
    del valid
    return times, p


def calibrate_theta(net, fluid0: fi.FluidProperties, times, observed, *, n_steps: int, iterations: int = 30,
                    optimizer: optax.GradientTransformation | None = None, theta_scale: float = 100.0,
                    tol: float = 1e-3, progress=None) -> CalibrationResult:
    """Fit θ (the other fluid parameters as in ``fluid0``) to ``observed`` P_inj(``times``).

    Each iteration records ``n_steps`` steps at the current θ, then takes one optimiser
    step on dL/du (u = θ/θ_scale). Stops after ``iterations`` or when |Δθ| < ``tol`` deg.
    """
    optimizer = optax.sgd(0.3) if optimizer is None else optimizer
    times = np.asarray(times, float)
    observed = jnp.asarray(observed)
    scale = float(jnp.max(jnp.abs(observed)))
    p_base = evs.fluid_vector(fluid0)
    # a strong float64 from the start: optax returns strong arrays, and a weak-typed first
    # iterate would compile the loss twice
    u = jnp.array(float(fluid0.contact_angle) / theta_scale, dtype=jnp.float64)
    state = optimizer.init(u)
    out = CalibrationResult()

    for _ in range(iterations):
        theta = float(u) * theta_scale
        fluid = evs.fluid_from_vector(p_base.at[0].set(theta))
        window = evs.record_window(net, fluid, n_steps, allow_simultaneous=True)
        valid = times < window.times[-1]
        loss, g = _loss_jvp(net, evs.window_arrays(window), p_base, u, theta_scale, jnp.asarray(times), observed,
                            jnp.asarray(valid), scale, window.options)
        out.theta.append(theta)
        out.loss.append(float(loss))
        out.grad.append(float(g) / theta_scale)
        out.samples_used.append(int(valid.sum()))
        if progress is not None:
            progress(theta, float(loss))
        updates, state = optimizer.update(g, state, u)
        u_new = optax.apply_updates(u, updates)
        done = abs(float(u_new - u)) * theta_scale < tol
        u = u_new
        if done:
            break
    out.theta.append(float(u) * theta_scale)
    return out


"""FIRE: fast inertial relaxation to a force-balanced state of frictionless grains.

Bitzek, Koskinen, Gähler, Moseler & Gumbsch, PRL 97, 170201 (2006). Velocity Verlet
without damping, plus, after each step, with P = F·v over all grains::

    v ← (1 − a) v + a |v| F̂                              (steer along the force)
    P > 0 for more than N_min steps:  Δt ← min(f_inc Δt, Δt_max),  a ← f_a a
    P ≤ 0:                            Δt ← f_dec Δt,  a ← a_0,  v ← 0

Cundall-damped dynamics (:func:`jwet.grains.dynamics.relax`) is the quasi-static solver
for frictional packs under load; FIRE is used where the contacts are frictionless and the
relaxation is an energy minimisation: the growth stages of :mod:`jwet.grains.packing`.
There Cundall damping stalls on the slow modes of a large jammed pack (6480 grains: the
unbalanced-force ratio was still 5e-3 after 40 000 steps), FIRE does not. The time step
grows at most to ``dt_max_factor`` times the starting one; the stability check of the
dynamics (ω Δt > 2) still guards every step.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jwet.grains import dynamics as dyn
from jwet.grains.state import GrainState

N_MIN = 5
F_INC = 1.1
F_DEC = 0.5
A_START = 0.1
F_A = 0.99


@functools.partial(jax.jit, static_argnames=("dem",))
def fire_chunk(dem: dyn.DEM, state: GrainState, grains, material, dt, dt_max, max_steps, tolerance,
               external_force=None):
    """Jitted: at most ``max_steps`` FIRE steps, stopping at ratio < tolerance or an error.

    ``material`` must have zero friction and zero local damping (checked by the host
    driver). A constant ``external_force`` (N, 2) is a conservative load and may be
    given. Returns the state and the FIRE time step reached (to resume with).
    """
    start = state.step
    active = grains.active[:, None]

    def cond(carry):
        s, _, _, _ = carry
        return ((s.step - start) < max_steps) & (s.error == 0) & (~(s.unbalanced_ratio < tolerance) | (s.step == start))

    def body(carry):
        s, step_dt, a, n_pos = carry
        s = dyn.step(dem, s, grains, material, step_dt, external_force)
        f, v = jnp.where(active, s.force, 0.0), jnp.where(active, s.velocity, 0.0)
        power = jnp.sum(f * v)
        f_norm = jnp.sqrt(jnp.sum(f * f))
        v_norm = jnp.sqrt(jnp.sum(v * v))
        steer = jnp.where(f_norm > 0, v_norm / jnp.where(f_norm > 0, f_norm, 1.0), 0.0)
        mixed = (1.0 - a) * v + a * steer * f
        downhill = power > 0
        v_new = jnp.where(downhill, mixed, 0.0)
        accelerate = downhill & (n_pos >= N_MIN)
        step_dt = jnp.where(downhill, jnp.where(accelerate, jnp.minimum(step_dt * F_INC, dt_max), step_dt),
                            step_dt * F_DEC)
        a = jnp.where(downhill, jnp.where(accelerate, a * F_A, a), A_START)
        n_pos = jnp.where(downhill, n_pos + 1, 0)
        return s.replace(velocity=v_new), step_dt, a, n_pos

    init = (state, jnp.asarray(dt, state.position.dtype), jnp.asarray(A_START, state.position.dtype),
            jnp.zeros((), jnp.int32))
    s, step_dt, _, _ = jax.lax.while_loop(cond, body, init)
    return s, step_dt


def fire_relax(dem: dyn.DEM, state: GrainState, grains, material, dt, *, tolerance: float = 1e-4,
               max_steps: int = 200_000, chunk: int = 5_000, dt_max_factor: float = 2.5, external_force=None,
               progress=None, throw: bool = False):
    """Host driver of FIRE with neighbour-list recovery; returns ``(state, RelaxResult)``.

    ``dt`` is the starting (and reference) step; it is checked like any DEM step. A
    failure: reported in the result (``throw=False``, default) or raised
    (:class:`jwet.grains.dynamics.GrainFailure`), as in :func:`jwet.grains.dynamics.relax`.
    """
    if float(material.friction) != 0.0 or float(material.local_damping) != 0.0:
        raise ValueError("FIRE minimises the energy of frictionless, undamped grains: "
                         "pass a material with friction = 0 and local_damping = 0")
    dyn.check_time_step(dt, grains, material)
    fire_dt = [dt]  # the adaptive FIRE step carries over from one chunk to the next

    def advance(s, budget):
        s, fire_dt[0] = fire_chunk(dem, s, grains, material, fire_dt[0], dt_max_factor * dt, budget, tolerance,
                                   external_force)
        return s

    state, result = dyn.drive_chunks(dem, state, advance, tolerance=tolerance, max_steps=max_steps, chunk=chunk,
                                     progress=progress)
    if throw and result.outcome == dyn.RelaxOutcome.FAILED:
        raise dyn.GrainFailure(dyn.failure_message(result.error, "FIRE relax", result.steps))
    return state, result

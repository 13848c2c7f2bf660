"""Derivatives of the moving-capacitor dynamics along a window of fixed event sequence.

A rigid-pack run (:mod:`jwet.flow.interface`) is a sequence of steps, each one backward-
Euler step of the circuit to the next breakpoint. Step n, from the state S_n (the discrete
part: pore states, meniscus sets, filling and pinned flags; the continuous part: the
front volumes v_n), goes to the time t_{n+1} = t_n + Δt_n at which the firing pore f*
reaches its target::

    g_n(Δt; p, v_n) = v_f*(Δt; p, v_n) − target_f*(p) = 0                              (1)

(target: v_c charging, V filling, 0 receding), with v(Δt) = v_n + Δt q(Δt) from one
pressure solve and the inlet pressure P_inj,n+1 = p_inlet(Δt_n) of that solve. Given the
discrete sequence, everything is a smooth function of the parameters p = (θ, γ, η_inv,
η_def, Q): the breakpoint times by the implicit function theorem on (1),

    dΔt_n/dp = −(∂g_n/∂p + ∂g_n/∂v_n · dv_n/dp) / (∂g_n/∂Δt),

(``jax.lax.custom_root``, one scalar division), the pressures and fluxes between events
through the solve (jwet's pressure solve has an adjoint; the pinning active set of a step is
a ``lax.while_loop``, so the flow is differentiated in **forward mode**: ``jax.jvp``,
``jax.jacfwd``; a scalar loss of a few parameters takes its gradient by ``jacfwd`` as
well). P_inj at any time t of step n's interval is the solve of the step of length
t − t_n from S_n, as jwet's own breakpoint search evaluates it.

**Which pore invades next carries no gradient.** The sequence (which pore fires at each
step, which pores pin, trapping) is recorded from a forward run at the nominal parameters
and held fixed; the derivative is that of the outcome on the window where that sequence
does not change (a change moves P_inj by a jump, not by a derivative). Steps where two
pores fire together (within the event tolerance) are refused in a window: a perturbation
separates them. No smoothing of events is applied (an explicit option would be needed,
none is offered).

The replay is built from jwet's public flow functions (:func:`jwet.flow.interface.
pore_tables`, :func:`~jwet.flow.interface.advance_fixed`, :func:`~jwet.flow.interface.
flow_step`) and mirrors the start-of-step filling rule of ``flow_step``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jwet.flow import interface as fi
from jwet.flow import trapping as tr

#: The differentiable fluid parameters, in the order of :func:`fluid_vector`.
FLUID_PARAMS = ("contact_angle", "surface_tension", "viscosity_invading", "viscosity_defending", "injection_rate")


def fluid_vector(fluid: fi.FluidProperties) -> jax.Array:
    """(5,) θ [deg], γ [N/m], η_inv, η_def [Pa s], Q [m³/s]."""
    return jnp.stack([jnp.asarray(getattr(fluid, k), jnp.result_type(float)) for k in FLUID_PARAMS])


def fluid_from_vector(p) -> fi.FluidProperties:
    return fi.FluidProperties(**{k: p[i] for i, k in enumerate(FLUID_PARAMS)})


class WindowError(ValueError):
    """A window that the replay cannot differentiate (simultaneous events, a stopped run)."""


@dataclass
class EventWindow:
    """The recorded discrete sequence of steps n0 … n0 + K − 1 of a rigid-pack run (host).

    Attributes:
      states: K + 1 :class:`FlowState` (numpy leaves): the state before each step (with the
        start-of-step filling applied) and the state after the last.
      fire: (K,) the pore whose breakpoint ends each step.
      receding: (K,) bool, the breakpoint is a pore receding to v = 0.
      cleared: (K, P) bool, pores whose v is reset by the step's events (newly invaded,
        newly front).
      times: (K + 1,) t_n [s]; inlet_pressure: (K,) P_inj at the end of each step [Pa].
      options: the :class:`FlowOptions` of the run.
    """

    states: list
    fire: np.ndarray
    receding: np.ndarray
    cleared: np.ndarray
    times: np.ndarray
    inlet_pressure: np.ndarray
    options: fi.FlowOptions = field(default_factory=fi.FlowOptions)

    @property
    def n_steps(self) -> int:
        return len(self.fire)


def _stack_states(states):
    return jax.tree.map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *states)


def _start_filling(net, tables, st: fi.FlowState, options) -> fi.FlowState:
    """The start-of-step rule of ``flow_step``: a front pore past its v_c, or with no
    charging phase, starts filling."""
    ids = jnp.arange(net.n_pores)
    vc = tables.capacitor_volume[ids, st.meniscus_set]
    front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    start = front & ~st.filling & ((vc <= 0) | (st.front_volume >= vc - options.event_tol * net.pore_volume))
    return fi.FlowState(**{**st.__dict__, "filling": st.filling | start})


def _target(net, tables, st: fi.FlowState, pore, receding):
    vc = tables.capacitor_volume[pore, st.meniscus_set[pore]]
    t = jnp.where(st.filling[pore] | (vc <= 0), net.pore_volume[pore], vc)
    return jnp.where(receding, 0.0, t)


_step_jit = jax.jit(fi.flow_step, static_argnames=("options",))


def record_window(net: fi.FlowNetwork, fluid: fi.FluidProperties, n_steps: int, *, start_step: int = 0,
                  options: fi.FlowOptions = fi.FlowOptions(event_tol=1e-12), state: fi.FlowState | None = None,
                  allow_simultaneous: bool = False) -> EventWindow:
    """Run jwet's dynamics step by step (host) and record steps start_step … start_step + n − 1.

    The default event tolerance is tightened to 1e-12 of a pore volume so that the
    recorded breakpoints are roots of Eq. (1) to round-off. Raises :class:`WindowError`
    if the run stops inside the window, or (unless ``allow_simultaneous``) if a step
    fires more than one pore.
    """
    tables = fi.pore_tables(net, fluid, options)
    st = fi.init_flow(net) if state is None else state
    states, fire, receding, cleared, times, p_inj = [], [], [], [], [], []
    filling_rule = jax.jit(_start_filling, static_argnames=("options",))
    k = 0
    while k < start_step + n_steps:
        if int(st.status) != fi.RUNNING:
            raise WindowError(f"the run stopped ({fi.STATUS_NAMES[int(st.status)]}) at step {k}, inside the window")
        before = filling_rule(net, tables, st, options)
        rec0 = _empty(net, st)
        after, rec1 = _step_jit(net, tables, fluid, st, rec0, options)
        if k >= start_step:
            v_old = np.asarray(before.front_volume)
            vol = np.asarray(net.pore_volume)
            ps0, ps1 = np.asarray(before.pore_state), np.asarray(after.pore_state)
            newly_inv = (ps1 == tr.INVADED) & (ps0 != tr.INVADED)
            newly_front = (ps1 == tr.FRONT) & (ps0 == tr.DEFENDING)
            n_ev = int(rec1.n_events)
            kinds = np.asarray(rec1.event_kind)[:n_ev]
            pores = np.asarray(rec1.event_pore)[:n_ev]
            firing = pores[kinds != fi.PINNED] if n_ev else pores
            pinned_now = pores[kinds == fi.PINNED]
            rec_pin = [q for q in pinned_now if not bool(np.asarray(before.pinned)[q])]
            recede = [q for q in rec_pin if v_old[q] > options.event_tol * vol[q]]
            cand = list(firing) + recede
            if len(cand) != 1 and not allow_simultaneous:
                raise WindowError(f"step {k} fires {len(cand)} pores ({cand}): the sequence is not "
                                  "differentiable there (a perturbation separates simultaneous events)")
            if not cand:
                raise WindowError(f"step {k} has no breakpoint event")
            f = int(cand[0])
            states.append(jax.tree.map(np.asarray, before))
            fire.append(f)
            receding.append(f in recede)
            cleared.append(newly_inv | newly_front)
            times.append(float(before.time))
            p_inj.append(float(after.inlet_pressure))
        st = after
        k += 1
    states.append(jax.tree.map(np.asarray, st))
    times.append(float(st.time))
    return EventWindow(states=states, fire=np.array(fire), receding=np.array(receding, bool),
                       cleared=np.array(cleared), times=np.array(times), inlet_pressure=np.array(p_inj),
                       options=options)


def _empty(net, st):
    # the record of one step: one step slot, room for every pore to fire
    return fi._empty_record(1, 4 * net.n_pores + 4, st.front_volume.dtype)


# ----------------------------------------------------------------------------- replay
def _newton_scalar(g, x0):
    """Secant iterations on a scalar g from x0 (the recorded root): to round-off."""
    def body(_, c):
        x, xp, gx, gp = c
        slope = (gx - gp) / jnp.where(x != xp, x - xp, 1.0)
        slope = jnp.where((x != xp) & (slope != 0), slope, 1.0)
        xn = jnp.where(gx != 0, x - gx / slope, x)
        return xn, x, g(xn), gx
    x1 = x0 * (1.0 + 1e-7)
    c = jax.lax.fori_loop(0, 8, body, (x1, x0, g(x1), g(x0)))
    return c[0]


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class WindowArrays:
    """The arrays of an :class:`EventWindow` (a pytree: an argument of jitted functions)."""

    states: fi.FlowState        # stacked, (K, ...): the state before each step
    fire: jax.Array
    receding: jax.Array
    cleared: jax.Array
    times: jax.Array            # (K + 1,) nominal t_n


def window_arrays(window: EventWindow) -> WindowArrays:
    return WindowArrays(states=_stack_states(window.states[:-1]), fire=jnp.asarray(window.fire),
                        receding=jnp.asarray(window.receding), cleared=jnp.asarray(window.cleared),
                        times=jnp.asarray(window.times))


def _replay(net, w, p, options=None):
    """(t_n (K+1,), P_inj at the end of each step (K,), v at the start of each step (K, P)).

    ``w``: an :class:`EventWindow` or its :class:`WindowArrays` (then pass ``options``)."""
    if isinstance(w, EventWindow):
        options = w.options
        w = window_arrays(w)
    fluid = fluid_from_vector(p)
    tables = fi.pore_tables(net, fluid, options)

    def step_fn(carry, xs):
        v, t = carry
        st_rec, fire, receding, cleared, dt_rec = xs
        st = fi.FlowState(**{**st_rec.__dict__, "front_volume": v})
        target = _target(net, tables, st, fire, receding)

        def g(dt):          # Eq. (1)
            return fi.advance_fixed(net, tables, fluid, st, dt, options).front_volume[fire] - target

        dt = jax.lax.custom_root(g, dt_rec, lambda fun, x0: _newton_scalar(fun, x0),
                                 lambda gl, y: y / gl(jnp.ones_like(y)))
        out = fi.advance_fixed(net, tables, fluid, st, dt, options)
        front = st_rec.pore_state == tr.FRONT
        v_next = jnp.where(cleared, 0.0, jnp.where(front, out.front_volume, v))
        return (v_next, t + dt), (t + dt, out.inlet_pressure, v)

    xs = (w.states, w.fire, w.receding, w.cleared, jnp.diff(w.times))
    v0 = w.states.front_volume[0]
    t0 = w.times[0]
    _, (times, p_inj, vs) = jax.lax.scan(step_fn, (v0, t0), xs)
    return jnp.concatenate([t0[None], times]), p_inj, vs


def signal_at(net, w: WindowArrays, params, times, options: fi.FlowOptions):
    """P_inj at ``times`` (traced; each in the step of the nominal window that holds it,
    clipped to the window) as a smooth function of ``params`` (pure, jittable)."""
    times = jnp.asarray(times)
    k = w.fire.shape[0]
    which = jnp.clip(jnp.searchsorted(w.times, times, side="right") - 1, 0, k - 1)
    fluid = fluid_from_vector(params)
    tables = fi.pore_tables(net, fluid, options)
    t_n, _, vs = _replay(net, w, params, options)

    def one(a):
        t, n = a
        st_rec = jax.tree.map(lambda x: x[n], w.states)
        st = fi.FlowState(**{**st_rec.__dict__, "front_volume": vs[n]})
        return fi.advance_fixed(net, tables, fluid, st, jnp.maximum(t - t_n[n], 0.0), options).inlet_pressure

    return jax.lax.map(one, (times, which))


def window_signal(net: fi.FlowNetwork, window: EventWindow, params) -> tuple[jax.Array, jax.Array]:
    """(t_n (K+1,), P_inj,n (K,)) of the window as smooth functions of ``params``
    (:func:`fluid_vector`): differentiate with ``jax.jacfwd``; jit and vmap freely."""
    times, p_inj, _ = _replay(net, window, params)
    return times, p_inj


def inlet_pressure_at(net: fi.FlowNetwork, window: EventWindow, params, times) -> jax.Array:
    """P_inj(t) [Pa] at sample times inside the window (intervals chosen at the nominal
    parameters): the backward-Euler solve of length t − t_n(p) from the state of step n,
    with the state's front volumes and t_n differentiable in ``params``."""
    times_np = np.asarray(times, float)
    if np.any(times_np < window.times[0]) or np.any(times_np >= window.times[-1]):
        raise WindowError("sample times must lie inside the window [t_first, t_last)")
    return signal_at(net, window_arrays(window), params, times_np, window.options)


def entry_pressures(net: fi.FlowNetwork, params, meniscus_set=None,
                    options: fi.FlowOptions = fi.FlowOptions()) -> jax.Array:
    """(P,) P_e = γ(κ_t − 2cosθ/h) of each pore for its meniscus set (default: the
    single-meniscus set of throat 0, bit 1) [Pa]; inf where no event exists. κ_t has
    implicit gradients in θ (:mod:`jwet.flow.capillary`); differentiate with jacfwd/grad."""
    tables = fi.pore_tables(net, fluid_from_vector(params), options)
    s = jnp.ones(net.n_pores, jnp.int32) if meniscus_set is None else jnp.asarray(meniscus_set, jnp.int32)
    return tables.entry_pressure[jnp.arange(net.n_pores), s]


def jacfwd(fun, argnum: int = 0):
    """Forward-mode Jacobian of ``fun`` w.r.t. a 1-D argument, column by column with
    ``lax.map`` of ``jax.jvp``: one column's memory at a time (``jax.jacfwd`` vmaps all the
    columns of the replay at once)."""
    def jac(*args):
        p = jnp.asarray(args[argnum])

        def column(e):
            a = list(args)
            a[argnum] = p
            return jax.jvp(lambda x: fun(*a[:argnum], x, *a[argnum + 1:]), (p,), (e,))[1]

        cols = jax.lax.map(column, jnp.eye(p.shape[0], dtype=p.dtype))
        return jax.tree.map(lambda c: jnp.moveaxis(c, 0, -1), cols)
    return jac

"""The breakpoint search of the moving-capacitor dynamics: the step Δt to the next event.

Each step goes to the next breakpoint: the earliest unpinned front pore to reach its target
(v_c while charging, V_f while filling, 0 while receding), the root in Δt of
f(Δt) = max_f r_f(Δt), r_f = (v_f(Δt) − target_f)/V_f; accepted when −``event_tol`` ≤ f ≤ 0
(docs/interface.md, docs/model.md §R5). Each next Δt is the root of a model of the last
evaluation: on the direct path its Δt model (:class:`jwet.flow.circuit.DtModel`: Woodbury
on the capacitor links with a Krylov basis of the kept factor, :func:`_model_root`), on
CG a per-pore capacitor model of the last two evaluations (:func:`_predict`); the bracket
of real solves is the safeguard (the Illinois variant of regula falsi, bisection in a
long search).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.flow import trapping as tr
from jwet.flow.circuit import _Eval, _evaluate, circuit_pattern, model_volumes


def _targets(net, laws, st, options):
    """Per-pore breakpoint target volume and which pores advance (unpinned, untrapped fronts)."""
    inv = net.invasion
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    target = jnp.where(st.filling | ~laws.chargeable, net.pore_volume, laws.vc)
    cap_step = st.front_volume + options.max_step_fraction * net.pore_volume
    return jnp.minimum(target, cap_step), target, is_front


def _residual(v_new, v_old, target, moving, vol, tol):
    """r_f = (v − target)/V for advancing pores; −v/V for a receding pore that started above 0."""
    up = (v_new - target) / vol
    down = jnp.where(v_old > tol * vol, -v_new / vol, -jnp.inf)
    r = jnp.maximum(up, down)
    return jnp.where(moving, r, -jnp.inf)


def _safe_vol(net):
    return jnp.where(net.pore_volume > 0, net.pore_volume, 1.0)


def _estimate(v, q, target, moving, vol, tol):
    """Time for the first pore to reach its target (or 0) at fluxes q; inf if none moves."""
    t_up = jnp.where(moving & (q > 0), (target - v) / jnp.where(q > 0, q, 1.0), jnp.inf)
    t_dn = jnp.where(moving & (q < 0) & (v > tol * vol), v / jnp.where(q < 0, -q, 1.0), jnp.inf)
    return jnp.min(jnp.minimum(t_up, t_dn))


class _Search(NamedTuple):
    """Loop carry of the breakpoint search (:func:`_find_step`)."""

    lo: jax.Array        # longest Δt known to fall short (f < −tol), 0 at first
    flo: jax.Array
    hi: jax.Array        # shortest Δt known to overshoot (f > 0); valid when ``bracket``
    fhi: jax.Array
    ev: _Eval            # the last evaluation
    ev_lo: _Eval         # the evaluation at ``lo``
    r: jax.Array         # per-pore residuals of ``ev``
    r_lo: jax.Array
    r_hi: jax.Array      # per-pore residuals at ``hi``
    x: jax.Array         # Δt of ``ev``
    x_prev: jax.Array    # Δt of the evaluation before ``ev``
    v_prev: jax.Array    # ... and its volumes
    have_prev: jax.Array
    side: jax.Array      # +1 / −1: the side of the last Illinois point (for the halving)
    it: jax.Array
    bracket: jax.Array
    done: jax.Array
    solves: jax.Array


def _predict(v0, v, x, v_prev, x_prev, have_prev, aim_up, aim_dn, moving):
    """Δt at which the first moving pore reaches its aim, from the last two evaluations.

    Between events each pore's volume after a backward-Euler step of length Δt is, for a
    capacitor C_f charged through a linear resistive network (Thévenin resistance R_f,
    drive E_f), v(Δt) = (v0 + αΔt)/(1 + βΔt) with α = E_f/R_f, β = 1/(R_f C_f): its secant
    slope s = (v − v0)/Δt = α − βv is linear in v. Two evaluations give α, β per pore and
    the step to v = aim exactly, Δt = (aim − v0)/s(aim); one gives s constant (the flux
    extrapolation). The coupling between capacitors makes this a prediction, not the
    root: the search checks it with a solve. A pore's prediction must lie on the side of
    ``x`` that its volume at ``x`` says (beyond x while short of its aim); where the
    two-point model says otherwise, the chord through the last two points is used.
    Returns +inf when no pore moves towards its aim.
    """
    s = (v - v0) / jnp.where(x > 0, x, 1.0)
    s_prev = (v_prev - v0) / jnp.where(x_prev > 0, x_prev, 1.0)
    dv = v - v_prev
    use2 = have_prev & (jnp.abs(dv) > 0) & (x_prev > 0)
    slope_sv = jnp.where(use2, (s - s_prev) / jnp.where(use2, dv, 1.0), 0.0)
    dx = x - jnp.where(have_prev, x_prev, 0.0)
    chord = (v - jnp.where(have_prev, v_prev, v0)) / jnp.where(dx > 0, dx, 1.0)

    def t_at(aim, up):
        finite = jnp.isfinite(aim)
        aim = jnp.where(finite, aim, 0.0)
        s_aim = s + slope_sv * (aim - v)
        gap = aim - v0
        ok = finite & moving & jnp.where(up, (s_aim > 0) & (gap > 0), (s_aim < 0) & (gap < 0))
        t2 = jnp.where(ok, gap / jnp.where(ok, s_aim, 1.0), jnp.inf)
        short = jnp.where(up, v < aim, v > aim)
        consistent = jnp.where(short, t2 > x, t2 < x)
        ok1 = finite & moving & jnp.where(up, chord > 0, chord < 0) & (dx > 0)
        t1 = jnp.where(ok1, x + (aim - v) / jnp.where(ok1, chord, 1.0), jnp.inf)
        t = jnp.where(consistent, t2, t1)
        return jnp.where(t > 0, t, jnp.inf)

    return jnp.min(jnp.minimum(t_at(aim_up, True), t_at(aim_dn, False)))


#: model evaluations of :func:`_model_root`: the doublings that look for the upper end,
#: then the bisections (2⁻⁵⁶ of the bracket: below round-off of Δt)
_MODEL_GROW = 24
_MODEL_BISECT = 56


def _model_root(ev: _Eval, x, v0, aim_up, aim_dn, moving, vol, lo):
    """Δt where the evaluation's Δt model (:class:`jwet.flow.circuit.DtModel`, Eq. 3 of
    circuit.py) puts the first moving pore at its aim: the root of
    g(Δt) = max_f max((v_f − aim_f)/V_f, (aim_dn_f − v_f)/V_f), by bisection on the model.

    g(x) is the evaluation's own value (the model is exact there). If g(x) > 0 the root
    lies in (max(lo, 10⁻⁶x), x); else in the first doubling x·2^k with g > 0 (k ≤ 24).
    +inf when the model's g stays negative (no pore reaches its aim), or when the model is
    not finite."""
    def g(dt):
        v = model_volumes(ev.model, v0, ev.q_front, dt)
        up = jnp.where(moving & jnp.isfinite(aim_up), (v - jnp.where(jnp.isfinite(aim_up), aim_up, 0.0)) / vol,
                       -jnp.inf)
        dn = jnp.where(moving & jnp.isfinite(aim_dn), (jnp.where(jnp.isfinite(aim_dn), aim_dn, 0.0) - v) / vol,
                       -jnp.inf)
        out = jnp.max(jnp.maximum(up, dn))
        return jnp.where(jnp.isnan(out), jnp.inf, out)

    gx = g(x)
    ks = 2.0 ** jnp.arange(1, _MODEL_GROW + 1, dtype=x.dtype)
    g_up = jax.vmap(g)(x * ks)
    found = jnp.any(g_up > 0)
    k = jnp.argmax(g_up > 0)
    over = gx > 0
    a = jnp.where(over, jnp.maximum(lo, 1e-6 * x), jnp.where(k > 0, x * ks[jnp.maximum(k - 1, 0)], x))
    b = jnp.where(over, x, x * ks[k])

    def bisect(_, ab):
        a, b = ab
        mid = 0.5 * (a + b)
        hi_side = g(mid) > 0
        return jnp.where(hi_side, a, mid), jnp.where(hi_side, mid, b)

    a, b = jax.lax.fori_loop(0, _MODEL_BISECT, bisect, (a, b))
    root = 0.5 * (a + b)
    ok = (over | found) & jnp.isfinite(root) & (root > 0)
    return jnp.where(ok, root, jnp.inf)


def _find_step(net, laws, fluid, st, options, roles):
    """The breakpoint search: returns (dt, _Eval, residuals, ok, solves).

    f(Δt) = max_f r_f(Δt) must land in [−tol, 0]. Each evaluation is one backward-Euler
    solve (with its pinning passes, started from the last evaluation's pinned set). The
    next Δt aims every pore at the middle of its window (v = target − tol V/2, or tol V/2
    for a receding pore): the root of the last evaluation's Δt model (:func:`_model_root`,
    direct path; exact where the capacitors fit the Krylov space, else its Galerkin error:
    about 2 solves a breakpoint) or of :func:`_predict` from the last two evaluations (CG;
    exact for one capacitor: 5–6 solves a breakpoint). Once the root is bracketed a
    prediction outside the bracket is replaced by the Illinois step (regula falsi with
    halving), a guaranteed fallback.
    """
    tol = options.event_tol
    vol = _safe_vol(net)
    target, _, is_front = _targets(net, laws, st, options)
    moving = is_front & ~st.pinned
    v0 = st.front_volume
    aim_up = target - 0.5 * tol * vol
    aim_dn = jnp.where(v0 > tol * vol, 0.5 * tol * vol, -jnp.inf)
    # first guess from the last fluxes (or from Q into the nearest target)
    guess = _estimate(v0, st.front_flux, aim_up, moving, vol, tol)
    gap_min = jnp.min(jnp.where(moving, target - v0, jnp.inf))
    fallback = gap_min / fluid.injection_rate
    guess = jnp.where(jnp.isfinite(guess) & (guess > 0), guess, fallback)
    guess = jnp.where(jnp.isfinite(guess) & (guess > 0), guess, 1.0)

    def resid(ev):
        r = _residual(ev.v_new, v0, target, is_front & ~ev.pinned, vol, tol)
        fmax = jnp.max(r)
        return jnp.where(jnp.isfinite(fmax), fmax, -2.0), r

    pattern = circuit_pattern(net, laws, st, options, roles)     # once per step: the lanes are fixed

    def run(dt, pinned0=None):
        ev = _evaluate(net, laws, fluid, st, dt, options, roles, pattern, pinned0)
        fmax, r = resid(ev)
        return ev, fmax, r

    ev0, f0, r0 = run(guess)
    short0 = f0 < -tol
    # f at Δt = 0 needs no solve (v = v0): the lower end of the bracket
    f_zero = jnp.max(_residual(v0, v0, target, moving, vol, tol))
    f_zero = jnp.minimum(jnp.where(jnp.isfinite(f_zero), f_zero, -1.0), -2.0 * tol)
    init = _Search(lo=jnp.where(short0, guess, 0.0), flo=jnp.where(short0, f0, f_zero), hi=guess, fhi=f0,
                   ev=ev0, ev_lo=ev0, r=r0, r_lo=r0, r_hi=r0, x=guess, x_prev=jnp.zeros_like(guess), v_prev=v0,
                   have_prev=jnp.bool_(False), side=jnp.int32(0), it=jnp.int32(1), bracket=f0 > 0,
                   done=(f0 <= 0) & ~short0, solves=ev0.solves)

    def cond(c):
        return ~c.done & (c.it < options.max_root_iter)

    def body(c):
        lo, flo, hi, fhi = c.lo, c.flo, c.hi, c.fhi
        moving_now = is_front & ~c.ev.pinned
        if c.ev.model is not None:      # direct solves: the Δt model of the last solve
            pred = _model_root(c.ev, c.x, v0, aim_up, aim_dn, moving_now, vol, lo)
        else:                           # CG: the two-point capacitor prediction
            pred = _predict(v0, c.ev.v_new, c.x, c.v_prev, c.x_prev, c.have_prev, aim_up, aim_dn, moving_now)
        # not bracketed: the prediction, kept within [lo, 1e3 x]; after a prediction that
        # fell short (a pore slower than its model), at least 1.5 x (no creeping up)
        # (with the Δt model: only in a long search; its prediction is the next solve's aim)
        slow = c.have_prev if c.ev.model is None else c.it >= 4
        grow = jnp.where(slow, 1.5, 1.0) * c.x
        x_expand = jnp.where(jnp.isfinite(pred), jnp.clip(pred, grow, 1e3 * c.x), 2.0 * c.x)
        # bracketed: the prediction if it lies inside, else regula falsi (Illinois) on the
        # residual of the pore that overshoots at hi (smooth in Δt, unlike the max f)
        k = jnp.argmax(c.r_hi)
        rl, rh = c.r_lo[k], c.r_hi[k]
        rl = jnp.where(jnp.isfinite(rl), rl, flo)
        x_ill = (lo * rh - hi * rl) / jnp.where(rh != rl, rh - rl, 1.0)
        x_ill = jnp.where((x_ill > lo) & (x_ill < hi), x_ill, 0.5 * (lo + hi))
        inside = jnp.isfinite(pred) & (pred > lo) & (pred < hi)
        # a long search bisects every fourth evaluation (guaranteed progress)
        bisect = (c.it >= 10) & (c.it % 4 == 1)
        x_br = jnp.where(bisect, 0.5 * (lo + hi), jnp.where(inside, pred, x_ill))
        x = jnp.where(c.bracket, x_br, x_expand)
        ev, fx, r = run(x, c.ev.pinned)
        short, long_ = fx < -tol, fx > 0
        side = jnp.where(long_, 1, -1).astype(jnp.int32)
        lo2, flo2 = jnp.where(short, x, lo), jnp.where(short, fx, flo)
        hi2, fhi2 = jnp.where(long_, x, hi), jnp.where(long_, fx, fhi)
        flo2 = jnp.where(c.bracket & long_ & (c.side == 1), 0.5 * flo2, flo2)
        fhi2 = jnp.where(c.bracket & short & (c.side == -1), 0.5 * fhi2, fhi2)
        pick = lambda n, o: jax.tree.map(lambda a, b: jnp.where(short, a, b), n, o)  # noqa: E731
        return _Search(lo=lo2, flo=flo2, hi=hi2, fhi=fhi2, ev=ev, ev_lo=pick(ev, c.ev_lo), r=r,
                       r_lo=jnp.where(short, r, c.r_lo), r_hi=jnp.where(long_, r, c.r_hi), x=x, x_prev=c.x, v_prev=c.ev.v_new,
                       have_prev=jnp.bool_(True), side=side, it=c.it + 1, bracket=c.bracket | long_,
                       done=~short & ~long_, solves=c.solves + ev.solves)

    out = jax.lax.while_loop(cond, body, init)
    # not converged: fall back on the longest step known to fall short (no event fires)
    use_lo = ~out.done & (out.lo > 0)
    ev = jax.tree.map(lambda a, b: jnp.where(use_lo, b, a), out.ev, out.ev_lo)
    r = jnp.where(use_lo, out.r_lo, out.r)
    dt = jnp.where(out.done, out.x, jnp.where(use_lo, out.lo, 0.0))
    ok = out.done | use_lo
    return dt, ev, r, ok, out.solves

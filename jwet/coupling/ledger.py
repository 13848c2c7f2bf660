"""The volume ledger: Σ v + Σ_invaded V = Q t kept exactly when the grains move the pore walls.

docs/coupling.md, "The staggered quasi-static scheme", step 4; docs/model.md §R6.

When the pore volumes change from V_old to V_new on a fixed topology:

* the invaded pores' change ΔV_inv = Σ_invaded (V_new − V_old) moves the ledger of invaded
  fluid (it is not reset to Σ_invaded V: a pore counts as filled at v ≥ (1 − 1e-7) V);
* growth (ΔV_inv > 0) is taken from the front pores in proportion to their invaded volume
  v; what they cannot give is filled by the next injected fluid: the clock advances by
  the remainder / Q with nothing else moving (``paid``);
* invading fluid pushed out (−ΔV_inv when the invaded pores shrink, and v − V_new of every
  front or trapped pore squeezed below the fluid it holds) goes into the fronts' free room
  V_new − v in proportion to it; when it is more than that room every front is filled and
  invaded (:func:`jwet.flow.interface.invade`: their neighbours become fronts with room of
  their own) and the rest goes on, round after round (a ``lax.while_loop``, at most
  ``max_rounds``), until it fits, breakthrough, or no untrapped front is left (``excess``,
  kept out of the ledger and shown by the volume check).

One jitted function (:func:`pay_volume_change`), vmappable over a batch.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.flow import interface as fi
from jwet.flow import trapping as tr


class Payment(NamedTuple):
    """What :func:`pay_volume_change` returns."""

    flow: fi.FlowState       #: the flow state after the change
    paid: jax.Array          #: () volume filled by injection [m³]
    excess: jax.Array        #: () pushed-out volume that found no room [m³]
    pushed: jax.Array        #: () int32, pores invaded by pushed-out fluid


class _Push(NamedTuple):
    """Carry of the push loop."""

    st: fi.FlowState
    surplus: jax.Array
    pushed: jax.Array
    rounds: jax.Array
    done: jax.Array


def _push_into_fronts(net, st: fi.FlowState, vol, surplus, max_rounds: int) -> _Push:
    """Put ``surplus`` into the fronts' free room; fill and invade them while it does not fit."""

    def body(c: _Push) -> _Push:
        v = c.st.front_volume
        room = jnp.where(c.st.pore_state == tr.FRONT, jnp.maximum(vol - v, 0.0), 0.0)
        total = jnp.sum(room)
        no_room = total <= 0.0
        fits = c.surplus < total

        def give(_):
            share = c.surplus / jnp.where(no_room, 1.0, total)
            st = fi.FlowState(**{**c.st.__dict__, "front_volume": v + room * share})
            return _Push(st, jnp.zeros_like(c.surplus), c.pushed, c.rounds + 1, jnp.array(True))

        def fill(_):
            full = room > 0.0                       # every front is filled, and invaded
            st = fi.FlowState(**{**c.st.__dict__, "front_volume": jnp.where(full, vol, v)})
            st = fi.invade(net, st, full)
            through = jnp.any(full & net.invasion.pore_outlet)
            st = fi.FlowState(**{**st.__dict__, "status": jnp.where(through, jnp.int32(fi.BREAKTHROUGH), st.status)})
            left = c.surplus - total
            return _Push(st, left, c.pushed + jnp.sum(full).astype(jnp.int32), c.rounds + 1, through | (left <= 0.0))

        def stop(_):
            return c._replace(done=jnp.array(True))

        branch = jnp.where(no_room, 0, jnp.where(fits, 1, 2))
        return jax.lax.switch(branch, (stop, give, fill), None)

    start = _Push(st, surplus, jnp.int32(0), jnp.int32(0), surplus <= 0.0)
    return jax.lax.while_loop(lambda c: ~c.done & (c.rounds < max_rounds), body, start)


@functools.partial(jax.jit, static_argnames=("max_rounds",))
def pay_volume_change(net, st: fi.FlowState, old_vol, new_vol, rate, max_rounds: int = 10_000) -> Payment:
    """Keep Σ v + Σ_invaded V = Q t after the pore volumes change from ``old_vol`` to
    ``new_vol`` (module docstring); ``net`` gives the invasion arrays (neighbours, outlet),
    ``rate`` is Q [m³/s]. Every field keeps its dtype (the jitted flow sees one signature)."""
    state = st.pore_state
    invaded = state == tr.INVADED
    front = state == tr.FRONT
    holds = front | (state == tr.TRAPPED)
    d_inv = jnp.sum(jnp.where(invaded, new_vol - old_vol, 0.0))
    v = st.front_volume
    over = jnp.where(holds, jnp.maximum(v - new_vol, 0.0), 0.0)
    v = v - over
    surplus = jnp.sum(over) + jnp.maximum(-d_inv, 0.0)
    avail = jnp.sum(jnp.where(front, jnp.maximum(v, 0.0), 0.0))
    grow = d_inv > 0
    take = jnp.where(grow, jnp.minimum(d_inv, avail), 0.0)
    v = jnp.where(front & grow & (avail > 0), v - jnp.maximum(v, 0.0) * (take / jnp.where(avail > 0, avail, 1.0)), v)
    paid = jnp.where(grow, d_inv - take, 0.0)
    paid_st = fi.FlowState(**{**st.__dict__, "front_volume": v, "invaded_volume": st.invaded_volume + d_inv,
                              "time": st.time + paid / rate, "injected_volume": st.injected_volume + paid})
    out = _push_into_fronts(net, paid_st, new_vol, surplus, max_rounds)
    flow = jax.tree.map(lambda ref, a: a.astype(jnp.asarray(ref).dtype), st, out.st)
    return Payment(flow, paid, jnp.maximum(out.surplus, 0.0), out.pushed)

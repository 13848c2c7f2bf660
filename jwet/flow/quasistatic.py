"""Quasi-static (Ca → 0) invasion on a rigid pack: the Cieplak–Robbins event rule.

docs/model.md §R4.3: *the front advances where the threshold is lowest; an avalanche runs at
constant pressure.* This is invasion percolation with trapping (Wilkinson & Willemsen,
J. Phys. A 16, 3365 (1983)) with the pore thresholds of Cieplak & Robbins (PRL 60, 2042
(1988); PRB 41, 11508 (1990)): bursts, touches and overlaps of the menisci.

Rule. Pore states are those of :mod:`jwet.flow.trapping`. Initially every pore attached to
the inlet node is a FRONT pore, all others DEFENDING. Each step invades the FRONT pore of
lowest entry pressure

    P_e,t = γ (κ_t − 2 cos θ / h),                                                   (1)

κ_t = the smallest critical curvature over the pore's menisci (throats to INVADED
neighbours, :func:`jwet.flow.capillary.pore_threshold`; ``events="burst"`` keeps only the
bursts), ties broken by the lowest pore id. Its DEFENDING neighbours become FRONT, the
thresholds of its neighbours are updated (their meniscus sets changed), then the defending
clusters cut off from the outlet are TRAPPED (the rule of :func:`jwet.flow.trapping.mark_trapped`)
and never invaded. The run stops at breakthrough (the invaded pore is attached to the outlet
node) or when no FRONT pore is left.

Applied pressure and avalanches. With P_e,k the entry pressure of the k-th invasion, the
quasi-static injection pressure is the running maximum

    P_app,k = max_{j ≤ k} P_e,j,                                                     (2)

the lowest pressure at which the first k invasions all happen. Invasion k starts a new
avalanche when P_e,k ≥ P_app,k−1 (the pressure has to be raised); otherwise it belongs to
the running avalanche (it happens at constant applied pressure, P_e,k < P_app,k−1).

Choices (docs/quasistatic.md):

* Inlet: the invading fluid fills the port disk (radius R_in); its meniscus there is a
  circle of in-plane curvature κ_in = 1/R_in, the threshold of every pore attached to the
  inlet node (kind :data:`INLET`), combined by min with the pore's own menisci.
* Touching grains: a pore–pore throat between two grains with w ≤ 0 is open through the
  opening above and below the contact, the slot of the floor aperture w_floor of the pair
  (:mod:`jwet.network.conductance`, Eqs. (2)/(2b) at the mean radius R̄ = (R_i + R_j)/2). Its
  threshold is the Young–Laplace curvature of that slot, κ_floor = −2 cos θ / w_floor
  (:mod:`jwet.flow.throats`, docs/model.md §R4.4): positive in drainage, negative in
  imbibition. The floor also caps the open grain–grain throats narrower than it
  (0 < w < w_floor, where the conductance uses w_floor): κ = min(κ_event, κ_floor), so a
  nearly touching pair is never harder to pass than a touching one (without the cap one 3 µm
  throat set P_app ≈ 180 γ/d on the loose tiny pack). Per-pair values keep the thresholds
  distinct (a single constant would tie 60 % of the throats of a dense pack, and the
  invasion order would then be decided by the tie rule). The arc takes part in no touch or
  overlap (the arc geometry of overlapping disks is not physical). ``floor_width=0`` seals
  those throats (κ = +inf) and drops the cap; a positive float sets one w_floor for all.
* Ghost vertices (the port vertex and the rim ring, radius 0) enter the thresholds as
  disks of zero radius: the cavity and rim pores get whatever (1) gives.

Implementation. On a rigid pack a pore's threshold depends only on which of its three
throats hold menisci, so :func:`threshold_table` evaluates ``pore_threshold`` once for the
7 non-empty meniscus sets of every pore (plus the inlet) and the invasion loop looks the
threshold up by a 3-bit mask: "recomputing the thresholds of the pores whose neighbours
changed" is an update of their masks. The invasion runs in two steps (Masson, Comput. Phys.
Commun. 198, 31 (2016)): a ``lax.while_loop`` of invasion percolation *without* trapping
(argmin over the front, O(1) neighbour update), then trapping decided once by
:func:`jwet.flow.trapping.trapped_on_invasion` (pore k is trapped iff it had no path to the
outlet through pores invaded after it). A trapped cluster is bounded by invaded pores, so
invading it changes no other pore's meniscus set or front: the untrapped steps, in order, are
the invasion with trapping after every step. jit; vmap over θ.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jwet.flow import capillary as cap
from jwet.flow import throats as th_
from jwet.flow import trapping as tr
from jwet.flow.status import STATUS_NAMES as _STATUS_NAMES
from jwet.flow.status import FlowStatus as _FS

#: Event kind of an entry from the port (the kinds of :mod:`.capillary` otherwise).
INLET = 3
KIND_NAMES = {**cap.KIND_NAMES, INLET: "inlet"}

#: Why the run stopped.
# the flow layer's one status vocabulary (jwet.flow.status)
RUNNING, BREAKTHROUGH, NO_FRONT, MAX_STEPS = (int(_FS.RUNNING), int(_FS.BREAKTHROUGH), int(_FS.NO_FRONT),
                                              int(_FS.MAX_STEPS))
STATUS_NAMES = {int(k): v for k, v in _STATUS_NAMES.items()}

#: Surface tension of the paper's water–oil pair [N/m] (docs/model.md §R1).
GAMMA = 13e-3

_BITS = np.array([[(s >> m) & 1 for m in range(3)] for s in range(8)], bool)  # (8, 3)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class InvasionNetwork:
    """What the quasi-static invasion needs of a network, in padded arrays (P pores, T throats).

    Attributes:
      centres: (P, 3, 2) vertex positions of each pore triangle [m] (ghosts included).
      radii: (P, 3) vertex radii [m] (0 for ghosts).
      neighbors: (P, 3) the pore across throat m (opposite vertex m), −1 for none.
      closed: (P, 3) bool, throat m joins two touching grains (w ≤ 0).
      floor_width: (P, 3) w_floor of throat m, a pore–pore throat between two grains [m]
        (0 elsewhere; 0 on a closed throat seals it, κ = +inf).
      pore_mask, pore_inlet, pore_outlet: (P,) bool.
      throat_conns: (T, 2) node ids (pores 0…P−1, inlet P, outlet P+1).
      throat_mask: (T,) bool.
      inner_radius, gap: () [m]: R_in, h.
    """

    centres: jax.Array
    radii: jax.Array
    neighbors: jax.Array
    closed: jax.Array
    floor_width: jax.Array
    pore_mask: jax.Array
    pore_inlet: jax.Array
    pore_outlet: jax.Array
    throat_conns: jax.Array
    throat_mask: jax.Array
    inner_radius: jax.Array
    gap: jax.Array

    @property
    def n_pores(self) -> int:
        return self.centres.shape[-3]


def pad_network(net: InvasionNetwork, n_pores: int, n_throats: int) -> InvasionNetwork:
    """Pad ``net`` to ``n_pores`` pores and ``n_throats`` throats (host side), so that
    networks of different packings share one compilation and can be stacked for vmap.

    Padded pores are masked out (no neighbours, not inlet or outlet); the inlet and outlet
    node ids move to n_pores and n_pores + 1; padded throats are masked outlet self-loops.
    """
    p, t = net.n_pores, net.throat_conns.shape[0]
    if n_pores < p or n_throats < t:
        raise ValueError("can only pad to larger sizes")
    dp, dt = n_pores - p, n_throats - t

    def pad(x, n, value):
        x = np.asarray(x)
        return jnp.asarray(np.concatenate([x, np.full((n,) + x.shape[1:], value, x.dtype)]))

    conns = np.asarray(net.throat_conns)
    conns = np.where(conns >= p, conns + dp, conns)
    conns = np.concatenate([conns, np.full((dt, 2), n_pores + 1, conns.dtype)])
    # a harmless equilateral pore (side d = 300 µm, R = 0.3 d) on the padded lanes
    safe_c = np.broadcast_to(300e-6 * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.75 ** 0.5]]),
                             (dp, 3, 2))
    return InvasionNetwork(
        centres=jnp.asarray(np.concatenate([np.asarray(net.centres), safe_c])),
        radii=pad(net.radii, dp, 90e-6), neighbors=pad(net.neighbors, dp, -1),
        closed=pad(net.closed, dp, False), floor_width=pad(net.floor_width, dp, 0.0),
        pore_mask=pad(net.pore_mask, dp, False),
        pore_inlet=pad(net.pore_inlet, dp, False), pore_outlet=pad(net.pore_outlet, dp, False),
        throat_conns=jnp.asarray(conns), throat_mask=pad(net.throat_mask, dt, False),
        inner_radius=net.inner_radius, gap=net.gap)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ThresholdTable:
    """κ_t of every pore for each meniscus set s (bit m of s: throat m holds a meniscus).

    kappa: (P, 8) [1/m], +inf where the pore cannot be entered (s = 0 of a non-inlet pore).
    kind: (P, 8) int32 event kind (:data:`INLET` or the kinds of :mod:`.capillary`).
    """

    kappa: jax.Array
    kind: jax.Array


@functools.partial(jax.jit, static_argnames=("events",))
def threshold_table(net: InvasionNetwork, theta_deg, events: str = "all") -> ThresholdTable:
    """Tabulate κ_t over the 8 meniscus sets of each pore (module docstring).

    κ_t(s) = min(κ_pore(s ∩ open), min_{m ∈ s, floor throat} κ_floor,m, κ_in if the pore is
    an inlet pore); κ_pore from :func:`capillary.pore_threshold` (``events="all"``) or the
    burst curvatures alone (``events="burst"``); κ_floor = −2 cos θ / w_floor of a throat
    between grains narrower than its floor (touching included, :mod:`jwet.flow.throats`,
    docs/model.md §R4.4); κ_in = 1/R_in. Ties between kinds go to the earlier in that list.
    """
    if events not in ("all", "burst"):
        raise ValueError("events must be 'all' or 'burst'")
    bits = jnp.asarray(_BITS)                                        # (8, 3)
    theta = jnp.asarray(theta_deg, jnp.result_type(float))
    cen, rad, closed = net.centres, net.radii, net.closed
    i, j = jnp.array([1, 2, 0]), jnp.array([2, 0, 1])
    ci, cj = cen[:, i], cen[:, j]
    ri, rj = rad[:, i], rad[:, j]
    dist = jnp.linalg.norm(cj - ci, axis=-1)
    kb = cap.burst_curvature(dist, ri, rj, theta)                     # (P, 3)
    wf = net.floor_width
    # floor throats (touching, or narrower than the floor): κ_floor = −2cosθ/w_floor (throats.py)
    kf = jnp.where(th_.is_floor_throat(dist - ri - rj, wf, closed), th_.floor_curvature(wf, theta), jnp.inf)
    men_open = bits[None] & ~closed[:, None, :]                       # (P, 8, 3)
    men_any = bits[None] & (wf > 0)[:, None, :]
    if events == "all":
        # the events of a pore do not depend on its meniscus set: one evaluation per pore
        # (fully closed and padded pores get a harmless stand-in), then 8 masked minima
        ev = cap.pore_events(cen, rad, theta, net.pore_mask & ~jnp.all(closed, axis=-1))
        ev = cap.PoreEvents(*(e[:, None, :] for e in ev))
        th = cap.select_threshold(ev, men_open)
        k_open, kind_open = th.kappa, th.kind
    else:
        kbm = jnp.where(men_open, kb[:, None, :], jnp.inf)
        k_open = jnp.min(kbm, axis=-1)
        kind_open = jnp.where(jnp.isfinite(k_open), cap.BURST, cap.NONE)
    k_closed = jnp.min(jnp.where(men_any, kf[:, None, :], jnp.inf), axis=-1)
    k_in = jnp.where(net.pore_inlet, 1.0 / net.inner_radius, jnp.inf)[:, None]
    kappa = jnp.minimum(jnp.minimum(k_open, k_closed), k_in)
    kind = jnp.where(kappa == k_open, kind_open,
                     jnp.where(kappa == k_closed, cap.BURST, INLET))
    kind = jnp.where(jnp.isfinite(kappa), kind, cap.NONE).astype(jnp.int32)
    ok = net.pore_mask[:, None]
    return ThresholdTable(kappa=jnp.where(ok, kappa, jnp.inf), kind=jnp.where(ok, kind, cap.NONE))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Invasion:
    """Result of a quasi-static invasion (arrays padded to P invasions; −1 / NaN beyond).

    Attributes:
      order: (P,) int32 pore invaded at step k.
      kappa: (P,) κ_t of invasion k [1/m].
      entry_pressure: (P,) P_e,k of Eq. (1) [Pa].
      applied_pressure: (P,) P_app,k, Eq. (2) [Pa].
      kind: (P,) int32 event kind of invasion k.
      avalanche: (P,) int32 avalanche id of invasion k (0, 1, …; module docstring).
      state: (P,) int8 final pore states (:mod:`.trapping`).
      n_invaded: () int32 invasions made.
      n_breakthrough: () int32 invasions up to and including the first outlet pore (−1: none).
      n_trapped: () int32 pores trapped at the end.
      status: () int32, :data:`BREAKTHROUGH`, :data:`NO_FRONT` or :data:`MAX_STEPS`.
    """

    order: jax.Array
    kappa: jax.Array
    entry_pressure: jax.Array
    applied_pressure: jax.Array
    kind: jax.Array
    avalanche: jax.Array
    state: jax.Array
    n_invaded: jax.Array
    n_breakthrough: jax.Array
    n_trapped: jax.Array
    status: jax.Array


#: Block size of the invasion loop's priority queue (about √P at the paper scene).
_BLOCK = 128


class _Step(NamedTuple):
    """Carry of the invasion loop (invasion percolation without trapping, module docstring)."""

    state: jax.Array      #: (P,) int8 DEFENDING / FRONT / INVADED
    mask: jax.Array       #: (P,) int32 meniscus set of every pore (bit m: throat m)
    key: jax.Array        #: (NB·B,) κ_t of the front pores, +inf elsewhere [1/m] (blocks of B)
    block_min: jax.Array  #: (NB,) the smallest key of each block
    step: jax.Array       #: (P,) int32 step at which each pore was invaded, −1: not (yet)
    order: jax.Array      #: (P,) int32 pore invaded at step k
    kappa: jax.Array      #: (P,) κ_t of step k
    kind: jax.Array       #: (P,) int32 event kind of step k
    k: jax.Array          #: () int32 steps made
    status: jax.Array     #: () int32


def _back_slots(nb):
    """(P, 3) slot m' of pore nb[p, m] whose throat leads back to p (0 where there is none)."""
    p = nb.shape[0]
    other = nb[jnp.clip(nb, 0, p - 1)]                                   # (P, 3, 3)
    hit = (other == jnp.arange(p, dtype=nb.dtype)[:, None, None]) & (nb >= 0)[..., None]
    return jnp.argmax(hit, axis=-1).astype(jnp.int32), jnp.any(hit, axis=-1)


@functools.partial(jax.jit, static_argnames=("events", "max_invasions", "stop_at_breakthrough"))
def invade(net: InvasionNetwork, theta_deg, *, events: str = "all", gamma=GAMMA,
           max_invasions: int | None = None, stop_at_breakthrough: bool = True) -> Invasion:
    """Quasi-static invasion with trapping to breakthrough (module docstring).

    Args:
      net: :class:`InvasionNetwork` (``jwet.coupling.rigid_network.invasion_network``).
      theta_deg: () contact angle through the invading fluid [degrees]; vmap over it for
        several angles (``jax.vmap(lambda t: invade(net, t))``).
      events: "all" (burst, touch, overlap) or "burst".
      gamma: surface tension γ [N/m].
      max_invasions: static cap on the invasions (default P).
      stop_at_breakthrough: static; False goes on past breakthrough until no front pore is
        left (the residual, trapped defending fluid of a full drainage).
    Returns:
      :class:`Invasion`.
    """
    p = net.n_pores
    cap_k = p if max_invasions is None else int(max_invasions)
    table = threshold_table(net, theta_deg, events)
    fdt = table.kappa.dtype
    nb = net.neighbors
    back, linked = _back_slots(nb)
    weights = jnp.array([1, 2, 4], jnp.int32)
    ids = jnp.arange(p, dtype=jnp.int32)
    inf = jnp.asarray(jnp.inf, fdt)
    # The front's priority queue: the keys in NB blocks of B with their block minima, so
    # that the argmin reads NB + B entries and an update rescans only the touched blocks
    # (a full argmin over P per step was the loop's cost).
    nblk = -(-p // _BLOCK)
    bids, lids = jnp.arange(nblk, dtype=jnp.int32), jnp.arange(_BLOCK, dtype=jnp.int32)

    # Step 1: invasion percolation without trapping (every pore once at most).
    front0 = net.pore_mask & net.pore_inlet
    key0 = jnp.full(nblk * _BLOCK, inf, fdt).at[:p].set(jnp.where(front0, table.kappa[:, 0], inf))
    init = _Step(state=jnp.where(front0, tr.FRONT, tr.DEFENDING).astype(jnp.int8),
                 mask=jnp.zeros(p, jnp.int32), key=key0, block_min=jnp.min(key0.reshape(nblk, _BLOCK), axis=1),
                 step=jnp.full(p, -1, jnp.int32), order=jnp.full(p, -1, jnp.int32),
                 kappa=jnp.full(p, jnp.nan, fdt), kind=jnp.full(p, cap.NONE, jnp.int32),
                 k=jnp.int32(0), status=jnp.int32(RUNNING))

    def body(c: _Step) -> _Step:
        k_t = jnp.min(c.block_min)                   # ties to the lowest id: first block, first lane
        b = jnp.minimum(jnp.min(jnp.where(c.block_min == k_t, bids, nblk)), nblk - 1)
        row = jax.lax.dynamic_slice(c.key, (b * _BLOCK,), (_BLOCK,))
        t = jnp.minimum(b * _BLOCK + jnp.min(jnp.where(row == k_t, lids, _BLOCK)), p - 1).astype(jnp.int32)
        found = jnp.isfinite(k_t)
        tt = jnp.where(found, t, p)                  # p: the scatters on (P,) arrays are dropped
        # t's neighbours get a meniscus through the throat they share with t
        n3 = nb[t]
        nc = jnp.clip(n3, 0, p - 1)
        ok3 = found & (n3 >= 0) & linked[t]
        mask = c.mask.at[jnp.where(ok3, n3, p)].add(weights[back[t]], mode="drop")
        open3 = ok3 & (c.step[nc] < 0) & (nc != t) & net.pore_mask[nc]
        tgt = jnp.where(open3, n3, p)
        state = c.state.at[tt].set(jnp.int8(tr.INVADED), mode="drop").at[tgt].set(jnp.int8(tr.FRONT), mode="drop")
        out_k = nblk * _BLOCK                        # past the padded key array: dropped
        key = c.key.at[jnp.where(found, t, out_k)].set(inf, mode="drop")
        key = key.at[jnp.where(open3, n3, out_k)].set(table.kappa[nc, mask[nc]], mode="drop")
        blocks = jnp.concatenate([b[None], nc // _BLOCK])     # rescanning any block is harmless
        rows = key.reshape(nblk, _BLOCK)[blocks]
        block_min = c.block_min.at[blocks].set(jnp.min(rows, axis=1))
        status = jnp.where(net.pore_outlet[t] & stop_at_breakthrough, BREAKTHROUGH, RUNNING)
        status = jnp.where((status == RUNNING) & (c.k + 1 >= p), MAX_STEPS, status)
        status = jnp.where(found, status, NO_FRONT).astype(jnp.int32)
        kk = jnp.where(found, c.k, p)
        return _Step(state=state, mask=mask, key=key, block_min=block_min, step=c.step.at[tt].set(c.k, mode="drop"),
                     order=c.order.at[kk].set(t, mode="drop"), kappa=c.kappa.at[kk].set(k_t, mode="drop"),
                     kind=c.kind.at[kk].set(table.kind[t, c.mask[t]], mode="drop"),
                     k=c.k + found.astype(jnp.int32), status=status)

    run = jax.lax.while_loop(lambda c: c.status == RUNNING, body, init)

    # Step 2: trapping decided once (trapping.trapped_on_invasion); the untrapped steps, in
    # order, are the invasion with trapping. Cap at max_invasions.
    m = tr.outlet_bottleneck(run.step, net.throat_conns, p, throat_mask=net.throat_mask,
                             pore_mask=net.pore_mask)
    oc = jnp.clip(run.order, 0, p - 1)
    done = jnp.arange(p) < run.k
    keep = done & (m[oc] > run.step[oc])                                # not trapped when taken
    rank = jnp.cumsum(keep.astype(jnp.int32)) - 1                      # position in the kept sequence
    keep = keep & (rank < cap_k)
    # the last step of the run with trapping, in steps of the run without
    tau = jnp.where(jnp.any(keep), jnp.max(jnp.where(keep, jnp.arange(p), -1)), -1)
    tau = jnp.where(jnp.sum(keep) < cap_k, run.k - 1, tau)
    slot = jnp.where(keep, rank, p)
    order = jnp.full(p, -1, jnp.int32).at[slot].set(run.order, mode="drop")
    kappa = jnp.full(p, jnp.nan, fdt).at[slot].set(run.kappa, mode="drop")
    kind = jnp.full(p, cap.NONE, jnp.int32).at[slot].set(run.kind, mode="drop")
    n_inv = jnp.sum(keep).astype(jnp.int32)
    valid = ids < n_inv
    pe = jnp.where(valid, cap.entry_pressure(kappa, gamma, theta_deg, net.gap), jnp.nan)
    p_app = jax.lax.cummax(jnp.where(valid, pe, -inf))
    prev = jnp.concatenate([jnp.full(1, -inf, fdt), p_app[:-1]])
    avalanche = jnp.where(valid, jnp.cumsum((valid & (pe >= prev)).astype(jnp.int32)) - 1, -1)
    applied = jnp.where(valid, p_app, jnp.nan)
    # breakthrough within the kept invasions?
    is_out = valid & net.pore_outlet[jnp.clip(order, 0, p - 1)]
    n_bt = jnp.where(jnp.any(is_out), jnp.argmax(is_out) + 1, -1).astype(jnp.int32)
    status = jnp.where(stop_at_breakthrough & (n_bt > 0), BREAKTHROUGH,
                       jnp.where(n_inv >= cap_k, MAX_STEPS, NO_FRONT)).astype(jnp.int32)
    # final states: invaded = the kept pores; trapped = the others cut off from the outlet
    # after step tau (M ≤ tau); front = the untrapped neighbours of invaded pores, and the
    # untrapped inlet pores
    invaded = jnp.zeros(p, bool).at[jnp.where(keep, run.order, p)].set(True, mode="drop")
    trapped = net.pore_mask & ~invaded & (m <= tau)
    near = jnp.any(invaded[jnp.clip(nb, 0, p - 1)] & (nb >= 0), axis=1) | net.pore_inlet
    state = jnp.where(invaded, tr.INVADED,
                      jnp.where(trapped, tr.TRAPPED,
                                jnp.where(near & net.pore_mask, tr.FRONT, tr.DEFENDING))).astype(jnp.int8)
    return Invasion(order=order, kappa=kappa, entry_pressure=pe, applied_pressure=applied, kind=kind,
                    avalanche=avalanche, state=state, n_invaded=n_inv, n_breakthrough=n_bt,
                    n_trapped=jnp.sum(state == tr.TRAPPED).astype(jnp.int32), status=status)

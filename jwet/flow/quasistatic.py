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
clusters cut off from the outlet are TRAPPED (:func:`jwet.flow.trapping.mark_trapped`) and
never invaded. The run stops at breakthrough (the invaded pore is attached to the outlet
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
* Touching grains: a pore–pore throat between two grains with width w ≤ 0 (floor
  aperture case of :mod:`jwet.network.conductance`) gets the classical slot curvature
  κ_floor = 2 / w_floor at the bead floor aperture of the pair,
  w_floor = ``bead_floor_aperture(min(R̄, h/2), h)``, R̄ = (R_i + R_j)/2 (the law holds for
  2R ≤ h), for every θ: the largest burst curvature of a slot of that width
  (κ_burst·w/2 ≤ 1), so it is high in drainage and imbibition alike. The floor also caps
  every open grain–grain throat, κ = min(κ_event, 2/w_floor), as the conductance uses
  max(w, w_floor): a nearly touching pair (w of a few µm) is never harder to pass than a
  touching one (without the cap one 3 µm throat set P_app ≈ 180 γ/d on the loose tiny
  pack). Per-pair values keep the thresholds distinct (a single constant would tie 60 % of
  the throats of a dense pack, and the invasion order would then be decided by the tie
  rule). The arc takes part in no touch or overlap (the arc geometry of overlapping disks
  is not physical). ``floor_width=0`` seals those throats (κ = +inf) and drops the cap; a
  positive float sets one w_floor for all.
* Ghost vertices (the port vertex and the rim ring, radius 0) enter the thresholds as
  disks of zero radius: the cavity and rim pores get whatever (1) gives.

Implementation. On a rigid pack a pore's threshold depends only on which of its three
throats hold menisci, so :func:`threshold_table` evaluates ``pore_threshold`` once for the
7 non-empty meniscus sets of every pore (plus the inlet) and the invasion loop looks the
threshold up by a 3-bit mask: "recomputing the thresholds of the pores whose neighbours
changed" is an update of their masks. The loop is a ``lax.while_loop`` over invasions on
fixed-size arrays (jit; vmap over θ), one :func:`mark_trapped` per invasion.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jwet.flow import capillary as cap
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

    κ_t(s) = min(κ_pore(s ∩ open), min_{m ∈ s, grain–grain} κ_floor,m, κ_in if the pore is an
    inlet pore); κ_pore from :func:`capillary.pore_threshold` (``events="all"``) or the
    burst curvatures alone (``events="burst"``); κ_floor = 2/w_floor of the touching
    throat, also a cap on the open ones; κ_in = 1/R_in. Ties between kinds go to the earlier in that list.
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
    kf = jnp.where(wf > 0, 2.0 / jnp.where(wf > 0, wf, 1.0), jnp.inf)   # (P, 3)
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
    weights = jnp.array([1, 2, 4], jnp.int32)
    ids = jnp.arange(p, dtype=jnp.int32)

    state0 = jnp.where(net.pore_mask & net.pore_inlet, tr.FRONT, tr.DEFENDING).astype(jnp.int8)
    state0 = tr.mark_trapped(state0, net.throat_conns, p, throat_mask=net.throat_mask,
                             pore_mask=net.pore_mask)
    init = dict(  # noqa: C408
        state=state0, mask=jnp.zeros(p, jnp.int32), k=jnp.int32(0), status=jnp.int32(RUNNING),
        order=jnp.full(p, -1, jnp.int32), kappa=jnp.full(p, jnp.nan, fdt),
        kind=jnp.full(p, cap.NONE, jnp.int32), avalanche=jnp.full(p, -1, jnp.int32),
        applied=jnp.full(p, jnp.nan, fdt), p_app=jnp.asarray(-jnp.inf, fdt), n_aval=jnp.int32(-1),
        n_bt=jnp.int32(-1))

    def current(c):
        kap = table.kappa[ids, c["mask"]]
        return jnp.where(c["state"] == tr.FRONT, kap, jnp.inf)

    def cond(c):
        return c["status"] == RUNNING

    def body(c):
        kap = current(c)
        t = jnp.argmin(kap).astype(jnp.int32)       # first minimum: ties to the lowest id
        k_t = kap[t]
        found = jnp.isfinite(k_t)
        k = c["k"]
        pe = cap.entry_pressure(k_t, gamma, theta_deg, net.gap)
        new_aval = pe >= c["p_app"]
        p_app = jnp.maximum(c["p_app"], pe)
        n_aval = c["n_aval"] + new_aval.astype(jnp.int32)
        state = c["state"].at[t].set(tr.INVADED)
        # neighbours of t: t becomes a meniscus source through the throat they share with t
        is_nb = (nb == t) & (nb >= 0)                                   # (P, 3)
        mask = c["mask"] + jnp.sum(jnp.where(is_nb, weights, 0), axis=1).astype(jnp.int32)
        touched = jnp.any(is_nb, axis=1) & (state == tr.DEFENDING) & net.pore_mask
        state = jnp.where(touched, jnp.int8(tr.FRONT), state)
        state = tr.mark_trapped(state, net.throat_conns, p, throat_mask=net.throat_mask,
                                pore_mask=net.pore_mask)
        first_bt = net.pore_outlet[t] & (c["n_bt"] < 0)
        n_bt = jnp.where(first_bt, k + 1, c["n_bt"])
        status = jnp.where(net.pore_outlet[t] & stop_at_breakthrough, BREAKTHROUGH, RUNNING)
        status = jnp.where((status == RUNNING) & (k + 1 >= cap_k), MAX_STEPS, status)
        upd = dict(  # noqa: C408
            state=state, mask=mask, k=k + 1, status=status.astype(jnp.int32),
            order=c["order"].at[k].set(t), kappa=c["kappa"].at[k].set(k_t),
            kind=c["kind"].at[k].set(table.kind[t, c["mask"][t]]),
            avalanche=c["avalanche"].at[k].set(n_aval), applied=c["applied"].at[k].set(p_app),
            p_app=p_app, n_aval=n_aval, n_bt=n_bt)
        stop = dict(c, status=jnp.int32(NO_FRONT))
        return jax.tree.map(lambda a, b: jnp.where(found, a, b), upd, stop)

    out = jax.lax.while_loop(cond, body, init)
    pe = jnp.where(out["order"] >= 0,
                   cap.entry_pressure(out["kappa"], gamma, theta_deg, net.gap), jnp.nan)
    return Invasion(order=out["order"], kappa=out["kappa"], entry_pressure=pe,
                    applied_pressure=out["applied"], kind=out["kind"], avalanche=out["avalanche"],
                    state=out["state"], n_invaded=out["k"], n_breakthrough=out["n_bt"],
                    n_trapped=jnp.sum(out["state"] == tr.TRAPPED).astype(jnp.int32),
                    status=out["status"])

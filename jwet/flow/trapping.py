"""Connected components of the padded pore graph, and trapping of the defending fluid.

docs/model.md §R4.3: a defending cluster cut off from the outlet cannot be displaced. After
each change of pore state, the *defending graph* — defending and front pores, plus the
outlet node, joined by the throats that carry defending fluid — is split into connected
components; its pores outside the outlet's component are trapped (their front pores
freeze and their nodes leave the pressure solve, :mod:`jwet.flow.pressure`).

Node numbering is the network's (:mod:`jwet.flow.pressure`, ``CircuitSpec``): pores
``0 … P−1``, the inlet node ``P``, the outlet node ``P+1``. Throats are padded (T, 2)
arrays of node ids with a mask; a padded throat may join any two nodes (the network pads
with outlet–outlet self-loops).

Components are found by label hooking with pointer jumping (the hook-and-compress scheme
of Shiloach & Vishkin, J. Algorithms 3, 57 (1982)), in a ``lax.while_loop``: every node
starts with its own id as label; each sweep takes, for every edge with end labels
l_a ≠ l_b, lo = min(l_a, l_b), and lowers both the edge's ends *and the node whose id is
the larger label* (the root the larger end points to) to lo, then shortcuts
``label ← label[label]`` twice. A label is always the id of a node of the same component
and never increases, and a sweep changes nothing only when every edge has equal labels at
its ends, so the fixed point gives every component the smallest node id it contains.
Hooking the roots merges whole trees per sweep: 6 sweeps on the paper scene's network
(13 240 nodes), where propagating the minimum along the edges took 37 (1 ms against 17 ms
there, benchmarks/flow_solve.py). Jittable and vmappable (integer outputs; nothing to
differentiate).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

#: Pore states of the two-phase dynamics (small ints, int8 or int32 arrays).
DEFENDING = 0   #: full of defending fluid
FRONT = 1       #: holds a meniscus fed from an invaded neighbour (partly invaded)
INVADED = 2     #: full of invading fluid
TRAPPED = 3     #: defending fluid cut off from the outlet (frozen)

STATE_NAMES = {DEFENDING: "defending", FRONT: "front", INVADED: "invaded", TRAPPED: "trapped"}


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Components:
    """Connected components of a masked graph.

    Attributes:
      labels: (n,) int32, the smallest node id of each node's component; −1 on masked nodes.
      n_components: () int32, the number of components among the unmasked nodes
        (an unmasked node without active throats is a component of its own).
      iterations: () int32, the propagation sweeps used.
      converged: () bool, the fixed point was reached within the sweep cap.
    """

    labels: jax.Array
    n_components: jax.Array
    iterations: jax.Array
    converged: jax.Array


def _edge_mask(conns, n_nodes, throat_mask, node_mask):
    """Active throats: masked in, both ends valid node ids and unmasked nodes."""
    a, b = conns[:, 0], conns[:, 1]
    ok = (a >= 0) & (a < n_nodes) & (b >= 0) & (b < n_nodes)
    if throat_mask is not None:
        ok = ok & throat_mask
    if node_mask is not None:
        ac, bc = jnp.clip(a, 0, n_nodes - 1), jnp.clip(b, 0, n_nodes - 1)
        ok = ok & node_mask[ac] & node_mask[bc]
    return ok


# Jitted with static sizes: the host calls it between chunks, and one compilation must
# serve every call of a network size (an eager lax.while_loop compiles at each call).
@functools.partial(jax.jit, static_argnames=("n_nodes", "max_iter"))
def connected_components(conns, n_nodes: int, *, throat_mask=None, node_mask=None, max_iter=None) -> Components:
    """Connected components of the graph (``n_nodes`` nodes, throats ``conns``) restricted to the masks.

    Args:
      conns: (T, 2) int node ids (out-of-range ids make a throat inactive).
      n_nodes: static node count.
      throat_mask: (T,) bool, or None (all throats).
      node_mask: (n,) bool, or None (all nodes); a masked node gets label −1 and its throats
        are ignored.
      max_iter: sweep cap (static; default ``n_nodes``, enough for any graph).
    Returns:
      :class:`Components`.
    """
    conns = jnp.asarray(conns)
    n = int(n_nodes)
    cap = n if max_iter is None else int(max_iter)
    edge = _edge_mask(conns, n, throat_mask, node_mask)
    sentinel = jnp.int32(n)                      # larger than every node id
    a = jnp.where(edge, conns[:, 0], n).astype(jnp.int32)   # inactive throats scatter into a dump slot
    b = jnp.where(edge, conns[:, 1], n).astype(jnp.int32)
    nodes = jnp.arange(n, dtype=jnp.int32)
    alive = jnp.ones(n, bool) if node_mask is None else jnp.asarray(node_mask, bool)
    lab0 = jnp.where(alive, nodes, sentinel)

    def sweep(lab):
        ext = jnp.concatenate([lab, sentinel[None]])          # label of the dump slot: sentinel
        la, lb = ext[a], ext[b]
        hi, lo = jnp.maximum(la, lb), jnp.minimum(la, lb)
        # hook: the edge's ends and the node named by the larger label take the smaller one
        # (inactive edges and masked nodes carry the sentinel: they write the dump slot n)
        new = ext.at[hi].min(lo).at[a].min(lo).at[b].min(lo)[:n]
        new = jnp.where(alive, new, sentinel)
        # Pointer jumping: the label is a node of the same component, whose label is no larger.
        for _ in range(2):
            new = jnp.where(alive, new[jnp.clip(new, 0, n - 1)], sentinel)
        return new

    def cond(s):
        _, changed, k = s
        return changed & (k < cap)

    def body(s):
        lab, _, k = s
        new = sweep(lab)
        return new, jnp.any(new != lab), k + 1

    lab, changed, k = jax.lax.while_loop(cond, body, (lab0, jnp.bool_(True), jnp.int32(0)))
    labels = jnp.where(alive, lab, -1).astype(jnp.int32)
    n_comp = jnp.sum(alive & (labels == nodes)).astype(jnp.int32)
    return Components(labels=labels, n_components=n_comp, iterations=k, converged=~changed)


def component_of(conns, n_nodes: int, node: int, *, throat_mask=None, node_mask=None) -> jax.Array:
    """(n,) bool: the nodes connected to ``node`` (False everywhere if ``node`` itself is masked)."""
    comp = connected_components(conns, n_nodes, throat_mask=throat_mask, node_mask=node_mask)
    target = comp.labels[node]
    return (comp.labels == target) & (target >= 0)


def defending_throats(pore_state, conns, n_pores: int, *, throat_mask=None) -> jax.Array:
    """(T,) bool: the throats that carry defending fluid, by the rule of docs/model.md §R5.4.

    A throat carries defending fluid when both its ends are on the defending side: a
    defending or front pore, or the outlet node (node P+1). Throats between an invaded
    and a front pore hold a meniscus (invading fluid up to it) and are excluded, as are
    throats to the inlet node and to trapped pores.
    """
    state = jnp.asarray(pore_state)
    conns = jnp.asarray(conns)
    n = n_pores + 2
    side = jnp.concatenate([(state == DEFENDING) | (state == FRONT), jnp.array([False, True])])
    a, b = conns[:, 0], conns[:, 1]
    ok = (a >= 0) & (a < n) & (b >= 0) & (b < n) & (a != b)
    ok = ok & side[jnp.clip(a, 0, n - 1)] & side[jnp.clip(b, 0, n - 1)]
    return ok if throat_mask is None else ok & throat_mask


def mark_trapped(pore_state, conns, n_pores: int, *, defending_throat=None, throat_mask=None, pore_mask=None):
    """Mark the defending clusters that do not reach the outlet as trapped (docs/model.md §R4.3).

    The defending graph has the defending and front pores and the outlet node as nodes,
    and as edges the throats that carry defending fluid (``defending_throat``; default
    :func:`defending_throats`, always restricted to throats whose two ends are nodes of
    the defending graph). Every defending or front pore outside the outlet's component
    becomes :data:`TRAPPED`; other states are unchanged (trapped stays trapped).

    Args:
      pore_state: (P,) int, the states :data:`DEFENDING`, :data:`FRONT`, :data:`INVADED`,
        :data:`TRAPPED`.
      conns: (T, 2) node ids (pores 0…P−1, inlet P, outlet P+1).
      n_pores: static P.
      defending_throat: (T,) bool, or None for the default rule.
      throat_mask: (T,) bool, or None.
      pore_mask: (P,) bool, or None; masked (padded) pores are left as they are.
    Returns:
      (P,) the new states, same dtype as ``pore_state``.
    """
    state = jnp.asarray(pore_state)
    on_side = (state == DEFENDING) | (state == FRONT)
    if pore_mask is not None:
        on_side = on_side & pore_mask
    node_mask = jnp.concatenate([on_side, jnp.array([False, True])])
    edge = defending_throats(state, conns, n_pores, throat_mask=throat_mask)
    if defending_throat is not None:
        edge = edge & defending_throat
    reach = component_of(conns, n_pores + 2, n_pores + 1, throat_mask=edge, node_mask=node_mask)
    trapped = on_side & ~reach[:n_pores]
    return jnp.where(trapped, jnp.asarray(TRAPPED, state.dtype), state)


class _Bottleneck(NamedTuple):
    """Carry of the sweeps of :func:`trapped_on_invasion`."""

    value: jax.Array     #: (P + 2,) int32, V of every node (−1: no path to the outlet yet)
    changed: jax.Array   #: () bool
    sweeps: jax.Array    #: () int32


def trapped_on_invasion(invasion_step, conns, n_pores: int, *, throat_mask=None, pore_mask=None,
                        max_sweeps=None):
    """Which pores of an invasion *without* trapping the trapping rule would have kept out.

    The two-step form of invasion percolation with trapping (Masson, Comput. Phys. Commun.
    198, 31 (2016); the trapping pass of OpenPNM's ``InvasionPercolation``): run the invasion
    without trapping, then decide trapping once for all. Pore k, invaded at step t_k, was
    cut off from the outlet at that moment iff no path joins it to the outlet node through
    pores that are still defending then (invaded later, t > t_k, or never) along throats of
    the defending graph (:func:`defending_throats`: pore–pore and pore–outlet throats; the
    inlet node is never on the defending side). With the bottleneck value

        V(outlet) = ∞,   V(u) = min(t_u, max_{w ~ u} V(w)),                           (1)

    the largest over paths u → outlet of the smallest step on the path, pore k is trapped
    iff M_k = max_{w ~ k} V(w) ≤ t_k. (1) is found by parallel sweeps from V = −1
    (Bellman–Ford for the widest path: V only grows, one hop per sweep), so the cost is
    O(T) per sweep, a number of sweeps of the order of the path lengths to the outlet, once
    per invasion instead of a component labelling after every invasion.

    Why the untrapped subsequence is exactly the invasion *with* trapping: a trapped cluster
    is bounded by invaded pores only, so invading it exposes no throat outside it and changes
    no other pore's meniscus set; removing its invasions leaves the order of the others.

    Args:
      invasion_step: (P,) int, the step t (0 … P−1) at which each pore is invaded, −1 for a
        pore never invaded (it counts as t = P, and is trapped iff M < P: all the pores
        never invaded are defending together at the end).
      conns: (T, 2) node ids (pores 0…P−1, inlet P, outlet P+1).
      n_pores: static P.
      throat_mask: (T,) bool, or None.
      pore_mask: (P,) bool, or None (masked pores are not nodes; they come out False).
      max_sweeps: static cap on the sweeps (default P + 2, enough for any graph).
    Returns:
      (P,) bool, pore k was trapped when (or before) the invasion without trapping took it;
      for pores never invaded: trapped at the end.
    """
    step = jnp.asarray(invasion_step, jnp.int32)
    m = outlet_bottleneck(step, conns, n_pores, throat_mask=throat_mask, pore_mask=pore_mask, max_sweeps=max_sweeps)
    ok = jnp.ones(step.shape, bool) if pore_mask is None else jnp.asarray(pore_mask, bool)
    return ok & jnp.where(step < 0, m < n_pores, m <= step)


def outlet_bottleneck(invasion_step, conns, n_pores: int, *, throat_mask=None, pore_mask=None, max_sweeps=None):
    """(P,) int32 M_k = max over the neighbours w of pore k of the bottleneck V(w) of Eq. (1)
    of :func:`trapped_on_invasion` (the outlet counts as int32 max, −1: no path; −1 on masked
    pores). At the moment after step τ of the invasion without trapping, a pore not yet
    invaded is cut off from the outlet iff M_k ≤ τ. Arguments as in :func:`trapped_on_invasion`."""
    conns = jnp.asarray(conns)
    p = int(n_pores)
    n = p + 2
    cap = n if max_sweeps is None else int(max_sweeps)
    step = jnp.asarray(invasion_step, jnp.int32)
    step = jnp.where(step < 0, p, step)
    big = jnp.int32(jnp.iinfo(jnp.int32).max)
    a, b = conns[:, 0], conns[:, 1]
    node_ok = jnp.ones(p, bool) if pore_mask is None else jnp.asarray(pore_mask, bool)
    node_ok = jnp.concatenate([node_ok, jnp.array([False, True])])          # inlet out, outlet in
    ok = (a >= 0) & (a < n) & (b >= 0) & (b < n) & (a != b)
    ac, bc = jnp.clip(a, 0, n - 1), jnp.clip(b, 0, n - 1)
    ok = ok & node_ok[ac] & node_ok[bc]
    if throat_mask is not None:
        ok = ok & throat_mask
    src = jnp.concatenate([jnp.where(ok, ac, n), jnp.where(ok, bc, n)]).astype(jnp.int32)   # n: dump slot
    dst = jnp.concatenate([jnp.where(ok, bc, n), jnp.where(ok, ac, n)]).astype(jnp.int32)
    t_node = jnp.concatenate([step, jnp.array([-1, 0], jnp.int32)])         # inlet: never a path
    t_node = jnp.where(node_ok, t_node, -1)
    outlet = jnp.arange(n) == p + 1
    v0 = jnp.where(outlet, big, -1).astype(jnp.int32)

    def best_neighbour(v):
        ext = jnp.concatenate([v, jnp.array([-1], jnp.int32)])
        return jax.ops.segment_max(ext[src], dst, num_segments=n + 1)[:n]

    def body(c: _Bottleneck) -> _Bottleneck:
        new = jnp.where(outlet, big, jnp.minimum(t_node, best_neighbour(c.value)))
        new = jnp.maximum(new, c.value)
        return _Bottleneck(new, jnp.any(new != c.value), c.sweeps + 1)

    out = jax.lax.while_loop(lambda c: c.changed & (c.sweeps < cap), body,
                             _Bottleneck(v0, jnp.bool_(True), jnp.int32(0)))
    return jnp.where(node_ok[:p], best_neighbour(out.value)[:p], -1)

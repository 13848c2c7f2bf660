"""The circuit of one step of the moving-capacitor dynamics, and its backward-Euler evaluation.

Primkulov et al., J. Fluid Mech. 875 R4 (2019); docs/model.md §R5.4; docs/interface.md.
Throats are resistors g = k/η (η_inv between invading nodes, η_def between defending-side
nodes, (η_inv + η_def)/2 in a throat holding a meniscus). Each charging front pore f gets a
meniscus node m_f = P + f joined to f by the backward-Euler capacitor, a conductance C_f/Δt
with the jump P_0 + v_f^n/C_f, so that

    v_f^{n+1} = v_f^n + Δt q_f,   p_m − p_f = P_0 + v_f^{n+1}/C_f                          (1)

holds exactly after one SPD solve (:func:`jwet.flow.pressure.solve_pressure`) of the 2P + 2
nodes (pores, meniscus nodes, the port 2P, the rim 2P + 1). A filling pore's meniscus
throats carry the jump P_fill and end at f. :func:`_evaluate` settles the complementarity
v ≥ 0 (pinning) by active-set passes.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jwet.flow import pressure as ps
from jwet.flow import trapping as tr
from jwet.flow.network import FlowNetwork
from jwet.flow.state import FlowState
from jwet.flow.status import ERR_SINGULAR, ERR_SOLVE
from jwet.flow.tables import PoreTables


class Laws(NamedTuple):
    """Per-pore values of the current meniscus sets (:func:`pore_laws`), (P,) arrays [SI]."""

    kind: jax.Array         # event kind of the pore's lowest threshold
    pe: jax.Array           # P_e, the entry pressure [Pa]
    pfill: jax.Array        # P_fill [Pa]
    vc: jax.Array           # v_c [m³] (0: no charging phase)
    p0: jax.Array           # () P_0 [Pa]
    chargeable: jax.Array   # v_c > 0
    cap: jax.Array          # C = v_c / (P_e − P_0) [m³/Pa] (0 where not chargeable)


def pore_laws(tables: PoreTables, st: FlowState, net: FlowNetwork) -> Laws:
    """The rows of ``tables`` for each pore's current meniscus set."""
    ids = jnp.arange(net.n_pores)
    s = st.meniscus_set
    vc = tables.capacitor_volume[ids, s]
    pe = tables.entry_pressure[ids, s]
    chargeable = vc > 0
    cap = jnp.where(chargeable, vc / jnp.where(chargeable, pe - tables.battery, 1.0), 0.0)
    return Laws(kind=tables.kind[ids, s], pe=pe, pfill=tables.fill_pressure[ids, s], vc=vc, p0=tables.battery,
                chargeable=chargeable, cap=cap)


class Roles(NamedTuple):
    """The throats by the fluids at their ends (:func:`_throat_roles`), (T,) arrays."""

    both_inv: jax.Array     # invading fluid at both ends
    both_def: jax.Array     # defending fluid at both ends (front, defending, the rim)
    menisc: jax.Array       # a meniscus: invaded (or the port) at one end, a front pore at the other
    front: jax.Array        # the front pore of a meniscus throat (0 elsewhere)
    source: jax.Array       # its invading end (0 elsewhere)


class DtModel(NamedTuple):
    """The front fluxes as a function of Δt, from one solve at Δt₁ (same pinned set).

    Between events the circuit is L(s) = L₀ + s E Eᵀ with s = 1/Δt (E: the capacitor links,
    √C_f (e_m_f − e_f)); Woodbury's identity gives p(s) − p₁ = −δ L₁⁻¹E (I + δM)⁻¹ s₁,
    δ = s − s₁, M = Eᵀ L₁⁻¹ E, s₁ = Eᵀp₁ − √C J = Δt₁ C^{-1/2} q₁. In the Krylov basis U of
    M (:func:`jwet.flow.pressure.solve_pressure_subspace`, T = UᵀMU, Z = L₁⁻¹EU):

        q_front(Δt) ≈ q₁ + Qᵀ y,   y = −δ ‖s₁‖ (I + δT)⁻¹ e₁,   v(Δt) = v⁰ + Δt q_front    (3)

    with Q = the front fluxes of the columns of Z (the menisci's linear part). Exact at Δt₁;
    for one capacitor, or with m (``SolverOptions.subspace_dim``, default 8) ≥ the
    capacitors, exact for every Δt; otherwise the Galerkin error of the shifted system,
    whose condition number is at most max(Δt/Δt₁, Δt₁/Δt) (M's eigenvalues lie in
    [0, Δt₁)), falls like ((√κ − 1)/(√κ + 1))^m: ~0.1⁸ of the change within a factor 1.5."""

    dt: jax.Array           # () Δt₁ of the solve
    flux_basis: jax.Array   # (m, P) Q
    projected: jax.Array    # (m, m) T
    start_norm: jax.Array   # () ‖s₁‖


class _PinPass(NamedTuple):
    """Loop carry of the pinning passes of :func:`_evaluate`."""

    it: jax.Array
    pinned: jax.Array       # the pinned set of this pass's solve
    cand: jax.Array         # the pinned set it asks for
    p: jax.Array
    q: jax.Array
    v_new: jax.Array
    code: jax.Array         # the solve's error bits
    model: DtModel | None   # the Δt model of this pass's solve (direct path), else None


def _throat_roles(net: FlowNetwork, st: FlowState) -> Roles:
    """Classify the T throats by the fluids at their ends (module docstring)."""
    inv = net.invasion
    p = net.n_pores
    conns = inv.throat_conns
    a, b = conns[:, 0], conns[:, 1]
    state_n = jnp.concatenate([st.pore_state.astype(jnp.int32), jnp.array([tr.INVADED, tr.DEFENDING])])
    alive = jnp.concatenate([inv.pore_mask, jnp.array([True, True])])
    sa, sb = state_n[a], state_n[b]
    ok = inv.throat_mask & (a != b) & alive[a] & alive[b]
    invaded_a, invaded_b = sa == tr.INVADED, sb == tr.INVADED
    front_a = (a < p) & (sa == tr.FRONT)
    front_b = (b < p) & (sb == tr.FRONT)
    def_side = lambda s: (s == tr.DEFENDING) | (s == tr.FRONT)  # noqa: E731
    both_inv = ok & invaded_a & invaded_b
    both_def = ok & def_side(sa) & def_side(sb)
    men_b = ok & invaded_a & front_b          # meniscus into b
    men_a = ok & invaded_b & front_a          # meniscus into a
    menisc = men_a | men_b
    front = jnp.where(men_b, b, jnp.where(men_a, a, 0))          # the front pore of a meniscus throat
    source = jnp.where(men_b, a, jnp.where(men_a, b, 0))         # its invading end
    return Roles(both_inv, both_def, menisc, front, source)


def _aug(ids, p):
    """Original node ids (pores, inlet P, outlet P+1) → circuit ids (inlet 2P, outlet 2P+1)."""
    return jnp.where(ids == p, 2 * p, jnp.where(ids == p + 1, 2 * p + 1, ids))


class _Eval(NamedTuple):
    """One backward-Euler evaluation at Δt (with the pinning active set settled)."""

    v_new: jax.Array
    p: jax.Array
    q_front: jax.Array
    pinned: jax.Array
    err: jax.Array
    solves: jax.Array
    model: DtModel | None = None    # the Δt model of its last solve (search with a pattern)


def model_volumes(model: DtModel, v0, q_front, dt):
    """v(Δt) of Eq. (3) for the front pores of the evaluation that built ``model``."""
    delta = 1.0 / dt - 1.0 / model.dt
    m = model.projected.shape[0]
    e1 = jnp.zeros(m, model.projected.dtype).at[0].set(1.0)
    y = -delta * model.start_norm * jnp.linalg.solve(jnp.eye(m, dtype=model.projected.dtype)
                                                     + delta * model.projected, e1)
    return v0 + dt * (q_front + y @ model.flux_basis)


def coarse_grid_for(n_pores: int) -> int:
    """The automatic coarse grid for a network of pore capacity P (2N + M, padded): about
    50 pores per cell, n = √(P/50) clipped to [4, 24]; none (Jacobi) below P = 400.

    Scenes: tiny 4, small 5, medium 6–7, paper 15–16. Measured (docs/flow_solve.md,
    benchmarks/flow_coarse_grid.py): the paper scene's circuit advances 1.83 times faster
    at n = 16 than with the scatter-Jacobi CG; on the small scene the choice is within the
    noise of the measurement (0.82–1.19)."""
    if n_pores < 400:
        return 0
    return int(min(24, max(4, round((n_pores / 50) ** 0.5))))


def _circuit_aggregates(net, n_side: int):
    """(2P + 2,) coarse-cell ids of the circuit's nodes: pores by their centres on an
    n_side² grid over the real pores, each meniscus node m_f with its pore f (the stiff
    capacitor link C/Δt joins them), the inlet in the cell at the centre."""
    inv = net.invasion
    xy = jnp.where(inv.pore_mask[:, None], net.pore_coords, 0.0)
    extent = 1.000001 * jnp.max(jnp.abs(xy)) + 1e-300
    pore_agg = ps.grid_aggregates(xy, n_side, extent)
    centre = ps.grid_aggregates(jnp.zeros((1, 2), xy.dtype), n_side, extent)
    return jnp.concatenate([pore_agg, pore_agg, centre, centre])


def _circuit_conns(net, laws, st, options, roles):
    """(T + P, 2) the circuit's lanes: the throats (a meniscus throat from its invading end
    to the meniscus node of a charging pore, or to the pore itself), then the capacitor
    links m_f → f of the charging pores (implicit scheme); the lane of any other pore is the
    self-loop m_f → m_f (no entry), so its meniscus node, outside every solve, is not tied
    to the network in the sparsity pattern either: KLU's block-triangular form leaves it a
    1×1 block, and the factorisation works on the ~P solved nodes, not on 2P (with the link
    in place for every pore, the step's pattern and each factorisation cost about 1.5–2
    times more at the paper scene; benchmarks/flow_events.py). They depend on the state of
    the step only, not on Δt or the pinned set (a pinned or idle lane keeps its place with
    g = 0): one direct-solve pattern per step."""
    inv = net.invasion
    p = net.n_pores
    menisc, front, source = roles.menisc, roles.front, roles.source
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    charging = is_front & ~st.filling & laws.chargeable
    implicit = options.scheme == "implicit"
    conns = inv.throat_conns
    a_aug = _aug(conns[:, 0], p)
    b_aug = _aug(conns[:, 1], p)
    to_node = jnp.where(charging[front] & implicit, p + front, front)       # meniscus node or the pore
    a_aug = jnp.where(menisc, _aug(source, p), a_aug)
    b_aug = jnp.where(menisc, to_node, b_aug)
    ids = jnp.arange(p)
    cap_to = jnp.where(charging & implicit, ids, p + ids)
    return jnp.concatenate([jnp.stack([a_aug, b_aug], 1), jnp.stack([p + ids, cap_to], 1)])


def circuit_pattern(net, laws, st, options, roles):
    """The direct solve's pattern of the step's circuit (:func:`jwet.flow.pressure.direct_pattern`
    of :func:`_circuit_conns`), or None where the solve is CG."""
    if options.solver.resolved_method() != "direct":
        return None
    return ps.direct_pattern(_circuit_conns(net, laws, st, options, roles), ps.CircuitSpec(2 * net.n_pores))


class CircuitSystem(NamedTuple):
    """The arguments of the circuit's :func:`jwet.flow.pressure.solve_pressure` for one Δt
    and pinned set (:func:`circuit_system`), 2P + 2 nodes, T + P lanes."""

    conns: jax.Array
    conductance: jax.Array
    throat_mask: jax.Array
    node_mask: jax.Array
    sources: jax.Array
    jumps: jax.Array
    jump_front: jax.Array     # (P,) the jump of each front pore's menisci (explicit: frozen)
    menisci_on: jax.Array     # (T,) meniscus throats of unpinned front pores


def circuit_system(net, laws, fluid, st, dt, pinned, options, roles) -> CircuitSystem:
    """The circuit of a step Δt with the given pinned set (module docstring, Eq. 1)."""
    inv = net.invasion
    p = net.n_pores
    both_inv, both_def, menisc, front, source = roles
    f_state = st.pore_state
    is_front = (f_state == tr.FRONT) & inv.pore_mask
    charging = is_front & ~st.filling & laws.chargeable
    active_front = is_front & ~pinned
    implicit = options.scheme == "implicit"
    k = net.transmissivity
    eta_men = 0.5 * (fluid.viscosity_invading + fluid.viscosity_defending)
    men_on = menisc & active_front[front]
    g_t = jnp.where(both_inv, k / fluid.viscosity_invading,
                    jnp.where(both_def, k / fluid.viscosity_defending, jnp.where(men_on, k / eta_men, 0.0)))
    mask_t = both_inv | both_def | men_on
    cap_jump = laws.p0 + st.front_volume / jnp.where(laws.chargeable, laws.cap, 1.0)
    jump_f = jnp.where(charging, cap_jump, laws.pfill)              # explicit: frozen capacitor jump
    j_t = jnp.where(menisc, jnp.where(charging[front] & implicit, 0.0, jump_f[front]), 0.0)
    # capacitor throats m_f → f (implicit scheme)
    cap_on = charging & ~pinned & implicit
    g_c = jnp.where(cap_on, laws.cap / dt, 0.0)
    j_c = jnp.where(cap_on, cap_jump, 0.0)
    node_mask = jnp.concatenate([inv.pore_mask & (f_state != tr.TRAPPED), cap_on, jnp.array([True, True])])
    src = jnp.where(node_mask[:p], -net.pore_volume_rate, 0.0)
    return CircuitSystem(conns=_circuit_conns(net, laws, st, options, roles), conductance=jnp.concatenate([g_t, g_c]),
                         throat_mask=jnp.concatenate([mask_t, cap_on]), node_mask=node_mask,
                         sources=jnp.concatenate([src, jnp.zeros(p + 2, src.dtype)]),
                         jumps=jnp.concatenate([j_t, j_c]), jump_front=jump_f, menisci_on=men_on)


def circuit_solver(net, options) -> tuple:
    """(SolverOptions, aggregates or None) of the circuit's solve (the flow's defaults)."""
    p = net.n_pores
    solver = options.solver
    if solver.max_iter is None:
        # short steps make the capacitor conductances C/Δt stiff: CG then needs a little more
        # than n iterations (measured 866 for n = 828 at Δt = 5e-8 s in a compacting pack)
        solver = dataclasses.replace(solver, max_iter=4 * (2 * p + 2))
    aggregates = None
    n_side = coarse_grid_for(p) if options.coarse_grid < 0 else options.coarse_grid
    if n_side > 0 and solver.resolved_method() == "cg":
        aggregates = _circuit_aggregates(net, n_side)
        solver = dataclasses.replace(solver, n_coarse=n_side ** 2)
    return solver, aggregates


def _solve_circuit(net, laws, fluid, st, dt, pinned, options, roles, pattern=None):
    """Pressures and front fluxes for a step Δt with the given pinned set (``pattern``:
    :func:`circuit_pattern` of the step, or None)."""
    p = net.n_pores
    menisc, front, source = roles.menisc, roles.front, roles.source
    is_front = (st.pore_state == tr.FRONT) & net.invasion.pore_mask
    active_front = is_front & ~pinned
    k = net.transmissivity
    eta_men = 0.5 * (fluid.viscosity_invading + fluid.viscosity_defending)
    sysm = circuit_system(net, laws, fluid, st, dt, pinned, options, roles)
    men_on, jump_f = sysm.menisci_on, sysm.jump_front
    solver, aggregates = circuit_solver(net, options)
    model = None
    if pattern is not None and solver.subspace_dim > 0:
        # the capacitor links (lanes T … T+P−1, m_f → f) as E = √C (e_m − e_f), Eq. (3)
        cap_on = sysm.throat_mask[net.n_throats:]
        ids = jnp.arange(p)
        root_c = jnp.where(cap_on, jnp.sqrt(jnp.where(cap_on, laws.cap, 0.0)), 0.0)
        sub_spec = ps.SubspaceSpec(plus=p + ids, minus=ids, weight=root_c,
                                   offset=root_c * sysm.jumps[net.n_throats:])
        sol, sub = ps.solve_pressure_subspace(sysm.conns, sysm.conductance, ps.CircuitSpec(2 * p), sub_spec,
                                              solver.subspace_dim, throat_mask=sysm.throat_mask,
                                              node_mask=sysm.node_mask,
                                              sources=sysm.sources, inlet_rate=fluid.injection_rate,
                                              jumps=sysm.jumps, options=solver, pattern=pattern)
        conns_t = sysm.conns[: net.n_throats]
        z = sub.solves
        g_men = jnp.where(men_on & sol.active_throats[: net.n_throats], sysm.conductance[: net.n_throats], 0.0)
        qz_t = g_men[None, :] * (z[:, conns_t[:, 0]] - z[:, conns_t[:, 1]])
        qz = jax.vmap(lambda r: jax.ops.segment_sum(r, front, num_segments=p))(qz_t)
        model = DtModel(dt=jnp.asarray(dt, z.dtype), flux_basis=jnp.where(active_front[None, :], qz, 0.0),
                        projected=sub.projected, start_norm=sub.start_norm)
    else:
        sol = ps.solve_pressure(sysm.conns, sysm.conductance, ps.CircuitSpec(2 * p), throat_mask=sysm.throat_mask,
                                node_mask=sysm.node_mask, sources=sysm.sources, inlet_rate=fluid.injection_rate,
                                jumps=sysm.jumps, initial_guess=st.pressure, aggregates=aggregates, options=solver,
                                pattern=pattern)
    q_t = sol.throat_flux[: net.n_throats]
    q_front = jax.ops.segment_sum(jnp.where(men_on, q_t, 0.0), front, num_segments=p)
    q_front = jnp.where(active_front, q_front, 0.0)
    # drive of the pinned pores: the flux their menisci would take at the current pressures
    pres = sol.pressure
    pf = jnp.concatenate([pres[:p], pres[2 * p:]])            # original node ids
    drive_t = jnp.where(menisc & pinned[front],
                        k / eta_men * (pf[source] - pf[front] - jump_f[front]), 0.0)
    drive = jax.ops.segment_sum(drive_t, front, num_segments=p)
    return sol, q_front, drive, model


def _evaluate(net, laws, fluid, st, dt, options, roles, pattern=None, pinned0=None) -> _Eval:
    """Backward-Euler step of length Δt with the complementarity v ≥ 0 settled.

    The passes start from ``pinned0`` (default: the state's pinned set; the breakpoint
    search passes the set its last evaluation settled, at a nearby Δt, so that a search
    pays the passes once, not at every evaluation).

    Active set: pin the pores at v = 0 whose flux would be negative, release pinned pores
    whose drive is positive, re-solve; at most ``max_pin_iter`` passes. A solve that finds
    the inlet cut off releases every pin: at constant Q the pressure rises until some
    meniscus moves.

    The passes can cycle: the drive of a pinned pore is measured with its menisci closed,
    and once released its meniscus throats join its invaded neighbours through the meniscus
    node, which can reverse the flux (seen in the small 46° coupled run: drive +3e-10 m³/s
    pinned, −2.8e-11 m³/s released, alternating). So the last allowed pass pins what the
    pass before would pin and releases nothing ("the pin wins"; not after a solve with the
    inlet cut off, whose release of every pin stands): a front pore at v = 0
    never ends a step below it (it once ended at −1.5 % of its volume, fluid the
    coupling's remap then clipped), at the price of a meniscus held at v = 0 for that step
    although its closed-meniscus drive is positive; the next step tries to release it again.
    """
    inv = net.invasion
    is_front = (st.pore_state == tr.FRONT) & inv.pore_mask
    tol_v = options.event_tol * net.pore_volume
    at_zero = st.front_volume <= tol_v

    def once(it, pinned):
        sol, q, drive, model = _solve_circuit(net, laws, fluid, st, dt, pinned, options, roles, pattern)
        v_new = st.front_volume + dt * q
        pin = is_front & ~pinned & at_zero & (v_new < 0)
        release = pinned & (drive > 0)
        disconnected = (sol.error & ps.ERR_INLET_DISCONNECTED) != 0
        cand = jnp.where(disconnected, jnp.zeros_like(pinned), (pinned | pin) & ~release)
        # CG at its iteration cap is accepted when the true mass-balance residual is below
        # 1e-9 Q (ill-conditioned circuits: pores squeezed by grains, huge conductance ratios)
        stalled = ((sol.error & ps.ERR_NOT_CONVERGED) != 0) & (sol.residual <= 1e-9 * fluid.injection_rate)
        code = jnp.where(stalled, sol.error & ~ps.ERR_NOT_CONVERGED, sol.error)
        return _PinPass(it=it, pinned=pinned, cand=cand, p=sol.pressure, q=q, v_new=v_new, code=code, model=model)

    def cond(c: _PinPass):
        return jnp.any(c.cand != c.pinned) & (c.it < options.max_pin_iter)

    def body(c: _PinPass):
        # the pin wins on the last pass (docstring), unless the inlet was cut off: then the
        # release of every pin stands, as on the other passes
        cut_off = (c.code & ps.ERR_INLET_DISCONNECTED) != 0
        last_pass = (c.it >= options.max_pin_iter - 1) & ~cut_off
        return once(c.it + 1, jnp.where(last_pass, c.pinned | c.cand, c.cand))

    out = jax.lax.while_loop(cond, body, once(jnp.int32(1), st.pinned if pinned0 is None else pinned0))
    pinned, pres, q, v_new, serr, it = out.pinned, out.p, out.q, out.v_new, out.code, out.it
    v_new = jnp.where(is_front, v_new, st.front_volume)
    err = (jnp.where((serr & ps.ERR_INLET_DISCONNECTED) != 0, ERR_SINGULAR, 0)
           | jnp.where((serr & (ps.ERR_NOT_CONVERGED | ps.ERR_NONFINITE | ps.ERR_DEGREE | ps.ERR_FACTOR)) != 0,
                       ERR_SOLVE, 0))
    return _Eval(v_new, pres, q, pinned, err.astype(jnp.int32), it, out.model)


def front_jump(net: FlowNetwork, tables: PoreTables, st: FlowState) -> jax.Array:
    """(P,) the pressure jump Δp across the menisci of each front pore [Pa] (Eq. 1 while
    charging, Eq. 2 while filling); 0 elsewhere."""
    laws = pore_laws(tables, st, net)
    cap_jump = laws.p0 + st.front_volume / jnp.where(laws.chargeable, laws.cap, 1.0)
    jump = jnp.where(st.filling | ~laws.chargeable, laws.pfill, cap_jump)
    return jnp.where((st.pore_state == tr.FRONT) & net.invasion.pore_mask, jump, 0.0)

"""Quasi-static invasion throughput, and agreement with OpenPNM's InvasionPercolation.

Burst-only drainage (θ = 140°) on a rigid packing of the paper scene if cached
(benchmarks/.cache/packing_paper_0.84.h5), else the 'medium' one. jwet: jwet.flow.quasistatic
(threshold table + lax.while_loop with trapping after every invasion), timed after
compilation; OpenPNM 3.x InvasionPercolation on the same network (jwet.network.export),
throat entry pressures P_e = γ(κ_burst − 2cosθ/h) (touching throats −2cosθ/w_floor of the pair, docs/model.md R4.4; inlet throats
1/R_in: jwet's choices), without trapping and with OpenPNM's post-hoc apply_trapping.
Agreement: the invaded set at jwet's breakthrough against OpenPNM's pores invaded up to its
first outlet-attached pore.

The moving-capacitor dynamics (``--dynamic-steps N``): breakpoints per second and pressure
solves per breakpoint of the default search (the Δt model of each direct solve) side by
side with the previous search (``subspace_dim=0``, the two-point prediction) on the same
steps from the same start, and one circuit solve per solver path against spsolve.

    python benchmarks/flow_events.py [--theta 140] [--dynamic-steps 32] [--dynamic-only]

Writes benchmarks/results/flow_events.json (``--dynamic-only``: only its ``dynamic`` part,
the quasi-static fields kept from the file already there and marked as such).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jwet.coupling import rigid_network
from jwet.flow import quasistatic as qs
from jwet.flow.throats import throat_curvature
from jwet.io import load_packing
from jwet.network import (
    bead_floor_aperture,
    network_geometry,
    network_spec,
    triangulate,
)
from jwet.network.export import openpnm_dict

HERE = Path(__file__).parent


def openpnm_entry_pressures(d, net_pores, spec, topo, positions, radii, theta, gamma):
    """Throat entry pressures of the exported network, from jwet's burst thresholds."""
    from jwet.network.triangulate import vertex_arrays

    pos, rad = vertex_arrays(np.asarray(positions), np.asarray(radii), spec)
    tmask = np.asarray(topo.throat_mask)
    tv = np.asarray(topo.throat_vertices)[tmask]
    t_in = np.asarray(topo.throat_inlet)[tmask]
    t_out = np.asarray(topo.throat_outlet)[tmask]
    u, v = np.clip(tv[:, 0], 0, None), np.clip(tv[:, 1], 0, None)
    dist = np.linalg.norm(pos[u] - pos[v], axis=1)
    touching = (tv[:, 0] < spec.n_grains) & (tv[:, 1] < spec.n_grains) & (d["throat.width"] <= 0)
    grains = (tv[:, 0] >= 0) & (tv[:, 1] >= 0) & (tv[:, 0] < spec.n_grains) & (tv[:, 1] < spec.n_grains)
    # jwet's throat law (docs/model.md R4.4): the burst, or the floor law -2cos(theta)/w_floor
    # between touching or nearly touching grains, w_floor of the pair by Eq. (2)/(2b).
    wf = np.where(grains & ~t_in & ~t_out, np.asarray(bead_floor_aperture(0.5 * (rad[u] + rad[v]), spec.gap)), 0.0)
    kb = np.asarray(throat_curvature(dist, rad[u], rad[v], wf, theta, touching & grains))
    kb = np.where(t_in, 1.0 / spec.inner_radius, kb)
    kb = np.where(t_out, -1e12, kb)          # outlet boundary pores: no threshold (breakthrough)
    return gamma * (kb - 2.0 * np.cos(np.deg2rad(theta)) / spec.gap)


def _timed_steps(net, tables, fluid, options, n_steps):
    """From init_flow: 8 steps (compilation + 8 steps, timed apart), then ``n_steps``
    steps timed in chunks of 8 (same shapes: no recompilation). Returns (state, dict)."""
    from jwet.flow import interface as fi

    st = fi.init_flow(net)
    t0 = time.perf_counter()
    st, rec = fi.flow_chunk(net, tables, fluid, st, n_steps=8, options=options)
    jax.block_until_ready(st)
    t_first = time.perf_counter() - t0          # compilation + 8 steps
    s0, k0 = int(st.n_solves), int(st.n_steps)
    t0 = time.perf_counter()
    st, rec = fi.flow_chunk(net, tables, fluid, st, n_steps=8, options=options)
    while int(st.n_steps) - k0 < n_steps and int(st.status) == fi.RUNNING:
        st, rec = fi.flow_chunk(net, tables, fluid, st, n_steps=8, options=options)
    jax.block_until_ready(st)
    t_run = time.perf_counter() - t0
    steps, solves = int(st.n_steps) - k0, int(st.n_solves) - s0
    m = options.solver.subspace_dim if options.solver.resolved_method() == "direct" else 0
    return st, {"compile_plus_8_steps_s": t_first, "steps_timed": steps, "run_s": t_run,
                "breakpoints_per_s": steps / t_run, "solves_per_breakpoint": solves / max(steps, 1),
                "kept_factor_solves_per_breakpoint": m * solves / max(steps, 1),
                "s_per_solve_in_run": t_run / max(solves, 1), "subspace_dim": m,
                "n_invaded_after": int(st.n_invaded), "time_after_s": float(st.time),
                "injected_volume_after_m3": float(st.injected_volume),
                "status": fi.STATUS_NAMES[int(st.status)]}


def dynamic_side(pk, theta, n_steps):
    """The moving-capacitor dynamics on the same rigid network at the paper's Ca* = 0.5:
    breakpoints (events) per second, pressure solves per breakpoint, time per solve, and a
    single solve of the circuit timed apart (warm, after compilation). The breakpoint
    search of the default options (the Δt model of each direct solve, 8 Lanczos steps)
    side by side with the previous search (subspace_dim 0: the two-point prediction) on
    the same steps from the same start, and the events of the two compared."""
    import dataclasses

    from jwet.coupling.rigid_network import rigid_flow_network
    from jwet.flow import interface as fi

    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    fluid = fi.paper_fluids(theta, fi.rate_for_capillary_number(0.5, pk.scene))
    t0 = time.perf_counter()
    tables = fi.pore_tables(net, fluid)
    jax.block_until_ready(tables)
    t_tables_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fi.pore_tables(net, fluid))
    t_tables = time.perf_counter() - t0
    new_opts = fi.FlowOptions()
    old_opts = dataclasses.replace(new_opts, solver=dataclasses.replace(new_opts.solver, subspace_dim=0))
    st, new = _timed_steps(net, tables, fluid, new_opts, n_steps)
    st_old, old = _timed_steps(net, tables, fluid, old_opts, n_steps)
    same = {"n_invaded": int(st.n_invaded) == int(st_old.n_invaded),
            "invaded_pores": bool(np.array_equal(np.asarray(st.pore_state), np.asarray(st_old.pore_state))),
            "time_rel_diff": abs(float(st.time) - float(st_old.time)) / float(st_old.time),
            "front_volume_rel_diff": float(np.abs(np.asarray(st.front_volume) - np.asarray(st_old.front_volume)).max()
                                           / np.asarray(net.pore_volume).max())}
    adv = jax.jit(lambda s, dt: fi.advance_fixed(net, tables, fluid, s, dt))
    jax.block_until_ready(adv(st, 1e-3))
    t0 = time.perf_counter()
    for _ in range(5):
        jax.block_until_ready(adv(st, 1e-3))
    t_solve = (time.perf_counter() - t0) / 5
    circuit = circuit_solves(net, tables, fluid, st)
    return {"capillary_number": 0.5, "tables_first_call_s": t_tables_first, "tables_s": t_tables,
            **new, "one_fixed_step_solve_s": t_solve,
            "table_us_per_pore_row": 1e6 * t_tables / net.n_pores,
            "solver": fi.FlowOptions().solver.resolved_method(),
            "previous_search": old, "ratio_breakpoints_per_s_vs_previous": new["breakpoints_per_s"]
            / old["breakpoints_per_s"], "same_state_as_previous_search": same,
            "circuit_solve": circuit}


def circuit_solves(net, tables, fluid, st, dt=1e-3, repeat=5):
    """One solve of the dynamics' circuit (2P + 2 nodes) in the state ``st``, per solver
    path, interleaved with scipy's spsolve of the same matrix in each round (medians):
    the direct solve with the step's kept pattern (what the breakpoint search does), with
    the pattern built in the call, and the CG path of the flow's defaults."""
    import dataclasses
    import statistics

    import jax.numpy as jnp
    import scipy.sparse as sps
    import scipy.sparse.linalg as spl

    from jwet.flow import circuit as ci
    from jwet.flow import interface as fi
    from jwet.flow import pressure as ps

    opts = fi.FlowOptions()
    p = net.n_pores
    spec = ps.CircuitSpec(2 * p)
    laws = fi.pore_laws(tables, st, net)
    roles = fi._throat_roles(net, st)
    sysm = jax.jit(lambda: ci.circuit_system(net, laws, fluid, st, dt, st.pinned, opts, roles))()
    t0 = time.perf_counter()
    pattern = jax.block_until_ready(jax.jit(lambda: ci.circuit_pattern(net, laws, st, opts, roles))())
    t_pattern = time.perf_counter() - t0

    def make(method, kept):
        o = dataclasses.replace(opts, solver=dataclasses.replace(opts.solver, method=method))
        solver, agg = ci.circuit_solver(net, o)
        f = jax.jit(lambda pat: ps.solve_pressure(sysm.conns, sysm.conductance, spec, throat_mask=sysm.throat_mask,
                                                  node_mask=sysm.node_mask, sources=sysm.sources,
                                                  inlet_rate=fluid.injection_rate, jumps=sysm.jumps,
                                                  aggregates=agg, options=solver, pattern=pat))
        return (lambda: f(pattern)) if kept else (lambda: f(None))

    paths = {"direct, kept pattern": make("direct", True), "direct, pattern per call": make("direct", False),
             "cg (flow defaults)": make("cg", False)}
    # what one evaluation of the search costs: the solve and the Δt model's Lanczos steps
    m = opts.solver.subspace_dim
    cap_on = sysm.throat_mask[net.n_throats:]
    root_c = jnp.where(cap_on, jnp.sqrt(jnp.where(cap_on, laws.cap, 0.0)), 0.0)
    sub_spec = ps.SubspaceSpec(plus=p + jnp.arange(p), minus=jnp.arange(p), weight=root_c,
                               offset=root_c * sysm.jumps[net.n_throats:])
    sub_f = jax.jit(lambda pat: ps.solve_pressure_subspace(
        sysm.conns, sysm.conductance, spec, sub_spec, m, throat_mask=sysm.throat_mask, node_mask=sysm.node_mask,
        sources=sysm.sources, inlet_rate=fluid.injection_rate, jumps=sysm.jumps, options=opts.solver,
        pattern=pat)[0])
    paths[f"direct, kept pattern + {m} Lanczos steps (the search's evaluation)"] = lambda: sub_f(pattern)
    ref = jax.block_until_ready(paths["direct, kept pattern"]())
    free = np.asarray(ref.solved)
    idx = np.flatnonzero(free)
    c = np.asarray(sysm.conns)
    act = np.asarray(ref.active_throats)
    g = np.where(act, np.asarray(sysm.conductance), 0.0)
    gj = g * np.where(act, np.asarray(sysm.jumps), 0.0)
    n = spec.n_nodes
    b = np.asarray(sysm.sources, float).copy()
    b[spec.inlet_node] += float(fluid.injection_rate)
    np.add.at(b, c[act, 0], gj[act])
    np.add.at(b, c[act, 1], -gj[act])

    def scipy_solve():
        ca, cb = c[act], g[act]
        adj = sps.coo_matrix((np.r_[cb, cb], (np.r_[ca[:, 0], ca[:, 1]], np.r_[ca[:, 1], ca[:, 0]])),
                             shape=(n, n)).tocsr()
        lap = (sps.diags(np.asarray(adj.sum(1)).ravel()) - adj).tocsc()
        return spl.spsolve(lap[idx][:, idx], b[idx])

    x_ref = scipy_solve()
    out = {}
    for name, fn in paths.items():
        t0 = time.perf_counter()
        sol = jax.block_until_ready(fn())
        out[name] = {"first_call_s": time.perf_counter() - t0, "error": int(sol.error),
                     "max_rel_diff_vs_spsolve": float(np.abs(np.asarray(sol.pressure)[idx] - x_ref).max()
                                                      / np.abs(x_ref).max())}
    times = {k: [] for k in [*paths, "scipy spsolve"]}
    for _ in range(repeat):
        for name, fn in paths.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        scipy_solve()
        times["scipy spsolve"].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    for name in paths:
        out[name]["solve_ms"] = 1e3 * med[name]
        out[name]["ratio_to_spsolve"] = med[name] / med["scipy spsolve"]
    return {"n_nodes": n, "n_solved": int(free.sum()), "dt_s": dt, "pattern_first_call_s": t_pattern,
            "spsolve_ms": 1e3 * med["scipy spsolve"], "paths": out, "repeat": repeat}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--theta", type=float, default=140.0)
    ap.add_argument("--dynamic-steps", type=int, default=128,
                    help="breakpoints of the moving-capacitor dynamics to time (0: skip)")
    ap.add_argument("--dynamic-only", action="store_true",
                    help="time the dynamics only; the quasi-static fields are kept from the JSON already "
                         "there (marked quasistatic_from_earlier_run)")
    args = ap.parse_args()
    theta, gamma = args.theta, qs.GAMMA
    path = HERE / ".cache" / "packing_paper_0.84.h5"
    if not path.exists():
        path = HERE / ".cache" / "packing_medium_0.84.h5"
    if path.exists():
        pk = load_packing(path)
    else:
        # no DEM packing cached: the geometric paper-scene packing of benchmarks/flow_solve.py
        # (13 238 pores; random sequential addition, seed 0)
        import types

        sys.path.insert(0, str(HERE))
        from flow_solve import paper_packing

        scene, pos, radii = paper_packing()
        pk = types.SimpleNamespace(scene=scene, positions=pos, radii=radii)
        path = Path("geometric_paper_0.84_seed0")
    spec = network_spec(pk.scene, len(pk.radii))
    topo = triangulate(pk.positions, pk.radii, spec)
    geom = network_geometry(topo, pk.positions, pk.radii, spec)
    net = rigid_network.invasion_network(topo, geom, pk.positions, pk.radii, spec)
    load0 = list(os.getloadavg())
    out = HERE / "results" / "flow_events.json"
    if args.dynamic_only:
        res = json.loads(out.read_text()) if out.exists() else {}
        res.update(quasistatic_from_earlier_run=True, dynamic_command="python benchmarks/flow_events.py "
                   + " ".join(sys.argv[1:]))
        res["dynamic"] = dynamic_side(pk, theta, args.dynamic_steps)
        res["dynamic_load_average_before_after"] = [load0, list(os.getloadavg())]
        out.write_text(json.dumps(res, indent=2))
        print(json.dumps(res["dynamic"], indent=2))
        return
    res = {"scene": pk.scene.name, "packing": path.name, "n_grains": len(pk.radii),
           "n_pores": int(np.asarray(topo.pore_mask).sum()), "theta_deg": theta, "events": "burst",
           "platform": platform.platform(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
           "device": str(jax.devices()[0])}

    t0 = time.perf_counter()
    inv = qs.invade(net, theta, events="burst")
    inv.n_invaded.block_until_ready()
    res["jwet_first_call_s"] = time.perf_counter() - t0
    reps = []
    for _ in range(3):
        t0 = time.perf_counter()
        inv = qs.invade(net, theta + 1e-9 * len(reps), events="burst")
        inv.n_invaded.block_until_ready()
        reps.append(time.perf_counter() - t0)
    n = int(inv.n_invaded)
    res.update(jwet_run_s=min(reps), jwet_invasions=n, jwet_status=qs.STATUS_NAMES[int(inv.status)],
               jwet_trapped=int(inv.n_trapped), jwet_invasions_per_s=n / min(reps),
               jwet_applied_pressure_gamma_over_d=float(inv.applied_pressure[n - 1])
               / (gamma / pk.scene.mean_diameter))
    t0 = time.perf_counter()
    qs.threshold_table(net, theta, "burst").kappa.block_until_ready()
    res["jwet_table_s"] = time.perf_counter() - t0
    jwet_set = set(np.asarray(inv.order[:n]).tolist())

    try:
        import openpnm as op
    except ImportError:  # pragma: no cover
        res["openpnm"] = "not installed"
    else:
        d = openpnm_dict(topo, geom, spec)
        pores = np.flatnonzero(np.asarray(topo.pore_mask))
        n_int = len(pores)
        pe = openpnm_entry_pressures(d, pores, spec, topo, pk.positions, pk.radii, theta, gamma)
        pn = op.network.Network(conns=d["throat.conns"], coords=d["pore.coords"])
        phase = op.phase.Phase(network=pn)
        phase["throat.entry_pressure"] = pe
        is_out = np.asarray(topo.pore_outlet)[pores]
        state = np.asarray(inv.state)
        res["openpnm_version"] = op.__version__
        for trap in (False, True):
            t0 = time.perf_counter()
            ip = op.algorithms.InvasionPercolation(network=pn, phase=phase)
            ip.set_inlet_BC(pores=np.flatnonzero(d["pore.inlet"]))
            ip.run()
            if trap:   # OpenPNM's trapping is post hoc, over the whole invasion
                ip.set_outlet_BC(pores=np.flatnonzero(d["pore.outlet"]))
                ip.apply_trapping()
            t_run = time.perf_counter() - t0
            seq = np.asarray(ip["pore.invasion_sequence"], float)[:n_int]
            seq = np.where(np.isfinite(seq) & (seq >= 0), seq, np.inf)
            bt = np.min(seq[is_out])           # the first internal pore attached to the outlet
            op_set = set(pores[seq <= bt].tolist())
            only_op = np.array(sorted(op_set - jwet_set), int)
            res[f"openpnm_{'trapping' if trap else 'no_trapping'}"] = {
                "run_s": t_run, "invaded_at_breakthrough": len(op_set),
                "common": len(op_set & jwet_set), "only_jwet": len(jwet_set - op_set),
                "only_openpnm": len(only_op),
                "only_openpnm_trapped_in_jwet": int(np.sum(state[only_op] == 3)),
                "jaccard": len(op_set & jwet_set) / max(1, len(op_set | jwet_set)),
                "same_breakthrough_pore": bool(pores[np.argmin(np.where(is_out, seq, np.inf))]
                                               == int(inv.order[n - 1])),
            }
    if args.dynamic_steps > 0:
        res["dynamic"] = dynamic_side(pk, theta, args.dynamic_steps)
    res["load_average_before_after"] = [load0, list(os.getloadavg())]
    res["command"] = "python benchmarks/flow_events.py " + " ".join(sys.argv[1:])
    res["gpu"] = "not measured: no GPU was available to this session"
    out.write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()

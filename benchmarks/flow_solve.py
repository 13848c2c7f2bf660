"""Benchmark: one pressure solve of the capacitor circuit at the paper scene.

    python benchmarks/flow_solve.py            # writes benchmarks/results/flow_solve.json

Network: the paper's cell (R_out 13.25 mm) at φ0 = 0.84, 6480 grains, 13 238 pores; the
packing is the geometric one of the network tests (random sequential addition and
overlap removal, ``tests/network/net_packings.py``, seed 0, shared /tmp cache with
benchmarks/network_rebuild.py), not a DEM packing: the solve cost depends on the network
size and its conductance spread only. Oil conductances (η = 0.34 Pa·s) from
``jwet.network.throat_conductance``; injection at the paper's Q = 4.3e-11 m³/s.

Measures (medians over ``--repeat`` interleaved rounds, compile time apart), side by side
with ``scipy.sparse.linalg.spsolve`` in each round: the jitted ``solve_pressure`` on each
solver path (the KLU direct solve, the default on CPU; Jacobi-CG with the scatter and the
gathered operator, warm-started from the solution of 1 % perturbed conductances, and with
the two-level preconditioner on a 16² grid); each path's agreement with spsolve; KLU's
pieces (analysis, analysis + factorisation + solve, factorisation + solve with a kept analysis, the
pattern of ``jwet.flow.pressure.direct_pattern`` and a solve with a kept factorisation); the direct
path also with a kept pattern (its sort and analysis once per topology, as the dynamics does per step);
the gradient of the inlet pressure w.r.t. all conductances through the direct solve;
connected components and ``mark_trapped`` on the network. CPU timings on
this machine (2 cores shared with other jobs: the two-level timings, which use a
multi-threaded dense mat-vec, vary by up to 5× with the load; Jacobi's by ~20 %); no GPU
was available to the session that wrote the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sps  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "network"))

from net_packings import random_packing  # noqa: E402

from jwet.flow import pressure as pr  # noqa: E402
from jwet.flow import trapping as tr  # noqa: E402
from jwet.network import VISCOSITY_OIL, network_geometry, network_spec, throat_conductance, triangulate  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

Q_PAPER = 4.3e-11


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def paper_packing(phi=0.84, seed=0):
    scene = scene_by_name("paper")
    cache = Path(f"/tmp/jwet_network_bench_paper_{phi}_{seed}.npz")
    if cache.exists():
        z = np.load(cache)
        return scene, z["pos"], z["radii"]
    pos, radii = random_packing(scene, phi, seed)
    np.savez(cache, pos=pos, radii=radii, seconds=0.0)
    return scene, pos, radii


LOAD0 = list(os.getloadavg())


def run(repeat):
    scene, pos, radii = paper_packing()
    spec = network_spec(scene, len(radii))
    topo = triangulate(pos, radii, spec)
    geom = network_geometry(topo, pos, radii, spec)
    assert int(topo.error) == 0 and int(geom.error) == 0
    g = throat_conductance(topo, geom, spec, VISCOSITY_OIL)
    cs = pr.CircuitSpec.like(spec)
    node_mask = jnp.concatenate([topo.pore_mask, jnp.array([True, True])])
    conns, tmask = topo.throat_conns, topo.throat_mask
    coords = jnp.concatenate([geom.pore_coords, jnp.zeros((2, 2))])
    agg16 = pr.grid_aggregates(coords, 16, scene.outer_radius)

    def solve(gg, opt, x0=None, agg=None, pattern=None):
        return pr.solve_pressure(conns, gg, cs, throat_mask=tmask, node_mask=node_mask, inlet_rate=Q_PAPER,
                                 initial_guess=x0, aggregates=agg, options=opt, pattern=pattern)

    # the direct solve's pattern (sort + KLU analysis), built once per topology
    pattern_fn = jax.jit(lambda: pr.direct_pattern(conns, cs))
    t = time.perf_counter()
    kept = jax.block_until_ready(pattern_fn())
    pattern_first = time.perf_counter() - t

    # scipy reference (assembly + spsolve on the solved nodes), timed in the same process
    ref = solve(g, pr.SolverOptions(method="direct"))
    m = np.asarray(tmask)
    c = np.asarray(conns)[m]
    gg = np.asarray(g)[m]
    n = cs.n_nodes
    idx = np.flatnonzero(np.asarray(ref.solved))

    def scipy_solve():
        adj = sps.coo_matrix((np.r_[gg, gg], (np.r_[c[:, 0], c[:, 1]], np.r_[c[:, 1], c[:, 0]])), shape=(n, n)).tocsr()
        lap = (sps.diags(np.asarray(adj.sum(1)).ravel()) - adj).tocsc()
        b = np.zeros(n)
        b[cs.inlet_node] = Q_PAPER
        return spl.spsolve(lap[idx][:, idx], b[idx])

    x_ref = scipy_solve()
    g2 = g * (1.0 + 0.01 * jax.random.uniform(jax.random.PRNGKey(0), g.shape, minval=-1.0, maxval=1.0))
    paths = {
        "direct (KLU, analyse+factor+solve per call)": dict(opt=pr.SolverOptions(method="direct")),
        "direct, kept pattern (factor+solve per call)": dict(opt=pr.SolverOptions(method="direct"), pattern=kept),
        "cg jacobi (scatter)": dict(opt=pr.SolverOptions(method="cg")),
        "cg jacobi (gathered, max_degree 8)": dict(opt=pr.SolverOptions(method="cg", max_degree=8)),
        "cg jacobi warm start (1% perturbed g)": dict(opt=pr.SolverOptions(method="cg"), warm=True),
        "cg two-level 16x16": dict(opt=pr.SolverOptions(method="cg", n_coarse=256), agg=agg16),
    }
    out = {}
    fns = {}
    for name, cfg in paths.items():
        x0 = ref.pressure if cfg.get("warm") else None
        gg_ = g2 if cfg.get("warm") else g
        fn = (lambda gg_=gg_, cfg=cfg, x0=x0: solve(gg_, cfg["opt"], x0, cfg.get("agg"), cfg.get("pattern")))
        t = time.perf_counter()
        sol = jax.block_until_ready(fn())
        first = time.perf_counter() - t
        fns[name] = fn
        p = np.asarray(sol.pressure)[idx]
        out[name] = {"first_call_s": round(first, 3), "error": int(sol.error), "iterations": int(sol.iterations),
                     "residual_over_q": float(sol.residual) / Q_PAPER,
                     "max_rel_diff_vs_spsolve": (float(np.abs(p - x_ref).max() / np.abs(x_ref).max())
                                                 if not cfg.get("warm") else None)}
    # interleaved repeats: every path and spsolve side by side under the same load
    times = {k: [] for k in list(paths) + ["scipy spsolve"]}
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t)
        t = time.perf_counter()
        scipy_solve()
        times["scipy spsolve"].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    for name in paths:
        out[name]["solve_ms"] = round(1e3 * med[name], 3)
        out[name]["ratio_to_spsolve"] = round(med[name] / med["scipy spsolve"], 3)
        out[name]["compile_s"] = round(out[name]["first_call_s"] - med[name], 3)

    # KLU pieces on the same matrix (klujax directly): what a kept factorisation would give
    import klujax

    from jwet.flow import direct as dr
    a, b = jnp.clip(conns[:, 0], 0, n - 1), jnp.clip(conns[:, 1], 0, n - 1)
    free = ref.solved
    gm = jnp.where(ref.active_throats, g, 0.0)
    off = jnp.where(free[a] & free[b], -gm, 0.0)
    diag = jnp.where(free, jnp.zeros(n).at[a].add(gm).at[b].add(gm), 1.0)
    ai, aj, ax = jax.jit(dr.assemble)(jnp.concatenate([a, b]), jnp.concatenate([b, a]), jnp.concatenate([off, off]),
                                      diag)
    rhs = jnp.zeros(ai.shape[0] - 2 * a.shape[0]).at[cs.inlet_node].set(Q_PAPER)
    sym = klujax.analyze(ai, aj, rhs.shape[0])
    num = klujax.factor(ai, aj, ax, sym)
    bind = jax.jit(dr._bind_solve)
    pieces = {"analyse": lambda: klujax.analyze(ai, aj, rhs.shape[0]),
              "factor+solve with a kept analysis (jwet.flow.direct)": lambda: bind(ai, aj, ax[None], rhs[None],
                                                                                    kept.symbolic),
              "pattern (sort + analyse, once per topology)": pattern_fn,
              "analyse+factor+solve (klujax.solve)": lambda: jax.jit(klujax.solve)(ai, aj, ax, rhs),
              "solve with a kept factor": lambda: klujax.solve_with_numeric(num, rhs, sym)}
    klu = {}
    for k, f in pieces.items():
        jax.block_until_ready(f())
        klu[k + "_ms"] = round(1e3 * median_time(f, repeat), 3)

    grad_fn = jax.jit(jax.grad(lambda gg: solve(gg, pr.SolverOptions(method="direct")).pressure[cs.inlet_node]))
    t = time.perf_counter()
    jax.block_until_ready(grad_fn(g))
    grad_first = time.perf_counter() - t
    t_grad = median_time(lambda: grad_fn(g), repeat)

    comp_fn = jax.jit(lambda: tr.connected_components(conns, n, throat_mask=tmask, node_mask=node_mask))
    comp = jax.block_until_ready(comp_fn())
    t_comp = median_time(comp_fn, repeat)
    rng = np.random.default_rng(1)
    state = jnp.asarray(np.where(rng.random(cs.n_pores) < 0.3, tr.INVADED, tr.DEFENDING).astype(np.int8))
    trap_fn = jax.jit(lambda s: tr.mark_trapped(s, conns, cs.n_pores, throat_mask=tmask, pore_mask=topo.pore_mask))
    trapped = jax.block_until_ready(trap_fn(state))
    t_trap = median_time(lambda: trap_fn(state), repeat)

    return {
        "scene": "paper", "phi0": 0.84, "n_grains": int(len(radii)), "n_pores": int(topo.n_pores),
        "n_throats": int(topo.n_throats), "n_nodes_padded": n, "throat_capacity": int(conns.shape[0]),
        "paths": out,
        "spsolve_ms": round(1e3 * med["scipy spsolve"], 3),
        "klu_pieces": klu, "pattern_first_call_s": round(pattern_first, 3),
        "load_average_before_after": [LOAD0, list(os.getloadavg())],
        "grad_inlet_pressure_direct_ms": round(1e3 * t_grad, 3), "grad_first_call_s": round(grad_first, 3),
        "components_ms": round(1e3 * t_comp, 3), "components_sweeps": int(comp.iterations),
        "n_components": int(comp.n_components),
        "mark_trapped_ms": round(1e3 * t_trap, 3), "trapped_pores_30pct_random": int((trapped == tr.TRAPPED).sum()),
        "inlet_pressure_gamma_over_d_at_paper_q": float(ref.pressure[cs.inlet_node]) / (13e-3 / scene.mean_diameter),
        "note": ("medians of interleaved repeats (every path and spsolve in each round); the 2-core machine was "
                 "shared with other jobs (load in load_average_before_after), so absolute times are inflated and "
                 "noisy, ratios less so"),
        "device": jax.default_backend(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
        "jax": jax.__version__, "gpu": "not measured: no GPU was available to this session",
        "dtype": "float64", "repeat": repeat, "command": "python benchmarks/flow_solve.py",
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "flow_solve.json"))
    args = ap.parse_args()
    res = run(args.repeat)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()

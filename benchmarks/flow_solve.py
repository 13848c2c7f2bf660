"""Benchmark: one pressure solve of the capacitor circuit at the paper scene.

    python benchmarks/flow_solve.py            # writes benchmarks/results/flow_solve.json

Network: the paper's cell (R_out 13.25 mm) at φ0 = 0.84, 6480 grains, 13 238 pores; the
packing is the geometric one of the network tests (random sequential addition and
overlap removal, ``tests/network/net_packings.py``, seed 0, shared /tmp cache with
benchmarks/network_rebuild.py), not a DEM packing: the solve cost depends on the network
size and its conductance spread only. Oil conductances (η = 0.34 Pa·s) from
``jwet.network.throat_conductance``; injection at the paper's Q = 4.3e-11 m³/s.

Measures (medians over ``--repeat`` calls, compile time apart): the jitted
``solve_pressure`` (Jacobi-PCG, rtol 1e-12) cold and warm-started from the solution of a
network with 1 % perturbed conductances; its CG iterations; the same with the two-level
preconditioner (aggregates on an 8², 16², 24² grid over the cell, ``grid_aggregates``);
its agreement with and time of ``scipy.sparse.linalg.spsolve``; the gradient of the
inlet pressure w.r.t. all conductances; connected components and ``mark_trapped`` on the
network. CPU timings on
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

    def solve(gg, x0=None):
        return pr.solve_pressure(conns, gg, cs, throat_mask=tmask, node_mask=node_mask, inlet_rate=Q_PAPER,
                                 initial_guess=x0)

    t = time.perf_counter()
    sol = jax.block_until_ready(solve(g))
    first = time.perf_counter() - t
    t_solve = median_time(lambda: solve(g), repeat)
    g2 = g * (1.0 + 0.01 * jax.random.uniform(jax.random.PRNGKey(0), g.shape, minval=-1.0, maxval=1.0))
    cold2 = solve(g2)
    solve(g2, sol.pressure)  # compile the warm-start signature
    t = time.perf_counter()
    jax.block_until_ready(solve(g2, sol.pressure))
    warm = solve(g2, sol.pressure)
    t_warm = median_time(lambda: solve(g2, sol.pressure), repeat)

    # Two-level preconditioner: aggregates on square grids over the cell.
    coords = jnp.concatenate([geom.pore_coords, jnp.zeros((2, 2))])
    two_level = {}
    for n_side in (8, 16, 24):
        agg = pr.grid_aggregates(coords, n_side, scene.outer_radius)
        opt = pr.SolverOptions(n_coarse=n_side**2)

        def solve2(gg=g, agg=agg, opt=opt):
            return pr.solve_pressure(conns, gg, cs, throat_mask=tmask, node_mask=node_mask, inlet_rate=Q_PAPER,
                                     aggregates=agg, options=opt)

        t = time.perf_counter()
        s2 = jax.block_until_ready(solve2())
        first2 = time.perf_counter() - t
        t2 = median_time(solve2, repeat)
        two_level[f"{n_side}x{n_side}"] = {
            "cg_iterations": int(s2.iterations), "error": int(s2.error), "solve_ms": round(1e3 * t2, 3),
            "compile_s": round(first2 - t2, 3), "residual_over_q": float(s2.residual) / Q_PAPER,
            "max_rel_diff_vs_jacobi": float(jnp.abs(s2.pressure - sol.pressure).max() / jnp.abs(sol.pressure).max())}

    # scipy reference.
    m = np.asarray(tmask)
    c = np.asarray(conns)[m]
    gg = np.asarray(g)[m]
    n = cs.n_nodes

    def scipy_solve():
        adj = sps.coo_matrix((np.r_[gg, gg], (np.r_[c[:, 0], c[:, 1]], np.r_[c[:, 1], c[:, 0]])), shape=(n, n)).tocsr()
        lap = (sps.diags(np.asarray(adj.sum(1)).ravel()) - adj).tocsc()
        idx = np.flatnonzero(np.asarray(sol.solved))
        b = np.zeros(n)
        b[cs.inlet_node] = Q_PAPER
        return idx, spl.spsolve(lap[idx][:, idx], b[idx])

    idx, x_ref = scipy_solve()
    t_scipy = median_time(scipy_solve, repeat)
    rel = float(np.abs(np.asarray(sol.pressure)[idx] - x_ref).max() / np.abs(x_ref).max())

    grad_fn = jax.jit(jax.grad(lambda gg: solve(gg).pressure[cs.inlet_node]))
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
        "solver": "Jacobi-preconditioned CG, lax.while_loop, matrix-free segment_sum; rtol 1e-12 on ||r||2/||b||2",
        "cg_iterations": int(sol.iterations), "converged": bool(sol.converged), "error": int(sol.error),
        "residual_over_q": float(sol.residual) / Q_PAPER,
        "max_rel_diff_vs_spsolve": rel,
        "solve_ms": round(1e3 * t_solve, 3),
        "first_call_s": round(first, 3), "compile_s": round(first - t_solve, 3),
        "perturbed_1pct": {"cold_iterations": int(cold2.iterations), "warm_iterations": int(warm.iterations),
                           "warm_solve_ms": round(1e3 * t_warm, 3)},
        "two_level": two_level,
        "spsolve_ms": round(1e3 * t_scipy, 3),
        "grad_inlet_pressure_ms": round(1e3 * t_grad, 3), "grad_first_call_s": round(grad_first, 3),
        "components_ms": round(1e3 * t_comp, 3), "components_sweeps": int(comp.iterations),
        "n_components": int(comp.n_components),
        "mark_trapped_ms": round(1e3 * t_trap, 3), "trapped_pores_30pct_random": int((trapped == tr.TRAPPED).sum()),
        "inlet_pressure_gamma_over_d_at_paper_q": float(sol.pressure[cs.inlet_node]) / (13e-3 / scene.mean_diameter),
        "note": ("two-level times are bimodal on this shared 2-core machine (quiet: 45-60 ms at 16x16, "
                 "57-78 ms at 24x24; contended: as recorded); iteration counts are the robust result"),
        "device": jax.default_backend(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
        "jax": jax.__version__, "gpu": "not measured: no GPU was available to this session",
        "repeat": repeat, "command": "python benchmarks/flow_solve.py",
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

"""Benchmark: pore-network rebuild and geometry update at the paper scene.

    python benchmarks/network_rebuild.py                 # writes benchmarks/results/network_rebuild.json
    python benchmarks/network_rebuild.py --figure docs/img/network_cavity.png

Measures, for the paper's cell (R_out 13.25 mm) at φ0 = 0.84 (6480 grains):

* rebuild on the host: the regular triangulation (Qhull on the lifted points) and the
  padded arrays (``triangulate``);
* the same rebuild called from jitted code through ``jax.pure_callback``
  (``triangulate_jax``), so its overhead over the plain host call;
* the geometry update on the fixed topology (jitted ``network_geometry``), single and
  batched (vmap over 4 configurations);
* the trigger check and the remap of the invaded fraction after the grains moved;
* the single-phase inlet pressure at the paper's rate (Hele-Shaw-like law vs duct law),
  in units of γ/d.

The packing is the geometric one of the network tests (random sequential addition and
overlap removal, ``tests/network/net_packings.py``), not a DEM packing: the network cost
depends on the grain count and the positions' randomness only. It is cached in /tmp.
All timings on this machine's CPU: medians of wall time, and for the rebuild and the
geometry update also of process CPU time (all threads), which other users of a shared
machine disturb less. No GPU was available in the session that wrote the committed JSON.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "network"))

from net_packings import open_cavity, random_packing  # noqa: E402
from net_reference import inlet_pressure  # noqa: E402

from jwet.network import (  # noqa: E402
    VISCOSITY_OIL,
    network_geometry,
    network_spec,
    remap_invaded_fraction,
    retriangulation_reasons,
    throat_conductance,
    transfer_plan,
    triangulate,
    triangulate_jax,
)
from jwet.network.regular import regular_triangulation  # noqa: E402
from jwet.network.triangulate import _triangulate_arrays, vertex_arrays  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def median_cpu_time(fn, repeat):
    """Median process CPU time (all threads): less sensitive than wall time to other
    users of a shared machine, which only delay this process."""
    times = []
    for _ in range(repeat):
        t = time.process_time()
        jax.block_until_ready(fn())
        times.append(time.process_time() - t)
    return statistics.median(times)


def paper_packing(phi, seed):
    scene = scene_by_name("paper")
    cache = Path(f"/tmp/jwet_network_bench_paper_{phi}_{seed}.npz")
    if cache.exists():
        z = np.load(cache)
        return scene, z["pos"], z["radii"], float(z["seconds"])
    t = time.perf_counter()
    pos, radii = random_packing(scene, phi, seed)
    secs = time.perf_counter() - t
    np.savez(cache, pos=pos, radii=radii, seconds=secs)
    return scene, pos, radii, secs


def run(repeat):
    scene, pos, radii, pack_s = paper_packing(0.84, 0)
    spec = network_spec(scene, len(radii))
    out = {"scene": "paper", "phi0": 0.84, "n_grains": int(len(radii)), "packing_seconds": round(pack_s, 2),
           "capacities": {"max_pores": spec.max_pores, "max_throats": spec.max_throats,
                          "n_rim_ghosts": spec.n_rim, "max_inlet_throats": spec.max_inlet_throats,
                          "max_outlet_throats": spec.max_outlet_throats}}

    # Host rebuild, and its Qhull part.
    vpos, vrad = vertex_arrays(pos, radii, spec)
    t_qhull = median_time(lambda: regular_triangulation(vpos, vrad**2, scale=spec.rim_radius), repeat)
    t_host = median_time(lambda: _triangulate_arrays(pos, radii, spec), repeat)
    c_host = median_cpu_time(lambda: _triangulate_arrays(pos, radii, spec), repeat)
    topo = triangulate(pos, radii, spec)
    assert int(topo.error) == 0

    # The same through pure_callback inside jit; host and callback calls interleaved so
    # that the load of the (shared) machine hits both alike, overhead = median difference.
    pj, rj = jnp.asarray(pos), jnp.asarray(radii)
    tri_cb = jax.jit(lambda p, r: triangulate_jax(p, r, spec))
    jax.block_until_ready(tri_cb(pj, rj))
    pairs = [(median_time(lambda: _triangulate_arrays(pos, radii, spec), 1), median_time(lambda: tri_cb(pj, rj), 1))
             for _ in range(3 * repeat)]
    t_cb = statistics.median(b for _, b in pairs)
    overhead = statistics.median(b - a for a, b in pairs)

    # Geometry update on the fixed topology.
    t = time.perf_counter()
    geom = jax.block_until_ready(network_geometry(topo, pj, rj, spec))
    t_compile = time.perf_counter() - t
    t_geom = median_time(lambda: network_geometry(topo, pj, rj, spec), 5 * repeat)
    c_geom = median_cpu_time(lambda: network_geometry(topo, pj, rj, spec), 5 * repeat)
    rng = np.random.default_rng(0)
    batch = jnp.asarray(np.stack([pos + rng.normal(0, 1e-6, pos.shape) for _ in range(4)]))
    geom_b = jax.jit(jax.vmap(lambda p: network_geometry(topo, p, rj, spec)))
    jax.block_until_ready(geom_b(batch))
    t_geom_b = median_time(lambda: geom_b(batch), repeat)
    trig = jax.jit(lambda p, g: retriangulation_reasons(topo, g, p, rj, spec))
    jax.block_until_ready(trig(pj, geom))
    t_trig = median_time(lambda: trig(pj, geom), 5 * repeat)

    # Move the grains (15 µm rms, 0.05 d), rebuild and remap an invaded region.
    moved = pos + rng.normal(0, 15e-6 / np.sqrt(2), pos.shape)
    g_old = network_geometry(topo, moved, radii, spec)
    reasons = int(retriangulation_reasons(topo, g_old, moved, radii, spec))
    new = triangulate(moved, radii, spec)
    g_new = network_geometry(new, moved, radii, spec)
    rc = np.sqrt((np.asarray(g_old.pore_coords) ** 2).sum(1))
    s = np.where(np.asarray(topo.pore_mask), np.clip((4e-3 - rc) / 1e-3, 0, 1), 0.0)
    t = time.perf_counter()
    plan = transfer_plan(topo, new, moved, radii, spec)
    t_plan = time.perf_counter() - t
    t = time.perf_counter()
    s_new, _ = remap_invaded_fraction(plan, s, g_old.pore_volume, g_new.pore_volume)
    t_remap = time.perf_counter() - t
    w_old = float((s * np.asarray(g_old.pore_volume)).sum())
    w_new = float((s_new * np.asarray(g_new.pore_volume)).sum())

    # Sum identity at this scale.
    from net_reference import analytic_void_area

    void = analytic_void_area(pos, radii, scene)

    # Single-phase inlet pressure at the paper's rate, in units of γ/d.
    gamma_d = 13e-3 / scene.mean_diameter
    m = np.asarray(topo.throat_mask)
    conns = np.asarray(topo.throat_conns)[m]
    g_hs = np.asarray(throat_conductance(topo, geom, spec, VISCOSITY_OIL))[m]
    p_hs, _ = inlet_pressure(conns, g_hs, spec.max_pores, spec.inlet_node, spec.outlet_node, 4.3e-11)
    w = np.asarray(geom.throat_width)[m]
    length = np.maximum(np.asarray(geom.throat_length)[m], 0.05 * spec.mean_diameter)
    bnd = np.asarray(topo.throat_inlet | topo.throat_outlet)[m]
    we = np.where(bnd, np.minimum(w, spec.gap), np.clip(w, 1e-7, spec.gap))
    g_duct = spec.gap * we**3 / (12 * VISCOSITY_OIL * length) * (1 - 0.63 * we / spec.gap)
    p_duct, _ = inlet_pressure(conns, g_duct, spec.max_pores, spec.inlet_node, spec.outlet_node, 4.3e-11)

    out.update({
        "n_pores": int(topo.n_pores), "n_throats": int(topo.n_throats),
        "n_inlet_throats": int(topo.throat_inlet.sum()), "n_outlet_throats": int(topo.throat_outlet.sum()),
        "rebuild_host_ms": round(1e3 * t_host, 2),
        "rebuild_host_cpu_ms": round(1e3 * c_host, 2),
        "rebuild_qhull_ms": round(1e3 * t_qhull, 2),
        "rebuild_pure_callback_in_jit_ms": round(1e3 * t_cb, 2),
        "pure_callback_overhead_ms": round(1e3 * overhead, 2),
        "geometry_update_ms": round(1e3 * t_geom, 3),
        "geometry_update_cpu_ms": round(1e3 * c_geom, 3),
        "geometry_update_vmap4_ms": round(1e3 * t_geom_b, 3),
        "geometry_compile_s": round(t_compile, 2),
        "trigger_check_ms": round(1e3 * t_trig, 3),
        "remap_after_move": {"displacement_rms_um": 15.0, "trigger_reasons": reasons,
                             "kept_pores": plan.n_kept, "clusters": plan.n_clusters,
                             "transfer_plan_ms": round(1e3 * t_plan, 2), "remap_ms": round(1e3 * t_remap, 2),
                             "invaded_volume_rel_error": abs(w_new - w_old) / w_old},
        "void_area_rel_error": abs(float(geom.pore_area.sum()) - void) / void,
        "single_phase_inlet_pressure": {"rate_m3_s": 4.3e-11, "viscosity_pa_s": VISCOSITY_OIL,
                                        "hele_shaw_gamma_over_d": round(p_hs / gamma_d, 3),
                                        "duct_law_gamma_over_d": round(p_duct / gamma_d, 1)},
        "touching_fraction": float((w[~bnd] <= 0).mean()),
        "device": "cpu", "cpu_count": os.cpu_count(), "platform": platform.platform(),
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
        "jax": jax.__version__,
        "gpu": "not measured: no GPU was available to this session",
        "repeat": repeat,
        "command": "python benchmarks/network_rebuild.py",
    })
    return out


def figure(path):
    """The example picture: a network over grains with a cavity pushed open round the port."""
    import matplotlib

    matplotlib.use("Agg")
    from jwet.network.figures import network_cavity_figure

    scene = scene_by_name("small")
    pos, radii = random_packing(scene, 0.72, seed=3)
    pos = open_cavity(pos, radii, scene, 1.4e-3)
    spec = network_spec(scene, len(radii))
    topo = triangulate(pos, radii, spec)
    geom = network_geometry(topo, pos, radii, spec)
    fig = network_cavity_figure(topo, geom, spec, pos, radii, zoom_radius=2.4e-3,
                                title=f"'small' cell, {len(radii)} grains, φ0 = 0.72, cavity pushed open to 1.4 mm")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print("wrote", path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "network_rebuild.json"))
    ap.add_argument("--figure", default=None, help="write the example PNG here instead of benchmarking")
    args = ap.parse_args()
    if args.figure:
        figure(args.figure)
        return
    res = run(args.repeat)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()

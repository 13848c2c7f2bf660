"""Benchmark: the capillary tables (``jwet.flow.interface.pore_tables``), per pore row and compile.

    python benchmarks/flow_tables.py [--rows 2048] [--repeat 5] [--peer-root /work/main] [--whole]

Network: the paper's cell (R_out 13.25 mm) at φ0 = 0.84, 13 238 pores, on the geometric
packing of benchmarks/flow_solve.py (random sequential addition, seed 0; same /tmp cache).
A pore row is one pore's 8 meniscus sets (κ_t, kind, P_e, P_fill, v_c). Each code version
runs in its own fresh Python process (``PYTHONPATH`` = its checkout): the time of
``jax.jit(pore_tables).lower(...)`` and ``.compile()`` on ``--rows`` pores (the rows of
``refresh_tables``, so the compile is that of a new user's first call), the first call and
the median of ``--repeat`` calls of the compiled table; per row = that median / rows. The
peer is the same function of the checkout ``--peer-root`` (the code before this change,
``main``), run in the same session right after, so the two see the same machine load; the
ratio is quoted. Side by side in one process, interleaved: ``pore_events`` (the threshold
part) of both versions on the same rows. Agreement of the two versions' tables on the
common rows: κ_t, kinds, capacitor volumes (max relative difference, counts above 1e-12
and 1e-6). ``--whole``: also the whole 13 238-pore table with this checkout.

Writes benchmarks/results/flow_tables.json.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
NET_CACHE = Path("/tmp/jwet_flow_tables_paper_net.pkl")


def _x64():
    import jax

    jax.config.update("jax_enable_x64", True)
    return jax


def build_network():
    """The paper-scene FlowNetwork (host numpy leaves), cached in /tmp."""
    if NET_CACHE.exists():
        return
    jax = _x64()
    import numpy as np

    sys.path.insert(0, str(HERE))
    from flow_solve import paper_packing

    from jwet.coupling.rigid_network import rigid_flow_network

    scene, pos, radii = paper_packing()
    net, _ = rigid_flow_network(pos, radii, scene)
    with open(NET_CACHE, "wb") as f:
        pickle.dump(jax.tree.map(np.asarray, net), f)


def child(rows: int, repeat: int, out: str, whole: bool):
    """Runs in a fresh process: times lowering, compile, first call and repeats."""
    t_imp = time.perf_counter()
    jax = _x64()
    import jax.numpy as jnp
    import numpy as np

    from jwet.flow import interface as fi

    try:   # the pore-row helper moved from interface.py to tables.py in the split
        from jwet.flow.tables import _pore_rows
    except ImportError:
        _pore_rows = fi._pore_rows
    import_s = time.perf_counter() - t_imp
    with open(NET_CACHE, "rb") as f:
        net = jax.tree.map(jnp.asarray, pickle.load(f))
    fluid = fi.paper_fluids(46.0, 4.3e-11)
    res = {"jwet_file": fi.__file__, "import_s": import_s, "n_pores_network": int(net.n_pores),
           "load_at_start": os.getloadavg()}
    sizes = [("rows", rows)] + ([("whole", int(net.n_pores))] if whole else [])
    kappas = {}
    for name, n in sizes:
        sub = _pore_rows(net, jnp.arange(n)) if n < net.n_pores else net
        t = time.perf_counter()
        low = fi.pore_tables.lower(sub, fluid)
        t_low = time.perf_counter() - t
        t = time.perf_counter()
        comp = low.compile()
        t_comp = time.perf_counter() - t
        t = time.perf_counter()
        tab = jax.block_until_ready(comp(sub, fluid))
        t_first = time.perf_counter() - t
        times = []
        for _ in range(repeat):
            t = time.perf_counter()
            jax.block_until_ready(comp(sub, fluid))
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        res[name] = {"n_rows": n, "lower_s": t_low, "compile_s": t_comp, "first_call_s": t_first,
                     "load_at_compile": os.getloadavg()[0],
                     "run_s": times, "median_run_s": med, "us_per_row": 1e6 * med / n}
        kappas[name] = tab
    np.savez(out + ".npz", kappa=np.asarray(kappas["rows"].kappa), kind=np.asarray(kappas["rows"].kind),
             capacitor_volume=np.asarray(kappas["rows"].capacitor_volume))
    with open(out, "w") as f:
        json.dump(res, f)


def side_by_side(rows: int, repeat: int, peer_root: str):
    """In this process, interleaved: the threshold part of the table (``pore_events``, the
    9 candidate events of each pore), this checkout's against the peer's, same inputs;
    compile + first call of each, medians of ``repeat`` calls and their ratio, and the
    agreement of the events (max relative difference over finite entries)."""
    import importlib.util

    jax = _x64()
    import jax.numpy as jnp
    import numpy as np

    from jwet.flow import capillary as cap

    spec = importlib.util.spec_from_file_location("peer_capillary", Path(peer_root) / "jwet/flow/capillary.py")
    peer_cap = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer_cap)
    with open(NET_CACHE, "rb") as f:
        net = pickle.load(f)
    inv = net.invasion
    cen, rad = jnp.asarray(inv.centres[:rows]), jnp.asarray(inv.radii[:rows])
    closed = np.asarray(inv.closed[:rows])
    use = jnp.asarray(np.asarray(inv.pore_mask[:rows]) & ~closed.all(1))
    theta = jnp.float64(46.0)
    new = jax.jit(lambda c, r, t, u: jnp.stack(cap.pore_events(c, r, t, u)))
    old = jax.jit(lambda c, r, t, u: jnp.stack(peer_cap.pore_events(c, r, t, u)))
    out = {}
    t = time.perf_counter()
    k_new = np.asarray(new(cen, rad, theta, use))
    out["this_compile_and_first_s"] = time.perf_counter() - t
    t = time.perf_counter()
    k_old = np.asarray(old(cen, rad, theta, use))
    out["peer_compile_and_first_s"] = time.perf_counter() - t
    tn, to = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(new(cen, rad, theta, use))
        tn.append(time.perf_counter() - t)
        t = time.perf_counter()
        jax.block_until_ready(old(cen, rad, theta, use))
        to.append(time.perf_counter() - t)
    fin = np.isfinite(k_new) & np.isfinite(k_old)
    rel = np.abs(k_new - k_old)[fin] / np.abs(k_old[fin])
    out.update({"n_rows": rows, "this_run_s": tn, "peer_run_s": to,
                "this_us_per_row": 1e6 * statistics.median(tn) / rows,
                "peer_us_per_row": 1e6 * statistics.median(to) / rows,
                "ratio_peer_over_this": statistics.median(to) / statistics.median(tn),
                "events_max_rel_diff": float(rel.max()) if rel.size else 0.0,
                "events_n_rel_above_1e-12": int(np.sum(rel > 1e-12)),
                "events_n_finiteness_differs": int(np.sum(np.isfinite(k_new) != np.isfinite(k_old)))})
    return out


def agreement(a, b):
    """This checkout's table rows against the peer's: κ_t, kinds and capacitor volumes."""
    import numpy as np

    ka, kb = a["kappa"], b["kappa"]
    fin = np.isfinite(ka) & np.isfinite(kb)
    rel_k = np.abs(ka - kb)[fin] / np.maximum(np.abs(kb[fin]), 1e-300)
    va, vb = a["capacitor_volume"], b["capacitor_volume"]
    nz = vb != 0
    rel_v = np.abs(va - vb)[nz] / np.abs(vb[nz])
    return {"n_entries": int(ka.size),
            "kappa_max_rel_diff_finite": float(rel_k.max()) if rel_k.size else 0.0,
            "kappa_n_rel_above_1e-12": int(np.sum(rel_k > 1e-12)),
            "kappa_n_rel_above_1e-6": int(np.sum(rel_k > 1e-6)),
            "kappa_n_finiteness_differs": int(np.sum(np.isfinite(ka) != np.isfinite(kb))),
            "kind_n_differs": int(np.sum(a["kind"] != b["kind"])),
            "vc_max_rel_diff": float(rel_v.max()) if rel_v.size else 0.0,
            "vc_n_rel_above_1e-12": int(np.sum(rel_v > 1e-12)),
            "vc_n_rel_above_1e-6": int(np.sum(rel_v > 1e-6)),
            "vc_n_zero_differs": int(np.sum((va == 0) != (vb == 0)))}


def run_child(root: str, rows: int, repeat: int, tag: str, whole: bool):
    out = f"/tmp/jwet_flow_tables_{tag}_{os.getpid()}.json"
    env = {**os.environ, "PYTHONPATH": root}
    t = time.perf_counter()
    subprocess.run([sys.executable, __file__, "--child", out, "--rows", str(rows), "--repeat", str(repeat)]
                   + (["--whole"] if whole else []), env=env, check=True)
    wall = time.perf_counter() - t
    with open(out) as f:
        res = json.load(f)
    res["process_wall_s"] = wall
    res["root"] = root
    import numpy as np

    return res, dict(np.load(out + ".npz"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--peer-root", default="/work/main")
    ap.add_argument("--child", default=None)
    ap.add_argument("--whole", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results" / "flow_tables.json"))
    args = ap.parse_args()
    if args.child:
        child(args.rows, args.repeat, args.child, args.whole)
        return
    import numpy as np

    t0 = time.perf_counter()
    build_network()
    load = os.getloadavg()
    sbs = side_by_side(args.rows, args.repeat, args.peer_root)
    this, k_this = run_child(str(ROOT), args.rows, args.repeat, "this", args.whole)
    peer, k_peer = run_child(args.peer_root, args.rows, args.repeat, "peer", False)
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    peer_git = subprocess.run(["git", "-C", args.peer_root, "rev-parse", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
    import jax

    res = {
        "benchmark": "flow_tables", "command": " ".join(sys.argv), "commit": git, "peer_commit": peer_git,
        "device": f"cpu ({platform.processor() or platform.machine()}), {os.cpu_count()} cores visible",
        "dtype": "float64", "jax": jax.__version__, "scene": "paper", "phi0": 0.84,
        "theta_deg": 46.0, "load_before": load, "load_after": os.getloadavg(),
        "threshold_side_by_side": sbs, "this": this, "peer": peer,
        "ratio_us_per_row_peer_over_this": peer["rows"]["us_per_row"] / this["rows"]["us_per_row"],
        "ratio_compile_peer_over_this": peer["rows"]["compile_s"] / this["rows"]["compile_s"],
        "table_agreement_this_vs_peer": agreement(k_this, k_peer),
        "wall_s": time.perf_counter() - t0,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print("side by side", json.dumps(sbs, indent=1))
    print(json.dumps({k: res[k] for k in ("ratio_us_per_row_peer_over_this", "ratio_compile_peer_over_this",
                                          "table_agreement_this_vs_peer")}, indent=1))
    print("this", this["rows"]["us_per_row"], "us/row, compile", this["rows"]["compile_s"], "s")
    print("peer", peer["rows"]["us_per_row"], "us/row, compile", peer["rows"]["compile_s"], "s")


if __name__ == "__main__":
    main()

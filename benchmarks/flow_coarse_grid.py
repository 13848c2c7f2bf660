"""Linear-solver options of the moving-capacitor flow, side by side on a coupled run's state.

From a jwet checkpoint (default: the small-scene 46° state of tests/data; the paper scene
with ``--checkpoint``), the flow advances ``--invasions`` pores (``flow_chunk``, the
coupling's rule) with each solver configuration:

* ``scatter-jacobi``: Jacobi CG, L applied by a scatter over the throats (the earlier default);
* ``gathered-jacobi``: the same CG, L applied from the per-node slot table (max_degree 5);
* ``gathered-grid-n``: plus the two-level preconditioner on an n × n grid (n = 0 auto).

Each configuration runs twice (the first call includes compilation); the second is timed.
Reported: run time, its ratio to ``scatter-jacobi`` (the machine is shared: ratios are the
result), pressure solves, and the largest difference of the event times and of the final
front volumes from ``scatter-jacobi`` (the options change the path to the pressures, not
the physics).

    python benchmarks/flow_coarse_grid.py [--checkpoint PATH] [--invasions 3] [--grids 0,4,8,16]

Writes benchmarks/results/flow_coarse_grid_<scene>.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np

from jwet import io
from jwet.flow import interface as fi

HERE = Path(__file__).parent
DEFAULT_CHECKPOINT = HERE.parent / "tests" / "data" / "small_46deg_step72_checkpoint.h5"


def configurations(flow: fi.FlowOptions, grids):
    solver = flow.solver
    yield "scatter-jacobi", dataclasses.replace(flow, coarse_grid=0,
                                                solver=dataclasses.replace(solver, max_degree=0))
    gathered = dataclasses.replace(solver, max_degree=5)
    yield "gathered-jacobi", dataclasses.replace(flow, coarse_grid=0, solver=gathered)
    for n in grids:
        yield f"gathered-grid-{n if n else 'auto'}", dataclasses.replace(flow, coarse_grid=n if n else -1,
                                                                          solver=gathered)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--invasions", type=int, default=3)
    ap.add_argument("--grids", default="0,4,8,16", help="coarse grids n (0: the automatic rule)")
    args = ap.parse_args()
    c, packing, fluid, material, options = io.load_checkpoint(args.checkpoint)
    p = c.net.n_pores
    grids = [int(g) for g in args.grids.split(",") if g != ""]
    res = {"checkpoint": Path(args.checkpoint).name, "scene": packing.scene.name, "n_grains": packing.n_grains,
           "n_pores_padded": p, "theta_deg": float(fluid.contact_angle), "coupling_step": c.step,
           "invasions": args.invasions, "automatic_coarse_grid": fi.coarse_grid_for(p),
           "dtype": str(c.flow.front_volume.dtype), "platform": platform.platform(), "cpu_count": os.cpu_count(),
           "jax": jax.__version__, "device": str(jax.devices()[0]), "configurations": {},
           "command": "python benchmarks/flow_coarse_grid.py " + " ".join(
               f"--{k} {v}" for k, v in vars(args).items())}
    ref = None
    for name, flow in configurations(options.flow, grids):
        def run():
            out = fi.flow_chunk(c.net, c.tables, c.fluid, c.flow, n_steps=options.max_flow_steps,
                                event_capacity=c.event_capacity, options=flow,
                                max_invaded=c.flow.n_invaded + args.invasions)
            return jax.block_until_ready(out)

        t0 = time.perf_counter()
        run()
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        st, rec = run()
        wall = time.perf_counter() - t0
        n, e = int(rec.n_records), int(rec.n_events)
        ev_t = np.asarray(rec.event_time)[:e]
        row = {"first_call_s": round(first, 3), "compile_s": round(first - wall, 3), "run_s": round(wall, 3),
               "flow_steps": n, "solves": int(np.sum(np.asarray(rec.solves)[:n])), "status": int(st.status),
               "error": int(st.error), "n_invaded": int(st.n_invaded),
               "volume_error": float(st.volume_error())}
        if ref is None:
            ref = (ev_t, np.asarray(st.front_volume), wall)
        else:
            same = len(ev_t) == len(ref[0])
            row["same_event_count"] = same
            if same:
                row["max_rel_event_time_diff"] = float(np.max(np.abs(ev_t - ref[0]) / np.abs(ref[0])))
            vol = np.asarray(c.net.pore_volume)
            row["max_front_volume_diff_over_pore_volume"] = float(
                np.max(np.abs(np.asarray(st.front_volume) - ref[1]) / np.where(vol > 0, vol, 1.0)))
        row["speedup_vs_scatter_jacobi"] = round(ref[2] / wall, 3)
        res["configurations"][name] = row
        print(name, json.dumps(row), flush=True)
    out = HERE / "results" / f"flow_coarse_grid_{packing.scene.name}.json"
    out.write_text(json.dumps(res, indent=2))
    print("wrote", out)


if __name__ == "__main__":
    main()

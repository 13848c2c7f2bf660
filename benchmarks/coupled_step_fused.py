"""Per-step wall time of the coupled step: one jitted function (``fused=True``) against the
host-driven pieces (``fused=False``), side by side in one process on one packing.

Both paths start from the same state and run the same coupling steps; the first step of
each (compilation) is timed apart. The paths must agree (same invasions, P_inj to 1e-9
relative: the fused program sums in another order), and the script checks that they do.

    python benchmarks/coupled_step_fused.py --scene tiny --steps 20 --batch 1 4

Writes benchmarks/results/coupled_step_fused.json (device, dtype, sizes, compile and run
time per path, the ratio host/fused, load average).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)


def _run(system, states, options, fused: bool, n_steps: int):
    from jwet.coupling.step import coupled_step

    room, walls, p_inj = None, [], []
    for _ in range(n_steps):
        t = time.perf_counter()
        steps, room = coupled_step(system, states, options, room, fused=fused)
        jax.block_until_ready([s.state for s in steps])
        walls.append(time.perf_counter() - t)
        states = [s.state for s in steps]
        p_inj.append([float(s.state.flow.inlet_pressure) for s in steps])
        if any(int(s.state.status) != 0 for s in steps):
            break
    return walls, np.array(p_inj), states


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="tiny")
    ap.add_argument("--phi0", type=float, default=0.84)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "coupled_step_fused.json"))
    args = ap.parse_args(argv)

    from jwet.coupling import simulate as sim
    from jwet.flow import driver
    from jwet.flow import interface as fi
    from jwet.grains.packing import pack
    from jwet.scene import scene_by_name

    scene = scene_by_name(args.scene)
    pk = pack(scene, args.phi0, seed=7)
    q = fi.rate_for_capillary_number(0.5, scene)
    options = sim.CouplingOptions(max_relax_steps=1000)
    rows = []
    for b in args.batch:
        thetas = np.linspace(140.0, 100.0, b) if b > 1 else [140.0]
        members = sim.init_shared(pk, driver.stack_fluids([fi.paper_fluids(float(t), q) for t in thetas]),
                                  options=options)
        system, states = members[0].system, [m.state for m in members]
        row = {"batch": b, "n_grains": pk.n_grains, "n_pores": int(states[0].net.n_pores)}
        out = {}
        for fused in (False, True):
            walls, p, _ = _run(system, states, options, fused, args.steps)
            out[fused] = p
            key = "fused" if fused else "host"
            row[key] = {"compile_and_first_step_s": walls[0], "steps_timed": len(walls) - 1,
                        "run_s_per_step": float(np.mean(walls[1:])), "median_s_per_step": float(np.median(walls[1:]))}
        n = min(len(out[True]), len(out[False]))
        rel = float(np.max(np.abs(out[True][:n] - out[False][:n]) / np.abs(out[False][:n])))
        assert rel < 1e-9, f"the fused step departs from the host path: P_inj {rel:.3g} relative"
        row["p_inj_max_rel_diff"] = rel
        row["host_over_fused"] = row["host"]["median_s_per_step"] / row["fused"]["median_s_per_step"]
        rows.append(row)
        print(json.dumps(row))
    doc = {"benchmark": "coupled_step_fused", "device": str(jax.devices()[0]), "platform": platform.platform(),
           "dtype": "float64", "scene": args.scene, "phi0": args.phi0, "steps": args.steps,
           "options": {"max_relax_steps": options.max_relax_steps}, "load_average": os.getloadavg(), "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Sweep throughput: member-runs per hour of ``jwet.sweep`` in batches of 1, 4, 16 against
the same members run one by one in a Python loop of :func:`jwet.coupling.simulate.simulate`.

Each member is one coupled run of a fixed number of coupling steps (``--steps``; the
members do not break through that soon on these packings: checked, a member that stops
early is reported) on one packing of the scene (φ0 0.84, seed 7), θ spread over
100°–160°, the paper's material and Ca* = 0.5. For each batch size B:

* ``sweep``: :func:`jwet.sweep.run.sweep` of B members with ``batch_size = B`` (one batched
  call; the sweep file written), first a 1-step warm-up sweep of the same members (it
  compiles every shape; ``compile_s`` = its time − one step of the timed sweep), then the
  timed sweep of ``--steps`` steps;
* ``loop``: the same B members through ``simulate`` one after the other, after a 1-step
  warm-up member (``compile_s`` likewise).

Member-runs per hour = B / run time × 3600; ``batch_efficiency`` = loop time / sweep time
for the same B members (> 1: the batch is faster). Side by side in one process, so the ratio
holds under load (the load average is recorded). JSON in benchmarks/results/sweep_throughput.json::

    python benchmarks/sweep_throughput.py [--scenes tiny small] [--batches 1 4 16] [--steps 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path


def _load():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def bench_scene(scene_name: str, batches, steps: int, log, on_row=None) -> dict:
    import jax
    import numpy as np

    from jwet.coupling import simulate as sim
    from jwet.flow import interface as fi
    from jwet.grains import dynamics as dyn
    from jwet.grains.packing import pack
    from jwet.params import GrainMaterial
    from jwet.scene import scene_by_name
    from jwet.sweep.grid import SweepGrid
    from jwet.sweep.run import packing_path, sweep
    from jwet import io

    scene = scene_by_name(scene_name)
    t = time.perf_counter()
    pk = pack(scene, 0.84, seed=7)
    pack_s = time.perf_counter() - t
    dt = dyn.default_time_step(pk.grains(), GrainMaterial().as_arrays())
    log(f"{scene_name}: {pk.n_grains} grains, packed in {pack_s:.0f} s, dt {dt:.3g} s")
    q = fi.rate_for_capillary_number(0.5, scene)
    options = sim.CouplingOptions(max_coupling_steps=steps, time_step=dt)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for b in batches:
            thetas = tuple(float(x) for x in np.round(np.linspace(100.0, 160.0, b), 6)) if b > 1 else (120.0,)
            grid = SweepGrid(scene=scene, ca=0.5, contact_angle=thetas, phi0=(0.84,), seed=(7,), batch_size=b,
                             options={"max_coupling_steps": steps, "time_step": dt})
            warm_grid = SweepGrid(scene=scene, ca=0.5, contact_angle=thetas, phi0=(0.84,), seed=(7,), batch_size=b,
                                  options={"max_coupling_steps": 1, "time_step": dt})
            walls = []
            for rep, g in enumerate((warm_grid, grid)):     # a 1-step warm-up (compiles), then the timed sweep
                out = Path(tmp) / f"{scene_name}_b{b}_{rep}"
                for spec in g.members():
                    p = packing_path(out, spec)
                    if not p.exists():
                        io.save_packing(p, pk)
                t = time.perf_counter()
                outcome = sweep(g, out)
                walls.append(time.perf_counter() - t)
            statuses = [int(s) for s in outcome.status]
            # the loop: a 1-step warm-up member (compiles), then the B members one by one
            t = time.perf_counter()
            sim.simulate(pk, fi.paper_fluids(130.0, q), None, dataclasses.replace(options, max_coupling_steps=1))
            warm_s = time.perf_counter() - t
            t = time.perf_counter()
            loop_steps = []
            for th in thetas:
                r = sim.simulate(pk, fi.paper_fluids(th, q), None, options)
                loop_steps.append(int(r.time.size))
            loop_s = time.perf_counter() - t
            per_step_sweep = walls[1] / steps
            per_step_loop = loop_s / (b * steps)
            row = {"batch_size": b, "members": b, "coupling_steps_per_member": steps,
                   "sweep_warmup_1step_s": walls[0], "sweep_run_s": walls[1],
                   "sweep_compile_s": max(walls[0] - per_step_sweep, 0.0),
                   "loop_warmup_1step_s": warm_s, "loop_run_s": loop_s,
                   "loop_compile_s": max(warm_s - per_step_loop, 0.0),
                   "sweep_member_runs_per_hour": b / walls[1] * 3600.0,
                   "loop_member_runs_per_hour": b / loop_s * 3600.0,
                   "batch_efficiency": loop_s / walls[1],
                   "member_statuses": statuses, "sweep_steps_done": [int(s) for s in outcome.steps_done],
                   "loop_steps_done": loop_steps, "load_avg_after": _load()}
            rows.append(row)
            if on_row is not None:
                on_row(rows)
            log(f"  B={b:3d}: sweep {walls[1]:7.1f} s run (+{row['sweep_compile_s']:.0f} s compile), loop "
                f"{loop_s:7.1f} s -> {row['sweep_member_runs_per_hour']:8.0f} vs {row['loop_member_runs_per_hour']:8.0f} "
                f"member-runs/h, efficiency {row['batch_efficiency']:.2f}, load {_load()}")
    return {"scene": scene_name, "n_grains": pk.n_grains, "phi0": 0.84, "seed": 7, "pack_s": pack_s,
            "time_step_s": dt, "device": str(jax.devices()[0]), "platform": jax.default_backend(),
            "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["tiny"])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 4, 16])
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "sweep_throughput.json"))
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    t0 = time.perf_counter()
    log = lambda s: print(s, flush=True)  # noqa: E731
    result = {"benchmark": "sweep_throughput", "command": " ".join([sys.executable] + sys.argv),
              "dtype": str(np.asarray(jax.numpy.zeros(1)).dtype), "device": str(jax.devices()[0]),
              "device_count": jax.device_count(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
              "jax": jax.__version__, "load_avg_start": _load(),
              "notes": "side by side in one process; efficiency = loop time / batched sweep time for the same members",
              "scenes": []}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)

    def write(partial_rows=None, name=None):       # after every row: a run cut short keeps what it measured
        doc = dict(result)
        if partial_rows is not None:
            doc["scenes"] = result["scenes"] + [{"scene": name, "rows": partial_rows, "partial": True}]
        doc["wall_s"] = time.perf_counter() - t0
        doc["load_avg_end"] = _load()
        Path(args.out).write_text(json.dumps(doc, indent=1))

    for name in args.scenes:
        result["scenes"].append(bench_scene(name, args.batches, args.steps, log,
                                            on_row=lambda rows, name=name: write(rows, name)))
        write()
    log(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Where the time of one DEM step goes: the XLA CPU thunks of ``run_scan``, per step.

Runs ``dynamics.run_scan`` on the packings of benchmarks/dem_throughput.py (same
scenes, φ0 = 0.84) under ``jax.profiler.trace`` and reads the trace back with
``jax.profiler.ProfileData``: every XLA thunk (a fusion, a reduction, a conditional) is
one event per step. The time of a thunk is the median of its events times the number
per step: on a shared machine a thread that loses its core inflates a few events, the
median does not see them. The sum over the thunks is the step without the loop's own
overhead; the top thunks are named with the HLO op they compute (the fused law, the
gather of the partners, the history output, the neighbour-list check).

    python benchmarks/dem_step_profile.py [--sizes medium paper] [--steps 200] [--top 12]

Same threading as dem_throughput.py (one core, single-threaded XLA). Writes
benchmarks/results/dem_step_profile.json (float64).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def _pin():
    """One core, single-threaded XLA (as dem_throughput.py), before jax is imported."""
    args = sys.argv[1:]
    cpu = int(args[args.index("--cpu") + 1]) if "--cpu" in args else 0
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
    return cpu


PINNED_CPU = _pin() if __name__ == "__main__" else None
sys.path.insert(0, str(Path(__file__).resolve().parent))
import dem_throughput as bt  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.profiler import ProfileData  # noqa: E402

from jwet.grains import dynamics as dyn  # noqa: E402
from jwet.grains.state import Grains  # noqa: E402
from jwet.params import GrainMaterial  # noqa: E402

RESULT = bt.ROOT / "benchmarks" / "results" / "dem_step_profile.json"


def _thunk_of(hlo: str, name: str) -> str:
    """The op_name metadata of the HLO instruction ``name`` (what the thunk computes)."""
    key = f"%{name} = "
    at = hlo.find(key)
    if at < 0:
        return ""
    line = hlo[at:hlo.find("\n", at)]
    meta = line.find('op_name="')
    return line[meta + 9:line.find('"', meta + 9)] if meta >= 0 else ""


def profile(name, steps, top, lattice):
    scene, pos, radii, how = bt.get_packing(name, lattice)
    dtype = jnp.float64
    mat = GrainMaterial().as_arrays(dtype)
    n = radii.size
    grains = Grains(jnp.asarray(radii, dtype), jnp.ones(n, bool))
    dem = dyn.dem_for_scene(scene, n, n_parked=0)
    dt = dyn.default_time_step(grains, GrainMaterial())
    state = dyn.init_state(dem, jnp.asarray(pos, dtype), grains, mat)
    if how.startswith("jittered"):
        state = dyn.run(dem, state, grains, mat, dt, 300)
    dta = jnp.asarray(dt, dtype)
    fn = jax.jit(lambda s: dyn.run_scan(dem, s, grains, mat, dta, steps).position)
    jax.block_until_ready(fn(state))
    hlo = fn.lower(state).compile().as_text()
    if os.environ.get("JWET_HLO_DUMP"):
        Path(os.environ["JWET_HLO_DUMP"]).write_text(hlo)
    c0 = time.process_time()
    jax.block_until_ready(fn(state))
    cpu = time.process_time() - c0
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp):
            jax.block_until_ready(fn(state))
        files = sorted(Path(tmp).rglob("*.xplane.pb"))
        data = ProfileData.from_file(str(files[-1]))
    durations = collections.defaultdict(list)
    for plane in data.planes:
        for line in plane.lines:
            if "XLA" not in line.name:
                continue
            for ev in line.events:
                durations[ev.name].append(ev.duration_ns)
    rows = []
    for k, v in durations.items():
        if len(v) < steps or k.startswith(("while", "ThunkExecutor")):
            continue
        rows.append(dict(thunk=k, us_per_step=float(np.median(v)) * len(v) / steps / 1e3,
                         per_step=len(v) / steps, op=_thunk_of(hlo, k)))
    rows.sort(key=lambda r: -r["us_per_step"])
    total = sum(r["us_per_step"] for r in rows)
    print(f"{name}: {n} grains, M = {state.neighbors.idx.shape[1]}: {total:.0f} us/step in {len(rows)} thunks "
          f"(CPU time of an unprofiled run: {cpu / steps * 1e6:.0f} us/step)", flush=True)
    for r in rows[:top]:
        print(f"  {r['us_per_step']:8.1f} us  {r['thunk']:32s} {r['op'][-70:]}", flush=True)
    return dict(scene=name, n_grains=int(n), packing=how, neighbor_capacity=int(state.neighbors.idx.shape[1]),
                n_steps=steps, dtype="float64", cpu_us_per_step_unprofiled=cpu / steps * 1e6,
                thunk_sum_us_per_step=total, n_thunks=len(rows), top=rows[:top])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["medium", "paper"])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--lattice", nargs="*", default=["paper"])
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument("--out", default=str(RESULT))
    args = ap.parse_args(argv)
    load = os.getloadavg()
    results = [profile(name, args.steps, args.top, args.lattice) for name in args.sizes]
    doc = dict(benchmark="dem_step_profile", description=__doc__.split("\n\n")[0],
               date=time.strftime("%Y-%m-%d %H:%M:%S %Z"), device=str(jax.devices()[0]),
               jax_version=jax.__version__, threads=f"pinned to core {PINNED_CPU}; XLA single-threaded",
               load_average_before=load, load_average_after=os.getloadavg(),
               command="python benchmarks/dem_step_profile.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               results=results)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Cost of the coupled model at the paper scene: a few coupling steps, timed piece by piece.

A paper-scene run to breakthrough takes hours on a 2-core CPU, so this script times
``--steps`` coupling steps of one (θ, φ0) run on the paper's packing (6480 grains at
φ0 = 0.84) and extrapolates to breakthrough with the number of invasions the rigid
quasi-static run of the same packing needs (``flow_events.json``: 1615 at 140°; one coupling
step invades one pore).

    python benchmarks/paper_coupled.py [--theta 120] [--steps 6]

Writes benchmarks/results/paper_coupled.json: device, dtype, sizes, the set-up time
(packing load, triangulation, full capillary tables: compilation included), the first step
(compilations) apart from the later ones, and per piece the mean wall time of the later
steps (``MemberStep.times`` of :func:`jwet.coupling.step.coupled_step`: ``step``, the fused
device step; ``geometry``, ``retriangulation``, ``tables`` where the host followed a
re-triangulation; ``flow``, ``forces``, ``relax`` on the host path).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jwet.coupling import simulate as sim  # noqa: E402
from jwet.flow import interface as fi  # noqa: E402
from jwet.grains.packing import pack  # noqa: E402
from jwet.io import load_packing, save_packing  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

HERE = Path(__file__).parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--theta", type=float, default=120.0)
    ap.add_argument("--phi0", type=float, default=0.84)
    ap.add_argument("--steps", type=int, default=6)
    args = ap.parse_args(argv)
    path = HERE / ".cache" / f"packing_paper_{args.phi0}.h5"
    t0 = time.perf_counter()
    if path.exists():
        pk = load_packing(path)
    else:
        pk = pack(scene_by_name("paper"), args.phi0, seed=0)
        save_packing(path, pk)
    t_pack = time.perf_counter() - t0
    fluid = fi.paper_fluids(args.theta, fi.rate_for_capillary_number(0.5, pk.scene))
    options = sim.CouplingOptions()
    t0 = time.perf_counter()
    c = sim.init_coupled(pk, fluid, options=options)
    t_init = time.perf_counter() - t0
    per_step, room = [], None
    for k in range(args.steps):
        t0 = time.perf_counter()
        (s,), room = sim.coupled_step(c.system, [c.state], options, room)
        jax.block_until_ready(s.state)
        wall = time.perf_counter() - t0
        if s.error is not None:
            raise s.error
        c, rec, split = sim.Coupled(c.system, s.state), s.record, dict(s.times)
        per_step.append(dict(wall_s=wall, relax_steps=c.relax_steps, n_invaded=int(c.flow.n_invaded),
                             breakpoints=int(rec.n_records), retriangulated=c.retriangulations, split_s=split))
        print(f"step {k + 1}: {wall:.1f} s", {n: round(v, 2) for n, v in split.items()}, flush=True)
        if int(c.flow.status) != fi.RUNNING:
            break
    later = per_step[1:] or per_step
    mean_wall = float(np.mean([s["wall_s"] for s in later]))
    names = sorted({n for s in later for n in s["split_s"]})
    ref = json.loads((HERE / "results" / "flow_events.json").read_text())
    invasions = int(ref["jwet_invasions"])
    doc = dict(benchmark="paper_coupled", date=time.strftime("%Y-%m-%d %H:%M:%S"), device=str(jax.devices()[0]),
               platform=platform.platform(), cpu_count=os.cpu_count(), jax=jax.__version__, dtype="float64",
               scene="paper", phi0=args.phi0, theta_deg=args.theta, n_grains=pk.n_grains,
               n_pores=int(c.net.n_pores), packing_s=t_pack, setup_s=t_init, first_step_s=per_step[0]["wall_s"],
               later_step_mean_s=mean_wall,
               later_step_split_mean_s={n: float(np.mean([s["split_s"].get(n, 0.0) for s in later])) for n in names},
               steps=per_step, invasions_to_breakthrough_rigid=invasions,
               extrapolated_breakthrough_h=(t_init + per_step[0]["wall_s"] + mean_wall * (invasions - 1)) / 3600.0,
               note="one coupling step invades one pore; the extrapolation uses the rigid quasi-static count")
    out = HERE / "results" / "paper_coupled.json"
    out.write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: v for k, v in doc.items() if k != "steps"}, indent=1))


if __name__ == "__main__":
    main()

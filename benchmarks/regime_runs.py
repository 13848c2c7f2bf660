"""One coupled run per invasion regime, classified automatically.

The (θ, φ0) pairs where the paper puts each regime (Meng et al. 2020, Fig. 1): I drainage in
a loose pack (140°, 0.68), II weak wetting (100°, 0.77), III a dense pack (120°, 0.84),
IV strong imbibition in a loose pack (46°, 0.68); the paper's Ca* = 0.5, seed 7 packings.

    python benchmarks/regime_runs.py [--scene tiny] [--cases I II III IV]

Writes benchmarks/results/regimes/<scene>.json (label, reasons, evidence, wall time and its
split over the coupling pieces per case) and, per case, morphology_<scene>_<case>.png and
signals_<scene>_<case>.png; HDF5 records in benchmarks/.cache/.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jwet.analysis.regimes import REGIMES, classify  # noqa: E402
from jwet.coupling import simulate as sim  # noqa: E402
from jwet.flow import interface as fi  # noqa: E402
from jwet.grains.packing import pack  # noqa: E402
from jwet.io import load_packing, save_packing, save_simulation  # noqa: E402
from jwet.plot import plot_invasion_pattern, plot_run_signals  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

HERE = Path(__file__).parent
CASES = {"I": (140.0, 0.68), "II": (100.0, 0.77), "III": (120.0, 0.84), "IV": (46.0, 0.68)}


def packing(scene_name, phi0, seed=7):
    path = HERE / ".cache" / f"packing_{scene_name}_{phi0}_seed{seed}.h5"
    if path.exists():
        return load_packing(path)
    pk = pack(scene_by_name(scene_name), phi0, seed=seed)
    save_packing(path, pk)
    return pk


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="tiny")
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    args = ap.parse_args(argv)
    out_dir = HERE / "results" / "regimes"
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{args.scene}.json"
    doc = json.loads(json_path.read_text()) if json_path.exists() else {}
    doc.update(benchmark="regime_runs", date=time.strftime("%Y-%m-%d %H:%M:%S"), device=str(jax.devices()[0]),
               platform=platform.platform(), cpu_count=os.cpu_count(), dtype="float64", scene=args.scene)
    doc.setdefault("cases", {})
    for case in args.cases:
        theta, phi0 = CASES[case]
        pk = packing(args.scene, phi0)
        fluid = fi.paper_fluids(theta, fi.rate_for_capillary_number(0.5, pk.scene))
        t0 = time.perf_counter()

        def progress(c, case=case, t0=t0):
            if c.step % 20 == 0:
                print(f"  {case}: step {c.step} invaded {int(c.flow.n_invaded)} "
                      f"P* {float(c.flow.inlet_pressure) / (13e-3 / pk.scene.mean_diameter):.2f} "
                      f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

        res = sim.simulate(pk, fluid, progress=progress)
        wall = time.perf_counter() - t0
        ev = sim.regime_evidence(res, pk)
        label, reasons = classify(ev, sim.regime_thresholds(res, pk.scene))
        gd = 13e-3 / pk.scene.mean_diameter
        c = res.final
        doc["cases"][case] = dict(
            theta=theta, phi0=phi0, n_grains=pk.n_grains, label=label, expected=case, regime_name=REGIMES[label],
            reasons=reasons, evidence=dataclasses.asdict(ev), status=res.status, coupling_steps=c.step,
            invaded=int(c.flow.n_invaded), breakthrough_time_s=float(c.flow.time),
            volume_error_max=float(np.max(np.abs(res.volume_error))), retriangulations=c.retriangulations,
            phi_outside_start_end=[float(res.phi_outside[0]), float(res.phi_outside[-1])],
            phi_invaded_end=float(res.phi_invaded[-1]),
            p_star_first_last=[float(res.inlet_pressure[0] / gd), float(res.inlet_pressure[-1] / gd)],
            wall_s=wall, timings_s=c.timings)
        print(json.dumps({case: doc["cases"][case]}, default=float), flush=True)
        title = f"{args.scene}: θ = {theta:g}°, φ0 = {phi0}: classified {label} ({REGIMES[label]}), expected {case}"
        plot_invasion_pattern(np.asarray(c.grain_state.position), np.asarray(c.grains.radius), pk.scene,
                              c.net.invasion.centres, c.flow.pore_state, title=title,
                              path=out_dir / f"morphology_{args.scene}_{case}.png")
        plot_run_signals(res, pressure_scale=gd, phi0=phi0, title=title,
                         path=out_dir / f"signals_{args.scene}_{case}.png")
        plt.close("all")
        save_simulation(HERE / ".cache" / f"run_{args.scene}_{case}.h5", res, pk, info=doc["cases"][case])
        json_path.write_text(json.dumps(doc, indent=1, default=float))


if __name__ == "__main__":
    main()

"""One coupled run per invasion regime, classified automatically.

The (θ, φ0) pairs where the paper puts each regime (Meng et al. 2020, Fig. 1): I drainage in
a loose pack (140°, 0.68), II weak wetting (90°, 0.77; at 60° and 80° the small scene runs
under suction), III a dense pack (120°, 0.84),
IV strong imbibition in a loose pack (46°, 0.68); the paper's Ca* = 0.5, seed 7 packings.

    python benchmarks/regime_runs.py [--scene tiny] [--cases I II III IV I@0.77] [--batch]

``--batch`` runs the cases as the members of one padded batch (:func:`jwet.coupling.
simulate.simulate_batch` over their packings: one vmapped flow advance and one batched
relaxation per coupling step for all members). Case I@0.77 is the paper's drainage trend at
φ0 = 0.77 (convex P_inj, cavity expansion then fracturing).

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
from jwet.flow.driver import stack_fluids  # noqa: E402
from jwet.grains.packing import pack  # noqa: E402
from jwet.io import load_packing, save_packing, save_simulation  # noqa: E402
from jwet.plot import plot_invasion_pattern, plot_run_signals  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

HERE = Path(__file__).parent
CASES = {"I": (140.0, 0.68), "II": (90.0, 0.77), "III": (120.0, 0.84), "IV": (46.0, 0.68),
         "I@0.77": (140.0, 0.77)}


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
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--batch", action="store_true", help="all cases in one padded batched run")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="cap on coupling steps (the run is classified on the evidence so far)")
    args = ap.parse_args(argv)
    out_dir = HERE / "results" / "regimes"
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{args.scene}.json"
    doc = json.loads(json_path.read_text()) if json_path.exists() else {}
    doc.update(benchmark="regime_runs", date=time.strftime("%Y-%m-%d %H:%M:%S"), device=str(jax.devices()[0]),
               platform=platform.platform(), cpu_count=os.cpu_count(), dtype="float64", scene=args.scene)
    doc.setdefault("cases", {})
    pks = {case: packing(args.scene, CASES[case][1]) for case in args.cases}
    q = fi.rate_for_capillary_number(0.5, next(iter(pks.values())).scene)
    fluids = {case: fi.paper_fluids(CASES[case][0], q) for case in args.cases}
    options = sim.CouplingOptions() if args.max_steps is None else sim.CouplingOptions(max_coupling_steps=args.max_steps)
    t0 = time.perf_counter()

    def progress(c, t0=t0):
        if c.step % 20 == 0:
            print(f"  θ {float(c.fluid.contact_angle):g}°: step {c.step} invaded {int(c.flow.n_invaded)} "
                  f"P* {float(c.flow.inlet_pressure) / (float(c.fluid.surface_tension) / c.scene.mean_diameter):.2f} "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

    if args.batch:
        doc["batch"] = dict(cases=args.cases, n_grains_padded=max(pk.n_grains for pk in pks.values()))
        results = sim.simulate_batch([pks[c] for c in args.cases], stack_fluids([fluids[c] for c in args.cases]),
                                     options=options, progress=progress)
        doc["batch"]["wall_s"] = time.perf_counter() - t0
        for case, res in zip(args.cases, results):
            report(doc, args.scene, out_dir, case, res, pks[case], res.wall_time)
        _write(json_path, doc, args.cases)
        return
    for case in args.cases:
        t0 = time.perf_counter()
        res = sim.simulate(pks[case], fluids[case], options=options, progress=progress)
        report(doc, args.scene, out_dir, case, res, pks[case], time.perf_counter() - t0)
        _write(json_path, doc, [case])


def _write(json_path, doc, cases):
    """Write this run's ``cases`` into the file as it is now (runs of other cases may have
    written it since this one started)."""
    now = json.loads(json_path.read_text()) if json_path.exists() else {"cases": {}}
    now.update({k: v for k, v in doc.items() if k != "cases"})
    now.setdefault("cases", {}).update({c: doc["cases"][c] for c in cases})
    json_path.write_text(json.dumps(now, indent=1, default=float))


def report(doc, scene_name, out_dir, case, res, pk, wall):
    """Classify one run; its JSON entry, figures and HDF5 record."""
    theta, phi0 = CASES[case]
    ev = sim.regime_evidence(res, pk)
    label, reasons = classify(ev, sim.regime_thresholds())
    gd = float(res.final.fluid.surface_tension) / pk.scene.mean_diameter
    c = res.final
    expected = case.split("@")[0]
    p_star = res.inlet_pressure / gd
    fifths = [float(np.mean(part)) for part in np.array_split(p_star, 5)] if p_star.size >= 5 else []
    doc["cases"][case] = dict(
        theta=theta, phi0=phi0, n_grains=pk.n_grains, label=label, expected=expected, regime_name=REGIMES[label],
        reasons=reasons, evidence=dataclasses.asdict(ev), status=str(res.status), coupling_steps=c.step,
        invaded=int(c.flow.n_invaded), breakthrough_time_s=float(c.flow.time),
        volume_error_max=float(np.max(np.abs(res.volume_error))), retriangulations=c.retriangulations,
        pushed_invasions=c.pushed_invasions, excess_volume_m3=c.excess_volume,
        phi_outside_start_end=[float(res.phi_outside[0]), float(res.phi_outside[-1])],
        phi_invaded_end=float(res.phi_invaded[-1]),
        cavity_area_ratio_series=[float(a / (np.pi * pk.scene.inner_radius ** 2)) for a in res.cavity_area],
        p_star_first_last=[float(p_star[0]), float(p_star[-1])], p_star_mean_by_fifths=fifths,
        wall_s=wall, timings_s=c.timings)
    print(json.dumps({case: doc["cases"][case]}, default=float), flush=True)
    title = f"{scene_name}: θ = {theta:g}°, φ0 = {phi0}: classified {label} ({REGIMES[label]}), expected {expected}"
    active = np.asarray(c.grains.active)
    tag = case.replace("@", "_at_")
    plot_invasion_pattern(np.asarray(c.grain_state.position)[active], np.asarray(c.grains.radius)[active], pk.scene,
                          c.net.invasion.centres, c.flow.pore_state, title=title,
                          path=out_dir / f"morphology_{scene_name}_{tag}.png")
    plot_run_signals(res, pressure_scale=gd, phi0=phi0, title=title,
                     path=out_dir / f"signals_{scene_name}_{tag}.png")
    plt.close("all")
    save_simulation(HERE / ".cache" / f"run_{scene_name}_{tag}.h5", res, pk, info=doc["cases"][case])


if __name__ == "__main__":
    main()

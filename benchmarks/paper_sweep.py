"""A (θ, φ0) sweep of coupled runs, its sweep file, the paper's four figures and numbers.

    python benchmarks/paper_sweep.py [--scene tiny] [--group theta077 loose_dense] [--analyse-only]

Groups (each one padded batch, :func:`jwet.coupling.simulate.simulate_batch`):

- ``theta077``: θ = 75°, 90°, 120°, 140° at φ0 = 0.77 on one packing (the paper's Figs. 2, 3);
- ``loose_dense``: (140°, 0.68), (46°, 0.68), (120°, 0.84), (46°, 0.77): the corners of Fig. 1
  where the paper puts regimes I, IV, III and IV/III;
- ``corners``: (140°, 0.68) and (120°, 0.84) only (I and III: the two quickest to breakthrough).

``--max-steps N`` caps every run of the invocation at N coupling steps (the record then has
status "coupling-step cap reached": a morphology and signals up to there, not at breakthrough).

Every run is measured at every coupling step (``measure_every = 1``: the jamming series of
Fig. 3 needs the points), classified with the fixed thresholds of
:func:`jwet.coupling.simulate.regime_thresholds` and written to
``benchmarks/.cache/sweep_<scene>/run_theta<θ>_phi<φ0>.h5`` (run.h5's layout). The analysis
step gathers the run files present into ``sweep_<scene>.h5`` (:mod:`jwet.analysis.sweepfile`),
draws Figs. 1–4 into ``docs/img/fig{1..4}_<scene>_*.png`` and writes the numbers, with the
zero-load compression of the same grains, to ``benchmarks/results/sweeps/<scene>.json``.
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

import numpy as np  # noqa: E402

HERE = Path(__file__).parent
ROOT = HERE.parent
GROUPS = {
    "theta077": [(75.0, 0.77), (90.0, 0.77), (120.0, 0.77), (140.0, 0.77)],
    "loose_dense": [(140.0, 0.68), (46.0, 0.68), (120.0, 0.84), (46.0, 0.77)],
    "corners": [(140.0, 0.68), (120.0, 0.84)],
}
SEED = 7


def _packing(scene_name, phi0):
    from jwet.grains.packing import pack
    from jwet.io import load_packing, save_packing
    from jwet.scene import scene_by_name

    path = HERE / ".cache" / f"packing_{scene_name}_{phi0}_seed{SEED}.h5"
    if path.exists():
        return load_packing(path)
    pk = pack(scene_by_name(scene_name), phi0, seed=SEED)
    save_packing(path, pk)
    return pk


def run_path(scene_name, theta, phi0) -> Path:
    return HERE / ".cache" / f"sweep_{scene_name}" / f"run_theta{theta:g}_phi{phi0:.2f}.h5"


def run_group(scene_name, cells, max_steps=None):
    """One padded batch over ``cells``; each member's run.h5 written as cmd_run writes it."""
    from jwet.analysis.regimes import REGIMES, classify
    from jwet.coupling import simulate as sim
    from jwet.flow import interface as fi
    from jwet.flow.driver import stack_fluids
    from jwet.io import save_simulation

    pks = [_packing(scene_name, phi0) for _, phi0 in cells]
    q = fi.rate_for_capillary_number(0.5, pks[0].scene)
    fluids = stack_fluids([fi.paper_fluids(theta, q) for theta, _ in cells])
    kw = dict(measure_every=1)
    if max_steps is not None:
        kw["max_coupling_steps"] = max_steps
    options = sim.CouplingOptions(**kw)
    t0 = time.perf_counter()

    def progress(c):
        if c.step % 20 == 0:
            print(f"  θ {float(c.fluid.contact_angle):g}°: step {c.step} invaded {int(c.flow.n_invaded)} "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

    results = sim.simulate_batch(pks, fluids, options=options, progress=progress)
    wall = time.perf_counter() - t0
    for (theta, phi0), res, pk in zip(cells, results, pks):
        ev = sim.regime_evidence(res, pk)
        label, reasons = classify(ev, sim.regime_thresholds())
        info = {"regime": label, "regime_name": REGIMES[label], "reasons": reasons,
                "evidence": dataclasses.asdict(ev), "wall_time_s": wall, "batch_cells": cells,
                "timings_s": res.final.timings, "retriangulations": res.final.retriangulations,
                "coupling_steps": res.final.step}
        save_simulation(run_path(scene_name, theta, phi0), res, pk, info=info)
        print(f"({theta:g}°, {phi0}): {res.status}, {res.final.step} steps, regime {label}", flush=True)
    return wall


def zero_load(scene_name, phi0=0.77):
    """The dry compressions (μ = 0 and 0.3) of the φ0 = 0.77 packing's grains, cached."""
    import pickle

    from jwet.analysis.compression import compression_series, jamming_point_from_compression

    cache = HERE / ".cache" / f"zero_load_{scene_name}_{phi0}.pkl"
    if cache.exists():   # the series are cached; the jamming point is recomputed from them
        return {k: (series, jamming_point_from_compression(series), wall)
                for k, (series, _, wall) in pickle.loads(cache.read_bytes()).items()}
    pk = _packing(scene_name, phi0)
    out = {}
    phis = np.r_[phi0, np.arange(0.78, 0.8801, 0.005)]
    for mu in (0.0, 0.3):
        t0 = time.perf_counter()
        series = compression_series(pk.positions, pk.radii, pk.scene, friction=mu, phis=phis, max_steps=40_000)
        jp = jamming_point_from_compression(series)
        out[f"mu={mu:g}"] = (series, jp, time.perf_counter() - t0)
        print(f"zero load, μ = {mu:g}: φ_c = {jp.phi_c:.4f} ± {jp.phi_c_stderr:.4f} (interior "
              f"{jp.phi_c_interior:.4f}), ψ = {jp.psi:.2f}, Z_c = {jp.z_c:.2f}, {out[f'mu={mu:g}'][2]:.0f} s", flush=True)
    cache.write_bytes(pickle.dumps(out))
    return out


def analyse(scene_name):
    """Sweep file, Figs. 1–4, and the JSON of numbers from the run files present."""
    from jwet.analysis import figures, sweepfile
    runs = sorted((HERE / ".cache" / f"sweep_{scene_name}").glob("run_*.h5"))
    if not runs:
        raise SystemExit("no run files; run a group first")
    sweep_path = HERE / ".cache" / f"sweep_{scene_name}.h5"
    sweepfile.write_sweep(sweep_path, runs)
    sweep = sweepfile.load_sweep(sweep_path)
    zero = zero_load(scene_name)
    img = ROOT / "docs" / "img"
    paths = figures.paper_figures(sweep, img, tag=scene_name, zero_load=zero["mu=0"][:2])
    summary = figures.sweep_numbers(sweep)
    doc = dict(benchmark="paper_sweep", date=time.strftime("%Y-%m-%d %H:%M:%S"), device=str(jax.devices()[0]),
               platform=platform.platform(), cpu_count=os.cpu_count(), dtype="float64", jax_version=jax.__version__,
               scene=scene_name, seed=SEED, figures=[str(p.relative_to(ROOT)) for p in paths], **summary)
    doc["zero_load"] = {k: dict(v[1].as_dict(), wall_s=v[2], series=v[0].as_dict()) for k, v in zero.items()}
    doc["vs_paper"] = vs_paper(summary["members"], doc["zero_load"])
    out = HERE / "results" / "sweeps"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{scene_name}.json").write_text(json.dumps(doc, indent=1, default=float))
    print(f"wrote {out / f'{scene_name}.json'} and {len(paths)} figures")


PAPER = dict(phi_c_at_077="0.83-0.86, rising with θ from 75° to 140°", psi="1.06-1.39", z_c="3.49-3.96",
             beta="0.87 (correction a = 8.94)", phi_c_zero_load="0.84", regime_iv_density="0.83",
             suction_pa="-50 to -10")


def vs_paper(rows, zero):
    """The table of the note: jwet's numbers beside the paper's."""
    at077 = sorted((r for r in rows if abs(r["phi0"] - 0.77) < 1e-6), key=lambda r: r["theta"])
    jam = lambda r, k: r["jamming"].get(k)  # noqa: E731
    iv = [r for r in rows if r["regime"] == "IV"]
    return dict(
        paper=PAPER,
        regimes={f"{r['theta']:g}/{r['phi0']:.2f}": dict(regime=r["regime"], status=r["status"],
                                                         borderline=r["borderline"]) for r in rows},
        phi_c_at_077={f"{r['theta']:g}": dict(phi_c=jam(r, "phi_c"), stderr=jam(r, "phi_c_stderr"),
                                              in_range=jam(r, "phi_c_in_range")) for r in at077},
        psi={f"{r['theta']:g}/{r['phi0']:.2f}": jam(r, "psi") for r in rows},
        z_c={f"{r['theta']:g}/{r['phi0']:.2f}": jam(r, "z_c") for r in rows},
        beta={f"{r['theta']:g}/{r['phi0']:.2f}": dict(corrected=jam(r, "beta"), plain=jam(r, "beta_plain"),
                                                      a=jam(r, "correction_a")) for r in rows},
        phi_c_zero_load={k: dict(whole_cell=v["phi_c"], interior=v["phi_c_interior"], z_c=v["z_c"], psi=v["psi"])
                         for k, v in zero.items()},
        regime_iv_density=[r["phi_invaded_last"] for r in iv] or "no regime IV cell in this sweep",
        suction_pa=[dict(min=r["min_p_inj_pa"], mean=r["mean_p_inj_pa"]) for r in iv]
        or "no regime IV cell in this sweep")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="tiny")
    ap.add_argument("--group", nargs="*", default=list(GROUPS), choices=list(GROUPS))
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--analyse-only", action="store_true")
    ap.add_argument("--no-analyse", action="store_true", help="run the groups only")
    ap.add_argument("--zero-load-only", action="store_true", help="only the dry compressions (cached)")
    args = ap.parse_args(argv)
    if args.zero_load_only:
        zero_load(args.scene)
        return
    if not args.analyse_only:
        for g in args.group:
            cells = [c for c in GROUPS[g] if not run_path(args.scene, *c).exists()]
            if cells:
                wall = run_group(args.scene, cells, args.max_steps)
                print(f"group {g}: {len(cells)} runs in {wall:.0f} s", flush=True)
    if not args.no_analyse:
        analyse(args.scene)


if __name__ == "__main__":
    main()

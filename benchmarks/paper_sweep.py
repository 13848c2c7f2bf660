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
    if cache.exists():
        return pickle.loads(cache.read_bytes())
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
    out = HERE / "results" / "sweeps"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{scene_name}.json").write_text(json.dumps(doc, indent=1, default=float))
    print(f"wrote {out / f'{scene_name}.json'} and {len(paths)} figures")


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

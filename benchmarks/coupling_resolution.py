"""Accuracy against cost of the staggered scheme's two resolution knobs.

The coupled run (:mod:`jwet.coupling.simulate`) relaxes the grains after every
``invasions_per_step`` pore invasions (default 1) and caps each relaxation at
``max_relax_steps`` DEM steps (default 4000; a loose pack with no contact runs to the cap,
so the cap sets how far a grain is pushed per relaxation). Both set the cost of a
paper-scene run, where the relaxation is ~70 % of the wall time. This benchmark runs one
small-scene case (default θ = 120°, φ0 = 0.77, the small analogue of the paper-scene run)
with the default and with coarser settings, and a second packing (another seed) at the
default settings as the sample-to-sample scale against which the differences are judged.

Per variant: wall time and its split, coupling steps, breakthrough time, the regime label
and its evidence, the volume error, and the injection-pressure signal P*(t) = P_inj d/γ,
smoothed over windows of 1/20 of the reference breakthrough time and compared with the
reference over the common time span (relative RMS difference).

    python benchmarks/coupling_resolution.py [--scene small] [--theta 120] [--phi0 0.77]
        [--variants ref k2 k4 cap2000 seed8] [--tag NAME]

The first variant run in a process pays the compilation (the others reuse it: same
capacities); ``--variants ref repeat --tag warm`` gives the reference's warm cost, and
``repeat`` must equal ``ref`` exactly (the run is deterministic on one machine).

Writes benchmarks/results/coupling_resolution_<scene>[_<tag>].json (after every variant) and
its .png (P*(t) of every variant; cost against difference).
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

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jwet.analysis.regimes import classify  # noqa: E402
from jwet.coupling import simulate as sim  # noqa: E402
from jwet.flow import interface as fi  # noqa: E402
from jwet.grains.packing import pack  # noqa: E402
from jwet.io import load_packing, save_packing  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

HERE = Path(__file__).parent

#: name: (invasions per step, relaxation cap, packing seed)
VARIANTS = {"ref": (1, 4000, 7), "k2": (2, 4000, 7), "k4": (4, 4000, 7), "cap2000": (1, 2000, 7),
            "seed8": (1, 4000, 8), "repeat": (1, 4000, 7)}


def packing(scene_name, phi0, seed):
    path = HERE / ".cache" / f"packing_{scene_name}_{phi0}_seed{seed}.h5"
    if path.exists():
        return load_packing(path)
    pk = pack(scene_by_name(scene_name), phi0, seed=seed)
    path.parent.mkdir(exist_ok=True)
    save_packing(path, pk)
    return pk


def smoothed(t, p, grid, window):
    """Mean of the samples p(t) within ±window/2 of each grid time (NaN where none)."""
    out = np.full(grid.shape, np.nan)
    for i, g in enumerate(grid):
        sel = np.abs(t - g) <= 0.5 * window
        if sel.any():
            out[i] = p[sel].mean()
    return out


def run_variant(name, scene_name, theta, phi0, progress_every=25):
    k, cap, seed = VARIANTS[name]
    pk = packing(scene_name, phi0, seed)
    fluid = fi.paper_fluids(theta, fi.rate_for_capillary_number(0.5, pk.scene))
    # the measures (cavity, φ, snapshots) at the same number of invasions in every variant
    options = sim.CouplingOptions(invasions_per_step=k, max_relax_steps=cap, measure_every=max(1, round(5 / k)))
    t0 = time.perf_counter()

    def progress(c):
        if c.step % progress_every == 0:
            print(f"  {name}: step {c.step}, {int(c.flow.n_invaded)} invaded, t {float(c.flow.time):.1f} s, "
                  f"{time.perf_counter() - t0:.0f} s wall", file=sys.stderr, flush=True)

    res = sim.simulate(pk, fluid, options=options, progress=progress)
    wall = time.perf_counter() - t0
    ev = sim.regime_evidence(res, pk)
    label, reasons = classify(ev, sim.regime_thresholds())
    c = res.final
    return res, dict(
        invasions_per_step=k, max_relax_steps=cap, seed=seed, n_grains=pk.n_grains, status=str(res.status),
        label=label, reasons=reasons, evidence=dataclasses.asdict(ev), coupling_steps=c.step,
        invaded=int(c.flow.n_invaded), breakthrough_time_s=float(c.flow.time),
        relax_capped_fraction=float(np.mean(res.relax_steps >= cap)),
        volume_error_max=float(np.max(np.abs(res.volume_error))), wall_s=wall,
        wall_per_invasion_s=wall / max(int(c.flow.n_invaded), 1), timings_s=dict(c.timings))


def compare(results, ref="ref", n_grid=200, window_fraction=0.05):
    """P*(t) of each variant, smoothed, against the reference over the common span."""
    c = results[ref][0].final
    gd = float(c.fluid.surface_tension) / c.scene.mean_diameter
    t_ref = results[ref][1]["breakthrough_time_s"]
    window = window_fraction * t_ref
    curves = {}
    for name, (res, _) in results.items():
        curves[name] = (np.asarray(res.flow_time), np.asarray(res.flow_inlet_pressure) / gd)
    out = {}
    for name, (t, p) in curves.items():
        span = min(t.max(), curves[ref][0].max())
        grid = np.linspace(0.5 * window, span - 0.5 * window, n_grid)
        a = smoothed(t, p, grid, window)
        b = smoothed(*curves[ref], grid, window)
        ok = np.isfinite(a) & np.isfinite(b)
        rel = float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2)) / np.sqrt(np.mean(b[ok] ** 2)))
        out[name] = dict(p_star_relative_rms_difference=rel, compared_span_s=float(span), window_s=window,
                         p_star_smoothed_mean=float(np.mean(a[ok])))
    return out, curves, window


def figure(results, curves, window, path, title):
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    for name, (t, p) in curves.items():
        grid = np.linspace(0.5 * window, t.max() - 0.5 * window, 300)
        ax.plot(grid, smoothed(t, p, grid, window), label=name, lw=2 if name == "ref" else 1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("P*_inj = P_inj d / γ (smoothed)")
    ax.legend()
    ax.set_title(title, fontsize=9)
    for name, (_, row) in results.items():
        bx.scatter(row["wall_per_invasion_s"], row["p_star_relative_rms_difference"], s=40)
        bx.annotate(f"{name} ({row['label']})", (row["wall_per_invasion_s"], row["p_star_relative_rms_difference"]),
                    fontsize=8, xytext=(4, 4), textcoords="offset points")
    bx.set_xlabel("wall time per invaded pore [s] (2-core CPU)")
    bx.set_ylabel("relative RMS difference of smoothed P* from ref")
    bx.set_title("cost against difference (seed8: another packing, the sample scale)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="small")
    ap.add_argument("--theta", type=float, default=120.0)
    ap.add_argument("--phi0", type=float, default=0.77)
    ap.add_argument("--variants", nargs="+", default=[v for v in VARIANTS if v != "repeat"], choices=list(VARIANTS))
    ap.add_argument("--tag", default="", help="suffix of the result files")
    args = ap.parse_args(argv)
    if "ref" not in args.variants:
        ap.error("the variants are compared with 'ref': include it")
    out = HERE / "results" / f"coupling_resolution_{args.scene}{'_' + args.tag if args.tag else ''}.json"
    doc = dict(benchmark="coupling_resolution", date=time.strftime("%Y-%m-%d %H:%M:%S"),
               command="python benchmarks/coupling_resolution.py " + " ".join(argv or sys.argv[1:]),
               device=str(jax.devices()[0]), platform=platform.platform(), cpu_count=os.cpu_count(),
               jax_version=jax.__version__, dtype="float64", scene=args.scene, theta=args.theta, phi0=args.phi0,
               variants={})
    results = {}
    for name in ["ref"] + [v for v in args.variants if v != "ref"]:
        res, row = run_variant(name, args.scene, args.theta, args.phi0)
        results[name] = (res, row)
        diffs, curves, window = compare(results)
        for n, d in diffs.items():
            results[n][1].update(d)
            doc["variants"][n] = results[n][1]
        out.write_text(json.dumps(doc, indent=1, default=float))
        print(json.dumps({name: {k: v for k, v in row.items() if k not in ("reasons", "evidence")}}, default=float),
              flush=True)
    figure(results, curves, window, out.with_suffix(".png"),
           f"{args.scene}: θ = {args.theta:g}°, φ0 = {args.phi0}, Ca* = 0.5")


if __name__ == "__main__":
    main()

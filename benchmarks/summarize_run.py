"""Summary of a finished (or stopped) ``jwet run`` folder, classified with the current classifier.

A long run (the paper scene takes hours on a CPU) is often continued across code versions
with ``jwet run --restart``; its ``run.h5`` then holds the last leg only, and the label it
printed is the classifier of the day. This script reads the final checkpoint (the whole run's
grain displacements: the initial positions travel in the checkpoint) and ``run.h5`` (the last
leg's P_inj, cavity and φ series), re-classifies, and writes:

* ``benchmarks/results/runs/<name>.json``: status, coupling steps, invaded pores, time,
  volume error, the displacement statistics, the evidence and label with its reasons, the
  leg's P* statistics and any notes passed with ``--note``;
* ``benchmarks/results/runs/<name>_morphology.png``: the interface over the grains.

    python benchmarks/summarize_run.py RUN_DIR [--name NAME] [--note TEXT ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from jwet import io, plot  # noqa: E402
from jwet.analysis.regimes import REGIMES, RegimeEvidence, classify  # noqa: E402
from jwet.coupling import simulate as sim  # noqa: E402

HERE = Path(__file__).parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--name", help="output name (default: the folder's name)")
    ap.add_argument("--note", action="append", default=[], help="a sentence stored with the summary")
    args = ap.parse_args(argv)
    run_dir = Path(args.run_dir)
    name = args.name or run_dir.name
    c, pk, fluid, material, options = io.load_checkpoint(run_dir / "checkpoint.h5")
    scene = pk.scene
    d = scene.mean_diameter
    with h5py.File(run_dir / "run.h5") as f:
        info = json.loads(f.attrs["info"]) if "info" in f.attrs else {}
        status = str(f.attrs.get("status_name", f.attrs.get("status", "unknown")))
        steps_t, steps_p = f["steps/time"][:], f["steps/inlet_pressure"][:]
        volume_error = f["steps/volume_error"][:]
    disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1) / d
    disp = disp[np.asarray(c.grains.active)]
    known = {fl.name for fl in dataclasses.fields(RegimeEvidence)}
    ev = {k: v for k, v in info.get("evidence", {}).items() if k in known}
    ev.update(max_grain_displacement=float(disp.max()), median_grain_displacement=float(np.median(disp)),
              moving_grain_displacement=float(np.quantile(disp, 0.99)))
    evidence = RegimeEvidence(**ev)
    label, reasons = classify(evidence, sim.regime_thresholds())
    p_star = steps_p / (float(fluid.surface_tension) / d)   # P* = P/(γ/d), γ of the run
    doc = {
        "benchmark": "summarize_run", "date": time.strftime("%Y-%m-%d %H:%M:%S"), "run_dir": str(run_dir),
        "scene": scene.name, "n_grains": int(pk.n_grains), "phi0": float(pk.phi0),
        "theta": float(fluid.contact_angle), "dtype": "float64",
        "status": status, "coupling_steps": int(c.step), "invaded": int(c.flow.n_invaded),
        "time_s": float(c.flow.time), "volume_error_final": float(c.flow.volume_error()),
        "volume_error_max_last_leg": float(np.max(np.abs(volume_error))) if volume_error.size else None,
        "retriangulations": int(c.retriangulations),
        "displacement_d": {"max": float(disp.max()), "p99": float(np.quantile(disp, 0.99)),
                           "p90": float(np.quantile(disp, 0.9)), "median": float(np.median(disp)),
                           "n_past_0.1d": int((disp > 0.1).sum())},
        "label_printed_by_the_run": info.get("regime"), "label": label, "regime_name": REGIMES[label],
        "reasons": reasons, "evidence": dataclasses.asdict(evidence),
        "last_leg": {"first_step_time_s": float(steps_t[0]) if steps_t.size else None,
                     "n_steps": int(steps_t.size), "p_star_mean": float(p_star.mean()) if p_star.size else None,
                     "p_star_min": float(p_star.min()) if p_star.size else None,
                     "p_star_max": float(p_star.max()) if p_star.size else None,
                     "wall_time_s": info.get("wall_time_s"), "timings_s": info.get("timings_s")},
        "notes": args.note,
    }
    out = HERE / "results" / "runs"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(doc, indent=1))
    title = (f"{scene.name}: θ = {float(fluid.contact_angle):g}°, φ0 = {pk.phi0:.2f}, {status} at step {c.step}: "
             f"regime {label} ({REGIMES[label]})")
    plot.plot_invasion_pattern(np.asarray(c.grain_state.position), np.asarray(c.grains.radius), scene,
                               c.net.invasion.centres, c.flow.pore_state, title=title,
                               path=out / f"{name}_morphology.png")
    print(f"{name}: {status}, step {c.step}, label {label} (the run printed {info.get('regime')})")
    for r in reasons:
        print(f"  - {r}")
    print(f"wrote {out / (name + '.json')} and {name}_morphology.png")


if __name__ == "__main__":
    main()

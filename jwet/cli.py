"""The ``jwet`` command line.

    jwet pack --phi0 0.77 [--scene small] [--seed 0] [--out packing.h5]
    jwet scenes

Turns on float64 at start (the library itself only checks it), prints progress, writes
HDF5 and a PNG beside it.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path


def _enable_x64():
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    import jax

    jax.config.update("jax_enable_x64", True)


def cmd_pack(args) -> int:
    _enable_x64()
    import numpy as np

    from jwet import io, plot
    from jwet.analysis import contacts
    from jwet.grains import dynamics as dyn
    from jwet.grains.packing import PackingError, pack
    from jwet.params import GrainMaterial
    from jwet.scene import load_scene

    scene = load_scene(args.scene)
    material = GrainMaterial(friction=args.friction)
    n = scene.grain_count(args.phi0)
    print(f"jwet pack: scene {scene.name!r} (R_in {scene.inner_radius * 1e3:g} mm, R_out {scene.outer_radius * 1e3:g} mm), "
          f"phi0 = {args.phi0}, {n} grains, seed {args.seed}", flush=True)
    t0 = time.perf_counter()

    def progress(msg):
        print(f"  [{time.perf_counter() - t0:7.1f} s] {msg}", flush=True)

    try:
        p = pack(scene, args.phi0, seed=args.seed, material=material, progress=progress if args.verbose else None)
    except PackingError as err:
        print(f"jwet pack: {err}", file=sys.stderr)
        return 2
    out = Path(args.out or f"packing_{scene.name}_phi{args.phi0:.2f}_seed{args.seed}.h5")
    io.save_packing(out, p)
    print(f"  packed in {p.info['seconds']:.1f} s, {p.info['steps']} DEM steps; phi = {p.packing_fraction:.6f}; "
          f"{p.info['n_contacts']} contacts, max overlap {100 * p.info['max_overlap_over_radius']:.2f} % of a radius")
    print(f"  wrote {out}")
    if not args.no_figure:
        grains = p.grains()
        mat = material.as_arrays()
        dem = dyn.dem_for_scene(scene, p.n_grains, n_parked=0)
        state = dyn.init_state(dem, p.positions, grains, mat)
        _, _, pairs, walls = dyn.contacts_now(dem, state, grains, mat)
        z = np.asarray(contacts.contact_counts(pairs, walls))
        png = out.with_suffix(".png")
        plot.plot_packing(p.positions, p.radii, scene, values=z, label="contacts per grain", cmap="YlGnBu",
                          vmin=0, vmax=max(6, int(z.max())),
                          title=f"{scene.name}: phi0 = {args.phi0}, N = {p.n_grains}, Z = {z.mean():.2f}", path=png)
        print(f"  wrote {png}")
    return 0


def cmd_run(args) -> int:
    _enable_x64()
    import dataclasses

    import numpy as np

    from jwet import io, plot
    from jwet.analysis.regimes import REGIMES, classify
    from jwet.coupling import simulate as sim
    from jwet.flow import interface as fi
    from jwet.grains.packing import PackingError, pack
    from jwet.scene import load_scene

    out_dir = Path(args.out or f"run_{Path(str(args.scene)).stem}_theta{args.theta:g}_phi{args.phi0:.2f}")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.restart:
        coupled, packing, fluid, material, options = io.load_checkpoint(args.restart)
        options = dataclasses.replace(options, max_coupling_steps=args.max_steps)
        print(f"jwet run: restart from {args.restart} at coupling step {coupled.step}", flush=True)
    else:
        if not 0.0 < args.theta < 180.0:
            raise ValueError(f"--theta must lie in (0, 180) degrees, got {args.theta}")
        if args.packing:
            packing = io.load_packing(args.packing)
        else:
            scene = load_scene(args.scene)
            print(f"jwet run: packing scene {scene.name!r} at phi0 = {args.phi0} (seed {args.seed}) ...", flush=True)
            try:
                packing = pack(scene, args.phi0, seed=args.seed)
            except PackingError as err:
                print(f"jwet run: {err}", file=sys.stderr)
                return 2
            io.save_packing(out_dir / "packing.h5", packing)
        rate = fi.rate_for_capillary_number(args.ca, packing.scene)
        fluid = fi.paper_fluids(args.theta, rate)
        material = None
        options = sim.CouplingOptions(invasions_per_step=args.invasions_per_step, max_coupling_steps=args.max_steps,
                                      frozen=args.frozen)
        coupled = None
    scene = packing.scene
    gd = float(fluid.surface_tension) / scene.mean_diameter      # the unit of P*
    theta = float(fluid.contact_angle)
    print(f"jwet run: scene {scene.name!r}, {packing.n_grains} grains, phi0 = {packing.phi0:.3f}, theta = {theta:g} deg, "
          f"Q = {float(fluid.injection_rate):.3g} m^3/s (Ca* = {float(fi.capillary_number(fluid, scene)):.3g})",
          flush=True)
    tty = sys.stdout.isatty()

    def progress(c):
        if not args.verbose:
            return
        inv = np.asarray(c.flow.pore_state) == 2
        reach = np.linalg.norm(np.asarray(c.net.pore_coords)[inv], axis=1).max() if inv.any() else 0.0
        frac = min(reach / scene.outer_radius, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = (f"  [{bar}] front {100 * frac:5.1f} % of R_out | step {c.step:5d} | t {float(c.flow.time):8.3g} s | "
                f"{int(c.flow.n_invaded):5d} invaded | P* {float(c.flow.inlet_pressure) / gd:7.2f} | "
                f"{time.perf_counter() - t0:6.0f} s")
        if tty:
            print("\r" + line, end="", flush=True)
        elif c.step % 10 == 0:
            print(line, flush=True)

    def checkpoint(c):
        if args.checkpoint_every and c.step % args.checkpoint_every == 0:
            io.save_checkpoint(out_dir / "checkpoint.h5", c, packing, options)

    stop_signal = []

    def request_stop(signum, frame):
        if stop_signal:                      # a second signal: stop now, without the record
            raise KeyboardInterrupt
        stop_signal.append(signum)
        print(f"\njwet run: {signal.Signals(signum).name}: stopping after this coupling step and writing "
              "the record (send it again to abort)", file=sys.stderr, flush=True)

    in_main_thread = threading.current_thread() is threading.main_thread()   # signal.signal's rule
    handlers = ({sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
                if in_main_thread else {})
    try:
        result = sim.simulate(packing, fluid, material, options, progress=progress, state=coupled,
                              checkpoint=checkpoint, stop=lambda: bool(stop_signal))
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    if tty and args.verbose:
        print()
    evidence = sim.regime_evidence(result, packing)
    label, reasons = classify(evidence, sim.regime_thresholds())
    info = {"regime": label, "regime_name": REGIMES[label], "reasons": reasons,
            "evidence": dataclasses.asdict(evidence), "wall_time_s": time.perf_counter() - t0,
            "timings_s": result.final.timings, "retriangulations": result.final.retriangulations}
    io.save_simulation(out_dir / "run.h5", result, packing, info=info)
    io.save_checkpoint(out_dir / "checkpoint.h5", result.final, packing, options)
    c = result.final
    title = (f"{scene.name}: theta = {theta:g} deg, phi0 = {packing.phi0:.2f}: regime {label} "
             f"({REGIMES[label]})")
    plot.plot_invasion_pattern(np.asarray(c.grain_state.position), np.asarray(c.grains.radius), scene,
                               c.net.invasion.centres, c.flow.pore_state, title=title,
                               path=out_dir / "morphology.png")
    plot.plot_run_signals(result, pressure_scale=gd, phi0=packing.phi0, path=out_dir / "signals.png", title=title)
    print(f"  {result.status} after {c.step} coupling steps, {int(c.flow.n_invaded)} pores invaded, "
          f"t = {float(c.flow.time):.4g} s, {time.perf_counter() - t0:.0f} s wall")
    print(f"  volume error {float(c.flow.volume_error()):.2e}; max grain displacement "
          f"{evidence.max_grain_displacement:.2f} d; mean P* {evidence.mean_injection_pressure_star:.2f}")
    print(f"  regime {label}: {REGIMES[label]}")
    for r in reasons:
        print(f"    - {r}")
    print(f"  wrote {out_dir}/run.h5, checkpoint.h5, morphology.png, signals.png")
    return 0


def cmd_scenes(args) -> int:
    from jwet.scene import SCENE_NAMES, scene_by_name

    for name in SCENE_NAMES:
        s = scene_by_name(name)
        print(f"{name:8s} R_in {s.inner_radius * 1e3:5.2f} mm  R_out {s.outer_radius * 1e3:6.2f} mm  h {s.gap * 1e6:.0f} um  "
              f"d {s.mean_diameter * 1e6:.0f} um +- {100 * s.diameter_cv:.0f} %  "
              f"N(0.68) = {s.grain_count(0.68)}, N(0.84) = {s.grain_count(0.84)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jwet", description="Fluid injection into wet granular media (JAX).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("pack", help="make a packing at a prescribed phi0; write HDF5 and a picture")
    p.add_argument("--phi0", type=float, required=True, help="packing fraction, 0.68 to 0.84 in the paper")
    p.add_argument("--scene", default="small", help="a named scene (tiny, small, medium, paper, large) or a TOML file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--friction", type=float, default=0.3, help="grain friction coefficient (final relaxation)")
    p.add_argument("--out", help="output HDF5 path (default: packing_<scene>_phi<phi0>_seed<seed>.h5)")
    p.add_argument("--no-figure", action="store_true", help="do not write the PNG picture")
    p.add_argument("-q", "--quiet", dest="verbose", action="store_false", help="no progress lines")
    p.set_defaults(func=cmd_pack)

    r = sub.add_parser("run", help="inject into a packing to breakthrough: the coupled model; HDF5 and figures")
    r.add_argument("--theta", type=float, default=120.0, help="contact angle through the invading fluid [deg]")
    r.add_argument("--phi0", type=float, default=0.77, help="initial packing fraction (0.68 to 0.84)")
    r.add_argument("--scene", default="tiny", help="a named scene (tiny: default, small, medium, paper) or TOML")
    r.add_argument("--packing", help="an HDF5 packing file instead of making one")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--ca", type=float, default=0.5, help="capillary number Ca* (0.5 in the paper)")
    r.add_argument("--invasions-per-step", type=int, default=1, help="pores invaded between grain relaxations")
    r.add_argument("--max-steps", type=int, default=20000, help="cap on coupling steps")
    r.add_argument("--frozen", action="store_true", help="hold the grains fixed (rigid flow model)")
    r.add_argument("--checkpoint-every", type=int, default=50, help="coupling steps between checkpoints (0: end only)")
    r.add_argument("--restart", help="continue from a checkpoint file")
    r.add_argument("--out", help="output folder (default run_<scene>_theta<theta>_phi<phi0>)")
    r.add_argument("-q", "--quiet", dest="verbose", action="store_false", help="no progress bar")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("scenes", help="list the named scenes")
    s.set_defaults(func=cmd_scenes)
    from jwet.cli_plot import add_parsers as add_plot_parsers  # jwet plot, jwet animate

    add_plot_parsers(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"jwet: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

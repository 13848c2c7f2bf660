"""The ``jwet`` command line.

    jwet pack --phi0 0.77 [--scene small] [--seed 0] [--out packing.h5]
    jwet scenes

Turns on float64 at start (the library itself only checks it), prints progress, writes
HDF5 and a PNG beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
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

    s = sub.add_parser("scenes", help="list the named scenes")
    s.set_defaults(func=cmd_scenes)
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

"""The paper's regime III on a rigid dense pack: moving-capacitor runs over θ.

Capillary invasion of a dense pack with no grain motion (Meng et al. 2020, regime III):
the paper scene (R_out = 13.25 mm) at φ0 = 0.84, its fluids and Ca* = 0.5, θ from 140°
(drainage) to 46° (imbibition), each run to breakthrough with jwet.flow.interface on the
rigid packing (benchmarks/.cache/packing_<scene>_0.84.h5, made if missing).

    python benchmarks/flow_regime_iii.py [--scene paper] [--thetas 140 120 90 60 46]

Writes benchmarks/results/regime_iii/<scene>.json (per θ: steps, invaded and trapped pores
at breakthrough, P*_inj statistics, event counts, box-counting dimension, volume error,
wall and compile time), the patterns (pattern_<scene>_<θ>.png), P*_inj(t) of all angles
(pressure_<scene>.png), and the HDF5 records in benchmarks/.cache/.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jwet.analysis.patterns import box_counting_dimension, front_roughness, trapped_fraction  # noqa: E402
from jwet.coupling.rigid_network import rigid_flow_network  # noqa: E402
from jwet.flow import driver  # noqa: E402
from jwet.flow import interface as fi  # noqa: E402
from jwet.flow import trapping as tr  # noqa: E402
from jwet.io import load_packing, save_flow_result, save_packing  # noqa: E402
from jwet.plot import plot_injection_pressure, plot_invasion_pattern  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

HERE = Path(__file__).parent


def packing(scene_name, phi0=0.84, seed=7):
    path = HERE / ".cache" / f"packing_{scene_name}_{phi0}.h5"
    if path.exists():
        return load_packing(path)
    from jwet.grains.packing import pack
    pk = pack(scene_by_name(scene_name), phi0, seed=seed)
    save_packing(path, pk)
    return pk


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="paper")
    ap.add_argument("--phi0", type=float, default=0.84)
    ap.add_argument("--ca", type=float, default=0.5)
    ap.add_argument("--thetas", type=float, nargs="+", default=[140.0, 120.0, 90.0, 60.0, 46.0])
    args = ap.parse_args(argv)
    pk = packing(args.scene, args.phi0)
    net, (spec, topo, geom) = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    q = fi.rate_for_capillary_number(args.ca, pk.scene)
    gd = 13e-3 / pk.scene.mean_diameter
    out_dir = HERE / "results" / "regime_iii"
    out_dir.mkdir(parents=True, exist_ok=True)
    tile_area = np.abs(np.asarray(geom.pore_cell_area))
    valid = np.asarray(net.invasion.pore_mask)
    runs, series = {}, {}
    for theta in args.thetas:
        fluid = fi.paper_fluids(theta, q)

        def progress(st, theta=theta):
            print(f"  θ={theta:.0f}° t={float(st.time):.4g} s steps={int(st.n_steps)} invaded={int(st.n_invaded)} "
                  f"P*={float(st.inlet_pressure) / gd:.2f}", file=sys.stderr, flush=True)

        res = driver.run_interface(net, fluid, progress=progress, raise_on_error=False)
        ct = res.chunk_times
        state = np.asarray(res.final.pore_state)
        inv = (state == tr.INVADED) & valid
        dt = np.diff(np.concatenate([[0.0], res.time]))
        p_mean = float(np.sum(res.inlet_pressure * dt) / max(np.sum(dt), 1e-300))
        kinds = {fi.EVENT_NAMES[k]: int(np.sum(res.event_kind == k)) for k in (0, 1, 2, 3, 4, 5)}
        try:
            dim = float(box_counting_dimension(np.asarray(net.pore_coords), tile_area, inv)[0])
        except ValueError:
            dim = float("nan")
        fr = front_roughness(np.asarray(net.pore_coords), tile_area, inv, pk.scene.inner_radius,
                             pk.scene.outer_radius)
        runs[f"{theta:g}"] = dict(
            status=res.message, steps=int(res.final.n_steps), solves=int(res.final.n_solves),
            invaded_at_breakthrough=int(inv.sum()), trapped=int(np.sum(state == tr.TRAPPED)),
            trapped_fraction=float(trapped_fraction(state, valid)), breakthrough_time_s=float(res.final.time),
            mean_p_star=p_mean / gd, max_p_star=float(np.max(res.inlet_pressure) / gd),
            min_p_star=float(np.min(res.inlet_pressure) / gd), events=kinds,
            box_counting_dimension=dim, compactness=float(fr.compactness),
            volume_error=res.volume_error(), wall_s=res.wall_time,
            first_chunk_s=ct[0] if ct else None, later_chunks_s_per_step=(
                float(sum(ct[1:]) / max(int(res.final.n_steps) - 128, 1)) if len(ct) > 1 else None))
        print(json.dumps({theta: runs[f"{theta:g}"]}), flush=True)
        series[f"θ = {theta:g}°"] = (res.time, res.inlet_pressure)
        save_flow_result(HERE / ".cache" / f"flow_{args.scene}_{args.phi0}_{theta:g}.h5", res, net, fluid)
        plot_invasion_pattern(pk.positions, pk.radii, pk.scene, net.invasion.centres, state,
                              invasion_time=res.invasion_time,
                              title=f"{args.scene}, φ0 = {args.phi0}, θ = {theta:g}°, Ca* = {args.ca}: "
                                    f"{inv.sum()} pores at breakthrough",
                              path=out_dir / f"pattern_{args.scene}_{theta:g}.png")
        import matplotlib.pyplot as plt
        plt.close("all")
    plot_injection_pressure(series, path=out_dir / f"pressure_{args.scene}.png",
                            title=f"{args.scene}, φ0 = {args.phi0}, Ca* = {args.ca} (rigid pack)")
    doc = dict(benchmark="flow_regime_iii", date=time.strftime("%Y-%m-%d %H:%M:%S"),
               device=str(jax.devices()[0]), platform=platform.platform(), cpu_count=os.cpu_count(),
               dtype="float64", scene=args.scene, phi0=args.phi0, capillary_number=args.ca,
               n_grains=len(pk.radii), n_pores=int(valid.sum()), injection_rate=q, runs=runs)
    (out_dir / f"{args.scene}.json").write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()

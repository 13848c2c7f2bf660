"""Quasi-static invasion against OpenPNM, and the touching-throat law in dense packs.

Two parts, each writing its section of benchmarks/results/flow_quasistatic.json (the other
sections are kept):

``ip`` — jwet.flow.quasistatic.invade (burst only, θ = 140°) against OpenPNM 3.x
``InvasionPercolation`` on the same network: the paper-scene packing of
benchmarks/flow_solve.py (13 238 pores; a DEM packing from benchmarks/.cache if present),
exported with jwet.network.export, OpenPNM's ``throat.entry_pressure`` set to jwet's public
per-throat entry pressure (jwet.flow.throats; inlet throats 1/R_in, the port circle; outlet
throats very low so that OpenPNM's first rim pore is its breakthrough). jwet traps during
the invasion, OpenPNM afterwards (``apply_trapping``). Both timed in this one process after a
warm-up call (jwet: compiled; OpenPNM: its numba kernels loaded), best of ``--reps``; the
compile time of jwet apart. Agreement: Jaccard of the invaded sets at breakthrough.

``dense`` — the moving-capacitor dynamics (jwet.flow.driver.run_interface) on the rigid
dense pack (``--scene``, φ0 = 0.84, Ca* = 0.5) at θ = 46°, 90°, 140°: the time-averaged P*
= P_inj d/γ, its range, invaded and trapped pores at breakthrough, stored under ``--label``
(run it once with the jwet of main for "before" and once with this branch for "after").

    python benchmarks/flow_quasistatic.py ip [--theta 140] [--reps 3]
    python benchmarks/flow_quasistatic.py dense --label after [--scene small] [--thetas 46 90 140]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

HERE = Path(__file__).parent
OUT = HERE / "results" / "flow_quasistatic.json"


def _stamp():
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=HERE).stdout.strip()
    except OSError:  # pragma: no cover
        commit = None
    import jwet
    return {"date": time.strftime("%Y-%m-%d %H:%M:%S"), "device": str(jax.devices()[0]),
            "platform": platform.platform(), "cpu_count": os.cpu_count(), "dtype": "float64",
            "jax": jax.__version__, "load_average": load, "commit": commit,
            "jwet_path": str(Path(jwet.__file__).parent), "command": " ".join(sys.argv)}


def _save(section, value):
    doc = json.loads(OUT.read_text()) if OUT.exists() else {"benchmark": "flow_quasistatic"}
    if isinstance(doc.get(section), dict) and isinstance(value, dict) and section == "dense":
        doc[section].update(value)
    else:
        doc[section] = value
    OUT.write_text(json.dumps(doc, indent=1))


def paper_network():
    """The paper-scene rigid packing (DEM cache if present, else flow_solve's geometric one)."""
    import types

    from jwet.io import load_packing

    path = HERE / ".cache" / "packing_paper_0.84.h5"
    if path.exists():
        return load_packing(path), path.name
    sys.path.insert(0, str(HERE))
    from flow_solve import paper_packing

    scene, pos, radii = paper_packing()
    return types.SimpleNamespace(scene=scene, positions=pos, radii=radii), "geometric_paper_0.84_seed0"


def run_ip(args):
    import openpnm as op

    from jwet.coupling import rigid_network
    from jwet.flow import quasistatic as qs
    from jwet.network import network_geometry, network_spec, triangulate
    from jwet.network.export import openpnm_dict

    theta, gamma = args.theta, qs.GAMMA
    pk, name = paper_network()
    spec = network_spec(pk.scene, len(pk.radii))
    topo = triangulate(pk.positions, pk.radii, spec)
    geom = network_geometry(topo, pk.positions, pk.radii, spec)
    net = rigid_network.invasion_network(topo, geom, pk.positions, pk.radii, spec)
    res = {**_stamp(), "scene": pk.scene.name, "packing": name, "n_grains": len(pk.radii),
           "n_pores": int(np.asarray(topo.pore_mask).sum()), "theta_deg": theta, "events": "burst",
           "openpnm_version": op.__version__}

    # jwet: first call (compile + run), then best of reps
    t0 = time.perf_counter()
    inv = qs.invade(net, theta, events="burst", gamma=gamma)   # the same call signature as below
    inv.n_invaded.block_until_ready()
    first = time.perf_counter() - t0
    jw = []
    for k in range(args.reps):
        t0 = time.perf_counter()
        inv = qs.invade(net, theta, events="burst", gamma=gamma * (1.0 + 1e-15 * k))
        inv.n_invaded.block_until_ready()
        jw.append(time.perf_counter() - t0)
    n = int(inv.n_invaded)
    jwet_set = set(np.asarray(inv.order[:n]).tolist())

    # OpenPNM on the exported network, the same per-throat entry pressures
    d = openpnm_dict(topo, geom, spec)
    tmask = np.asarray(topo.throat_mask)
    pe = np.asarray(rigid_network.throat_entry_pressure(topo, geom, pk.positions, pk.radii, spec, theta,
                                                        gamma=gamma))[tmask]
    t_in = np.asarray(topo.throat_inlet)[tmask]
    t_out = np.asarray(topo.throat_outlet)[tmask]
    port = gamma * (1.0 / spec.inner_radius - 2.0 * np.cos(np.deg2rad(theta)) / spec.gap)
    pe = np.where(t_in, port, np.where(t_out, -1e12, pe))
    assert np.all(np.isfinite(pe) | (pe == np.inf)), "entry pressures"
    pores = np.flatnonzero(np.asarray(topo.pore_mask))
    is_out = np.asarray(topo.pore_outlet)[pores]
    pn = op.network.Network(conns=d["throat.conns"], coords=d["pore.coords"])
    phase = op.phase.Phase(network=pn)
    phase["throat.entry_pressure"] = pe

    def openpnm_once():
        ip = op.algorithms.InvasionPercolation(network=pn, phase=phase)
        ip.set_inlet_BC(pores=np.flatnonzero(d["pore.inlet"]))
        ip.run()
        ip.set_outlet_BC(pores=np.flatnonzero(d["pore.outlet"]))
        ip.apply_trapping()
        return ip

    t0 = time.perf_counter()
    openpnm_once()
    op_first = time.perf_counter() - t0
    opt = []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        ip = openpnm_once()
        opt.append(time.perf_counter() - t0)
    seq = np.asarray(ip["pore.invasion_sequence"], float)[: len(pores)]
    seq = np.where(np.isfinite(seq) & (seq >= 0), seq, np.inf)
    bt = np.min(seq[is_out])
    op_set = set(pores[seq <= bt].tolist())
    res.update(
        jwet_first_call_s=first, jwet_compile_s_estimate=first - min(jw), jwet_run_s=min(jw), jwet_runs_s=jw,
        jwet_invasions=n, jwet_status=qs.STATUS_NAMES[int(inv.status)], jwet_trapped=int(inv.n_trapped),
        openpnm_first_call_s=op_first, openpnm_run_s=min(opt), openpnm_runs_s=opt,
        openpnm_invaded_at_breakthrough=len(op_set),
        time_ratio_jwet_over_openpnm=min(jw) / min(opt),
        jaccard=len(op_set & jwet_set) / max(1, len(op_set | jwet_set)),
        only_jwet=len(jwet_set - op_set), only_openpnm=len(op_set - jwet_set),
        same_breakthrough_pore=bool(pores[np.argmin(np.where(is_out, seq, np.inf))] == int(inv.order[n - 1])))
    print(json.dumps(res, indent=1))
    _save("ip", res)


def run_dense(args):
    from jwet.coupling.rigid_network import rigid_flow_network
    from jwet.flow import driver
    from jwet.flow import interface as fi
    from jwet.flow import trapping as tr
    from jwet.grains.packing import pack
    from jwet.io import load_packing, save_packing
    from jwet.scene import scene_by_name

    path = HERE / ".cache" / f"packing_{args.scene}_{args.phi0}.h5"
    if path.exists():
        pk = load_packing(path)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        pk = pack(scene_by_name(args.scene), args.phi0, seed=7)
        save_packing(path, pk)
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    q = fi.rate_for_capillary_number(args.ca, pk.scene)
    gd = 13e-3 / pk.scene.mean_diameter
    valid = np.asarray(net.invasion.pore_mask)
    runs = {}
    for theta in args.thetas:
        fluid = fi.paper_fluids(theta, q)
        res = driver.run_interface(net, fluid, raise_on_error=False, max_steps=args.max_steps)
        state = np.asarray(res.final.pore_state)
        dt = np.diff(np.concatenate([[0.0], res.time]))
        p_mean = float(np.sum(res.inlet_pressure * dt) / max(np.sum(dt), 1e-300))
        runs[f"{theta:g}"] = dict(
            status=res.message, steps=int(res.final.n_steps), invaded_at_breakthrough=int(np.sum((state == tr.INVADED) & valid)),
            trapped=int(np.sum(state == tr.TRAPPED)), mean_p_star=p_mean / gd,
            max_p_star=float(np.max(res.inlet_pressure) / gd), min_p_star=float(np.min(res.inlet_pressure) / gd),
            fraction_of_time_p_negative=float(np.sum(dt * (res.inlet_pressure < 0)) / max(np.sum(dt), 1e-300)),
            volume_error=res.volume_error(), wall_s=res.wall_time)
        print(json.dumps({theta: runs[f"{theta:g}"]}), flush=True)
    _save("dense", {args.label: {**_stamp(), "scene": args.scene, "phi0": args.phi0, "capillary_number": args.ca,
                                 "packing": path.name, "n_pores": int(valid.sum()), "runs": runs}})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="part", required=True)
    a = sub.add_parser("ip")
    a.add_argument("--theta", type=float, default=140.0)
    a.add_argument("--reps", type=int, default=3)
    b = sub.add_parser("dense")
    b.add_argument("--label", required=True)
    b.add_argument("--scene", default="small")
    b.add_argument("--phi0", type=float, default=0.84)
    b.add_argument("--ca", type=float, default=0.5)
    b.add_argument("--thetas", type=float, nargs="+", default=[46.0, 90.0, 140.0])
    b.add_argument("--max-steps", type=int, default=20_000)
    args = ap.parse_args(argv)
    (run_ip if args.part == "ip" else run_dense)(args)


if __name__ == "__main__":
    main()

"""DEM throughput: particle-steps per second of the full grain step, jwet against LAMMPS.

The full step is what every relaxation runs: contacts (Hertz-Mindlin with history,
each pair once on the half list of jax-md's Dense list), both walls, Cundall damping
and velocity Verlet, with the neighbour-list update. ``--full-list`` also times the
step on the full list (each pair from both sides, as ``dyn.step`` and the batched
steps run it), float64, for the half/full ratio. Sizes: N ≈ 1000 (the 'medium' scene at φ0 = 0.84), the paper scene (φ0 = 0.84,
6480 grains) and a larger one ('large', 26 000 grains). jwet runs in float64 and float32;
compile time is measured apart from run time. LAMMPS (``pair granular`` hertz/material +
mindlin/force, ``fix damping/cundall``, 1 MPI rank) runs the same packing, same Δt and
step count, in the same process, one after the other; the ratio is the number to quote
(the machines are shared and noisy).

Packings: 'medium' and 'paper' are DEM packings from :func:`jwet.grains.packing.pack`
(cached in benchmarks/.cache/); 'large' is a jittered triangular lattice of the same
grains at φ = 0.84 (generating a 26 000-grain DEM packing takes longer than the benchmark),
relaxed for a few hundred steps so that it carries contact forces.

    python benchmarks/dem_throughput.py [--sizes medium paper large] [--steps 1000] [--no-lammps]
        [--cpu 0] [--lattice paper] [--full-list]

Threads: the process pins itself to one core (``--cpu``, ``os.sched_setaffinity``) and
XLA runs single-threaded (``--xla_cpu_multi_thread_eigen=false`` in ``XLA_FLAGS``,
set before jax is imported), as LAMMPS does (1 MPI rank, ``OMP_NUM_THREADS=1``, same
process, same core). Both wall time and CPU time (``time.process_time``) of the timed
runs are recorded: on a shared, oversubscribed machine the wall time mostly measures
the wait for the core, the CPU time what each code needs; the ratios are given for both.
``--lattice NAME`` uses the jittered lattice (relaxed 300 steps) for a scene whose DEM
packing is not cached (making the paper-scene packing can take longer than the run).

Writes benchmarks/results/dem_throughput.json.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import sys
import time
from pathlib import Path


def _pin(argv):
    """Pin to one core and make XLA single-threaded, before jax starts its thread pool."""
    cpu = 0
    args = list(sys.argv[1:] if argv is None else argv)
    if "--cpu" in args:
        cpu = int(args[args.index("--cpu") + 1])
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
    os.environ["OMP_NUM_THREADS"] = "1"
    return cpu


PINNED_CPU = _pin(None) if __name__ == "__main__" else None

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jwet import io  # noqa: E402
from jwet.grains import dynamics as dyn  # noqa: E402
from jwet.grains.packing import draw_radii, pack  # noqa: E402
from jwet.grains.state import Grains  # noqa: E402
from jwet.params import GrainMaterial  # noqa: E402
from jwet.scene import scene_by_name  # noqa: E402

CACHE = ROOT / "benchmarks" / ".cache"
RESULT = ROOT / "benchmarks" / "results" / "dem_throughput.json"
PHI0 = 0.84


def lattice_packing(scene, phi0, seed=0):
    """Grains of the scene's law on a jittered triangular lattice filling the annulus at φ0."""
    rng = np.random.default_rng(seed)
    radii = draw_radii(scene, phi0, rng)
    n = radii.size
    rmax = radii.max()
    # lattice spacing a: one site per grain over the part of the annulus the centres can reach
    usable = math.pi * ((scene.outer_radius - rmax) ** 2 - (scene.inner_radius + rmax) ** 2)
    a = math.sqrt(2 * usable / (math.sqrt(3) * n)) * 0.99
    rows = np.arange(-scene.outer_radius, scene.outer_radius, a * math.sqrt(3) / 2)
    sites = []
    for k, y in enumerate(rows):
        xs = np.arange(-scene.outer_radius, scene.outer_radius, a) + (a / 2 if k % 2 else 0)
        sites.extend((x, y) for x in xs)
    sites = np.array(sites)
    r = np.hypot(sites[:, 0], sites[:, 1])
    sites = sites[(r > scene.inner_radius + rmax) & (r < scene.outer_radius - rmax)]
    if len(sites) < n:
        raise RuntimeError(f"lattice has {len(sites)} sites for {n} grains")
    sites = sites[rng.permutation(len(sites))[:n]]
    sites += rng.uniform(-0.02, 0.02, sites.shape) * a
    return sites, radii


def get_packing(name, lattice=()):
    scene = scene_by_name(name)
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"packing_{name}_{PHI0:.2f}.h5"
    if name == "large" or (name in lattice and not path.exists()):
        pos, radii = lattice_packing(scene, PHI0)
        return scene, pos, radii, "jittered triangular lattice (see module docstring)"
    if path.exists():
        p = io.load_packing(path)
    else:
        print(f"  generating the {name} packing (cached at {path}) ...", flush=True)
        p = pack(scene, PHI0, seed=0)
        io.save_packing(path, p)
    return scene, p.positions, p.radii, "jwet.grains.packing.pack (DEM radius growth), seed 0"


@functools.partial(jax.jit, static_argnames=("dem", "n_steps"))
def full_list_scan(dem, state, grains, mat, dt, n_steps):
    """``run_scan`` on the full list: ``dyn.step`` (each pair from both sides) in a scan."""

    def body(s, _):
        new = dyn.step(dem, s, grains, mat, dt)
        return jax.tree.map(lambda old, fresh: jnp.where(s.error != 0, old, fresh), s, new), None

    return jax.lax.scan(body, state, None, length=n_steps)[0]


def time_jwet(scene, positions, radii, n_steps, dtype, settle_steps=0, full_list=False):
    mat = GrainMaterial().as_arrays(dtype)
    n = radii.size
    grains = Grains(jnp.asarray(radii, dtype), jnp.ones(n, bool))
    dem = dyn.dem_for_scene(scene, n, n_parked=0)
    dt = dyn.default_time_step(grains, GrainMaterial())
    state = dyn.init_state(dem, jnp.asarray(positions, dtype), grains, mat)
    if settle_steps:
        state = dyn.run(dem, state, grains, mat, dt, settle_steps)
    dt_arr = jnp.asarray(dt, dtype)
    t0 = time.perf_counter()
    loop = full_list_scan if full_list else dyn.run_scan
    compiled = loop.lower(dem, state, grains, mat, dt_arr, n_steps).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm = compiled(state, grains, mat, dt_arr)
    warm.position.block_until_ready()
    first = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    out = compiled(warm, grains, mat, dt_arr)
    out.position.block_until_ready()
    run, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, _, pairs, walls = dyn.contacts_now(dem, out, grains, mat)
    return dict(
        dtype=jnp.dtype(dtype).name,
        neighbor_list="full (each pair from both sides, dyn.step)" if full_list else "half (each pair once, run_scan)",
        n_grains=int(n),
        n_steps=int(n_steps),
        dt=float(dt),
        compile_seconds=compile_s,
        first_run_seconds=first,
        run_seconds=run,
        cpu_seconds=cpu,
        particle_steps_per_second=n * n_steps / run,
        particle_steps_per_cpu_second=n * n_steps / cpu,
        neighbor_capacity=int(out.neighbors.idx.shape[1]),
        contacts=int(np.asarray(pairs["in_contact"]).sum() // 2 + np.asarray(walls["in_contact"]).sum()),
        error=int(out.error),
    ), np.asarray(out.position)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["medium", "paper", "large"])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--out", default=str(RESULT))
    ap.add_argument("--cpu", type=int, default=0, help="the core both codes are pinned to")
    ap.add_argument("--lattice", nargs="*", default=[], help="scenes that use the lattice if no DEM packing is cached")
    ap.add_argument("--no-float32", action="store_true")
    ap.add_argument("--full-list", action="store_true",
                    help="also time the full-list step (float64) for the half/full ratio")
    args = ap.parse_args(argv)

    lammps_fn = None
    if not args.no_lammps:
        try:
            sys.path.insert(0, str(ROOT / "benchmarks"))
            from peers.lammps_dem import run_lammps_dem as lammps_fn  # noqa: E402
        except Exception as err:  # the peers extra is optional
            print(f"LAMMPS not available ({err}); jwet only", flush=True)

    results = []
    load_before = os.getloadavg()
    for name in args.sizes:
        scene, pos, radii, how = get_packing(name, args.lattice)
        print(f"{name}: {radii.size} grains", flush=True)
        settle = 300 if how.startswith("jittered") else 0
        row = dict(scene=name, phi0=PHI0, packing=how, n_grains=int(radii.size))
        r64, pos64 = time_jwet(scene, pos, radii, args.steps, jnp.float64, settle)
        print(f"  jwet float64: {r64['particle_steps_per_second']:.3g} particle-steps/s "
              f"(compile {r64['compile_seconds']:.1f} s, run {r64['run_seconds']:.2f} s, {r64['contacts']} contacts)",
              flush=True)
        row["jwet"] = [r64]
        if args.full_list:
            rf, _ = time_jwet(scene, pos, radii, args.steps, jnp.float64, settle, full_list=True)
            print(f"  jwet float64, full list: {rf['particle_steps_per_second']:.3g} particle-steps/s "
                  f"(half list / full list {r64['particle_steps_per_cpu_second'] / rf['particle_steps_per_cpu_second']:.2f}"
                  " in CPU time)", flush=True)
            row["jwet_full_list"] = rf
            row["half_over_full_list_cpu_time"] = (r64["particle_steps_per_cpu_second"]
                                                   / rf["particle_steps_per_cpu_second"])
        if not args.no_float32:
            r32, _ = time_jwet(scene, pos, radii, args.steps, jnp.float32, settle)
            print(f"  jwet float32: {r32['particle_steps_per_second']:.3g} particle-steps/s "
                  f"(compile {r32['compile_seconds']:.1f} s)", flush=True)
            row["jwet"].append(r32)
        if lammps_fn is not None:
            # LAMMPS starts from the configuration jwet timed (after the same settling).
            start = pos if not settle else pos64
            lam = lammps_fn(np.asarray(start), radii, inner_radius=scene.inner_radius,
                            outer_radius=scene.outer_radius, dt=r64["dt"], n_steps=args.steps)
            lam.pop("final_positions", None)
            row["lammps"] = lam
            for r in row["jwet"]:
                row[f"ratio_jwet_{r['dtype']}_over_lammps"] = (r["particle_steps_per_second"]
                                                              / lam["particle_steps_per_second"])
                row[f"ratio_jwet_{r['dtype']}_over_lammps_cpu_time"] = (r["particle_steps_per_cpu_second"]
                                                                       / lam["particle_steps_per_cpu_second"])
            print(f"  LAMMPS:       {lam['particle_steps_per_second']:.3g} particle-steps/s; jwet/LAMMPS "
                  + ", ".join(f"{k[11:]} {v:.2f}" for k, v in row.items() if k.startswith("ratio_")), flush=True)
        results.append(row)

    doc = dict(
        benchmark="dem_throughput",
        description=__doc__.split("\n\n")[0],
        date=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        device=str(jax.devices()[0]),
        backend=jax.default_backend(),
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
        jax_version=jax.__version__,
        threads=(f"both pinned to core {PINNED_CPU} (os.sched_setaffinity); XLA single-threaded "
                 f"(XLA_FLAGS={os.environ.get('XLA_FLAGS')}); LAMMPS 1 MPI rank, OMP_NUM_THREADS=1, same process"
                 if PINNED_CPU is not None else "not pinned (imported, not run as a script)"),
        load_average_before=load_before,
        load_average_after=os.getloadavg(),
        command="python benchmarks/dem_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        results=results,
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

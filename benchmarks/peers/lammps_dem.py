"""LAMMPS half of the side-by-side DEM throughput benchmark.

``run_lammps_dem`` sets up a 2D packing of disks in an annulus in LAMMPS with the contact model of
jwet (Hertz normal force, Mindlin incremental tangential force with Coulomb slip, no viscous damping,
Cundall local damping), runs it once to warm up and times a second run of the same length.

Setup, as LAMMPS commands (all returned in ``result["commands"]``):

- ``units si``, ``dimension 2``, ``atom_style sphere``, ``boundary f f p`` (z periodic),
  ``comm_modify vel yes``; grains read from a data file with diameter and density per grain, which
  gives sphere mass rho (4/3) pi R^3 also in 2D; fix nve/sphere uses I = (2/5) m R^2.
- ``pair_style granular`` with ``hertz/material E 0 nu tangential mindlin/force NULL 0 mu damping
  viscoelastic`` (E = 2G(1 + nu); normal and tangential damping 0).
- Walls: two ``fix wall/gran/region`` with the same granular model on cylinder regions about z: the
  inner one with ``side out`` (grains live outside the port circle), the outer one with ``side in``.
  The wall has E* = E/(2(1 - nu^2)) and G* = G/(2(2 - nu)), as two identical grains. Quirks measured
  in LAMMPS 2025.7.22 (one grain pressed 1 um into each wall): a cylinder region reports its
  curvature radius as 2 Rw (region_cylinder.cpp stores +-2*radius), so the Hertz contact radius is
  R* = 2Rw R/(2Rw + R) at the convex port wall (130.4 um for R = 150 um, Rw = 0.5 mm; a true curved
  wall gives 115.4 um, a flat one 150 um) and 2Rw R/(2Rw - R) at the concave rim; and the wall torque
  lever is the full radius R, not R - delta/2 as between two grains. Neither matters for timing.
- ``fix damping/cundall alpha alpha`` (linear and angular; GRANULAR package, present in LAMMPS
  2025.7.22). If a build lacks it, the run is undamped and the result says so.
- ``neighbor 0.1*mean_diameter bin``, ``neigh_modify delay 0 every 1 check yes``.
- One MPI rank (the Python module in a plain process), ``OMP_NUM_THREADS=1``, no /omp styles.

Run as a script for a demo on a few hundred random disks::

    python benchmarks/peers/lammps_dem.py [--n 400] [--steps 2000]
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def import_lammps():
    """Import the ``lammps`` Python module, preloading the MPI library shipped in the environment.

    The PyPI wheel ``lammps[mpi]`` links against ``libmpi.so.12``, which lives in ``<prefix>/lib`` of
    the virtual environment; without ``LD_LIBRARY_PATH`` pointing there the import fails with an
    OSError. Preloading the library with RTLD_GLOBAL has the same effect. Raises ImportError when
    LAMMPS is not usable.
    """
    try:
        import lammps  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"lammps is not installed: {exc}") from exc
    for lib in ("libmpi.so.12", "libmpi.so"):
        path = os.path.join(sys.prefix, "lib", lib)
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            except OSError:
                pass
            break
    import lammps

    try:
        probe = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except OSError as exc:
        raise ImportError(f"the LAMMPS shared library does not load: {exc}") from exc
    ok = probe.has_package("GRANULAR")
    probe.close()
    if not ok:
        raise ImportError("this LAMMPS build lacks the GRANULAR package")
    return lammps


def _lammps_version(lmp) -> str:
    from importlib import metadata

    try:
        pip_version = metadata.version("lammps")
    except metadata.PackageNotFoundError:
        pip_version = "unknown"
    return f"{lmp.version()} (python package lammps {pip_version})"


def _write_data(path: Path, positions, radii, density, velocities, half_box, z_half):
    n = len(radii)
    # plain Python floats: repr() of a numpy scalar is 'np.float64(...)' under numpy 2
    radii = [float(r) for r in radii]
    positions = np.asarray(positions, dtype=float).tolist()
    if velocities is not None:
        velocities = np.asarray(velocities, dtype=float).tolist()
    half_box, z_half, density = float(half_box), float(z_half), float(density)
    lines = [
        "jwet benchmark packing (written by benchmarks/peers/lammps_dem.py)",
        "",
        f"{n} atoms",
        "1 atom types",
        "",
        f"{-half_box!r} {half_box!r} xlo xhi",
        f"{-half_box!r} {half_box!r} ylo yhi",
        f"{-z_half!r} {z_half!r} zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    # atom-ID atom-type diameter density x y z
    for i in range(n):
        lines.append(
            f"{i + 1} 1 {2.0 * radii[i]!r} {density!r} {positions[i][0]!r} {positions[i][1]!r} 0.0"
        )
    if velocities is not None:
        lines += ["", "Velocities", ""]
        # atom-ID vx vy vz wx wy wz (atom_style sphere)
        for i in range(n):
            lines.append(f"{i + 1} {velocities[i][0]!r} {velocities[i][1]!r} 0.0 0.0 0.0 0.0")
    path.write_text("\n".join(lines) + "\n")


def run_lammps_dem(
    positions,
    radii,
    *,
    inner_radius,
    outer_radius,
    shear_modulus=50e6,
    poisson_ratio=0.5,
    friction=0.3,
    density=1040.0,
    local_damping=0.7,
    dt,
    n_steps,
    velocities=None,
) -> dict:
    """Time ``n_steps`` of LAMMPS on a 2D annulus packing (SI units, centred on the origin).

    Parameters: ``positions`` (N, 2) in metres, ``radii`` (N,), ``velocities`` (N, 2) or None (rest).
    LAMMPS runs ``run 0`` (setup), ``run n_steps`` (warm-up) and then ``run n_steps pre no post no``,
    timed with the wall clock.

    Returns a dict: ``particle_steps_per_second`` (n_grains * n_steps / seconds), ``seconds`` (the
    timed run, wall clock), ``cpu_seconds`` and ``particle_steps_per_cpu_second`` (the same run in
    process CPU time), ``n_steps``, ``n_grains``, ``lammps_version``, ``setup_seconds`` (instance, commands,
    data file and ``run 0``), ``warmup_seconds``, ``commands`` (every LAMMPS command, in order; the
    data file named in ``read_data`` is temporary), ``final_positions`` (N x 2 list, ordered as the
    input, after 2 n_steps steps), ``damping`` (what damped the run), ``threads``, ``mpi_ranks``,
    ``neighbor_skin``, ``n_outside_annulus`` (grains whose centre ended outside the walls, should be 0).
    """
    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    n = radii.shape[0]
    if positions.shape != (n, 2):
        raise ValueError(f"positions must be (N, 2) with N = len(radii) = {n}, got {positions.shape}")
    if velocities is not None:
        velocities = np.asarray(velocities, dtype=float)
        if velocities.shape != (n, 2):
            raise ValueError(f"velocities must be (N, 2), got {velocities.shape}")
    if not 0.0 < inner_radius < outer_radius:
        raise ValueError("need 0 < inner_radius < outer_radius")
    n_steps = int(n_steps)

    os.environ["OMP_NUM_THREADS"] = "1"
    lammps = import_lammps()

    shear_modulus, poisson_ratio = float(shear_modulus), float(poisson_ratio)
    friction, density, local_damping = float(friction), float(density), float(local_damping)
    young = 2.0 * shear_modulus * (1.0 + poisson_ratio)
    model = (
        f"hertz/material {young!r} 0.0 {poisson_ratio!r} "
        f"tangential mindlin/force NULL 0.0 {friction!r} damping viscoelastic"
    )
    skin = 0.1 * float(np.mean(2.0 * radii))
    half_box = 1.05 * outer_radius + 2.0 * float(radii.max())
    z_half = float(radii.max())

    t0 = time.perf_counter()
    lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    try:
        has_cundall = lmp.has_style("fix", "damping/cundall")
        with tempfile.TemporaryDirectory(prefix="jwet_lammps_") as tmp:
            data_file = Path(tmp) / "grains.data"
            _write_data(data_file, positions, radii, density, velocities, half_box, z_half)
            commands = [
                "units si",
                "dimension 2",
                "atom_style sphere",
                "atom_modify map array",
                "boundary f f p",
                "comm_modify vel yes",
                f"read_data {data_file}",
                "pair_style granular",
                f"pair_coeff * * {model}",
                f"neighbor {skin!r} bin",
                "neigh_modify delay 0 every 1 check yes",
                f"region port cylinder z 0.0 0.0 {float(inner_radius)!r} INF INF side out",
                f"region rim cylinder z 0.0 0.0 {float(outer_radius)!r} INF INF side in",
                f"fix wall_port all wall/gran/region granular {model} region port",
                f"fix wall_rim all wall/gran/region granular {model} region rim",
                "fix integrate all nve/sphere",
            ]
            if has_cundall:
                commands.append(f"fix damp all damping/cundall {local_damping!r} {local_damping!r}")
                damping = f"fix damping/cundall {local_damping!r} {local_damping!r} (linear and angular)"
            else:
                damping = (
                    "none: this LAMMPS build has no fix damping/cundall; the run is undamped "
                    "(Cundall damping costs a few flops per grain, so timings stay comparable)"
                )
            commands += [
                "fix twod all enforce2d",
                f"timestep {float(dt)!r}",
                "thermo 0",
                "run 0",
            ]
            for c in commands:
                lmp.command(c)
            mass = np.asarray(lmp.numpy.extract_atom("rmass"))
            ids = np.asarray(lmp.numpy.extract_atom("id"))
            expect = density * 4.0 / 3.0 * math.pi * radii[ids - 1] ** 3
            if not np.allclose(mass, expect, rtol=1e-12, atol=0.0):
                raise RuntimeError("LAMMPS did not give the grains sphere mass rho (4/3) pi R^3")
            t1 = time.perf_counter()
            warmup_cmd = f"run {n_steps}"
            lmp.command(warmup_cmd)
            t2, c2 = time.perf_counter(), time.process_time()
            timed_cmd = f"run {n_steps} pre no post no"
            lmp.command(timed_cmd)
            t3, c3 = time.perf_counter(), time.process_time()
            commands += [warmup_cmd, timed_cmd]

        ids = np.asarray(lmp.numpy.extract_atom("id")).copy()
        x = np.asarray(lmp.numpy.extract_atom("x"))[:, :2].copy()
        final = np.empty((n, 2))
        final[ids - 1] = x[: len(ids)]
        n_atoms = int(lmp.get_natoms())
        threads = int(lmp.extract_setting("nthreads"))
        ranks = int(lmp.extract_setting("world_size"))
        version = _lammps_version(lmp)
    finally:
        lmp.close()
    if n_atoms != n:
        raise RuntimeError(f"LAMMPS lost grains: {n} in, {n_atoms} out")
    r = np.hypot(final[:, 0], final[:, 1])
    seconds = t3 - t2
    return {
        "particle_steps_per_second": n * n_steps / seconds,
        "seconds": seconds,
        "cpu_seconds": c3 - c2,
        "particle_steps_per_cpu_second": n * n_steps / (c3 - c2),
        "n_steps": n_steps,
        "n_grains": n,
        "lammps_version": version,
        "setup_seconds": t1 - t0,
        "warmup_seconds": t2 - t1,
        "commands": commands,
        "final_positions": final.tolist(),
        "damping": damping,
        "threads": threads,
        "mpi_ranks": ranks,
        "neighbor_skin": skin,
        "n_outside_annulus": int(np.sum((r < inner_radius) | (r > outer_radius))),
    }


def random_annulus_packing(n, inner_radius, outer_radius, mean_radius, *, spread=0.1, seed=0,
                           max_tries=200000):
    """Random non-overlapping disks inside an annulus (random sequential addition).

    Radii are normal with relative standard deviation ``spread`` (clipped to +-2 sigma); each disk
    keeps clear of both walls. Raises RuntimeError when ``n`` disks do not fit in ``max_tries``.
    """
    rng = np.random.default_rng(seed)
    radii = mean_radius * np.clip(1.0 + spread * rng.standard_normal(n), 1.0 - 2 * spread,
                                  1.0 + 2 * spread)
    pos = np.empty((n, 2))
    placed = 0
    tries = 0
    while placed < n:
        tries += 1
        if tries > max_tries:
            raise RuntimeError(f"placed only {placed} of {n} disks")
        rad = radii[placed]
        rr = math.sqrt(rng.uniform((inner_radius + rad) ** 2, (outer_radius - rad) ** 2))
        phi = rng.uniform(0.0, 2.0 * math.pi)
        p = np.array([rr * math.cos(phi), rr * math.sin(phi)])
        if placed:
            d = np.hypot(*(pos[:placed] - p).T)
            if np.any(d < radii[:placed] + rad):
                continue
        pos[placed] = p
        placed += 1
    return pos, radii


def _demo(argv=None) -> int:
    import argparse
    import json

    parser = argparse.ArgumentParser(description="LAMMPS DEM throughput on a random annulus packing")
    parser.add_argument("--n", type=int, default=400, help="number of disks")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--dt", type=float, default=3.1e-7)
    parser.add_argument("--speed", type=float, default=0.05, help="random initial speed scale, m/s")
    args = parser.parse_args(argv)

    mean_r = 150e-6
    inner = 0.5e-3
    # annulus area for a disk area fraction of about 0.5
    outer = math.sqrt(inner**2 + args.n * mean_r**2 / 0.5)
    pos, radii = random_annulus_packing(args.n, inner, outer, mean_r, seed=1)
    rng = np.random.default_rng(2)
    vel = args.speed * rng.standard_normal((args.n, 2))
    res = run_lammps_dem(pos, radii, inner_radius=inner, outer_radius=outer, dt=args.dt,
                         n_steps=args.steps, velocities=vel)
    shown = {k: v for k, v in res.items() if k != "final_positions"}
    print(json.dumps(shown, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(_demo())

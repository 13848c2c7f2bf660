"""Accuracy against cost of the DEM time step, and where the integrator fails.

A head-on Hertz collision of two paper grains (R = 150 µm, E* = 1e8 Pa, ρ = 1040 kg/m³) is
run at time steps from 0.002 T_R to beyond the stability limit, and a stiff one (approach
speed 5 m/s, so the contact is stiffer) is added to locate the failure. For each Δt:
the relative errors of the contact time t_c and the peak overlap δ_max against Hertz theory
(docs/model.md §R2.5), the restitution (1 without damping), the steps per contact (the cost),
the largest ω Δt seen (the stability number that jwet checks, ω² = k/m_eff with the
contact's tangent stiffness), and the error bits jwet raised.

    python benchmarks/dem_timestep.py

Writes benchmarks/results/dem_timestep.json and benchmarks/results/dem_timestep.png.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jwet.grains import dynamics as dyn  # noqa: E402
from jwet.grains.state import GrainError, Grains  # noqa: E402
from jwet.params import GrainMaterial, rayleigh_time  # noqa: E402

R = 150e-6
OUT = ROOT / "benchmarks" / "results"


def hertz_theory(v, rho=1040.0, e_star=1e8):
    m = rho * 4 / 3 * math.pi * R**3
    m_star, r_star = m / 2, R / 2
    t_c = 2.868 * (m_star**2 / (r_star * e_star**2 * v)) ** 0.2
    d_max = (15 * m_star * v**2 / (16 * e_star * math.sqrt(r_star))) ** 0.4
    return t_c, d_max


def collide(v, dt):
    """Run one head-on collision at approach speed v with step dt; sample every step."""
    mat = GrainMaterial(local_damping=0.0).as_arrays()
    grains = Grains(jnp.array([R, R]), jnp.ones(2, bool))
    dem = dyn.make_dem(0.5e-3, 13.25e-3, 2, R, n_parked=0)
    gap = min(0.5 * v * dt, 1e-6)  # contact starts within the first step or two
    x0 = np.array([[6e-3 - R - gap / 2, 0.0], [6e-3 + R + gap / 2, 0.0]])
    state = dyn.init_state(dem, x0, grains, mat, velocity=np.array([[v / 2, 0.0], [-v / 2, 0.0]]))
    t_c, _ = hertz_theory(v)
    n = int(3 * t_c / dt) + 4

    @jax.jit
    def trajectory(s):
        def body(s, _):
            s = dyn.step(dem, s, grains, mat, dt)
            sep = jnp.linalg.norm(s.position[1] - s.position[0])
            return s, (2 * R - sep, s.velocity[1, 0] - s.velocity[0, 0], s.error)

        return jax.lax.scan(body, s, None, length=n)

    _, (overlap, vrel, err) = trajectory(state)
    overlap, vrel, err = map(np.asarray, (overlap, vrel, err))
    return np.concatenate([[-gap], overlap]), vrel, int(np.bitwise_or.reduce(err))


def measure(v, dt):
    overlap, vrel, err = collide(v, dt)
    t_c, d_max = hertz_theory(v)
    row = dict(approach_speed=v, dt=dt, error_bits=err, error=GrainError.describe(err))
    inside = np.nonzero(overlap > 0)[0]
    if err or len(inside) < 2 or inside[-1] + 1 >= len(overlap):
        row.update(ok=False)
        return row

    def crossing(a, b):
        return a + (0 - overlap[a]) / (overlap[b] - overlap[a])

    i0, i1 = inside[0], inside[-1]
    contact = (crossing(i1, i1 + 1) - crossing(i0 - 1, i0)) * dt
    row.update(
        ok=True,
        steps_per_contact=contact / dt,
        contact_time_rel_error=contact / t_c - 1,
        peak_overlap_rel_error=overlap.max() / d_max - 1,
        restitution=float(vrel[-1] / v),
        max_omega_dt=float(math.sqrt(2 * 1e8 * math.sqrt(R / 2 * overlap.max())
                                     / (1040 * 4 / 3 * math.pi * R**3 / 2)) * dt),
    )
    return row


def main():
    t_r = rayleigh_time(R, GrainMaterial())
    fractions = [0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0, 8.0]
    rows = []
    t0 = time.perf_counter()
    for v in (0.2, 5.0):
        for f in fractions:
            row = measure(v, f * t_r)
            row["dt_over_rayleigh"] = f
            rows.append(row)
            tag = (f"t_c err {row['contact_time_rel_error']:+.2e}, δ err {row['peak_overlap_rel_error']:+.2e}, "
                   f"e = {row['restitution']:.6f}, {row['steps_per_contact']:.0f} steps/contact, "
                   f"ωΔt = {row['max_omega_dt']:.3f}") if row["ok"] else f"FAILED: {row['error']}"
            print(f"v = {v:4.1f} m/s, Δt = {f:6.3f} T_R: {tag}", flush=True)
    doc = dict(
        benchmark="dem_timestep",
        description=__doc__.split("\n\n")[0],
        device=str(jax.devices()[0]),
        dtype="float64",
        rayleigh_time=t_r,
        default_dt_over_rayleigh=dyn.DEFAULT_DT_FRACTION,
        seconds=time.perf_counter() - t0,
        command="python benchmarks/dem_timestep.py",
        rows=rows,
    )
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "dem_timestep.json").write_text(json.dumps(doc, indent=2))
    plot(rows, OUT / "dem_timestep.png")
    print(f"wrote {OUT / 'dem_timestep.json'} and .png")


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4), dpi=130)
    for v, marker in ((0.2, "o"), (5.0, "s")):
        sel = [r for r in rows if r["approach_speed"] == v and r["ok"]]
        bad = [r for r in rows if r["approach_speed"] == v and not r["ok"]]
        f = [r["dt_over_rayleigh"] for r in sel]
        ax[0].loglog(f, [abs(r["contact_time_rel_error"]) + 1e-16 for r in sel], marker + "-", label=f"t_c, v = {v} m/s")
        ax[0].loglog(f, [abs(r["peak_overlap_rel_error"]) + 1e-16 for r in sel], marker + "--", label=f"δ_max, v = {v} m/s")
        for r in bad:
            ax[0].axvline(r["dt_over_rayleigh"], color="r", alpha=0.3)
        ax[1].loglog([r["steps_per_contact"] for r in sel], [abs(r["peak_overlap_rel_error"]) + 1e-16 for r in sel],
                     marker + "-", label=f"v = {v} m/s")
    ax[0].axvline(0.2, color="k", ls=":", label="jwet default 0.2 T_R")
    ax[0].set_xlabel("Δt / T_R (Rayleigh time of the grain)")
    ax[0].set_ylabel("relative error against Hertz theory")
    ax[0].set_title("accuracy against time step (red: jwet reported failure)", fontsize=9)
    ax[0].legend(fontsize=7)
    ax[1].set_xlabel("steps per contact (cost)")
    ax[1].set_ylabel("|δ_max error|")
    ax[1].set_title("accuracy against cost", fontsize=9)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


if __name__ == "__main__":
    main()

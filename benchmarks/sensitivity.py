"""Sensitivities of jwet's outcomes, the cost of a gradient, and a θ calibration with optax.

    python benchmarks/sensitivity.py      # writes benchmarks/results/sensitivity.json
                                          # and docs/img/sensitivity_calibration.png

On the mini pack (jwet.sensitivity.examples: 93 grains, 222 pores), at the paper's material
(G = 50 MPa, ν = 0.5) and fluids (water into oil, γ = 13 mN/m, Ca* = 0.5, θ = 120°):

1. the loaded pack's equilibrium (φ, P, τ_max, cavity radius) and its implicit derivative
   in (G, μ): elasticities d ln y / d ln p; time and memory of the Jacobian against the
   forward root;
2. the first 6 steps of the rigid-pack injection: elasticities of the last breakpoint time
   and P_inj in (θ, γ, η_inv, η_def, Q); time and memory of the forward-mode Jacobian
   against the forward replay;
3. the run to breakthrough: central differences (±2 %) of P_inj at breakthrough, its
   maximum and the breakthrough time in (θ, γ, η_def, Q) (forward runs: the event sequence
   changes over a whole run, so these are finite differences, not derivatives);
4. θ recovered by optax's SGD from a synthetic P_inj(t) made at θ = 120°, starting at 96° (−20 %).

Compile time is reported apart from run time (the median of 3 runs). Other work shared
the 2 CPU cores while this ran: timings are noisy, compare the ratios.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jwet.coupling.rigid_network import rigid_flow_network  # noqa: E402
from jwet.flow import interface as fi  # noqa: E402
from jwet.params import GrainMaterial  # noqa: E402
from jwet.sensitivity import calibrate as cal  # noqa: E402
from jwet.sensitivity import equilibrium as eq  # noqa: E402
from jwet.sensitivity import events as evs  # noqa: E402
from jwet.sensitivity import examples as ex  # noqa: E402
from jwet.sensitivity import outcomes as outc  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "sensitivity.json"
FIG = ROOT / "docs" / "img" / "sensitivity_calibration.png"
PACK = ROOT / "tests" / "data" / "mini_pack_phi080_seed3.npz"


def timed(fn, *args, repeats=3):
    """(compile + first run [s], median run [s], output, temp memory [bytes] of the compiled program)."""
    jfn = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jfn.lower(*args).compile()
    out = jax.block_until_ready(compiled(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    try:
        mem = compiled.memory_analysis()
        memory = int(mem.temp_size_in_bytes + mem.output_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        memory = None
    return first, float(np.median(runs)), out, memory


def equilibrium_part(pos, rad):
    lp = ex.loaded_pack(pos, rad, material=GrainMaterial(friction=0.1),
                        load=ex.shear_load(pos, radial=2e-4, azimuthal=1e-3))
    mat = lp.material.replace(friction=jnp.asarray(0.099))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    s = ex.MINI_SCENE
    window = (s.inner_radius + 0.5 * s.mean_diameter, s.outer_radius - 0.5 * s.mean_diameter)
    names = ("phi", "pressure", "tau_max", "cavity_radius")

    def outcome(gm):
        p = eq.EquilibriumParams(prm.material.replace(shear_modulus=gm[0], friction=gm[1]), prm.external_force,
                                 prm.radius)
        q = eq.equilibrium(ref, p)
        m = eq.pack_measures(q, ref, p, window)
        cavity = jnp.min(jnp.linalg.norm(q[0], axis=1) - p.radius)
        return jnp.stack([m.phi, m.pressure, m.tau_max, cavity])

    gm0 = jnp.array([float(mat.shear_modulus), float(mat.friction)])
    f_c, f_run, y, f_mem = timed(outcome, gm0)
    j_c, j_run, jac, j_mem = timed(jax.jacfwd(outcome), gm0)
    r_c, r_run, _, r_mem = timed(jax.jacrev(outcome), gm0)
    elas = {n: {"G": float(jac[i, 0] * gm0[0] / y[i]), "mu": float(jac[i, 1] * gm0[1] / y[i])}
            for i, n in enumerate(names)}
    return dict(
        n_grains=int(len(rad)), n_contacts=int(ref.pair_contact.sum()) // 2 + int(ref.wall_contact.sum()),
        n_sliding=int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum()), mu_relax=0.1, mu_reference=0.099,
        load="2e-4 N radial on every grain + 1e-3 N azimuthal beyond r = 1 mm", window_m=list(window),
        values=dict(zip(names, map(float, y))), elasticities=elas,
        forward=dict(compile_s=f_c, run_s=f_run, memory_bytes=f_mem),
        jacfwd=dict(compile_s=j_c, run_s=j_run, memory_bytes=j_mem),
        jacrev=dict(compile_s=r_c, run_s=r_run, memory_bytes=r_mem),
    )


def flow_window_part(net, fluid, k=6):
    w = evs.record_window(net, fluid, k)
    p0 = evs.fluid_vector(fluid)

    def last(p):
        t, pin = evs.window_signal(net, w, p)
        return jnp.stack([t[-1], pin[-1]])

    f_c, f_run, y, f_mem = timed(last, p0)
    j_c, j_run, jac, j_mem = timed(evs.jacfwd(last), p0)
    elas = {n: {"t_last": float(jac[0, i] * p0[i] / y[0]), "p_inj_last": float(jac[1, i] * p0[i] / y[1])}
            for i, n in enumerate(evs.FLUID_PARAMS)}
    return dict(steps=k, fire=w.fire.tolist(), t_last_s=float(y[0]), p_inj_last_pa=float(y[1]),
                elasticities=elas, forward=dict(compile_s=f_c, run_s=f_run, memory_bytes=f_mem),
                jacfwd=dict(compile_s=j_c, run_s=j_run, memory_bytes=j_mem))


def breakthrough_part(net, fluid, rel=0.02):
    t0 = time.perf_counter()
    out = outc.breakthrough_elasticities(net, fluid, rel)
    out["wall_s_all_runs"] = time.perf_counter() - t0
    return out


def calibration_part(net, q):
    hidden, start, k = 120.0, 96.0, 6
    times, obs = cal.observe(net, fi.paper_fluids(hidden, q), k, 12)
    t0 = time.perf_counter()
    res = cal.calibrate_theta(net, fi.paper_fluids(start, q), times, obs, n_steps=k + 4, iterations=25,
                              optimizer=optax.sgd(0.3), progress=lambda th, l: print(f"  theta {th:.3f} loss {l:.3e}", flush=True))
    wall = time.perf_counter() - t0
    return dict(hidden_deg=hidden, start_deg=start, optimizer="sgd(0.3) on u = theta/100", samples=len(times),
                window_steps=k, theta=res.theta, loss=res.loss, grad=res.grad, samples_used=res.samples_used,
                final_deg=res.final, error_deg=res.final - hidden, wall_s=wall)


def figure(c):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    a.plot(c["theta"], "o-", ms=3)
    a.axhline(c["hidden_deg"], color="k", ls="--", lw=0.8, label="hidden θ")
    a.set_xlabel("iteration")
    a.set_ylabel("θ [deg]")
    a.legend()
    b.semilogy(c["loss"], "o-", ms=3)
    b.set_xlabel("iteration")
    b.set_ylabel("loss (mean squared relative P_inj misfit)")
    fig.suptitle("Calibration of θ from a synthetic P_inj(t) (mini pack, optax SGD)")
    fig.tight_layout()
    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG, dpi=120)


def main():
    pos, rad = ex.mini_packing(cache=PACK)
    net, _ = rigid_flow_network(pos, rad, ex.MINI_SCENE)
    q = fi.rate_for_capillary_number(0.5, ex.MINI_SCENE)
    fluid = fi.paper_fluids(120.0, q)
    result = dict(device=jax.devices()[0].device_kind, platform=platform.platform(), dtype="float64",
                  jax_version=jax.__version__, optax_version=optax.__version__, scene="mini (R_out 1.7 mm, phi0 0.80)",
                  n_pores=int(np.asarray(net.invasion.pore_mask).sum()),
                  note="other work shared the 2 CPU cores (load average ~10): timings are noisy")
    parts = [("calibration", lambda: calibration_part(net, q)),
             ("equilibrium", lambda: equilibrium_part(pos, rad)),
             ("flow_window", lambda: flow_window_part(net, fluid)),
             ("breakthrough", lambda: breakthrough_part(net, fluid))]
    only = set(sys.argv[1:])
    for name, fn in parts:
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        print(name, flush=True)
        result[name] = fn()
        result[name]["part_wall_s"] = time.perf_counter() - t0
        # read-modify-write: parts may run in separate processes (python benchmarks/sensitivity.py PART ...)
        merged = {**(json.loads(OUT.read_text()) if OUT.exists() else {}), **result}
        OUT.write_text(json.dumps(merged, indent=1))
        if name == "calibration":
            figure(result[name])
        print(json.dumps(result[name], indent=1)[:2000], flush=True)


if __name__ == "__main__":
    main()

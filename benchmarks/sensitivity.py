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
4. θ recovered by optax's SGD from a synthetic P_inj(t) made at θ = 120°, starting at 96° (−20 %);
5. (``small_window``, ``small_equilibrium``) parts 1–2's cost comparison on the ``small`` scene
   (582 grains, 1248 pores), with the dense and the matrix-free (GMRES) equilibrium solves;
6. (``cavity_growth``) the cavity of a coupled tiny run (θ = 120°, φ0 = 0.77) after a fixed
   injected volume: central differences (±2 %) in θ, G, μ, Q, γ (forward runs);
   ``cavity_growth_gamma`` adds γ alone to the stored table (against a rerun base);
   ``cavity_growth_wide`` the same secants at ±10 %; ``cavity_noise`` the round-off noise
   floor of one run (6 runs from the packing moved by 1e-12 R_min) and which stored secants it
   resolves; ``cavity_ensemble`` the table on ensemble means (8 moved packings per point,
   ±10 %, with standard errors): the table to read, since one coupled run is a sample of a
   run that is chaotic at round-off (docs/sensitivity.md, "Cavity growth");
7. (``small_preconditioner``) the block-Jacobi preconditioned Newton–Krylov equilibrium
   against the dense one and the unpreconditioned GMRES on the ``small`` scene, one process;
8. (``material_calibration``) G and μ recovered together by optax's L-BFGS from the creep
   (P, displacement field) of the loaded mini pack after a friction drop, from 20 % off;
   writes docs/img/sensitivity_calibration_material.png.

Compile time is reported apart from run time (the median of 3 runs). Other work shared
the 2 CPU cores while this ran: timings are noisy, compare the ratios.
"""

from __future__ import annotations

import functools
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
    """(compile + first run [s], median run [s], output, temp + output memory [bytes] or None):
    :func:`timed_parts` in the tuple form the mini-pack parts record."""
    t, out = timed_parts(fn, *args, repeats=repeats)
    mem = t["memory"]
    memory = None if mem is None else mem["temp_bytes"] + mem["output_bytes"]
    return t["compile_s"] + t["first_run_s"], t["run_s"], out, memory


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


SMALL_PACK = ROOT / "benchmarks" / ".cache" / "packing_small_0.84_seed7.h5"


def small_packing():
    """The ``small`` scene at φ0 = 0.84, seed 7 (cached in benchmarks/.cache, as regime_runs.py)."""
    from jwet.grains.packing import pack
    from jwet.io import load_packing, save_packing
    from jwet.scene import scene_by_name

    if SMALL_PACK.exists():
        return load_packing(SMALL_PACK)
    pk = pack(scene_by_name("small"), 0.84, seed=7)
    SMALL_PACK.parent.mkdir(parents=True, exist_ok=True)
    save_packing(SMALL_PACK, pk)
    return pk


def memory_parts(compiled):
    """Bytes of a compiled program: arguments, outputs, temporaries (None where not reported)."""
    try:
        m = compiled.memory_analysis()
        return dict(argument_bytes=int(m.argument_size_in_bytes), output_bytes=int(m.output_size_in_bytes),
                    temp_bytes=int(m.temp_size_in_bytes))
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def timed_parts(fn, *args, repeats=2):
    """dict(compile_s, first_run_s, run_s (median of ``repeats``), memory), output."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    comp = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    runs = runs or [first]            # repeats=0: the first run is the run time (programs of minutes)
    mem = memory_parts(compiled)
    if mem is not None:
        mem["temp_plus_output_mib"] = (mem["temp_bytes"] + mem["output_bytes"]) / 2**20
    return dict(compile_s=comp, first_run_s=first, run_s=float(np.median(runs)), memory=mem), out


def small_cost_part(newton_steps=4, k=6, parts=("equilibrium", "flow_window")):
    """Cost of a gradient against its forward run on the ``small`` scene (~580 grains).

    (a) the loaded pack's equilibrium: forward root + measures, jacfwd with the dense and
    the GMRES tangent solve, jacrev (dense); (b) the injection window (k steps): forward
    replay against its forward-mode Jacobian in the 5 fluid parameters."""
    from jwet.scene import scene_by_name

    pk = small_packing()
    scene = scene_by_name("small")
    pos, rad = np.asarray(pk.positions), np.asarray(pk.radii)
    out = dict(scene="small (R_out 4.0 mm), phi0 0.84, seed 7", n_grains=int(len(rad)), newton_steps=newton_steps)

    if "flow_window" in parts:
        out["flow_window"] = _small_window(pos, rad, scene, k)
    if "equilibrium" not in parts:
        return out

    # (a) equilibrium
    t0 = time.perf_counter()
    load = ex.shear_load(pos, radial=2e-4, azimuthal=1e-3, r_shear=2.5e-3)
    lp = ex.loaded_pack(pos, rad, scene=scene, material=GrainMaterial(friction=0.1), load=load, max_steps=200_000)
    out["dem_relax_s"] = time.perf_counter() - t0
    out["dem_relax_steps"] = int(np.asarray(lp.result.steps)) if hasattr(lp.result, "steps") else None
    mat = lp.material.replace(friction=jnp.asarray(0.099))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    window = (scene.inner_radius + 0.5 * scene.mean_diameter, scene.outer_radius - 0.5 * scene.mean_diameter)
    out.update(n_unknowns=3 * int(len(rad)),
               n_contacts=int(ref.pair_contact.sum()) // 2 + int(ref.wall_contact.sum()),
               n_sliding=int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum()),
               load="2e-4 N radial on every grain + 1e-3 N azimuthal beyond r = 2.5 mm")

    def outcome(gm, solver="dense"):
        p = eq.EquilibriumParams(prm.material.replace(shear_modulus=gm[0], friction=gm[1]), prm.external_force,
                                 prm.radius)
        q = eq.equilibrium(ref, p, newton_steps=newton_steps, solver=solver, newton_solver=solver)
        m = eq.pack_measures(q, ref, p, window)
        cavity = jnp.min(jnp.linalg.norm(q[0], axis=1) - p.radius)
        return jnp.stack([m.phi, m.pressure, m.tau_max, cavity, eq.residual_ratio(q, ref, p)])

    gm0 = jnp.array([float(mat.shear_modulus), float(mat.friction)])
    # the dense programs take minutes per run here (one SVD of n x n per Newton step): one
    # timed run after the compiled first run; the GMRES ones the median of 3
    eqm = {}
    eqm["forward_gmres"], yg = timed_parts(lambda g: outcome(g, "gmres"), gm0, repeats=3)
    print("  eq forward gmres", eqm["forward_gmres"], yg, flush=True)
    eqm["jacfwd_gmres"], jg = timed_parts(jax.jacfwd(lambda g: outcome(g, "gmres")), gm0, repeats=3)
    print("  eq jacfwd gmres", eqm["jacfwd_gmres"], flush=True)
    eqm["forward_dense"], y = timed_parts(outcome, gm0, repeats=1)
    print("  eq forward dense", eqm["forward_dense"], y, flush=True)
    eqm["jacfwd_dense"], jd = timed_parts(jax.jacfwd(outcome), gm0, repeats=1)
    print("  eq jacfwd dense", eqm["jacfwd_dense"], flush=True)
    eqm["jacrev_dense"], jr = timed_parts(jax.jacrev(outcome), gm0, repeats=1)
    print("  eq jacrev dense", eqm["jacrev_dense"], flush=True)
    names = ("phi", "pressure", "tau_max", "cavity_radius")
    jd, jg, jr, y, yg = map(np.asarray, (jd, jg, jr, y, yg))
    scale = np.abs(jd[:4]).max(axis=1, keepdims=True)
    out["equilibrium"] = dict(
        residual_ratio_dense=float(y[4]), residual_ratio_gmres=float(yg[4]),
        values=dict(zip(names, map(float, y[:4]))),
        gmres_vs_dense_values_max_rel=float(np.max(np.abs(yg[:4] - y[:4]) / np.abs(y[:4]))),
        elasticities={n: {"G": float(jd[i, 0] * gm0[0] / y[i]), "mu": float(jd[i, 1] * gm0[1] / y[i])}
                      for i, n in enumerate(names)},
        gmres_vs_dense_max_rel=float(np.max(np.abs(jg[:4] - jd[:4]) / scale)),
        jacrev_vs_jacfwd_max_rel=float(np.max(np.abs(jr[:4] - jd[:4]) / scale)),
        **eqm)
    for key, fwd in (("jacfwd_dense", "forward_dense"), ("jacrev_dense", "forward_dense"),
                     ("jacfwd_gmres", "forward_gmres"), ("forward_gmres", "forward_dense")):
        out["equilibrium"][key][f"run_ratio_to_{fwd}"] = eqm[key]["run_s"] / eqm[fwd]["run_s"]
        if eqm[key]["memory"] and eqm[fwd]["memory"]:
            out["equilibrium"][key][f"memory_ratio_to_{fwd}"] = (eqm[key]["memory"]["temp_plus_output_mib"]
                                                                 / eqm[fwd]["memory"]["temp_plus_output_mib"])

    return out


def small_loaded_pack():
    """The loaded, DEM-relaxed small pack of ``small_cost_part`` (μ 0.1, reference at μ 0.099)."""
    from jwet.scene import scene_by_name

    pk = small_packing()
    scene = scene_by_name("small")
    pos, rad = np.asarray(pk.positions), np.asarray(pk.radii)
    t0 = time.perf_counter()
    load = ex.shear_load(pos, radial=2e-4, azimuthal=1e-3, r_shear=2.5e-3)
    lp = ex.loaded_pack(pos, rad, scene=scene, material=GrainMaterial(friction=0.1), load=load, max_steps=200_000)
    relax_s = time.perf_counter() - t0
    mat = lp.material.replace(friction=jnp.asarray(0.099))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    window = (scene.inner_radius + 0.5 * scene.mean_diameter, scene.outer_radius - 0.5 * scene.mean_diameter)
    return lp, ref, prm, mat, window, relax_s


def small_preconditioner_part(newton_steps=4, newton_steps_gmres=6):
    """The block-Jacobi preconditioned Newton–Krylov equilibrium against the dense one on the
    ``small`` scene, side by side in one process: forward (root + measures) and the Jacobian
    in (G, μ); the dense values and Jacobian come from one program (vmapped jvps). Each path
    takes the Newton steps it needs from the DEM state (ratio 1e-7): dense 4 (ratio 1e-12),
    Newton–Krylov 6 (2.5e-13; 3.3e-10 after 4)."""
    lp, ref, prm, mat, window, relax_s = small_loaded_pack()
    n = int(ref.position.shape[0])
    out = dict(scene="small (R_out 4.0 mm), phi0 0.84, seed 7", n_grains=n, n_unknowns=3 * n,
               newton_steps=newton_steps, newton_steps_gmres=newton_steps_gmres, dem_relax_s=relax_s,
               n_contacts=int(ref.pair_contact.sum()) // 2 + int(ref.wall_contact.sum()),
               n_sliding=int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum()),
               gmres=dict(tol=eq.GMRES_TOL, restart=eq.GMRES_RESTART, maxiter=eq.GMRES_MAXITER,
                          block_regularisation=eq.BLOCK_REG, shift_preconditioned=eq.SHIFT_PRECONDITIONED,
                          shift_unpreconditioned=eq.SHIFT),
               load_average_before=list(__import__("os").getloadavg()))

    def outcome(gm, solver="dense", preconditioner="block_jacobi"):
        p = eq.EquilibriumParams(prm.material.replace(shear_modulus=gm[0], friction=gm[1]), prm.external_force,
                                 prm.radius)
        q = eq.equilibrium(ref, p, newton_steps=newton_steps if solver == "dense" else newton_steps_gmres,
                           solver=solver, newton_solver=solver, preconditioner=preconditioner)
        m = eq.pack_measures(q, ref, p, window)
        cavity = jnp.min(jnp.linalg.norm(q[0], axis=1) - p.radius)
        return jnp.stack([m.phi, m.pressure, m.tau_max, cavity, eq.residual_ratio(q, ref, p)])

    def value_and_jac(fn):
        def both(gm):
            y, jt = jax.vmap(lambda t: jax.jvp(fn, (gm,), (t,)))(jnp.eye(2, dtype=gm.dtype))
            return y[0], jt.T
        return both

    gm0 = jnp.array([float(mat.shear_modulus), float(mat.friction)])
    bj = functools.partial(outcome, solver="gmres")
    t = {}
    t["forward_gmres_block_jacobi"], yb = timed_parts(bj, gm0, repeats=3)
    print("  forward gmres bj", t["forward_gmres_block_jacobi"], yb, flush=True)
    t["jacfwd_gmres_block_jacobi"], jb = timed_parts(jax.jacfwd(bj), gm0, repeats=2)
    print("  jacfwd gmres bj", t["jacfwd_gmres_block_jacobi"], flush=True)
    t["forward_gmres_none"], yn = timed_parts(functools.partial(outcome, solver="gmres", preconditioner="none"),
                                              gm0, repeats=0)
    print("  forward gmres none", t["forward_gmres_none"], yn, flush=True)
    t["forward_dense"], yd = timed_parts(outcome, gm0, repeats=0)
    print("  forward dense", t["forward_dense"], yd, flush=True)
    t["values_and_jacfwd_dense"], (yd2, jd) = timed_parts(value_and_jac(outcome), gm0, repeats=0)
    print("  values + jacfwd dense", t["values_and_jacfwd_dense"], flush=True)
    yb, jb, yn, yd, jd = map(np.asarray, (yb, jb, yn, yd, jd))
    scale = np.abs(jd[:4]).max(axis=1, keepdims=True)
    names = ("phi", "pressure", "tau_max", "cavity_radius")
    r_bar = float(jnp.mean(prm.radius))
    out.update(
        residual_ratio=dict(dense=float(yd[4]), gmres_block_jacobi=float(yb[4]), gmres_none=float(yn[4])),
        values_dense=dict(zip(names, map(float, yd[:4]))),
        block_jacobi_vs_dense_values_max_rel=float(np.max(np.abs(yb[:4] - yd[:4]) / np.abs(yd[:4]))),
        none_vs_dense_values_max_rel=float(np.max(np.abs(yn[:4] - yd[:4]) / np.abs(yd[:4]))),
        block_jacobi_vs_dense_jacobian_max_rel=float(np.max(np.abs(jb[:4] - jd[:4]) / scale)),
        block_jacobi_vs_dense_jacobian_max_rel_per_entry=float(np.max(np.abs(jb[:4] - jd[:4]) / np.abs(jd[:4]))),
        elasticities_dense={n: {"G": float(jd[i, 0] * gm0[0] / yd[i]), "mu": float(jd[i, 1] * gm0[1] / yd[i])}
                            for i, n in enumerate(names)},
        mean_radius_m=r_bar, load_average_after=list(__import__("os").getloadavg()), **t)
    ratios = {}
    for key in t:
        ratios[key] = dict(run_to_forward_dense=t[key]["run_s"] / t["forward_dense"]["run_s"])
        if t[key]["memory"] and t["forward_dense"]["memory"]:
            ratios[key]["memory_to_forward_dense"] = (t[key]["memory"]["temp_plus_output_mib"]
                                                      / t["forward_dense"]["memory"]["temp_plus_output_mib"])
    ratios["jacfwd_gmres_block_jacobi_to_its_forward"] = (t["jacfwd_gmres_block_jacobi"]["run_s"]
                                                          / t["forward_gmres_block_jacobi"]["run_s"])
    out["ratios"] = ratios
    return out


def _small_window(pos, rad, scene, k):
    """(b) the injection window on the rigid small pack."""
    net, _ = rigid_flow_network(pos, rad, scene)
    fluid = fi.paper_fluids(120.0, fi.rate_for_capillary_number(0.5, scene))
    t0 = time.perf_counter()
    w = evs.record_window(net, fluid, k)
    rec_s = time.perf_counter() - t0
    p0 = evs.fluid_vector(fluid)

    def last(p):
        t, pin = evs.window_signal(net, w, p)
        return jnp.stack([t[-1], pin[-1]])

    fw = {}
    fw["forward"], yw = timed_parts(last, p0)
    print("  window forward", fw["forward"], flush=True)
    fw["jacfwd"], jw = timed_parts(evs.jacfwd(last), p0)
    print("  window jacfwd", fw["jacfwd"], flush=True)
    jw, yw = np.asarray(jw), np.asarray(yw)
    fw["jacfwd"]["run_ratio_to_forward"] = fw["jacfwd"]["run_s"] / fw["forward"]["run_s"]
    if fw["jacfwd"]["memory"] and fw["forward"]["memory"]:
        fw["jacfwd"]["memory_ratio_to_forward"] = (fw["jacfwd"]["memory"]["temp_plus_output_mib"]
                                                   / fw["forward"]["memory"]["temp_plus_output_mib"])
    return dict(
        n_pores=int(np.asarray(net.invasion.pore_mask).sum()), steps=k, record_s=rec_s, fire=w.fire.tolist(),
        t_last_s=float(yw[0]), p_inj_last_pa=float(yw[1]),
        elasticities={n: {"t_last": float(jw[0, i] * p0[i] / yw[0]), "p_inj_last": float(jw[1, i] * p0[i] / yw[1])}
                      for i, n in enumerate(evs.FLUID_PARAMS)}, **fw)


#: The injected volume at which the cavity is read [m³]: ~0.6 port volumes π r_in² h of the tiny
#: scene, ~10 % of its pore space at φ0 = 0.77 (some 20 pores: a short window of the run).
CAVITY_VOLUME = 1.5e-10
TINY_PACK = ROOT / "benchmarks" / ".cache" / "packing_tiny_0.77_seed7.h5"


#: The parameters of the cavity table, in its row order.
CAVITY_PARAMS = ("contact_angle", "shear_modulus", "friction", "injection_rate", "surface_tension")


def _show_cavity(name, r):
    """One line of progress per coupled run of the cavity parts."""
    print(f"  {name}: {({k: round(r[k], 6) for k in outc.CAVITY_OUTCOMES})} steps {r['coupling_steps']}", flush=True)


def cavity_part(theta=120.0, phi0=0.77, rel=0.02, injected_volume=None, params=CAVITY_PARAMS, merge=False):
    """Cavity growth of a coupled run on the tiny scene (θ = 120°, φ0 = 0.77, Ca* = 0.5):
    central-difference secants (±rel) of the cavity at a fixed injected volume.

    ``merge``: add ``params`` to the stored table (``cavity_growth`` in the JSON) instead of
    replacing it; the base run is redone and its difference from the stored base recorded
    (``base_rerun_max_rel_diff``: the stored secants hold only if it is at round-off)."""
    pk, fluid, _ = _tiny_cavity_case(theta, phi0)
    v_star = CAVITY_VOLUME if injected_volume is None else injected_volume
    t0 = time.perf_counter()

    base = outc.cavity_growth(pk, fluid, GrainMaterial(), v_star)
    _show_cavity("base", base)
    out = dict(scene="tiny (R_out 2.5 mm), seed 7", theta_deg=theta, phi0=phi0, n_grains=int(pk.n_grains),
               capillary_number=0.5, base_series=base["series"], elasticities={})
    if merge:
        stored = json.loads(OUT.read_text())["cavity_growth"]
        out = {**stored, "elasticities": dict(stored["elasticities"])}
        out["base_rerun_max_rel_diff"] = max(abs(base[k] - stored["base"][k]) / abs(stored["base"][k])
                                             for k in outc.CAVITY_OUTCOMES)
        print("  base rerun vs stored, max rel diff", out["base_rerun_max_rel_diff"], flush=True)
    for name in params:
        one = outc.cavity_growth_elasticities(pk, fluid, GrainMaterial(), v_star, rel=rel, params=(name,),
                                              base=base, progress=_show_cavity)
        if merge:   # the stored secants keep their base; the merged ones are against the rerun's
            out["base_rerun"] = one["base"]
            out["secants_against_base_rerun"] = sorted({*out.get("secants_against_base_rerun", []), name})
        else:
            out.update({k: v for k, v in one.items() if k != "elasticities"})
        out["elasticities"].update(one["elasticities"])
        out["wall_s_all_runs" if not merge else f"wall_s_{name}"] = time.perf_counter() - t0
        # partial results after each parameter (a long part on a loaded machine)
        OUT.write_text(json.dumps({**json.loads(OUT.read_text()), "cavity_growth": out}, indent=1))
    return out


def _tiny_cavity_case(theta=120.0, phi0=0.77):
    """The tiny pack (seed 7), its fluids at Ca* = 0.5, the nominal material: the cavity case."""
    from jwet.grains.packing import pack
    from jwet.io import load_packing, save_packing
    from jwet.scene import scene_by_name

    if TINY_PACK.exists():
        pk = load_packing(TINY_PACK)
    else:
        pk = pack(scene_by_name("tiny"), phi0, seed=7)
        TINY_PACK.parent.mkdir(parents=True, exist_ok=True)
        save_packing(TINY_PACK, pk)
    return pk, fi.paper_fluids(theta, fi.rate_for_capillary_number(0.5, pk.scene)), GrainMaterial()


def cavity_noise_part(n_runs=6, displacement=1e-12):
    """The round-off noise floor of the cavity table (``outcomes.cavity_growth_noise``): the
    nominal run from the packing moved by 1e-12 R_min, ``n_runs`` times, and what it makes of
    each stored secant (``secant_noise`` at the table's step; ``resolved``: |E| > 2 σ_E)."""
    pk, fluid, mat = _tiny_cavity_case()
    stored = json.loads(OUT.read_text())["cavity_growth"]

    t0 = time.perf_counter()
    noise = outc.cavity_growth_noise(pk, fluid, mat, CAVITY_VOLUME, n_runs=n_runs, displacement=displacement,
                                     progress=_show_cavity)
    noise["wall_s"] = time.perf_counter() - t0
    steps = {"elasticities": stored["relative_step"], "elasticities_rel_0.1": 0.1}   # table: its ±step
    for key, rel in steps.items():
        if key not in stored:
            continue
        tab = stored[key]
        sig = outc.secant_noise(noise, stored["base"], rel)
        noise[f"secant_std_rel_{rel:g}"] = sig
        noise[f"resolved_rel_{rel:g}"] = {p: {k: bool(abs(row[k]) > 2 * sig[k]) for k in outc.CAVITY_OUTCOMES}
                                         for p, row in tab.items()}
    return {**stored, "noise": noise}


def cavity_wide_part(rel=0.1):
    """The cavity table at ±``rel`` (10 %) on the stored base: a step 5× the default, for the
    secants that the round-off noise hides at 2 % (``cavity_noise``)."""
    pk, fluid, mat = _tiny_cavity_case()
    stored = json.loads(OUT.read_text())["cavity_growth"]
    base = {**stored["base"], "series": stored["base_series"]}

    t0 = time.perf_counter()
    one = outc.cavity_growth_elasticities(pk, fluid, mat, CAVITY_VOLUME, rel=rel, base=base, progress=_show_cavity,
                                          params=CAVITY_PARAMS)
    return {**stored, f"elasticities_rel_{rel:g}": one["elasticities"], f"wall_s_rel_{rel:g}": time.perf_counter() - t0}


def cavity_ensemble_part(rel=0.1, n_runs=8):
    """The cavity table on ensemble means (``outcomes.cavity_ensemble_elasticities``):
    ``n_runs`` packings moved by 1e-12 R_min at p₀, p₊ and p₋ (±``rel``), the elasticity of
    the mean with its standard error."""
    pk, fluid, mat = _tiny_cavity_case()
    stored = json.loads(OUT.read_text())["cavity_growth"]

    t0 = time.perf_counter()
    ens = outc.cavity_ensemble_elasticities(pk, fluid, mat, CAVITY_VOLUME, rel=rel, n_runs=n_runs,
                                            params=CAVITY_PARAMS, progress=_show_cavity)
    ens["wall_s"] = time.perf_counter() - t0
    return {**stored, "ensemble": ens}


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


#: The (G, μ) calibration: DEM relaxation at MU_RELAX, hidden friction MU_HIDDEN (the contacts
#: with |F_t| ≥ MU_HIDDEN F_n slide), hidden G the paper's; start 20 % off in both.
MU_RELAX, MU_HIDDEN, START_FACTORS = 0.1, 0.09, (1.2, 0.8)
FIG_MATERIAL = ROOT / "docs" / "img" / "sensitivity_calibration_material.png"


def material_calibration_part(pos, rad):
    """G and μ recovered together from the creep (P, u) of the loaded mini pack after a
    friction drop (jwet.sensitivity.calibrate_material), with optax's L-BFGS."""
    from jwet.sensitivity import calibrate_material as cm

    t0 = time.perf_counter()
    lp = ex.loaded_pack(pos, rad, material=GrainMaterial(friction=MU_RELAX),
                        load=ex.shear_load(pos, radial=2e-4, azimuthal=1e-3))
    relax_s = time.perf_counter() - t0
    mat = lp.material.replace(friction=jnp.asarray(MU_HIDDEN))
    ref = eq.reference_from_state(lp.dem, lp.state, lp.grains, mat, lp.load)
    prm = eq.params_from(mat, lp.grains, lp.load)
    s = ex.MINI_SCENE
    window = (s.inner_radius + 0.5 * s.mean_diameter, s.outer_radius - 0.5 * s.mean_diameter)
    g_star, mu_star = float(mat.shear_modulus), MU_HIDDEN
    kw = dict(newton_steps=8)
    target = jax.jit(lambda: cm.creep(ref, prm, g_star, mu_star, window, **kw))()
    cond = cm.jacobian_conditioning(ref, prm, g_star, mu_star, window, target=target, **kw)
    print("  conditioning", cond, flush=True)
    start = (START_FACTORS[0] * g_star, START_FACTORS[1] * mu_star)
    t0 = time.perf_counter()
    res = cm.calibrate_material(ref, prm, target, start, window, iterations=30, **kw,
                                progress=lambda g, mu, l: print(f"  G {g:.7e} mu {mu:.7f} loss {l:.3e}", flush=True))
    wall = time.perf_counter() - t0
    g, mu = res.final
    return dict(hidden=dict(shear_modulus=g_star, friction=mu_star), mu_relax=MU_RELAX, start=list(start),
                optimizer="optax.lbfgs() (zoom line search) on v = (ln G/G0, ln mu/mu0)", newton_steps=8,
                n_contacts=int(ref.pair_contact.sum()) // 2 + int(ref.wall_contact.sum()),
                n_sliding=int(ref.pair_sliding.sum()) // 2 + int(ref.wall_sliding.sum()),
                observation=dict(pressure_pa=float(target.pressure),
                                 displacement_norm_m=float(jnp.linalg.norm(target.displacement)),
                                 displacement_max_m=float(jnp.max(jnp.abs(target.displacement)))),
                conditioning=cond, shear_modulus=res.shear_modulus, friction=res.friction, loss=res.loss,
                grad_norm=res.grad_norm, iterations=res.iterations,
                rel_error=dict(shear_modulus=g / g_star - 1.0, friction=mu / mu_star - 1.0),
                dem_relax_s=relax_s, wall_s=wall)


def figure_material(c):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    a.plot(np.asarray(c["shear_modulus"]) / c["hidden"]["shear_modulus"], "o-", ms=3, label="G / G*")
    a.plot(np.asarray(c["friction"]) / c["hidden"]["friction"], "s-", ms=3, label="μ / μ*")
    a.axhline(1.0, color="k", ls="--", lw=0.8)
    a.set_xlabel("iteration")
    a.set_ylabel("parameter / hidden value")
    a.legend()
    b.semilogy(np.maximum(c["loss"], 1e-30), "o-", ms=3)
    b.set_xlabel("iteration")
    b.set_ylabel("loss (P and displacement misfit)")
    fig.suptitle("G and μ from the creep of a loaded pack (mini pack, optax L-BFGS, start 20 % off)")
    fig.tight_layout()
    FIG_MATERIAL.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIG_MATERIAL, dpi=120)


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
    import functools
    import os

    pos, rad = ex.mini_packing(cache=PACK)
    q = fi.rate_for_capillary_number(0.5, ex.MINI_SCENE)
    fluid = fi.paper_fluids(120.0, q)
    net = functools.cache(lambda: rigid_flow_network(pos, rad, ex.MINI_SCENE)[0])   # built when a mini part runs
    result = dict(device=jax.devices()[0].device_kind, platform=platform.platform(), dtype="float64",
                  jax_version=jax.__version__, optax_version=optax.__version__, scene="mini (R_out 1.7 mm, phi0 0.80)",
                  note="other work shared the 2 CPU cores (load average per part in load_average): "
                  "timings are noisy, compare the ratios measured in one part")
    parts = [("calibration", lambda: calibration_part(net(), q)),
             ("equilibrium", lambda: equilibrium_part(pos, rad)),
             ("flow_window", lambda: flow_window_part(net(), fluid)),
             ("breakthrough", lambda: breakthrough_part(net(), fluid)),
             ("small_window", lambda: small_cost_part(parts=("flow_window",))),
             ("small_equilibrium", lambda: small_cost_part(parts=("equilibrium",))),
             ("small_preconditioner", small_preconditioner_part),
             ("material_calibration", lambda: material_calibration_part(pos, rad)),
             ("cavity_growth", cavity_part),
             ("cavity_growth_gamma", lambda: cavity_part(params=("surface_tension",), merge=True)),
             ("cavity_growth_wide", cavity_wide_part),
             ("cavity_noise", cavity_noise_part),
             ("cavity_ensemble", cavity_ensemble_part)]
    only = set(sys.argv[1:])
    for name, fn in parts:
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        print(name, flush=True)
        key = "cavity_growth" if name.startswith("cavity_") else name   # these merge into the cavity table
        result[key] = fn()
        result[key]["part_wall_s" if key == name else f"part_wall_s_{name}"] = time.perf_counter() - t0
        result[key]["load_average_after" if key == name else f"load_average_after_{name}"] = list(os.getloadavg())
        if net.cache_info().currsize:
            result["n_pores"] = int(np.asarray(net().invasion.pore_mask).sum())
        # read-modify-write: parts may run in separate processes (python benchmarks/sensitivity.py PART ...)
        merged = {**(json.loads(OUT.read_text()) if OUT.exists() else {}), **result}
        OUT.write_text(json.dumps(merged, indent=1))
        if name == "calibration":
            figure(result[name])
        if name == "material_calibration":
            figure_material(result[name])
        print(json.dumps(result[key], indent=1)[:2000], flush=True)


if __name__ == "__main__":
    main()

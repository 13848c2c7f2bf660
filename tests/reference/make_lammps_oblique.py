"""Generate ``tests/data/lammps_oblique_impact.json``: two-grain impacts computed by LAMMPS.

The reference data let the JAX grain code (jwet.grains) be cross-checked against an independent
implementation of the same contact law: Hertz normal force, Mindlin incremental ("force history")
tangential force with a Coulomb clip, no damping, 2D disks carrying sphere mass and inertia, velocity
Verlet integration.

Four cases, two free grains each (no walls, no gravity):

a. ``head_on``: equal grains (R = 150 um), relative approach speed 0.2 m/s. Checked here against
   the analytic Hertz values (contact time, maximum overlap, restitution 1) to 1e-3.
b. ``oblique_stick_slip``: R1 = 150 um, R2 = 120 um, relative normal speed 0.2 m/s and relative
   tangential speed 0.05 m/s: the contact sticks first and slides later.
c. ``oblique_grazing``: same grains, normal 0.1 m/s, tangential 0.5 m/s: slides throughout.
d. ``spin``: same grains, normal 0.2 m/s, no tangential velocity, grain 1 spinning at 500 rad/s.

Each case places the grains so that they touch (centres on the x axis, contact point at the
origin) 20.5 time steps after the start, which puts the first contact inside a step, not on one.

Run from the repository root (needs the ``peers`` extra)::

    python tests/reference/make_lammps_oblique.py

``--check`` runs the cases and the assertions without writing the file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from peers.lammps_dem import import_lammps  # noqa: E402  (one loader for both LAMMPS scripts)

OUT_PATH = Path(__file__).resolve().parents[1] / "data" / "lammps_oblique_impact.json"

# Material (SI). E = 2G(1 + nu); LAMMPS's hertz/material takes E and nu and forms
# E* = 1/((1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j) = E/(2(1 - nu^2)) and, for mindlin with k_t = NULL,
# G* = 1/(2(2 - nu_i)(1 + nu_i)/E_i + ...) = G/(2(2 - nu)).
SHEAR_MODULUS = 50e6
POISSON = 0.5
YOUNG = 2.0 * SHEAR_MODULUS * (1.0 + POISSON)
FRICTION = 0.3
DENSITY = 1040.0
DT = 2e-8
N_STEPS = 700
OUTPUT_EVERY = 10
PRE_CONTACT_STEPS = 20.5  # time to first touch, in steps

PAIR_COEFF = (
    f"pair_coeff * * hertz/material {YOUNG!r} 0.0 {POISSON!r} "
    f"tangential mindlin/force NULL 0.0 {FRICTION!r} damping viscoelastic"
)

CASES = {
    "head_on": dict(r1=150e-6, r2=150e-6, v_normal=0.2, v_tangential=0.0, omega1=0.0),
    "oblique_stick_slip": dict(r1=150e-6, r2=120e-6, v_normal=0.2, v_tangential=0.05, omega1=0.0),
    "oblique_grazing": dict(r1=150e-6, r2=120e-6, v_normal=0.1, v_tangential=0.5, omega1=0.0),
    "spin": dict(r1=150e-6, r2=120e-6, v_normal=0.2, v_tangential=0.0, omega1=500.0),
}

# Analytic values quoted in docs/model.md §R2.5 for the head-on case.
QUOTED_TC = 9.309e-6
QUOTED_DELTA_MAX = 0.6326e-6

DESCRIPTION = (
    "Two-grain impacts computed by LAMMPS (pair_style granular, hertz/material normal force with zero "
    "damping, tangential mindlin/force with k_t = NULL, zero tangential damping and Coulomb friction mu), "
    "in 2D (dimension 2, atom_style sphere, fix enforce2d, z periodic), integrated by fix nve/sphere. "
    "Grains are disks carrying SPHERE mass m = rho (4/3) pi R^3 and moment of inertia I = (2/5) m R^2 "
    "(LAMMPS's default in 2D). The data check these conventions of a DEM code against LAMMPS: "
    "(1) the Mindlin incremental force law, F_t <- F_t - k_t v_t dt with k_t = 8 G* a, a = sqrt(R* delta), "
    "G* = G/(2(2 - nu)), then clipped to |F_t| <= mu F_n, the clipped value being stored as history "
    "(not the displacement form 'mindlin'); "
    "(2) the relative tangential velocity at the contact formed with the full radii: with "
    "n = (x_i - x_j)/|x_i - x_j| and t = z x n, v_t = t.(v_i - v_j) - (R_i omega_i + R_j omega_j), and the "
    "tangential force on grain i is F_t t (F_t a scalar history per contact, zeroed when it opens); "
    "(3) the torque lever R - delta/2: torque_z on grain i = -(R_i - delta/2) F_t and on grain j "
    "= -(R_j - delta/2) F_t (the lever runs from each centre to the middle of the overlap); "
    "(4) velocity Verlet with half kicks: at each recorded step the positions, velocities and angular "
    "velocities are those at the end of the step and the forces and torques are those computed at the "
    "recorded positions (the ones used for the second half kick). "
    "Units SI; angles in radians; omega_z and torque_z are the z components (right-handed, "
    "counter-clockwise positive). Each case: 'input' (everything needed to rerun it, including the exact "
    "LAMMPS commands), 'series' (every output_every steps from step 0; arrays of shape [n_records][2], "
    "index 0 is grain 1, index 1 grain 2; LAMMPS atom IDs 1 and 2), and 'measured' (contact time, "
    "maximum overlap and restitution from per-step data, slip diagnostics: a step counts as sliding when "
    "|F_t| >= (1 - 1e-9) mu F_n; numpy_replay_max_relative_error: a plain numpy integration with the "
    "conventions above (replay_numpy in the generator) against LAMMPS, relative to each field's largest "
    "magnitude)."
)


# ---------------------------------------------------------------------------------------------
# LAMMPS import


def lammps_versions(lammps_module) -> dict:
    from importlib import metadata

    lmp = lammps_module.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    version = lmp.version()
    lmp.close()
    try:
        pip_version = metadata.version("lammps")
    except metadata.PackageNotFoundError:
        pip_version = None
    return {"lammps_version": version, "lammps_python_package": pip_version}


# ---------------------------------------------------------------------------------------------
# analytic Hertz head-on values


def hertz_head_on(r1, r2, v):
    """Analytic contact time and maximum overlap for an undamped Hertz head-on impact."""
    m1 = DENSITY * 4.0 / 3.0 * math.pi * r1**3
    m2 = DENSITY * 4.0 / 3.0 * math.pi * r2**3
    m_eff = m1 * m2 / (m1 + m2)
    r_eff = r1 * r2 / (r1 + r2)
    e_eff = YOUNG / (2.0 * (1.0 - POISSON**2))
    t_c = 2.868 * (m_eff**2 / (r_eff * e_eff**2 * v)) ** 0.2
    delta_max = (15.0 * m_eff * v**2 / (16.0 * e_eff * math.sqrt(r_eff))) ** 0.4
    return t_c, delta_max


# ---------------------------------------------------------------------------------------------
# one case


def case_commands(r1, r2, v_normal, v_tangential, omega1, dt=DT):
    """LAMMPS commands for one case, and the initial state they set."""
    t_pre = PRE_CONTACT_STEPS * dt
    # (+ 0.0 turns -0.0 into 0.0 in the command text)
    vel1 = (0.5 * v_normal + 0.0, 0.5 * v_tangential + 0.0)
    vel2 = (-0.5 * v_normal + 0.0, -0.5 * v_tangential + 0.0)
    # positions at first touch: contact point at the origin, centres on the x axis
    pos1 = (-r1 - vel1[0] * t_pre + 0.0, -vel1[1] * t_pre + 0.0)
    pos2 = (r2 - vel2[0] * t_pre + 0.0, -vel2[1] * t_pre + 0.0)
    half = 4.0 * max(r1, r2)
    commands = [
        "units si",
        "dimension 2",
        "atom_style sphere",
        "atom_modify map array sort 0 0.0",
        "boundary f f p",
        "comm_modify vel yes",
        f"region box block {-half!r} {half!r} {-half!r} {half!r} {-0.5 * r1!r} {0.5 * r1!r}",
        "create_box 1 box",
        f"create_atoms 1 single {pos1[0]!r} {pos1[1]!r} 0.0 units box",
        f"create_atoms 1 single {pos2[0]!r} {pos2[1]!r} 0.0 units box",
        # diameter first, then density: 'set density' computes the mass from the current radius,
        # 'set diameter' does not update the mass.
        f"set atom 1 diameter {2.0 * r1!r}",
        f"set atom 2 diameter {2.0 * r2!r}",
        f"set atom * density {DENSITY!r}",
        f"set atom 1 vx {vel1[0]!r} vy {vel1[1]!r} vz 0.0",
        f"set atom 2 vx {vel2[0]!r} vy {vel2[1]!r} vz 0.0",
        f"set atom 1 omega 0.0 0.0 {omega1!r}",
        "pair_style granular",
        PAIR_COEFF,
        f"neighbor {0.1 * (r1 + r2)!r} bin",
        "neigh_modify delay 0 every 1 check yes",
        "fix integrate all nve/sphere",
        "fix twod all enforce2d",
        f"timestep {dt!r}",
        "run 0",
    ]
    initial = {
        "positions": [list(pos1), list(pos2)],
        "velocities": [list(vel1), list(vel2)],
        "omega_z": [omega1, 0.0],
    }
    return commands, initial


def _state(lmp):
    ids = np.asarray(lmp.numpy.extract_atom("id")).copy()
    order = np.argsort(ids)
    get = lambda name: np.asarray(lmp.numpy.extract_atom(name))[order].copy()  # noqa: E731
    x, v, om, f, tq = get("x"), get("v"), get("omega"), get("f"), get("torque")
    return {
        "x": x[:, 0], "y": x[:, 1], "vx": v[:, 0], "vy": v[:, 1], "omega_z": om[:, 2],
        "fx": f[:, 0], "fy": f[:, 1], "torque_z": tq[:, 2],
    }


FIELDS = ("x", "y", "vx", "vy", "omega_z", "fx", "fy", "torque_z")


def run_case(lammps_module, r1, r2, v_normal, v_tangential, omega1, *, dt=DT, n_steps=N_STEPS,
             output_every=OUTPUT_EVERY):
    """Run one case step by step; return (input, series, per-step arrays)."""
    commands, initial = case_commands(r1, r2, v_normal, v_tangential, omega1, dt)
    lmp = lammps_module.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    try:
        for c in commands:
            lmp.command(c)
        ids = np.asarray(lmp.numpy.extract_atom("id"))
        order = np.argsort(ids)
        radius = np.asarray(lmp.numpy.extract_atom("radius"))[order].copy()
        mass = np.asarray(lmp.numpy.extract_atom("rmass"))[order].copy()
        steps = [0]
        states = [_state(lmp)]
        for step in range(1, n_steps + 1):
            lmp.command("run 1 pre no post no")
            steps.append(step)
            states.append(_state(lmp))
    finally:
        lmp.close()
    per_step = {k: np.stack([s[k] for s in states]) for k in FIELDS}
    per_step["step"] = np.asarray(steps)

    inertia = 0.4 * mass * radius**2  # fix nve/sphere: I = (2/5) m R^2 unless its 'disc' keyword is set
    inp = {
        "radii": radius.tolist(),
        "masses": mass.tolist(),
        "moments_of_inertia": inertia.tolist(),
        "initial_positions": initial["positions"],
        "initial_velocities": initial["velocities"],
        "initial_omega_z": initial["omega_z"],
        "relative_normal_speed": v_normal,
        "relative_tangential_speed": v_tangential,
        "dt": dt,
        "n_steps": n_steps,
        "output_every": output_every,
        "first_touch_after_steps": PRE_CONTACT_STEPS,
        "lammps_commands": commands + [f"run 1 pre no post no  # repeated {n_steps} times"],
    }
    keep = slice(0, n_steps + 1, output_every)
    series = {"step": per_step["step"][keep].tolist()}
    for k in FIELDS:
        series[k] = per_step[k][keep].tolist()
    return inp, series, per_step


def measure(per_step, radius, dt, friction=FRICTION):
    """Contact time (zero crossings of the overlap, linearly interpolated), maximum overlap, slip."""
    dx = per_step["x"][:, 1] - per_step["x"][:, 0]
    dy = per_step["y"][:, 1] - per_step["y"][:, 0]
    dist = np.hypot(dx, dy)
    delta = radius[0] + radius[1] - dist
    inside = np.nonzero(delta > 0.0)[0]
    if inside.size == 0:
        raise RuntimeError("the grains never touched")
    i0, i1 = inside[0], inside[-1]
    if not np.all(delta[i0 : i1 + 1] > 0.0):
        raise RuntimeError("the contact opened and closed again")
    if i1 + 1 >= delta.size:
        raise RuntimeError("the grains are still in contact at the end of the run")
    t_start = (i0 - delta[i0] / (delta[i0] - delta[i0 - 1])) * dt
    t_end = (i1 + delta[i1] / (delta[i1] - delta[i1 + 1])) * dt
    # contact frame: n from grain 1 to grain 2, t = z x n
    nx, ny = dx / dist, dy / dist
    tx, ty = -ny, nx
    f1x, f1y = per_step["fx"][:, 0], per_step["fy"][:, 0]
    f_n = -(f1x * nx + f1y * ny)  # repulsion positive
    f_t = f1x * tx + f1y * ty  # tangential force on grain 1
    contact = np.zeros(delta.size, bool)
    contact[i0 : i1 + 1] = True
    sliding = contact & (np.abs(f_t) >= (1.0 - 1e-9) * friction * f_n) & (f_n > 0.0)
    slide_steps = np.nonzero(sliding)[0]
    # relative normal velocity, before and after
    vnx = per_step["vx"][:, 1] - per_step["vx"][:, 0]
    vny = per_step["vy"][:, 1] - per_step["vy"][:, 0]
    v_in = -(vnx[i0 - 1] * nx[i0 - 1] + vny[i0 - 1] * ny[i0 - 1])
    v_out = vnx[i1 + 1] * nx[i1 + 1] + vny[i1 + 1] * ny[i1 + 1]
    # runs of stick (S) and slide (L) during contact, e.g. "S213 L120"
    runs = []
    for flag in sliding[i0 : i1 + 1]:
        c = "L" if flag else "S"
        if runs and runs[-1][0] == c:
            runs[-1][1] += 1
        else:
            runs.append([c, 1])
    return {
        "contact_start_time": float(t_start),
        "contact_end_time": float(t_end),
        "contact_time": float(t_end - t_start),
        "first_contact_step": int(i0),
        "last_contact_step": int(i1),
        "delta_max": float(delta.max()),
        "delta_max_step": int(np.argmax(delta)),
        "normal_restitution": float(v_out / v_in),
        "contact_steps": int(i1 - i0 + 1),
        "sliding_steps": int(slide_steps.size),
        "first_sliding_step": int(slide_steps[0]) if slide_steps.size else None,
        "stick_slide_runs": " ".join(f"{c}{n}" for c, n in runs),
        "max_ft_over_mu_fn": float(np.max(np.abs(f_t[contact]) / (friction * f_n[contact]))),
        "final_omega_z": [float(w) for w in per_step["omega_z"][-1]],
        "final_velocities": [
            [float(per_step["vx"][-1, k]), float(per_step["vy"][-1, k])] for k in range(2)
        ],
    }


def replay_numpy(inp: dict, *, friction=FRICTION) -> dict:
    """Independent numpy integration of one case with the conventions the description states.

    Used as a check that the description matches what LAMMPS does; returns per-step arrays with the
    same keys as the series.
    """
    radius = np.asarray(inp["radii"])
    mass = np.asarray(inp["masses"])
    inertia = np.asarray(inp["moments_of_inertia"])
    x = np.asarray(inp["initial_positions"], float)
    v = np.asarray(inp["initial_velocities"], float)
    w = np.asarray(inp["initial_omega_z"], float)
    dt = inp["dt"]
    e_eff = YOUNG / (2.0 * (1.0 - POISSON**2))
    g_eff = SHEAR_MODULUS / (2.0 * (2.0 - POISSON))
    r_eff = radius.prod() / radius.sum()
    hist = 0.0

    def forces(x, v, w):
        nonlocal hist
        d = x[0] - x[1]
        r = math.hypot(d[0], d[1])
        delta = radius.sum() - r
        f = np.zeros((2, 2))
        tq = np.zeros(2)
        if delta <= 0.0:
            hist = 0.0
            return f, tq
        n = d / r
        t = np.array([-n[1], n[0]])
        f_n = 4.0 / 3.0 * e_eff * math.sqrt(r_eff) * delta**1.5
        k_t = 8.0 * g_eff * math.sqrt(r_eff * delta)
        v_t = t @ (v[0] - v[1]) - (radius[0] * w[0] + radius[1] * w[1])
        hist -= k_t * v_t * dt
        if abs(hist) > friction * f_n:
            hist = math.copysign(friction * f_n, hist)
        f[0] = f_n * n + hist * t
        f[1] = -f[0]
        tq[:] = -(radius - 0.5 * delta) * hist
        return f, tq

    f, tq = forces(x, v, w)
    rows = [np.c_[x, v, w, f, tq]]
    for _ in range(inp["n_steps"]):
        v = v + 0.5 * dt * f / mass[:, None]
        w = w + 0.5 * dt * tq / inertia
        x = x + dt * v
        f, tq = forces(x, v, w)
        v = v + 0.5 * dt * f / mass[:, None]
        w = w + 0.5 * dt * tq / inertia
        rows.append(np.c_[x, v, w, f, tq])
    rows = np.asarray(rows)
    return {k: rows[..., i] for i, k in enumerate(FIELDS)}


def replay_error(inp: dict, per_step: dict) -> float:
    """Largest deviation of the numpy replay from LAMMPS, relative to each field's largest value."""
    rep = replay_numpy(inp)
    return float(max(np.abs(rep[k] - per_step[k]).max() / np.abs(per_step[k]).max()
                     for k in FIELDS if np.abs(per_step[k]).max() > 0.0))


def build(lammps_module) -> dict:
    out = {
        "description": DESCRIPTION,
        **lammps_versions(lammps_module),
        "generator": "tests/reference/make_lammps_oblique.py",
        "material": {
            "shear_modulus": SHEAR_MODULUS,
            "poisson_ratio": POISSON,
            "young_modulus": YOUNG,
            "effective_young_modulus": YOUNG / (2.0 * (1.0 - POISSON**2)),
            "effective_shear_modulus": SHEAR_MODULUS / (2.0 * (2.0 - POISSON)),
            "friction": FRICTION,
            "density": DENSITY,
            "normal_damping": 0.0,
            "tangential_damping": 0.0,
            "mass": "sphere: rho (4/3) pi R^3",
            "moment_of_inertia": "sphere: (2/5) m R^2",
            "pair_coeff": PAIR_COEFF,
        },
        "cases": {},
    }
    for name, p in CASES.items():
        inp, series, per_step = run_case(lammps_module, **p)
        meas = measure(per_step, np.asarray(inp["radii"]), inp["dt"])
        meas["numpy_replay_max_relative_error"] = replay_error(inp, per_step)
        case = {"input": inp, "measured": meas, "series": series}
        if name == "head_on":
            t_c, d_max = hertz_head_on(p["r1"], p["r2"], p["v_normal"])
            case["analytic"] = {"contact_time": t_c, "delta_max": d_max, "normal_restitution": 1.0}
        out["cases"][name] = case
    return out


def check(data: dict) -> None:
    """Assertions on the generated data (head-on against the analytic Hertz values; regimes)."""
    for name, case in data["cases"].items():
        err = case["measured"]["numpy_replay_max_relative_error"]
        assert err < 1e-10, (name, "numpy replay of the stated conventions differs from LAMMPS", err)
    head = data["cases"]["head_on"]
    m, a = head["measured"], head["analytic"]
    for key, quoted in (("contact_time", QUOTED_TC), ("delta_max", QUOTED_DELTA_MAX)):
        assert abs(m[key] / a[key] - 1.0) < 1e-3, (key, m[key], a[key])
        assert abs(m[key] / quoted - 1.0) < 1e-3, (key, m[key], quoted)
    assert abs(m["normal_restitution"] - 1.0) < 1e-3, m["normal_restitution"]
    assert m["sliding_steps"] == 0
    assert abs(m["final_omega_z"][0]) < 1e-9 and abs(m["final_omega_z"][1]) < 1e-9

    ss = data["cases"]["oblique_stick_slip"]["measured"]
    # the first contact step may be clipped: there F_t/F_n = 2 v_t/v_n (incremental law, half-step
    # overlap), a discretisation artefact; after it the contact must stick, then slide
    runs = ss["stick_slide_runs"].split()
    if runs[0] == "L1":
        runs = runs[1:]
    assert runs[0].startswith("S") and any(r.startswith("L") for r in runs), ss["stick_slide_runs"]

    gr = data["cases"]["oblique_grazing"]["measured"]
    # every contact step slides, except possibly the first one (where F_t and F_n are both tiny)
    assert gr["sliding_steps"] >= gr["contact_steps"] - 1, gr["stick_slide_runs"]

    sp = data["cases"]["spin"]
    assert abs(sp["measured"]["final_omega_z"][1]) > 0.0
    assert sp["measured"]["final_omega_z"][0] < sp["input"]["initial_omega_z"][0]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="run and check, do not write the file")
    parser.add_argument("--out", type=Path, default=OUT_PATH)
    args = parser.parse_args(argv)
    lammps_module = import_lammps()
    data = build(lammps_module)
    check(data)
    for name, case in data["cases"].items():
        m = case["measured"]
        print(f"{name:20s} t_c = {m['contact_time'] * 1e6:.5f} us  delta_max = "
              f"{m['delta_max'] * 1e6:.5f} um  e_n = {m['normal_restitution']:.6f}  "
              f"runs: {m['stick_slide_runs']}  omega_final = {m['final_omega_z']}")
    if not args.check:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(data, indent=1)
        args.out.write_text(text + "\n")
        print(f"wrote {args.out} ({len(text) / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

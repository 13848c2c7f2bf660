"""Synthetic run records with run.h5's layout (jwet.io.save_simulation), for the figure tests.

A run of M measures: φ rises from φ0 to φ0 + 0.08 (or φ inside the interface under suction),
τ_max and P rise above a flat background past a known φ_c with a known exponent, Z jumps
to Z_c and rises as (φ − φ_c)^β; snapshots are a few triangles and grains.
"""

import json

import h5py
import numpy as np

PHI_C = 0.80
PSI = 1.2
BETA = 0.6
Z_C = 3.7


def write_run(path, theta, phi0, regime, *, n_meas=30, suction=False, n_grains=12, n_pores=8, seed=0):
    rng = np.random.default_rng(seed)
    scene = dict(name="synthetic", inner_radius=0.5e-3, outer_radius=2.5e-3, gap=330e-6, mean_diameter=300e-6,
                 diameter_cv=0.1)
    t = np.linspace(0.0, 10.0, 3 * n_meas)
    p_inj = (-20.0 if suction else 40.0) + 5.0 * np.sin(t)
    tm = t[::3]
    phi = np.linspace(PHI_C - 0.04, PHI_C + 0.04, n_meas)
    x = np.maximum(phi - PHI_C, 0.0)
    tau = 5.0 + 2.0 * (phi - PHI_C) + np.where(x > 0, 4e3 * (phi - PHI_C), 0.0)
    prs = 10.0 + 1e4 * x**PSI
    z = np.where(x > 0, Z_C + 6.0 * x**BETA, 1.0 + 10 * (phi - phi.min()))
    noise = lambda s: 1 + s * rng.normal(size=n_meas)  # noqa: E731
    with h5py.File(path, "w") as f:
        f.attrs.update(kind="simulation", jwet_version="0", status="breakthrough", contact_angle=float(theta),
                       injection_rate=4.3e-11, surface_tension=13e-3, viscosity_invading=8.9e-4,
                       viscosity_defending=0.34, phi0=float(phi0), seed=0, scene=json.dumps(scene))
        f.attrs["info"] = json.dumps({"regime": regime, "reasons": ["borderline: synthetic"] if regime == "II" else [],
                                      "evidence": {"mean_injection_pressure_star": float(np.mean(p_inj) / (13e-3 / 300e-6))},
                                      "wall_time_s": 1.0})
        s = f.create_group("steps")
        for k, v in dict(time=t, inlet_pressure=p_inj, n_invaded=np.arange(t.size), relax_steps=np.zeros(t.size),
                         unbalanced_ratio=np.zeros(t.size), max_displacement=np.zeros(t.size),
                         volume_error=np.zeros(t.size)).items():
            s.create_dataset(k, data=v)
        m = f.create_group("measures")
        phi_out = np.full(n_meas, phi0) if suction else phi
        phi_in = phi if suction else np.full(n_meas, np.nan)
        for k, v in dict(step=np.arange(n_meas) * 3, time=tm, phi_outside=phi_out, phi_invaded=phi_in,
                         cavity_radius=np.full(n_meas, 0.5e-3), cavity_area=np.full(n_meas, 1e-6),
                         tau_max=tau * noise(0.01), pressure_grains=prs * noise(0.005),
                         contact_number=z * noise(0.002)).items():
            m.create_dataset(k, data=v)
        sn = f.create_group("snapshots")
        ang = rng.uniform(0, 2 * np.pi, n_grains)
        rad = rng.uniform(0.8e-3, 2.2e-3, n_grains)
        pos = np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
        sn.create_dataset("positions", data=np.repeat(pos[None], n_meas, 0))
        states = np.zeros((n_meas, n_pores), np.int8)
        for k in range(n_meas):
            states[k, : 1 + k * n_pores // n_meas] = 2
        sn.create_dataset("pore_states", data=states)
        tri = rng.uniform(-2e-3, 2e-3, (n_pores, 3, 2))
        sn.create_dataset("pore_triangles", data=np.repeat(tri[None], n_meas, 0))
        fl = f.create_group("flow")
        fl.create_dataset("time", data=t)
        fl.create_dataset("inlet_pressure", data=p_inj)
        ev = f.create_group("events")
        ev.create_dataset("time", data=t[:3])
        ev.create_dataset("kind", data=np.zeros(3, np.int32))
        g = f.create_group("grains")
        g.create_dataset("position", data=pos)
        g.create_dataset("radius", data=np.full(n_grains, 150e-6))
    return path


def write_grid(tmp_path, cells):
    """run.h5 files for [(θ, φ0, regime, suction), …]."""
    return [write_run(tmp_path / f"run_{k}.h5", th, p0, reg, suction=suc, seed=k)
            for k, (th, p0, reg, suc) in enumerate(cells)]

"""Oblique frictional impacts against LAMMPS (pair_style granular, hertz/material +
tangential mindlin/force), reference data made by tests/reference/make_lammps_oblique.py.

Same initial state, same Δt = 2e-8 s, same number of steps: jwet must follow LAMMPS's
trajectories step for step. Both codes integrate the same equations in the same order
(velocity Verlet, half kicks), so the difference is round-off accumulated over 700 steps;
the generator's independent numpy replay matched LAMMPS to 3e-13. The tolerance, 1e-9
relative to each quantity's scale over the run, is three orders above that and still far
below the ~1e-3 by which a different lever (R instead of R − δ/2) or the displacement form
of Mindlin's law would move the spins. Positions are compared relative to the travel.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from jwet.grains import dynamics as dyn
from jwet.params import GrainMaterial

from helpers import OFFSET, two_grain_system

DATA = Path(__file__).resolve().parents[1] / "data" / "lammps_oblique_impact.json"
REFERENCE = json.loads(DATA.read_text())
CASES = ["head_on", "oblique_stick_slip", "oblique_grazing", "spin"]


def simulate(case):
    inp = case["input"]
    mat = REFERENCE["material"]
    material = GrainMaterial(shear_modulus=mat["shear_modulus"], poisson_ratio=mat["poisson_ratio"],
                             friction=mat["friction"], density=mat["density"], local_damping=0.0)
    dem, state, grains, m = two_grain_system(inp["radii"], inp["initial_positions"], inp["initial_velocities"],
                                             inp["initial_omega_z"], material=material)
    out = {k: [] for k in ["x", "y", "vx", "vy", "omega_z", "fx", "fy", "torque_z"]}
    s = state
    every = inp["output_every"]
    for k in range(len(case["series"]["step"])):
        if k > 0:
            s = dyn.run_scan(dem, s, grains, m, inp["dt"], every)
        force, torque, _, _ = dyn.contacts_now(dem, s, grains, m)
        pos = np.asarray(s.position) - OFFSET
        out["x"].append(pos[:, 0]); out["y"].append(pos[:, 1])
        out["vx"].append(np.asarray(s.velocity[:, 0])); out["vy"].append(np.asarray(s.velocity[:, 1]))
        out["omega_z"].append(np.asarray(s.spin))
        out["fx"].append(np.asarray(force[:, 0])); out["fy"].append(np.asarray(force[:, 1]))
        out["torque_z"].append(np.asarray(torque))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("name", CASES)
def test_matches_lammps(name):
    case = REFERENCE["cases"][name]
    ours = simulate(case)
    ref = {k: np.array(v) for k, v in case["series"].items() if k != "step"}
    for key in ["vx", "vy", "omega_z", "fx", "fy", "torque_z"]:
        scale = np.abs(ref[key]).max()
        if scale == 0:
            np.testing.assert_array_equal(ours[key], 0.0)
            continue
        err = np.abs(ours[key] - ref[key]).max() / scale
        assert err < 1e-9, f"{name}: {key} differs from LAMMPS by {err:.2e} of its scale"
    for key in ["x", "y"]:
        travel = np.abs(ref[key] - ref[key][0]).max()
        err = np.abs(ours[key] - ref[key]).max() / max(travel, 1e-12)
        assert err < 1e-8, f"{name}: {key} differs from LAMMPS by {err:.2e} of the travel"


def test_coulomb_limit_never_exceeded():
    # During the grazing impact the contact slides throughout: |F_t| must sit exactly
    # at, never above, μ F_n (to round-off, 1e-12 relative).
    case = REFERENCE["cases"]["oblique_grazing"]
    inp = case["input"]
    material = GrainMaterial(local_damping=0.0)
    dem, s, grains, m = two_grain_system(inp["radii"], inp["initial_positions"], inp["initial_velocities"],
                                         material=material)
    worst = 0.0
    sliding = 0
    for _ in range(70):
        s = dyn.run_scan(dem, s, grains, m, inp["dt"], 10)
        _, _, pairs, _ = dyn.contacts_now(dem, s, grains, m)
        ft = np.abs(np.asarray(pairs["history"]))
        fn = np.asarray(pairs["normal_force"])
        c = np.asarray(pairs["in_contact"])
        if c.any():
            ratio = ft[c] / (0.3 * fn[c])
            worst = max(worst, ratio.max())
            sliding += int(np.isclose(ratio, 1.0, rtol=1e-9).sum())
    assert sliding > 0
    assert worst <= 1.0 + 1e-12

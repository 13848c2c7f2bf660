"""LAMMPS, the peer code behind tests/data/lammps_oblique_impact.json, is installed and behaves.

Runs the head-on reference collision (two grains R = 150 um, sphere mass, E* = 1e8 Pa, relative
approach speed 0.2 m/s, no damping) through LAMMPS and checks the contact time and the maximum
overlap against the analytic Hertz values of docs/model.md §R2.5: 9.309 us and 0.6326 um.

Run with ``pytest -m peers tests/peers``; skipped when ``lammps`` cannot be imported.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ref = _load(ROOT / "tests" / "reference" / "make_lammps_oblique.py", "make_lammps_oblique")


@pytest.fixture(scope="module")
def lammps_module():
    try:
        return ref.import_lammps()
    except ImportError as exc:
        pytest.skip(f"lammps not importable: {exc}")


@pytest.mark.peers
def test_head_on_hertz_contact_time_and_overlap(lammps_module):
    p = ref.CASES["head_on"]
    inp, _, per_step = ref.run_case(lammps_module, **p, n_steps=520)
    m = ref.measure(per_step, np.asarray(inp["radii"]), inp["dt"])
    assert m["contact_time"] == pytest.approx(9.309e-6, rel=5e-3)
    assert m["delta_max"] == pytest.approx(0.6326e-6, rel=5e-3)
    assert m["normal_restitution"] == pytest.approx(1.0, abs=5e-3)
    # sphere mass in 2D, as the reference data assume
    assert inp["masses"][0] == pytest.approx(1040.0 * 4.0 / 3.0 * np.pi * 150e-6**3, rel=1e-12)


@pytest.mark.peers
def test_benchmark_peer_runs(lammps_module):
    bench = _load(ROOT / "benchmarks" / "peers" / "lammps_dem.py", "lammps_dem")
    inner, mean_r, n = 0.5e-3, 150e-6, 40
    outer = float(np.sqrt(inner**2 + n * mean_r**2 / 0.4))
    pos, radii = bench.random_annulus_packing(n, inner, outer, mean_r, seed=3)
    res = bench.run_lammps_dem(pos, radii, inner_radius=inner, outer_radius=outer, dt=3e-7,
                               n_steps=20, velocities=np.full((n, 2), 0.01))
    assert res["n_grains"] == n and res["n_steps"] == 20
    assert res["particle_steps_per_second"] > 0.0
    assert res["mpi_ranks"] == 1 and res["threads"] == 1
    assert res["n_outside_annulus"] == 0
    assert np.asarray(res["final_positions"]).shape == (n, 2)
    assert any("damping/cundall" in c for c in res["commands"])

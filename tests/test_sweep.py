"""Sweeps (jwet.sweep, ``jwet sweep``): the grid file, batched members against runs apart,
resume after an interrupt, the sweep file, the command's exit codes, two processes.

The runs are tiny (the 'tiny' scene's dense φ0 = 0.84 packing of the session fixture, seeded
into the sweep's packing cache so that nothing is repacked; 2 coupling steps per member):
the point is the orchestration, the physics is tested in tests/coupling/.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jwet import io
from jwet.status import RunStatus
from jwet.sweep import file as sfile
from jwet.sweep.grid import grid_from_dict, load_grid
from jwet.sweep.run import SweepEvent, packing_path, sweep
from jwet.validate import InputError

STEPS = 2
GRID = {"sweep": {"scene": "tiny", "ca": 0.5, "batch_size": 2},
        "grid": {"contact_angle": [140.0, 120.0], "phi0": 0.84, "seed": 7, "friction": [0.3, 0.5]},
        "options": {"max_coupling_steps": STEPS}}


def _toml(doc: dict) -> str:
    lines = []
    for table, body in doc.items():
        lines.append(f"[{table}]")
        for k, v in body.items():
            lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n"


def _seed_cache(out: Path, grid, packing) -> None:
    """Put the fixture's packing where the sweep looks for it (its cache), so no repacking."""
    for spec in grid.members():
        p = packing_path(out, spec)
        if not p.exists():
            io.save_packing(p, packing)


# ------------------------------------------------------------------------- the grid file


def test_grid_expands_in_product_order_with_defaults(tmp_path):
    """θ slowest, G fastest; seed/μ/G default to [0], [0.3], [50 MPa]; names unique."""
    path = tmp_path / "g.toml"
    path.write_text(_toml({"sweep": {"scene": "tiny"}, "grid": {"contact_angle": [46, 120, 150], "phi0": [0.77, 0.84]}}))
    g = load_grid(path)
    ms = g.members()
    assert g.n_members == len(ms) == 6 and g.batch_size == 4 and g.ca == 0.5
    assert [(m.contact_angle, m.phi0) for m in ms] == [(46, 0.77), (46, 0.84), (120, 0.77), (120, 0.84),
                                                       (150, 0.77), (150, 0.84)]
    assert {(m.seed, m.friction, m.shear_modulus) for m in ms} == {(0, 0.3, 50e6)}
    assert len({m.name for m in ms}) == 6
    assert grid_from_dict(g.to_dict()) == g          # what the sweep file stores reads back


BAD = [
    ({"grid": {"contact_angle": [190], "phi0": 0.8}}, "grid.contact_angle = 190"),
    ({"grid": {"contact_angle": 90, "phi0": 0.95}}, "phi0 = 0.95"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8, "seed": -1}}, "grid.seed = -1"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8, "seed": 1.5}}, "grid.seed = 1.5"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8, "friction": -0.1}}, "grid.friction = -0.1"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8, "shear_modulus": 0}}, "grid.shear_modulus = 0"),
    ({"grid": {"contact_angle": "wet", "phi0": 0.8}}, "grid.contact_angle = 'wet'"),
    ({"grid": {"contact_angle": [], "phi0": 0.8}}, "empty list"),
    ({"grid": {"contact_angle": [90, 90], "phi0": 0.8}}, "repeats a value"),
    ({"grid": {"contact_angle": 90}}, "lacks phi0"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8, "viscosity": 1}}, "unknown key(s) ['viscosity']"),
    ({"sweep": {"ca": "fast"}, "grid": {"contact_angle": 90, "phi0": 0.8}}, "sweep.ca = 'fast'"),
    ({"sweep": {"ca": 0}, "grid": {"contact_angle": 90, "phi0": 0.8}}, "sweep.ca = 0"),
    ({"sweep": {"batch_size": 0}, "grid": {"contact_angle": 90, "phi0": 0.8}}, "sweep.batch_size = 0"),
    ({"sweep": {"scene": "huge"}, "grid": {"contact_angle": 90, "phi0": 0.8}}, "unknown scene 'huge'"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8}, "options": {"max_coupling_steps": 0}},
     "options.max_coupling_steps = 0"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8}, "options": {"frozen": 1}}, "options.frozen = 1"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8}, "options": {"dt": 1e-7}}, "unknown option 'dt'"),
    ({"grid": {"contact_angle": 90, "phi0": 0.8}, "extra": {"a": 1}}, "unknown table(s) ['extra']"),
]


@pytest.mark.parametrize("doc, needle", BAD, ids=[b[1] for b in BAD])
def test_a_bad_grid_is_refused_in_one_line_naming_the_key(tmp_path, doc, needle):
    path = tmp_path / "bad.toml"
    path.write_text(_toml(doc))
    with pytest.raises(InputError) as err:
        load_grid(path)
    text = str(err.value)
    assert needle in text and "\n" not in text and str(path) in text


def test_unreadable_grid_files_are_refused_in_one_line(tmp_path):
    (tmp_path / "broken.toml").write_text("[grid\ncontact_angle = 1\n")
    for path, needle in ((tmp_path / "missing.toml", "does not exist"), (tmp_path, "is a folder"),
                         (tmp_path / "broken.toml", "not valid TOML")):
        with pytest.raises(InputError, match=needle) as err:
            load_grid(path)
        assert "\n" not in str(err.value)


# ------------------------------------------------------------------------- sweeps that run


@pytest.fixture(scope="module")
def straight(tiny_packings, tmp_path_factory):
    """The 4-member sweep of GRID (θ 140°, 120° × μ 0.3, 0.5; batches of 2) straight through."""
    out = tmp_path_factory.mktemp("straight")
    grid = grid_from_dict(GRID)
    _seed_cache(out, grid, tiny_packings[0.84])
    events = []
    outcome = sweep(grid, out, progress=events.append)
    return grid, out, outcome, events


def test_sweep_reports_every_member_and_its_progress(straight):
    """Each member ends at the step cap (2 steps of the tiny dense pack do not break
    through), the statuses are stacked ints, and the progress callback saw each member's
    steps 1..STEPS and each batch's end."""
    grid, out, outcome, events = straight
    assert outcome.path == out / "sweep.h5" and outcome.ran == [0, 1, 2, 3] and outcome.resumed == []
    np.testing.assert_array_equal(outcome.status, [int(RunStatus.STEP_CAP)] * 4)
    np.testing.assert_array_equal(outcome.steps_done, [STEPS] * 4)
    for k in range(4):
        assert [e.step for e in events if e.member == k] == list(range(1, STEPS + 1))
    ends = [e for e in events if e.member == -1]
    assert [(e.batch, e.done) for e in ends] == [(0, 2), (1, 4)]


@pytest.mark.slow   # 403 s on 2 loaded cores (2026-12-21); the default run keeps the coupled-level check
                    # tests/coupling/test_coupled_batch.py::test_a_batch_of_packings_and_materials_equals_its_members_alone
def test_batched_members_equal_the_members_run_one_by_one(straight, tiny_packings):
    """Each member of the sweep equals jwet.coupling.simulate of that member alone, with the
    options its record holds (the batch's DEM time step): same step count and invasion
    counts, P_inj to 1e-10 relative. The members share one packing, so nothing is padded;
    the vmapped flow sums in another order than the lone run (round-off: the coupling tests
    measured 7e-13 on this pack), far inside 1e-10; a real change of a member's run (its
    material, fluid or step) moves P_inj by more than 1e-3."""
    from jwet.coupling import simulate as sim
    from jwet.flow import interface as fi
    from jwet.params import GrainMaterial

    grid, out, outcome, _ = straight
    rec = sfile.load(out / "sweep.h5")
    pk = tiny_packings[0.84]
    q = fi.rate_for_capillary_number(grid.ca, pk.scene)
    for spec in grid.members():
        m = rec.members[spec.index]
        options = io._options_from_json(m.attrs["options"])
        assert options.time_step is not None and options.max_coupling_steps == STEPS
        apart = sim.simulate(pk, fi.paper_fluids(spec.contact_angle, q),
                             GrainMaterial(friction=spec.friction, shear_modulus=spec.shear_modulus), options)
        assert int(apart.status) == int(rec.status[spec.index])
        np.testing.assert_array_equal(m.steps["n_invaded"], apart.n_invaded)
        np.testing.assert_allclose(m.steps["inlet_pressure"], apart.inlet_pressure, rtol=1e-10, atol=0)
        assert json.loads(m.attrs["material"])["friction"] == spec.friction


def test_sweep_file_round_trips(straight, tmp_path):
    """load() gives back the grid, the statuses, the steps and one run record per member
    (run.h5's layout: the reader of one run reads a member), and jwet plot's reader reads
    the same file (``jwet plot`` draws from it)."""
    from jwet.analysis.sweepfile import load_sweep
    from jwet.cli import main

    grid, out, outcome, _ = straight
    rec = sfile.load(out / "sweep.h5")
    assert rec.grid == grid and rec.part is None
    np.testing.assert_array_equal(rec.status, outcome.status)
    np.testing.assert_array_equal(rec.steps_done, outcome.steps_done)
    assert sorted(rec.members) == [0, 1, 2, 3] and rec.names == [s.name for s in grid.members()]
    for spec in grid.members():
        m = rec.members[spec.index]
        assert m.contact_angle == spec.contact_angle and m.phi0 == pytest.approx(spec.phi0)
        assert m.steps["time"].shape == (STEPS,) and m.n_snapshots() >= 2
    sw = load_sweep(out / "sweep.h5")
    assert len(sw.members) == 4 and sw.index.shape == (4, 2)
    np.testing.assert_array_equal(sw.status, outcome.status)
    assert sorted(set(sw.contact_angles)) == [120.0, 140.0]
    assert main(["plot", str(out / "sweep.h5"), "--out", str(tmp_path), "--figures", "1", "4"]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["fig1_sweep_morphology.png",
                                                               "fig4_sweep_phase_diagram.png"]


@pytest.mark.slow   # 187 s on 2 cores (an interrupted sweep, then its resume); seen passing 2026-12-21
def test_an_interrupted_sweep_resumed_equals_one_run_straight_through(straight, tiny_packings, tmp_path):
    """KeyboardInterrupt from the progress callback in the second batch: the file keeps the
    first batch (statuses 0 for the second); the same call again reruns only the second
    batch, and the result equals the straight sweep's member for member (same batches, so
    the same computation: equal arrays)."""
    grid, out_straight, _, _ = straight
    out = tmp_path / "resumed"
    _seed_cache(out, grid, tiny_packings[0.84])

    def interrupt(ev: SweepEvent):
        if ev.batch == 1 and ev.step == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(grid, out, progress=interrupt)
    half = sfile.load(out / "sweep.h5")
    np.testing.assert_array_equal(half.status != 0, [True, True, False, False])
    assert sorted(half.members) == [0, 1]
    events = []
    again = sweep(grid, out, progress=events.append)
    assert again.resumed == [0, 1] and again.ran == [2, 3]
    assert {e.member for e in events if e.member >= 0} == {2, 3}
    a, b = sfile.load(out / "sweep.h5"), sfile.load(out_straight / "sweep.h5")
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.steps_done, b.steps_done)
    for k in range(4):
        for key in ("inlet_pressure", "n_invaded", "time"):
            np.testing.assert_array_equal(a.members[k].steps[key], b.members[k].steps[key])


def test_cli_exit_codes(straight, tmp_path, capsys):
    """``jwet sweep``: 2 for a refused grid or flag (one line on stderr, nothing written) and
    for a folder holding another sweep; 0 for a finished sweep rerun (nothing left to run)."""
    from jwet.cli import main

    grid, out, _, _ = straight
    bad = tmp_path / "bad.toml"
    bad.write_text(_toml({"grid": {"contact_angle": [0], "phi0": 0.8}}))
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    good = tmp_path / "good.toml"
    good.write_text(_toml(GRID))
    assert main(["sweep", str(good), "--out", str(tmp_path / "y"), "--batch-size", "0"]) == 2
    other = tmp_path / "other.toml"
    other.write_text(_toml({**GRID, "grid": {**GRID["grid"], "contact_angle": [100.0]}}))
    assert main(["sweep", str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "contact_angle = 0" in err and "--batch-size = 0" in err and "another sweep" in err
    assert main(["sweep", str(good), "--out", str(out), "-q"]) == 0
    assert "0 member(s) run now, 4 finished before" in capsys.readouterr().out


# ------------------------------------------------------------------------- two processes


@pytest.mark.slow   # two fresh processes compile the coupled run from scratch (193 s on 2 cores, 2026-12-21)
def test_two_processes_make_the_same_file_as_one(straight, tmp_path):
    """``jwet sweep`` as two processes of one jax.distributed runtime on localhost (CPU):
    process p runs batches j with j % 2 == p and writes its part; process 0 merges. The
    merged file's statuses and member records equal the one-process sweep's (whole batches
    per process: the same computations)."""
    import socket

    grid, out_one, _, _ = straight
    out = tmp_path / "two"
    for spec in grid.members():          # the same packing cache as the one-process sweep
        p = packing_path(out, spec)
        p.parent.mkdir(parents=True, exist_ok=True)
        if not p.exists():
            p.write_bytes(packing_path(out_one, spec).read_bytes())
    g = tmp_path / "grid.toml"
    g.write_text(_toml(GRID))
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_ENABLE_X64": "1"}
    code = "import sys; from jwet.cli import main; sys.exit(main(sys.argv[1:]))"
    procs = [subprocess.Popen([sys.executable, "-c", code, "sweep", str(g), "--out", str(out), "-q",
                               "--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(p)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for p in range(2)]
    logs = [p.communicate(timeout=1500)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(textwrap.shorten(x, 2000) for x in logs)
    a, b = sfile.load(out / "sweep.h5"), sfile.load(out_one / "sweep.h5")
    parts = [sfile.load(out / f"part{p}of2.h5") for p in range(2)]
    assert [sorted(r.members) for r in parts] == [[0, 1], [2, 3]]
    np.testing.assert_array_equal(a.status, b.status)
    for k in range(4):
        for key in ("inlet_pressure", "n_invaded"):
            np.testing.assert_array_equal(a.members[k].steps[key], b.members[k].steps[key])


def test_a_member_that_fails_reports_while_the_others_finish(tiny_packings, tmp_path, monkeypatch, capsys):
    """A member whose packing cannot be made (pack raises PackingError, simulated here for
    φ0 = 0.80) ends ``failed`` with the reason in the file; its batch-mate runs to the
    step cap; ``jwet sweep`` exits 2 (a failed member)."""
    from jwet.cli import main
    from jwet.grains import packing as packing_mod

    def refuse(scene, phi0, seed=0, **kw):
        raise packing_mod.PackingError(f"phi0 = {phi0} cannot be reached (test)")

    monkeypatch.setattr(packing_mod, "pack", refuse)
    doc = {**GRID, "grid": {"contact_angle": 140.0, "phi0": [0.84, 0.80], "seed": 7}}
    g = tmp_path / "g.toml"
    g.write_text(_toml(doc))
    out = tmp_path / "S"
    io.save_packing(packing_path(out, grid_from_dict(doc).members()[0]), tiny_packings[0.84])
    assert main(["sweep", str(g), "--out", str(out), "-q"]) == 2
    rec = sfile.load(out / "sweep.h5")
    np.testing.assert_array_equal(rec.status, [int(RunStatus.STEP_CAP), int(RunStatus.FAILED)])
    assert "packing: phi0 = 0.8 cannot be reached" in rec.reasons[1] and sorted(rec.members) == [0]
    assert "1 coupling-step cap reached, 1 failed" in capsys.readouterr().out


@pytest.mark.slow   # 194 s on 2 cores (seen passing 2026-12-21, load ~4)
def test_a_member_whose_run_fails_reports_while_the_others_finish(tiny_packings, tmp_path, capsys):
    """A member of a valid but impossibly soft material (G = 1 mPa, accepted: G > 0) cannot
    carry the pore pressures: inside its first relaxation an overlap passes half a grain
    radius (the grains' error bit) and the member ends ``failed``, the reason in the file;
    its batch-mate (G = 50 MPa) runs to the step cap in the same batched call; ``jwet
    sweep`` exits 2 (a failed member)."""
    from jwet.cli import main

    doc = {**GRID, "grid": {"contact_angle": 140.0, "phi0": 0.84, "seed": 7, "shear_modulus": [50e6, 1e-3]}}
    g = tmp_path / "g.toml"
    g.write_text(_toml(doc))
    out = tmp_path / "S"
    _seed_cache(out, grid_from_dict(doc), tiny_packings[0.84])
    assert main(["sweep", str(g), "--out", str(out), "-q"]) == 2
    rec = sfile.load(out / "sweep.h5")
    np.testing.assert_array_equal(rec.status, [int(RunStatus.STEP_CAP), int(RunStatus.FAILED)])
    np.testing.assert_array_equal(rec.steps_done, [STEPS, 1])
    assert "grain relaxation failed at coupling step 1" in rec.reasons[1] and "overlap" in rec.reasons[1]
    assert sorted(rec.members) == [0, 1]            # the failed member's record is in the file too
    assert "1 coupling-step cap reached, 1 failed" in capsys.readouterr().out

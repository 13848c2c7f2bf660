"""Reliability of the boundary (issue 21): every bad input refused early with one line that
names the value, nothing left behind or overwritten, no lost work on interrupts or failures,
and results files that reproduce their run.

Layout: (1) refused values and flags, driven through ``jwet.cli.main`` with no run (each
case asserts exit code 2, a one-line message naming the value, and an unchanged folder);
(2) the same for Python constructors; (3) damaged and wrong files; (4) runs on the tiny
scene (3 coupling steps, a few seconds each once compiled): interrupts at each phase, a
failing run, restarts, and a rebuild of the run from ``run.h5`` alone; (5) a second signal
ending a process stuck in a call that does not return (a subprocess, no JAX).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from jwet import io
from jwet.cli import main
from jwet.status import ExitCode, RunStatus
from jwet.validate import InputError, OutsideCheckedRangeWarning

ROOT = Path(__file__).resolve().parent.parent
STEPS = 3


def _listing(folder: Path) -> dict:
    """{relative path: (size, mtime)} of everything under ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


def _refused(argv, needle, capsys, folder: Path):
    """Run the CLI; assert exit 2, one line on stderr naming ``needle``, and no change under ``folder``."""
    before = _listing(folder)
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == ExitCode.FAILED, (argv, rc, err)
    lines = [ln for ln in err.splitlines() if not ln.startswith("jwet: warning")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert needle in lines[0], (needle, err)
    assert _listing(folder) == before, "a refused command changed the folder"
    return lines[0]


# --------------------------------------------------------------------------------------
# files to be refused (small, written with h5py alone)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A valid packing file (a 30-grain ring: no DEM needed) and damaged or wrong files."""
    d = tmp_path_factory.mktemp("files")
    from jwet.grains.packing import Packing
    from jwet.scene import scene_by_name

    scene = scene_by_name("tiny")
    ang = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    pos = np.c_[np.cos(ang), np.sin(ang)] * 1.5e-3
    good = io.save_packing(d / "good.h5", Packing(positions=pos, radii=np.full(30, 1.4e-4), scene=scene,
                                                   phi0=0.77, seed=1, info={"x": float("nan")}))
    out = {"good": good}
    (d / "empty.h5").write_bytes(b"")
    out["empty"] = d / "empty.h5"
    (d / "text.h5").write_text("not hdf5\n")
    out["text"] = d / "text.h5"
    raw = good.read_bytes()
    (d / "trunc.h5").write_bytes(raw[: len(raw) // 2])
    out["trunc"] = d / "trunc.h5"
    with h5py.File(d / "nokind.h5", "w") as f:
        f["x"] = 1
    out["nokind"] = d / "nokind.h5"

    def variant(name, edit):
        p = d / f"{name}.h5"
        p.write_bytes(raw)
        with h5py.File(p, "r+") as f:
            edit(f)
        out[name] = p

    variant("flowkind", lambda f: f.attrs.__setitem__("kind", "flow"))
    variant("oldschema", lambda f: f.attrs.__delitem__("schema_version"))
    variant("noradius", lambda f: f["grains"].__delitem__("radius"))
    variant("badphi", lambda f: f.attrs.__setitem__("phi0", 0.95))
    variant("badscene", lambda f: f.attrs.__setitem__("scene", json.dumps({"base": "tiny", "gap": "wide"})))
    variant("notjson", lambda f: f.attrs.__setitem__("scene", "{oops"))

    def checkpoint(name, fluid=None, material=None, state_n=30, schema=None, state=True, listed=None):
        def edit(f):
            if schema is not None:
                f.attrs["schema_version"] = schema
            f.attrs["kind"] = "checkpoint"
            f.attrs["fluid"] = json.dumps({"contact_angle": 120.0, "surface_tension": 0.013,
                                           "viscosity_invading": 8.9e-4, "viscosity_defending": 0.34,
                                           "injection_rate": 1e-10, **(fluid or {})})
            f.attrs["material"] = json.dumps({"shear_modulus": 5e7, "poisson_ratio": 0.5, "friction": 0.3,
                                              "density": 1040.0, "local_damping": 0.7, **(material or {})})
            f.attrs["options"] = "{}"
            f.attrs["step"] = 3
            if state:
                f.create_dataset("state/grain/position", data=np.zeros((state_n, 2)))
            if listed is not None:
                f["state"].attrs["names"] = json.dumps(listed)
        variant(name, edit)

    checkpoint("ck_theta400", fluid={"contact_angle": 400.0})
    checkpoint("ck_thetanan", fluid={"contact_angle": float("nan")})
    checkpoint("ck_friction", material={"friction": -1.0})
    checkpoint("ck_otherscene", state_n=31)
    checkpoint("ck_ok")
    checkpoint("ck_oldschema", schema=1)
    checkpoint("ck_nostate", state=False)
    checkpoint("ck_missing", listed=["flow/pressure", "grain/position"])
    toml = {"type": '[scene]\nbase = "tiny"\nouter_radius = "big"\n', "syntax": "[scene\nouter_radius = 1\n",
            "trunc": '[scene]\nbase = "tiny"\ndiameter_truncation = 20.0\n', "nan": '[scene]\nbase = "tiny"\ngap = nan\n',
            "unknown": "[scene]\nouter_radus = 6e-3\n", "base": "[scene]\nbase = 3\n"}
    for k, text in toml.items():
        (d / f"{k}.toml").write_text(text)
        out[f"toml_{k}"] = d / f"{k}.toml"
    out["dir"] = d
    return out


def F(name):
    return ("@file", name)


#: (argv, the text the message must hold). ``F(name)`` is a file of the fixture.
CLI_CASES = {
    "theta above 180": (["run", "--theta", "200"], "--theta = 200 deg"),
    "theta nan": (["run", "--theta", "nan"], "--theta = nan"),
    "theta zero": (["run", "--theta", "0"], "--theta = 0 deg"),
    "ca zero (hung before)": (["run", "--ca", "0"], "--ca = 0"),
    "ca infinite": (["run", "--ca", "inf"], "--ca = inf"),
    "ca negative": (["run", "--ca", "-1"], "--ca = -1"),
    "ca nan": (["run", "--ca", "nan"], "--ca = nan"),
    "max-steps zero": (["run", "--max-steps", "0"], "--max-steps = 0"),
    "max-steps negative": (["run", "--max-steps", "-5"], "--max-steps = -5"),
    "checkpoint-every negative": (["run", "--checkpoint-every", "-1"], "--checkpoint-every = -1"),
    "invasions-per-step zero": (["run", "--invasions-per-step", "0"], "--invasions-per-step = 0"),
    "seed negative": (["run", "--seed", "-1"], "--seed = -1"),
    "phi0 above hexagonal": (["run", "--phi0", "0.95"], "phi0 = 0.95"),
    "phi0 nan": (["run", "--phi0", "nan"], "phi0 = nan"),
    "unknown scene": (["run", "--scene", "nosuch"], "unknown scene 'nosuch'"),
    "scene is a folder": (["run", "--scene", F("dir")], "is a folder"),
    "toml value of wrong type": (["run", "--scene", F("toml_type")], "outer_radius = 'big'"),
    "toml syntax": (["run", "--scene", F("toml_syntax")], "not valid TOML"),
    "toml truncation gives d_min < 0": (["run", "--scene", F("toml_trunc")], "diameter_truncation"),
    "toml gap nan": (["run", "--scene", F("toml_nan")], "gap = nan"),
    "toml unknown key": (["run", "--scene", F("toml_unknown")], "outer_radus"),
    "toml base not a name": (["run", "--scene", F("toml_base")], "base = 3"),
    "restart with theta": (["run", "--restart", F("ck_ok"), "--theta", "100"], "--theta cannot be given with --restart"),
    "restart with ca": (["run", "--restart", F("ck_ok"), "--ca", "0.1"], "--ca cannot be given with --restart"),
    "restart with scene": (["run", "--restart", F("ck_ok"), "--scene", "small"], "--scene cannot be given"),
    "restart with packing": (["run", "--restart", F("ck_ok"), "--packing", F("good")], "--packing cannot be given"),
    "packing with phi0": (["run", "--packing", F("good"), "--phi0", "0.7"], "--phi0 cannot be given with --packing"),
    "packing with scene nosuch": (["run", "--packing", F("good"), "--scene", "nosuch"], "--scene cannot be given"),
    "packing with seed 0": (["run", "--packing", F("good"), "--seed", "0"], "--seed cannot be given"),
    "packing empty": (["run", "--packing", F("empty")], "is empty"),
    "packing not hdf5": (["run", "--packing", F("text")], "not an HDF5 file"),
    "packing truncated": (["run", "--packing", F("trunc")], "damaged"),
    "packing without kind": (["run", "--packing", F("nokind")], "not a jwet packing file"),
    "packing of another kind": (["run", "--packing", F("flowkind")], "is a jwet 'flow' file"),
    "packing of an older schema": (["run", "--packing", F("oldschema")], "schema version 1"),
    "packing without radius": (["run", "--packing", F("noradius")], "lacks the dataset /grains/radius"),
    "packing with phi0 0.95": (["run", "--packing", F("badphi")], "phi0 = 0.95"),
    "packing with a bad scene": (["run", "--packing", F("badscene")], "gap = 'wide'"),
    "packing scene not JSON": (["run", "--packing", F("notjson")], "not valid JSON"),
    "packing is a folder": (["run", "--packing", F("dir")], "is a folder"),
    "packing missing": (["run", "--packing", "/nonexistent/p.h5"], "does not exist"),
    "restart empty": (["run", "--restart", F("empty")], "is empty"),
    "restart not hdf5": (["run", "--restart", F("text")], "not an HDF5 file"),
    "restart truncated (half-written)": (["run", "--restart", F("trunc")], "damaged"),
    "restart is a folder": (["run", "--restart", F("dir")], "is a folder"),
    "restart missing": (["run", "--restart", "/nonexistent/checkpoint.h5"], "does not exist"),
    "restart of an older schema": (["run", "--restart", F("ck_oldschema")], "jwet upgrade"),
    "restart without state": (["run", "--restart", F("ck_nostate")], "lacks the run state"),
    "restart lacking a state array": (["run", "--restart", F("ck_missing")],
                                      "lacks the state dataset /state/flow/pressure that it lists"),
    "restart theta 400": (["run", "--restart", F("ck_theta400")], "contact_angle = 400"),
    "restart theta nan": (["run", "--restart", F("ck_thetanan")], "contact_angle = nan"),
    "restart friction -1": (["run", "--restart", F("ck_friction")], "friction = -1"),
    "restart of another scene": (["run", "--restart", F("ck_otherscene")], "the state holds 31 grains"),
    "restart from a packing": (["run", "--restart", F("good")], "is a jwet 'packing' file, not a checkpoint"),
    "restart max-steps not beyond": (["run", "--restart", F("ck_ok"), "--max-steps", "3"], "--max-steps 3"),
    "out is a file": (["run", "--out", F("good")], "is a file"),
    "out under a file": (["run", "--out", ("@file", "good", "sub")], "is a file"),
    "pack phi0 0.95": (["pack", "--phi0", "0.95"], "phi0 = 0.95"),
    "pack friction -1": (["pack", "--phi0", "0.77", "--friction", "-1"], "--friction = -1"),
    "pack out is a folder": (["pack", "--phi0", "0.77", "--out", F("dir")], "is a folder"),
    "pack out under a file": (["pack", "--phi0", "0.77", "--out", ("@file", "good", "p.h5")],
                              "good.h5/p.h5': '"),
    "pack out exists": (["pack", "--phi0", "0.77", "--out", F("good")], "exists"),
    "info of a text file": (["info", F("text")], "not an HDF5 file"),
    "info of an empty file": (["info", F("empty")], "is empty (0 bytes)"),
    "info of a truncated file": (["info", F("trunc")], "damaged"),
    "info of a folder": (["info", F("dir")], "is a folder"),
    "info missing": (["info", "/nonexistent/run.h5"], "does not exist"),
    "vtk of a packing": (["vtk", F("good")], "is a jwet 'packing' file, not a simulation file"),
}


def _argv(argv, files):
    out = []
    for a in argv:
        if isinstance(a, tuple):
            p = files[a[1]]
            out.append(str(p / a[2]) if len(a) > 2 else str(p))
        else:
            out.append(a)
    return out


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_cli_refuses_with_one_line(case, files, tmp_path, monkeypatch, capsys):
    """Each case of the issue's list: exit code 2, one line naming the value (and where it
    came from), nothing created or changed in the working folder nor beside the input files.
    None of these imports more than the checks need: no run, no compilation."""
    argv, needle = CLI_CASES[case]
    monkeypatch.chdir(tmp_path)
    before = _listing(files["dir"])
    line = _refused(_argv(argv, files), needle, capsys, tmp_path)
    assert _listing(files["dir"]) == before
    with capsys.disabled():
        print(f"\nCASE | {case} | {line.replace(str(files['dir']), '<dir>')}")


def test_refusal_comes_before_the_heavy_imports():
    """Time to error in a fresh process: --ca 0 and --theta 200 are refused before JAX is
    imported (the run's modules take ~10 s to import here, JAX alone 1.5 s). The bound (JAX
    not in sys.modules) is exact; the wall time is printed for the report."""
    code = textwrap.dedent("""
        import sys, time
        t = time.perf_counter()
        from jwet.cli import main
        rc = main(["run", "--ca", "0"])
        print(rc, "jax" in sys.modules, time.perf_counter() - t)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    rc, jax_loaded, seconds = r.stdout.split()
    assert rc == "2" and jax_loaded == "False", r.stdout + r.stderr
    assert "--ca = 0" in r.stderr
    print(f"time to error: {float(seconds):.2f} s")


def test_phi0_outside_the_papers_range_warns_but_is_allowed():
    from jwet.scene import check_phi0

    with pytest.warns(OutsideCheckedRangeWarning, match="phi0 = 0.5"):
        check_phi0(0.5, warn=True)
    check_phi0(0.77, warn=True)          # inside: no warning (pytest's filter turns one into a failure below)


# --------------------------------------------------------------------------------------
# Python constructors


@pytest.mark.parametrize("kwargs, needle", [
    (dict(friction=-1.0), "friction = -1"), (dict(friction=float("nan")), "friction = nan"),
    (dict(shear_modulus=0.0), "shear_modulus = 0"), (dict(poisson_ratio=0.6), "poisson_ratio = 0.6"),
    (dict(density=-1.0), "density = -1"), (dict(local_damping=1.0), "local_damping = 1"),
    (dict(friction="high"), "friction = 'high'"),
])
def test_grain_material_refuses_bad_values(kwargs, needle):
    from jwet.params import GrainMaterial

    with pytest.raises(InputError, match=needle.replace("(", r"\(")):
        GrainMaterial(**kwargs)


def test_grain_material_still_traces_and_batches():
    """The checks skip tracers and JAX's placeholders: jit, vmap and grad of a material work,
    and a stacked batch with one bad member is refused when built (concrete)."""
    import jax
    import jax.numpy as jnp

    from jwet.params import GrainMaterial, stack

    m = GrainMaterial().as_arrays()
    assert float(jax.jit(lambda m: m.young_modulus)(m)) == pytest.approx(1.5e8)
    b = stack([m, m.replace(friction=0.5)])
    np.testing.assert_allclose(jax.vmap(lambda m: m.friction * 2)(b), [0.6, 1.0])
    assert float(jax.grad(lambda g: GrainMaterial(shear_modulus=g).effective_shear_modulus)(jnp.float64(5e7))) > 0
    with pytest.raises(InputError, match="friction = -1"):
        GrainMaterial(friction=jnp.asarray([0.3, -1.0]))


@pytest.mark.parametrize("kwargs, needle", [
    (dict(gap=float("nan")), "gap = nan"), (dict(diameter_truncation=20.0), "diameter_truncation"),
    (dict(outer_radius=-1.0), "outer_radius = -1"), (dict(inner_radius=0.02), "inner_radius < outer_radius"),
    (dict(diameter_cv=0.7), "diameter_cv = 0.7"), (dict(outer_radius=1e-3), "4 grain diameters"),
])
def test_scene_refuses_bad_geometry(kwargs, needle):
    from jwet.scene import Scene

    with pytest.raises(InputError, match=needle):
        Scene(**kwargs)


@pytest.mark.parametrize("build, needle", [
    (lambda fi: fi.paper_fluids(200.0), "contact_angle = 200 deg (from paper_fluids)"),
    (lambda fi: fi.paper_fluids(float("nan")), "contact_angle = nan (from paper_fluids)"),
    (lambda fi: fi.paper_fluids("wet"), "contact_angle = 'wet' (from paper_fluids)"),
    (lambda fi: fi.paper_fluids(120.0, 0.0), "injection_rate = 0 m^3/s"),
    (lambda fi: fi.paper_fluids(120.0, -1e-10), "injection_rate = -1e-10 m^3/s"),
    (lambda fi: fi.FluidProperties(120.0, 0.013, 8.9e-4, float("nan"), 1e-10), "viscosity_defending = nan"),
    (lambda fi: fi.FluidProperties(120.0, -0.013, 8.9e-4, 0.34, 1e-10), "surface_tension = -0.013"),
], ids=["theta 200", "theta nan", "theta string", "Q zero", "Q negative", "viscosity nan", "gamma negative"])
def test_fluids_refuse_bad_values(build, needle):
    """θ = 200° or NaN in paper_fluids ran to breakthrough with status ok before (issue 21)."""
    from jwet.flow import interface as fi

    with pytest.raises(InputError) as info:
        build(fi)
    assert needle in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("field, value, needle", [
    ("max_coupling_steps", 0, "max_coupling_steps = 0 (from CouplingOptions)"),
    ("relax_tolerance", float("nan"), "relax_tolerance = nan (from CouplingOptions)"),
    ("relax_tolerance", 0.0, "relax_tolerance = 0 (from CouplingOptions)"),
    ("invasions_per_step", 0, "invasions_per_step = 0 (from CouplingOptions)"),
    ("time_step", -1e-7, "time_step = -1e-07 s (from CouplingOptions)"),
    ("measure_every", 0, "measure_every = 0 (from CouplingOptions)"),
    ("mobility", "fast", "mobility = 'fast' (from CouplingOptions)"),
])
def test_coupling_options_refuse_bad_values(field, value, needle):
    """Every field is checked when built, in one line naming the value and its source
    (relax_tolerance = nan was accepted before)."""
    from jwet.coupling.simulate import CouplingOptions

    with pytest.raises(InputError) as info:
        CouplingOptions(**{field: value})
    assert needle in str(info.value) and "\n" not in str(info.value)


# --------------------------------------------------------------------------------------
# files: strict JSON, atomic writes, info


def test_json_attributes_are_strict_and_writes_atomic(files, tmp_path):
    """NaN in a packing's info is written as null (the file's JSON parses strictly); a write
    interrupted inside the block leaves the previous file intact and no temporary file."""
    with h5py.File(files["good"]) as f:
        info = json.loads(f.attrs["info"], parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
        assert info == {"x": None}
        for k in ("schema_version", "versions", "command", "created", "description"):
            assert k in f.attrs
        assert set(json.loads(f.attrs["versions"])) >= {"jwet", "jax", "jaxlib", "jax-md", "numpy"}
    target = tmp_path / "p.h5"
    target.write_bytes(files["good"].read_bytes())
    before = target.read_bytes()
    with pytest.raises(KeyboardInterrupt):
        with io.atomic_h5(target) as f:
            f["x"] = np.zeros(10)
            raise KeyboardInterrupt
    assert target.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["p.h5"]


def test_info_prints_what_a_file_holds(files, capsys):
    assert main(["info", str(files["good"])]) == 0
    out = capsys.readouterr().out
    assert "jwet packing file, schema 2" in out and "/grains/radius  (30,) float64 [m]  grain radii" in out


# --------------------------------------------------------------------------------------
# runs on the tiny scene


@pytest.fixture(scope="module")
def packing_file(tmp_path_factory, tiny_packings):
    d = tmp_path_factory.mktemp("pk")
    return io.save_packing(d / "pk.h5", tiny_packings[0.84])


def _run(packing_file, out, *extra):
    return main(["run", "--packing", str(packing_file), "--max-steps", str(STEPS), "--out", str(out), "-q",
                 "--checkpoint-every", "1", *extra])


@pytest.fixture(scope="module")
def reference(packing_file, tmp_path_factory):
    """An uninterrupted 3-step run through the CLI: its folder."""
    out = tmp_path_factory.mktemp("ref") / "run"
    assert _run(packing_file, out) == ExitCode.OK
    return out


def _steps(path):
    with h5py.File(path) as f:
        return {k: np.array(f["steps"][k]) for k in f["steps"]}


def test_run_file_is_self_describing(reference):
    """run.h5 carries the stamp, the full configuration (scene, material, fluid, options,
    seed, Ca*), the code tables, units and a description on every dataset, events with pore
    and pressure, strict JSON, and one measure row per step. (Events of kind "none" are
    real: a front pore whose capillary table has no threshold starts filling at once, and
    the log records the start with the table's kind, NONE.)"""
    with h5py.File(reference / "run.h5") as f:
        a = f.attrs
        assert a["schema_version"] == io.SCHEMA_VERSION and a["status"] == RunStatus.STEP_CAP
        for k in ("versions", "command", "created", "fluid", "material", "options", "scene", "run_id",
                  "pore_state_names", "event_kind_names", "reason", "info"):
            json.loads(a[k], parse_constant=lambda c: pytest.fail(f"{k}: {c}")) if k not in (
                "command", "created", "run_id", "reason") else None
            assert k in a
        assert a["capillary_number"] == pytest.approx(0.5, rel=1e-12)
        assert json.loads(a["options"])["max_coupling_steps"] == STEPS
        bad = []
        f.visititems(lambda n, o: bad.append(n) if isinstance(o, h5py.Dataset) and not (
            "units" in o.attrs and o.attrs.get("description")) else None)
        assert bad == []
        ev = {k: np.array(f["events"][k]) for k in f["events"]}
        assert ev["pore"].shape == ev["kind"].shape == ev["pressure"].shape == ev["time"].shape
        assert ev["kind"].size > 0 and np.all(ev["pore"] >= 0) and np.all(np.isfinite(ev["pressure"]))
        names = {int(k): v for k, v in json.loads(a["event_kind_names"]).items()}
        assert {int(k) for k in ev["kind"]} <= set(names)
        steps = np.array(f["measures/step"])
        assert np.all(np.diff(steps) > 0), steps           # no duplicated measure row
        assert steps[-1] == STEPS


def test_checkpoint_is_self_describing(reference):
    """The checkpoint carries the stamp and the run's inputs, and every dataset (the state's
    ~80 arrays by pytree path included) has units and a one-line description."""
    with h5py.File(reference / "checkpoint.h5") as f:
        for k in ("schema_version", "versions", "command", "created", "fluid", "material", "options", "scene",
                  "step", "run_id"):
            assert k in f.attrs, k
        bad = []
        f.visititems(lambda n, o: bad.append(n) if isinstance(o, h5py.Dataset) and not (
            "units" in o.attrs and o.attrs.get("description")) else None)
        assert bad == [], f"datasets without units or description (add them to io.STATE_UNITS): {bad}"
        assert f["state/grain/position"].attrs["units"] == "m" and f["state/flow/time"].attrs["units"] == "s"
        held = []
        f["state"].visititems(lambda n, o: held.append(n) if isinstance(o, h5py.Dataset) else None)
        assert json.loads(f["state"].attrs["names"]) == sorted(held)     # the list a restart checks against


@pytest.mark.parametrize("name, kind", [("packing.h5", "packing"), ("run.h5", "simulation"),
                                        ("checkpoint.h5", "checkpoint")])
def test_info_of_each_file_kind(name, kind, reference, packing_file, capsys):
    """`jwet info` on every kind a run writes: the stamp line, then the datasets with units."""
    path = packing_file if kind == "packing" else reference / name
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"{path}: jwet {kind} file, schema {io.SCHEMA_VERSION} (")
    assert any(line.startswith("  /grains/position  ") and "[m]" in line for line in out)


@pytest.mark.slow
def test_run_rebuilt_from_its_file_alone_repeats_itself(reference):
    """load_run_config(run.h5) gives the packing, fluid, material and options; simulate()
    with them repeats the recorded steps bit for bit (same machine and software)."""
    from jwet.coupling import simulate as sim

    cfg = io.load_run_config(reference / "run.h5")
    res = sim.simulate(cfg["packing"], cfg["fluid"], cfg["material"], cfg["options"])
    rec = _steps(reference / "run.h5")
    for k in ("time", "inlet_pressure", "n_invaded", "volume_error"):
        np.testing.assert_array_equal(getattr(res, k), rec[k], err_msg=k)


def _send_sigint():
    os.kill(os.getpid(), signal.SIGINT)


def _wrap(monkeypatch, module, name, before=None, after=None, when=lambda n: True):
    """Replace module.name by a wrapper that calls before()/after() on the calls where
    when(call number) holds."""
    orig = getattr(module, name)
    calls = []

    def wrapper(*a, **k):
        calls.append(1)
        n = len(calls)
        if before and when(n):
            before()
        out = orig(*a, **k)
        if after and when(n):
            after()
        return out

    monkeypatch.setattr(module, name, wrapper)
    return calls


@pytest.mark.parametrize("phase, expect_steps", [
    ("before the first step", 0),
    pytest.param("during the first step", 1, marks=pytest.mark.slow),
    pytest.param("between steps", 2, marks=pytest.mark.slow)])
def test_interrupt_in_a_phase_leaves_a_valid_record(phase, expect_steps, packing_file, reference, tmp_path,
                                                    monkeypatch, capsys):
    """SIGINT at each phase of a run: exit 3, a run.h5 with status STOPPED and exactly the
    completed steps (equal to the uninterrupted run's first steps); 0 steps is a valid record
    too (it crashed on an empty reduction before). The checkpoint then restarts to the end
    of the uninterrupted run, bit for bit."""
    from jwet.coupling import simulate as sim

    if phase == "before the first step":
        _wrap(monkeypatch, sim, "init_coupled", after=_send_sigint)
    elif phase == "during the first step":
        _wrap(monkeypatch, sim, "coupled_step", before=_send_sigint, when=lambda n: n == 1)
    else:
        _wrap(monkeypatch, sim, "coupled_step", after=_send_sigint, when=lambda n: n == 2)
    out = tmp_path / "run"
    assert _run(packing_file, out) == ExitCode.STOPPED
    text = capsys.readouterr()
    with h5py.File(out / "run.h5") as f:
        assert f.attrs["status"] == RunStatus.STOPPED and f.attrs["status_name"] == "stopped"
        assert f["steps/time"].shape == (expect_steps,)
    ref = _steps(reference / "run.h5")
    for k, v in _steps(out / "run.h5").items():
        np.testing.assert_array_equal(v, ref[k][:expect_steps], err_msg=k)
    if expect_steps == 0:
        assert "no coupling step completed" in text.out
        return
    assert "provisional" in text.out
    monkeypatch.undo()
    assert main(["run", "--restart", str(out / "checkpoint.h5"), "--max-steps", str(STEPS), "-q"]) == 0
    leg = _steps(out / f"restart_step{expect_steps}" / "run.h5")
    for k, v in leg.items():
        np.testing.assert_array_equal(v, ref[k][expect_steps:], err_msg=k)
    with h5py.File(out / f"restart_step{expect_steps}" / "run.h5") as f:
        link = json.loads(f.attrs["continues"])
    assert link["step"] == expect_steps and link["run"] == str((out / "run.h5").resolve())


def test_interrupt_during_set_up_writes_nothing(packing_file, tmp_path, monkeypatch, capsys):
    """Ctrl-C while the input is read: exit 3, a message, and no output folder."""
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(io, "load_packing", interrupted)
    out = tmp_path / "run"
    assert _run(packing_file, out) == ExitCode.STOPPED
    assert "interrupted during set-up; nothing written" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_interrupt_during_the_write_completes_it(packing_file, reference, tmp_path, monkeypatch, capfd):
    """A first signal while run.h5 is written: the write completes (a valid file equal to the
    uninterrupted run's steps), and the run's own status decides the exit code."""
    _wrap(monkeypatch, io, "save_simulation", before=_send_sigint)
    out = tmp_path / "run"
    assert _run(packing_file, out) == ExitCode.OK
    assert "finishing the write" in capfd.readouterr().err
    ref = _steps(reference / "run.h5")
    for k, v in _steps(out / "run.h5").items():
        np.testing.assert_array_equal(v, ref[k], err_msg=k)
    assert not list(out.glob(".*.tmp-*"))


@pytest.mark.parametrize("at_step", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_a_failing_run_writes_its_record(at_step, packing_file, tmp_path, monkeypatch, capsys):
    """A SimulationError at a step: exit 2, the message, and a run.h5 with status FAILED, the
    reason, and the completed steps (none when the first fails)."""
    from jwet.coupling import simulate as sim

    def fail():
        raise sim.SimulationError(f"grain relaxation failed at coupling step {at_step}: test")

    _wrap(monkeypatch, sim, "coupled_step", before=fail, when=lambda n: n == at_step)
    out = tmp_path / "run"
    assert _run(packing_file, out) == ExitCode.FAILED
    assert f"failed: grain relaxation failed at coupling step {at_step}: test" in capsys.readouterr().err
    with h5py.File(out / "run.h5") as f:
        assert f.attrs["status"] == RunStatus.FAILED and f"step {at_step}: test" in f.attrs["reason"]
        assert f["steps/time"].shape == (at_step - 1,)


def test_restart_never_writes_into_another_run(reference, capsys):
    """--out pointing at a folder that holds a run is refused, the run is untouched."""
    _refused(["run", "--restart", str(reference / "checkpoint.h5"), "--max-steps", "9", "--out", str(reference)],
             "already holds a run", capsys, reference)


def test_status_never_goes_back():
    from jwet.status import settle

    assert settle(RunStatus.STOPPED, RunStatus.BREAKTHROUGH) is RunStatus.STOPPED
    assert settle(RunStatus.RUNNING, RunStatus.FAILED) is RunStatus.FAILED
    assert RunStatus.BREAKTHROUGH == "breakthrough" and RunStatus.FAILED == "failed: x"   # the old strings


# --------------------------------------------------------------------------------------
# a process stuck in a call that does not return


def test_second_signal_ends_a_stuck_call(tmp_path):
    """The main thread sleeps in C (as in a compiled chunk that never returns: no Python
    handler can run there). The first SIGINT asks for a stop, the second ends the process
    with exit 130 and removes the partial file of a write in progress. No JAX is imported."""
    code = textwrap.dedent(f"""
        import ctypes, os, sys
        from pathlib import Path
        from jwet.cli import SignalGuard
        out = Path({str(tmp_path)!r})
        (out / f".run.h5.tmp-{{os.getpid()}}").write_bytes(b"partial")
        with SignalGuard(out) as g:
            g.phase = "run"
            print("ready", flush=True)
            ctypes.CDLL(None).sleep(60)
        print("returned", flush=True)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.stdout.readline().strip() == "ready"
    t = time.perf_counter()
    p.send_signal(signal.SIGINT)
    time.sleep(0.5)
    assert p.poll() is None          # the first signal only asks
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=20)
    err = p.stderr.read()
    assert rc == ExitCode.ABORTED, err
    assert "stopping after this coupling step" in err and "aborted" in err
    assert time.perf_counter() - t < 10 and not list(tmp_path.iterdir())


def test_second_signal_removes_the_empty_folder_it_made(tmp_path):
    """An abort before anything was written (seen by hand: two SIGINTs to a run stuck in its
    first coupling step left an empty output folder) removes the folder the run made, and
    says so; a folder that held files before is kept (previous test)."""
    code = textwrap.dedent(f"""
        import ctypes
        from pathlib import Path
        from jwet.cli import SignalGuard, _OutDir
        out = _OutDir(Path({str(tmp_path)!r}) / "run")
        out.make()
        with SignalGuard(out.path, on_abort=out.cleanup_if_empty) as g:
            g.phase = "run"
            print("ready", flush=True)
            ctypes.CDLL(None).sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(signal.SIGINT)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    rc = p.wait(timeout=20)
    err = p.stderr.read()
    assert rc == ExitCode.ABORTED, err
    assert "was removed" in err and not (tmp_path / "run").exists(), err


def test_vtk_export_of_a_run(reference, capsys):
    """`jwet vtk run.h5`: a .pvd collection with one grains file and one pores file per
    measure, each a well-formed VTK PolyData whose point count is the grain count (and three
    corners per pore triangle)."""
    import xml.etree.ElementTree as ET

    assert main(["vtk", str(reference / "run.h5")]) == 0
    pvd = ET.parse(reference / "vtk" / "run.pvd").getroot()
    sets = pvd.findall(".//DataSet")
    with h5py.File(reference / "run.h5") as f:
        m, n = f["snapshots/positions"].shape[:2]
    assert len(sets) == 2 * m
    g = ET.parse(reference / "vtk" / sets[0].get("file")).getroot().find(".//Piece")
    assert int(g.get("NumberOfPoints")) == n == int(g.get("NumberOfVerts"))
    p = ET.parse(reference / "vtk" / sets[1].get("file")).getroot().find(".//Piece")
    assert int(p.get("NumberOfPoints")) == 3 * int(p.get("NumberOfPolys")) > 0


@pytest.mark.slow
def test_sigint_to_a_real_run_process(packing_file, tmp_path):
    """The command as a user runs it: SIGINT once the run has started (its set-up or first
    step, depending on the machine's speed) stops it at the next step boundary: exit 3,
    run.h5 with status STOPPED and the completed steps (0 is a valid record: on a loaded
    machine the signal came during the set-up of the coupled state), no temporary file."""
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "jwet.cli", "run", "--packing", str(packing_file), "--max-steps",
                          "50", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    for line in p.stdout:
        if line.startswith("jwet run: scene"):
            break
    time.sleep(2.0)
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=1200)
    assert p.returncode == ExitCode.STOPPED, err
    assert "stopping after this coupling step" in err
    with h5py.File(out / "run.h5") as f:
        assert f.attrs["status"] == RunStatus.STOPPED and 0 <= f["steps/time"].shape[0] < 50
    assert not list(out.glob(".*.tmp-*"))


# --------------------------------------------------------------------------------------
# throw= on the drivers (item 5): the flow drivers here, the grain drivers in
# tests/grains/test_failures.py, the coupled ones in tests/coupling/.


FLOW_STEPS, FLOW_CHUNK = 24, 16          # two chunks: the failure is read between chunks


@pytest.fixture(scope="module")
def flow_case(tiny_packings):
    """The rigid network of the tiny 0.84 pack, a good fluid (θ = 140°, Ca* = 0.5) and a bad
    one: Q = 1e300 m³/s, which every check accepts (Q > 0, finite) but whose pressures
    overflow, so the first pressure solve fails (SOLVE bit, measured) — a failure of the
    dynamics, not of the input checks."""
    from jwet.coupling.rigid_network import rigid_flow_network
    from jwet.flow import interface as fi

    pk = tiny_packings[0.84]
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    good = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    bad = fi.paper_fluids(140.0, 1e300)
    return net, good, bad


def test_flow_driver_throw(flow_case):
    """run_interface: throw=True (default) raises FlowError with one line naming the layer
    and the error bits; throw=False returns the result, status FAILED, the bits in error."""
    from jwet.flow import driver
    from jwet.flow import interface as fi
    from jwet.flow.status import FlowError as Bits

    net, _, bad = flow_case
    with pytest.raises(driver.FlowError) as info:
        driver.run_interface(net, bad, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("two-phase flow failed at t = ")
    assert "error bits 4 (SOLVE): a pressure solve failed" in msg, msg
    res = driver.run_interface(net, bad, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK, throw=False)
    assert res.status == fi.FAILED and res.error == Bits.SOLVE and int(res.final.n_steps) == 1
    assert res.status == driver.run_interface(net, bad, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK,
                                              raise_on_error=False).status      # the former name


def test_flow_batch_reports_a_failing_member_and_the_others_finish(flow_case):
    """run_interface_batch((good, bad)): throw=False (default) reports member 1 FAILED with
    its bit while member 0 runs on to the step cap, equal to its run alone (same events and
    step count; P_inj and times to 1e-6 relative: the batched solve sums in another order,
    3.9e-9 measured in tests/flow/test_interface.py); throw=True raises naming member 1."""
    from jwet.flow import driver
    from jwet.flow import interface as fi
    from jwet.flow.status import FlowError as Bits

    net, good, bad = flow_case
    fluids = driver.stack_fluids([good, bad])
    ok, failed = driver.run_interface_batch(net, fluids, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK)
    assert failed.status == fi.FAILED and failed.error == Bits.SOLVE and int(failed.final.n_steps) == 1
    assert ok.status == fi.MAX_STEPS and ok.error == 0
    alone = driver.run_interface(net, good, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK)
    assert int(ok.final.n_steps) == int(alone.final.n_steps) >= FLOW_STEPS
    np.testing.assert_array_equal(ok.event_pore, alone.event_pore)
    np.testing.assert_array_equal(ok.event_kind, alone.event_kind)
    np.testing.assert_allclose(ok.inlet_pressure, alone.inlet_pressure, rtol=1e-6)
    np.testing.assert_allclose(ok.time, alone.time, rtol=1e-6)
    with pytest.raises(driver.FlowError, match=r"^batch member 1: two-phase flow failed .*\(SOLVE\)"):
        driver.run_interface_batch(net, fluids, max_steps=FLOW_STEPS, chunk_steps=FLOW_CHUNK, throw=True)

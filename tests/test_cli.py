"""The `jwet` command: a packing written to HDF5 and PNG, read back, and clear errors."""

import json

import numpy as np
import pytest

from jwet import io
from jwet.cli import main


def test_pack_writes_hdf5_and_picture(tmp_path, capsys):
    out = tmp_path / "p.h5"
    assert main(["pack", "--phi0", "0.70", "--scene", "tiny", "--seed", "3", "--out", str(out), "-q"]) == 0
    assert out.exists() and out.with_suffix(".png").stat().st_size > 10_000
    p = io.load_packing(out)
    assert p.scene.name == "tiny" and p.seed == 3
    assert abs(p.packing_fraction - 0.70) < 1e-12
    assert p.positions.shape == (p.n_grains, 2) and np.all(np.isfinite(p.positions))
    assert "wrote" in capsys.readouterr().out


def test_scene_from_toml(tmp_path):
    from jwet.scene import load_scene

    f = tmp_path / "cell.toml"
    f.write_text('[scene]\nbase = "paper"\nouter_radius = 6.0e-3\nname = "mine"\n')
    s = load_scene(f)
    assert s.outer_radius == 6.0e-3 and s.gap == 330e-6 and s.name == "mine"
    f.write_text("[scene]\nouter_radus = 6.0e-3\n")
    with pytest.raises(ValueError, match="unknown scene keys"):
        load_scene(f)


def test_bad_input_is_a_clear_error(capsys):
    assert main(["pack", "--phi0", "0.95", "--scene", "tiny"]) == 2
    assert "phi0" in capsys.readouterr().err
    assert main(["pack", "--phi0", "0.7", "--scene", "nowhere", "--out", "/nonexistent_dir_jwet/p.h5"]) == 2
    assert "unknown scene" in capsys.readouterr().err


def test_x64_is_checked_not_flipped():
    import jax

    from jwet.config import require_x64

    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="jax_enable_x64"):
            require_x64()
        require_x64(np.float32)  # an explicit float32 request passes
    finally:
        jax.config.update("jax_enable_x64", True)


def test_run_writes_records_figures_and_a_regime(tmp_path, capsys, tiny_packings):
    """`jwet run` on a given packing, capped at 3 coupling steps: run.h5 (steps, measures,
    snapshots), a checkpoint that restarts, both figures, and a regime printed."""
    import h5py

    pk_path = io.save_packing(tmp_path / "pk.h5", tiny_packings[0.84])
    out = tmp_path / "run"
    assert main(["run", "--theta", "120", "--packing", str(pk_path), "--max-steps", "3", "--out", str(out), "-q"]) == 0
    text = capsys.readouterr().out
    assert "regime" in text and "coupling steps" in text
    for name in ("run.h5", "checkpoint.h5", "morphology.png", "signals.png"):
        assert (out / name).stat().st_size > 0
    with h5py.File(out / "run.h5") as f:
        assert f.attrs["kind"] == "simulation"
        assert f["steps/inlet_pressure"].shape == (3,)
        assert f["snapshots/positions"].shape[1:] == (tiny_packings[0.84].n_grains, 2)
    # a restart writes a new folder beside its checkpoint, never over the run it continues
    assert main(["run", "--restart", str(out / "checkpoint.h5"), "--max-steps", "4", "-q"]) == 0
    assert "after 4 coupling steps" in capsys.readouterr().out
    with h5py.File(out / "run.h5") as f:
        assert f["steps/inlet_pressure"].shape == (3,)
    with h5py.File(out / "restart_step3" / "run.h5") as f:
        assert f["steps/inlet_pressure"].shape == (1,)
        assert json.loads(f.attrs["continues"])["run"] == str((out / "run.h5").resolve())


def test_run_bad_angle_is_a_clear_error(capsys):
    assert main(["run", "--theta", "200"]) == 2
    assert "theta" in capsys.readouterr().err

"""The `jwet` command: a packing written to HDF5 and PNG, read back, and clear errors."""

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
    assert main(["pack", "--phi0", "0.7", "--scene", "nowhere"]) == 2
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

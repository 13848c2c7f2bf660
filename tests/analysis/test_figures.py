"""Sweep files, Figs. 1–4, ``jwet plot`` and ``jwet animate`` on synthetic run records.

The records have run.h5's layout with a known jamming point (tests/analysis/synthetic_runs.py),
so each figure can be checked for its listed elements: the grid and regime labels (Fig. 1),
one pressure and one φ line per run with a jamming cross (Fig. 2), fits and jamming points
(Fig. 3), trajectories, jamming points, the transition line and both regions on two axes of
different scales (Fig. 4); the GIF has one frame per snapshot.
"""

import h5py
import numpy as np
import pytest
from PIL import Image

from jwet.analysis import figures as fg
from jwet.analysis import sweepfile as sf
from synthetic_runs import PHI_C, write_grid, write_run

CELLS = [(140.0, 0.77, "I", False), (90.0, 0.77, "II", False), (120.0, 0.84, "III", False),
         (46.0, 0.68, "IV", True), (75.0, 0.77, "I", False)]


@pytest.fixture
def sweep_path(tmp_path):
    runs = write_grid(tmp_path, CELLS)
    return sf.write_sweep(tmp_path / "sweep.h5", runs)


def test_sweep_file_round_trip(sweep_path, tmp_path):
    # The grid is the sorted distinct θ and φ0; each member keeps run.h5's layout and reads
    # back as the run file itself does.
    sw = sf.load_sweep(sweep_path)
    assert list(sw.contact_angles) == [46.0, 75.0, 90.0, 120.0, 140.0]
    assert list(sw.phi0s) == [0.68, 0.77, 0.84]
    assert len(sw.members) == 5
    assert [m.regime for m in sw.cell(4, 1)] == ["I"] and sw.cell(0, 2) == []
    one = sf.load_run(tmp_path / "run_0.h5")
    mem = sw.at(140.0, 0.77)[0]
    np.testing.assert_array_equal(one.measures["tau_max"], mem.measures["tau_max"])
    assert mem.n_snapshots() == 30 and mem.snapshot(-1)[1].shape == (8,)
    with h5py.File(sweep_path) as f:
        assert f.attrs["kind"] == "sweep"
        assert set(f["members/theta140_phi0.77"]) >= {"steps", "measures", "snapshots", "flow", "grains"}
    # a run.h5 reads as a one-member sweep; a file of another kind is refused
    assert len(sf.load_sweep(tmp_path / "run_0.h5").members) == 1
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.attrs["kind"] = "packing"
    with pytest.raises(ValueError, match="neither"):
        sf.load_sweep(tmp_path / "other.h5")


def test_repeated_cell_gets_its_own_member(tmp_path):
    runs = write_grid(tmp_path, [(90.0, 0.77, "II", False), (90.0, 0.77, "I", False)])
    sw = sf.load_sweep(sf.write_sweep(tmp_path / "s.h5", runs))
    assert [m.name for m in sw.members] == ["theta90_phi0.77", "theta90_phi0.77_2"]
    assert len(sw.cell(0, 0)) == 2


def test_member_jamming_recovers_the_synthetic_point(sweep_path):
    # φ_c of the synthetic τ_max kink (slopes 2 and 4000 Pa, 1 % noise on 30 points): to
    # within 3 stderr + 2e-3; under suction φ is read inside the interface.
    sw = sf.load_sweep(sweep_path)
    for m in sw.members:
        ja = fg.member_jamming(m)
        assert abs(ja.phi_c - PHI_C) < 3 * ja.phi_c_stderr + 2e-3, (m.name, ja.phi_c)
        assert ja.pressure_fit is not None and 0.9 < ja.psi < 1.5
    iv = sw.at(46.0, 0.68)[0]
    assert iv.mean_p_star < 0 and np.allclose(iv.jamming_phi(), iv.measures["phi_invaded"])


def test_fig1_grid_and_labels(sweep_path):
    sw = sf.load_sweep(sweep_path)
    fig = fg.fig1_morphology(sw)
    axes = fig.get_axes()
    assert len(axes) == 5 * 3
    labels = [t.get_text() for ax in axes for t in ax.texts]
    assert sorted(labels) == sorted(["I", "II*", "III", "IV", "I"])       # II flagged borderline
    drawn = [ax for ax in axes if ax.collections]
    assert len(drawn) == 5 and all(len(ax.collections) == 2 for ax in drawn)  # fluid + grains
    assert {ax.get_xlabel() for ax in axes if ax.get_xlabel()} == {f"θ = {t:g}°" for t in (140, 120, 90, 75, 46)}


def test_fig2_signals(sweep_path):
    sw = sf.load_sweep(sweep_path)
    rep = fg.representative(sw, 0.77)
    assert [m.contact_angle for m in rep] == [75.0, 90.0, 140.0]
    fig = fg.fig2_signals(rep)
    a, b = fig.get_axes()
    assert "P^*_{inj}" in a.get_ylabel() and "phi" in b.get_ylabel() and "t_{bt}" in b.get_xlabel()
    crosses = lambda ax: [ln for ln in ax.get_lines() if ln.get_marker() == "x"]  # noqa: E731
    assert len(crosses(a)) == 3 and len(crosses(b)) == 3
    assert len(a.get_legend().get_texts()) == 3


def test_fig3_fits_and_insets(sweep_path):
    sw = sf.load_sweep(sweep_path)
    rep = fg.representative(sw, 0.77)
    fig = fg.fig3_jamming(rep)
    main = fig.get_axes()[:3]
    assert [ax.get_ylabel() for ax in main] == [r"$\tau_{max}$ [Pa]", "P [Pa]", "Z"]
    # per run: data + 2 fit lines + the φ_c cross on (a); data + fit on (b), (c); a φ_c line each
    assert sum(ln.get_marker() == "x" for ln in main[0].get_lines()) == 3
    for ax in main[1:]:
        assert sum(ln.get_linestyle() == "-" for ln in ax.get_lines()) >= 3
    insets = [c for ax in main for c in ax.child_axes]
    assert len(insets) == 2 and all(ax.get_xscale() == "log" for ax in insets)
    assert all(len(ax.get_lines()) == 6 for ax in insets)


def test_fig4_phase_diagram(sweep_path):
    sw = sf.load_sweep(sweep_path)
    fig = fg.fig4_phase_diagram(sw, zero_load_phi_c=0.84)
    axn, axp = fig.get_axes()
    assert axn.get_xlim()[1] == 0.0 and axp.get_xlim()[0] == 0.0        # two scales, split at 0
    assert axn.get_ylim()[0] > axn.get_ylim()[1]                         # 1/φ increases downwards
    assert axn.get_ylabel() == r"$1/\phi$"
    assert len(fig.jamming_points) == 6                                  # 5 runs + zero load
    assert any(abs(y - 1 / 0.84) < 1e-12 and x == 0.0 for x, y in fig.jamming_points)
    a, b = fig.transition_line
    assert np.isfinite(a) and np.isfinite(b)
    assert len(axp.collections) == 2 and len(axn.collections) == 2       # jammed + unjammed
    legend = [t.get_text() for t in axp.get_legend().get_texts()]
    assert {"jammed", "unjammed", "transition line", "jamming points"} <= set(legend)
    # one trajectory (and its start marker) per run on each axis
    traj = [ln for ln in axp.get_lines() if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 2 and ln.get_color() != "k"]
    assert len(traj) == 5


def test_animation_has_one_frame_per_snapshot(tmp_path):
    from jwet.animate import animate_run

    run = write_run(tmp_path / "run.h5", 120.0, 0.77, "I", n_meas=7)
    out = animate_run(run, tmp_path / "movie.gif", fps=10, dpi=40)
    with Image.open(out) as im:
        assert im.n_frames == 7
    out2 = animate_run(run, tmp_path / "every2.gif", dpi=40, every=2)
    with Image.open(out2) as im:
        assert im.n_frames == 4


def test_cli_plot_and_animate(sweep_path, tmp_path, capsys):
    from jwet.cli import main

    assert main(["plot", str(sweep_path), "--out", str(tmp_path / "figs")]) == 0
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["fig1_sweep_morphology.png", "fig2_sweep_signals.png", "fig3_sweep_jamming.png",
                     "fig4_sweep_phase_diagram.png"]
    assert "regime IV" in capsys.readouterr().out
    run = write_run(tmp_path / "r.h5", 90.0, 0.77, "II", n_meas=3)
    assert main(["animate", str(run), "--out", str(tmp_path / "r.gif")]) == 0
    with Image.open(tmp_path / "r.gif") as im:
        assert im.n_frames == 3

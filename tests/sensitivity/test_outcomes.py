"""The cavity growth of a coupled run read at a fixed injected volume (slow: two short
coupled runs on the mini pack, compilation-bound).

`cavity_growth` stops a run with the `stop` hook of `jwet.coupling.simulate.simulate` once
Q t reaches V* and reads the measures at V*. Checked against a plain run of the same
pack and fluids: with V* = Q t_k of the plain run's step k, the stopped run takes exactly k
coupling steps (the hook ends it at the first step that reaches V*, and does not alter the
steps before), and its outcomes equal the plain run's measures at step k to 1e-12 relative
(the same deterministic computation; the interpolation at a bracketing measure's own
volume returns that measure). A V* past the end of a capped run raises.
"""

from pathlib import Path

import numpy as np
import pytest

from jwet.coupling import simulate as sim
from jwet.coupling.record import SaveAt
from jwet.flow import interface as fi
from jwet.grains.packing import Packing
from jwet.params import GrainMaterial
from jwet.sensitivity import examples as ex
from jwet.sensitivity import outcomes as outc

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.slow
def test_cavity_growth_reads_the_run_at_the_injected_volume():
    pos, rad = ex.mini_packing(cache=DATA / "mini_pack_phi080_seed3.npz")
    pk = Packing(np.asarray(pos), np.asarray(rad), ex.MINI_SCENE, phi0=0.80, seed=3)
    q = fi.rate_for_capillary_number(0.5, ex.MINI_SCENE)
    fluid = fi.paper_fluids(120.0, q)
    mat = GrainMaterial()
    k = 3
    opts = sim.CouplingOptions(max_coupling_steps=k + 2)
    plain = sim.simulate(pk, fluid, mat, opts, save=SaveAt(every=1, fn=sim.measures, snapshots=False))
    assert len(plain.time) >= k + 1, "the plain run must pass step k"
    v_star = float(plain.time[k - 1]) * float(fluid.injection_rate)
    out = outc.cavity_growth(pk, fluid, mat, v_star, options=opts)
    assert out["coupling_steps"] == k
    # measure 0 is the initial state, measure j the state after coupling step j
    area_port = np.pi * ex.MINI_SCENE.inner_radius ** 2
    np.testing.assert_allclose(out["cavity_area_ratio"], plain.cavity_area[k] / area_port, rtol=1e-12)
    np.testing.assert_allclose(out["cavity_radius"], plain.cavity_radius[k], rtol=1e-12)
    np.testing.assert_allclose(out["p_inj"], plain.inlet_pressure[k - 1], rtol=1e-12)
    assert out["n_invaded"] == plain.n_invaded[k - 1]
    with pytest.raises(ValueError, match="before the injected volume"):
        outc.cavity_growth(pk, fluid, mat, 1e3 * v_star, options=sim.CouplingOptions(max_coupling_steps=2))


@pytest.mark.slow
def test_an_ensemble_of_unmoved_packings_has_no_spread(monkeypatch):
    """`cavity_growth_ensemble` with a zero displacement runs the same program on the same
    input n times: every outcome must be the same number (std exactly 0, the mean equal to
    one plain `cavity_growth`), or the noise floor it reports would include the code's own
    non-determinism. With a displacement the moved packings must differ from the unmoved
    one (the perturbation is applied) by about displacement × R_min."""
    pos, rad = ex.mini_packing(cache=DATA / "mini_pack_phi080_seed3.npz")
    pk = Packing(np.asarray(pos), np.asarray(rad), ex.MINI_SCENE, phi0=0.80, seed=3)
    fluid = fi.paper_fluids(120.0, fi.rate_for_capillary_number(0.5, ex.MINI_SCENE))
    mat = GrainMaterial()
    opts = sim.CouplingOptions(max_coupling_steps=5)
    one = outc.cavity_growth(pk, fluid, mat, 1e-12, options=opts)
    ens = outc.cavity_growth_ensemble(pk, fluid, mat, 1e-12, n_runs=2, displacement=0.0, options=opts)
    for k in outc.CAVITY_OUTCOMES:
        assert ens["std"][k] == 0.0, k
        assert ens["mean"][k] == one[k], k
    moved = []
    real = outc.cavity_growth

    def spy(packing, *a, **kw):
        moved.append(np.asarray(packing.positions))
        return real(packing, *a, **kw)

    monkeypatch.setattr(outc, "cavity_growth", spy)
    outc.cavity_growth_ensemble(pk, fluid, mat, 1e-12, n_runs=2, displacement=1e-12, options=opts)
    assert len(moved) == 2
    r_min = float(np.min(rad))
    for m in moved:
        d = np.abs(m - np.asarray(pos))
        assert 0 < d.max() < 1e-11 * r_min

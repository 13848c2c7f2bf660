"""The drag mobility (jwet.grains.mobility) in a coupled run: the tiny scene's loose pack.

The case that failed: θ = 120°, φ0 = 0.77 (seed 7), ``CouplingOptions(mobility="drag")``
stopped at coupling step 2 with EXCESSIVE_OVERLAP (the tangential force clipped to the
Coulomb cone of the Newton iterate drove the iteration into the grains; docs/model.md
§"Grain mobility in the defending fluid"). Here the run must pass that step and the next
with every relaxation CONVERGED (the guard not hit), the grains moving (a flow advance
drifts them up to ~1.8 d under the drag), and the fluid volume conserved to 1e-8 relative
at every coupling step (the tolerance of tests/coupling/test_simulate.py's moving-grain
run: the flow solve keeps 1e-12, the remap at each re-triangulation adds a few 1e-9).
Slow: 114 s (packing, compilation, 3 steps) on 2 shared cores at load ~4 (47 sub-steps of
~15 Newton iterations in the first flow advance).
"""

import numpy as np
import pytest

from jwet.coupling import simulate as sim
from jwet.flow import interface as fi
from jwet.status import RunStatus

N_STEPS = 3


@pytest.fixture(scope="module")
def drag_run():
    from jwet.grains.packing import pack
    from jwet.scene import scene_by_name

    pk = pack(scene_by_name("tiny"), 0.77, seed=7)
    fluid = fi.paper_fluids(120.0, fi.rate_for_capillary_number(0.5, pk.scene))
    return sim.simulate(pk, fluid, options=sim.CouplingOptions(mobility="drag", max_coupling_steps=N_STEPS))


@pytest.mark.slow
def test_drag_run_passes_the_step_where_it_failed_and_conserves_volume(drag_run):
    res = drag_run
    assert res.status is RunStatus.STEP_CAP, (res.status, res.reason)     # it ran all N_STEPS, none failed
    assert res.final.step == N_STEPS
    assert int(res.final.capped_relaxations) == 0
    assert int(res.final.error) == 0
    assert np.max(np.abs(res.volume_error)) < 1e-8
    assert res.max_displacement[-1] > 0.1 * 300e-6        # the grains moved (a tenth of a diameter at least)

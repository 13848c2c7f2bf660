"""θ recovered from a synthetic P_inj(t) with optax (slow: ~40 forward windows).

The observation is P_inj at 12 times over the first 6 steps of a run at θ = 120° on the mini
pack; Adam starts at 96° (20 % off). The event sequence differs between the start and the
hidden value (the loss jumps there), but on the sequence of 120° the loss is smooth with a
zero minimum at 120°: once the iterate is in that piece Adam converges to it. Tolerance 0.3°:
the final Adam steps (rate 0.04 on θ/100, decaying as the gradient's sign alternates) are
below that, and a misfit of 0.3° is a P_inj misfit of ~0.3 Pa in 110 Pa.
"""

from pathlib import Path

import optax
import pytest

from jwet.coupling.rigid_network import rigid_flow_network
from jwet.flow import interface as fi
from jwet.sensitivity import calibrate as cal
from jwet.sensitivity import examples as ex

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.slow
def test_theta_recovered_from_injection_pressure():
    pos, rad = ex.mini_packing(cache=DATA / "mini_pack_phi080_seed3.npz")
    net, _ = rigid_flow_network(pos, rad, ex.MINI_SCENE)
    q = fi.rate_for_capillary_number(0.5, ex.MINI_SCENE)
    times, obs = cal.observe(net, fi.paper_fluids(120.0, q), 6, 12)
    res = cal.calibrate_theta(net, fi.paper_fluids(96.0, q), times, obs, n_steps=10, iterations=40,
                              optimizer=optax.adam(0.04))
    assert res.theta[0] == pytest.approx(96.0)
    assert abs(res.final - 120.0) < 0.3
    assert res.loss[-1] < 1e-3 * res.loss[0]

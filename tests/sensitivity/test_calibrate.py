"""θ recovered from a synthetic P_inj(t) with optax (slow: ~40 forward windows).

The observation is P_inj at 12 times over the first 6 steps of a run at θ = 120° on the mini
pack; optax's SGD (rate 0.3 on u = θ/100) starts at 96° (20 % off). The event sequence
differs between the start and the hidden value (the loss jumps there), but the loss is close
to c (θ − 120°)² over the whole range (c = 1.2–1.4e-4 per deg², measured from the loss
values), so each step contracts the error by 1 − 0.3 · 2c·1e4 ≈ 0.2–0.3: after 25
iterations the error is far below the tolerance of 0.3° (a P_inj misfit of ~0.3 Pa in
110 Pa), which allows for a residual jump of the sequence near the optimum. (Adam at rate
0.04 overshot to 130° and was still oscillating after 17 iterations: momentum on a
one-parameter least-squares problem.)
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
    res = cal.calibrate_theta(net, fi.paper_fluids(96.0, q), times, obs, n_steps=10, iterations=25,
                              optimizer=optax.sgd(0.3))
    assert res.theta[0] == pytest.approx(96.0)
    assert abs(res.final - 120.0) < 0.3
    assert res.loss[-1] < 1e-3 * res.loss[0]

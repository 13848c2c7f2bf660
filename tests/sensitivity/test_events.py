"""Derivatives of the rigid-pack dynamics on a window of fixed event sequence, and of the
entry pressures.

* (slow: 535 s on the shared cores, nearly all compilation) d(P_e of every pore)/dθ (κ_t by implicit differentiation in jwet.flow.capillary) equals
  central differences with h = 1e-3° (truncation ~h² P''' ~ 1e-9 relative, the touch/overlap
  roots are converged to ~1e-12 in κa): tolerance 1e-6 relative to the largest entry; vmap
  over θ equals the loop to 1e-12.
* (slow) the breakpoint times t_n and inlet pressures P_inj,n of the first 6 steps of a
  run on the mini pack, differentiated in (θ, γ, η_inv, η_def, Q) by the implicit function
  theorem on the event condition and through the solve, equal central differences of
  jwet's own forward run (event tolerance 1e-12 V, CG to 1e-13) with h = 1e-4 of each
  parameter. Measured: θ 3e-7, γ 1e-8, η_def 1e-8, Q 1e-8 relative; η_inv 1.4e-4 (P_inj
  hardly depends on the invading viscosity, the FD difference is round-off of the
  solve): tolerance 1e-5, and 1e-3 for η_inv. P_inj at times between events equals a
  forward re-evaluation.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.coupling.rigid_network import rigid_flow_network
from jwet.flow import interface as fi
from jwet.sensitivity import events as evs
from jwet.sensitivity import examples as ex

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def mini_net():
    pos, rad = ex.mini_packing(cache=DATA / "mini_pack_phi080_seed3.npz")
    net, _ = rigid_flow_network(pos, rad, ex.MINI_SCENE)
    q = fi.rate_for_capillary_number(0.5, ex.MINI_SCENE)
    return net, fi.paper_fluids(120.0, q)


@pytest.mark.slow
def test_entry_pressure_derivative_in_theta(mini_net):
    net, fluid = mini_net
    p0 = evs.fluid_vector(fluid)

    def pe(theta):
        return evs.entry_pressures(net, p0.at[0].set(theta))

    f = jax.jit(lambda th: jax.jvp(pe, (th,), (1.0,)))
    v, d = f(120.0)
    h = 1e-3
    fd = (f(120.0 + h)[0] - f(120.0 - h)[0]) / (2 * h)
    ok = np.isfinite(np.asarray(v)) & np.asarray(net.invasion.pore_mask)
    assert ok.sum() > 100
    scale = float(jnp.max(jnp.abs(fd[ok])))
    assert float(jnp.max(jnp.abs((d - fd)[ok]))) < 1e-6 * scale
    # the battery part alone: d(−2γcosθ/h)/dθ = 2γ sinθ/h · π/180 is in every entry
    assert scale > 2 * 13e-3 * np.sin(np.radians(120)) / 330e-6 * np.pi / 180 * 0.5
    # vmap over θ equals the loop
    thetas = jnp.array([100.0, 120.0, 140.0])
    batched = jax.jit(jax.vmap(lambda th: f(th)[1]))(thetas)
    for i, th in enumerate(thetas):
        np.testing.assert_allclose(np.asarray(batched[i])[ok], np.asarray(f(th)[1])[ok], rtol=1e-12)


@pytest.mark.slow
def test_window_derivatives_match_forward_finite_differences(mini_net):
    net, fluid = mini_net
    k = 6
    w = evs.record_window(net, fluid, k)
    p0 = evs.fluid_vector(fluid)
    sig = jax.jit(lambda p: evs.window_signal(net, w, p))
    t_rep, p_rep = sig(p0)
    # the replay reproduces the recorded run at the nominal parameters
    np.testing.assert_allclose(np.asarray(t_rep), w.times, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(np.asarray(p_rep), w.inlet_pressure, rtol=1e-10)
    jac = np.asarray(jax.jit(evs.jacfwd(lambda p: jnp.concatenate(evs.window_signal(net, w, p))))(p0))

    def forward(p):
        ww = evs.record_window(net, evs.fluid_from_vector(jnp.asarray(p)), k)
        assert np.array_equal(ww.fire, w.fire)          # same event sequence within ±h
        return np.concatenate([ww.times, ww.inlet_pressure])

    for i, name in enumerate(evs.FLUID_PARAMS):
        h = 1e-4 * float(p0[i])
        e = np.zeros(5)
        e[i] = h
        fd = (forward(p0 + e) - forward(p0 - e)) / (2 * h)
        tol = 1e-3 if name == "viscosity_invading" else 1e-5
        for sl in (slice(1, k + 1), slice(k + 1, None)):       # times, pressures
            scale = np.max(np.abs(fd[sl]))
            assert scale > 0, name
            assert np.max(np.abs(jac[sl, i] - fd[sl])) < tol * scale, name

    # P_inj between events: the solve from the state of the step, at t − t_n
    ts = 0.5 * (w.times[1:] + w.times[:-1])
    p_mid = np.asarray(jax.jit(lambda p: evs.inlet_pressure_at(net, w, p, ts))(p0))
    for n, t in enumerate(ts):
        st = jax.tree.map(jnp.asarray, w.states[n])
        tables = fi.pore_tables(net, fluid, w.options)
        ref = fi.advance_fixed(net, tables, fluid, st, t - w.times[n], w.options)
        assert p_mid[n] == pytest.approx(float(ref.inlet_pressure), rel=1e-10)


@pytest.mark.slow
def test_window_vmap_over_parameter_sets_equals_loop(mini_net):
    """vmap of the replay (and of its θ-derivative) over three parameter sets near the
    nominal one (θ ± 0.01°, γ + 0.1 %: the event sequence holds) equals the loop to 1e-10."""
    net, fluid = mini_net
    w = evs.record_window(net, fluid, 4)
    p0 = evs.fluid_vector(fluid)
    ps = jnp.stack([p0, p0.at[0].add(0.01), p0.at[0].add(-0.01).at[1].multiply(1.001)])

    def f(p):
        t, pin = evs.window_signal(net, w, p)
        d = jax.jvp(lambda x: evs.window_signal(net, w, x)[1], (p,), (jnp.eye(5)[0],))[1]
        return jnp.concatenate([t, pin, d])

    fj = jax.jit(f)
    batched = np.asarray(jax.jit(jax.vmap(f))(ps))
    for i in range(3):
        np.testing.assert_allclose(batched[i], np.asarray(fj(ps[i])), rtol=1e-10)

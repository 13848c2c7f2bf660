"""The coupled run as a pure state, its batches and its sharding (jwet.coupling.step, .state,
.gather, .ledger, .sharding) on the tiny scene, a few coupling steps each.

* the device gather equals the host gather of jwet.coupling.rigid_network;
* the coupled step is a pure function of the state (same input, same output; input
  untouched), one jitted program with no host callback, equal to the host-driven step;
* a batch of members with different grain counts and different materials equals its
  members run one by one;
* a failing member (a valid material its grains cannot carry the load with) reports
  (status FAILED, its error bit and reason) while the others finish;
* the batch sharded over two (forced host) devices equals the unsharded batch.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.coupling import simulate as sim
from jwet.coupling.gather import gather_network
from jwet.coupling.rigid_network import rigid_flow_network
from jwet.coupling.state import CouplingError
from jwet.flow import driver
from jwet.flow import interface as fi
from jwet.params import GrainMaterial
from jwet.status import RunStatus

#: Few short relaxations: the checks are about how the pieces are held, not the physics.
OPTIONS = sim.CouplingOptions(max_coupling_steps=2, max_relax_steps=300)


def _leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


def test_device_gather_equals_the_host_gather(tiny_packings):
    """The jitted gather (between re-triangulations, no host round trip) builds the same
    FlowNetwork as the host one: integer and boolean arrays (neighbours, touching throats,
    masks) exactly; floats to 1e-12 relative: XLA's compiled arithmetic rounds otherwise
    than the eager calls of the host gather (Eq. (2)'s R³: 1 ulp; the inscribed radius, a
    quadratic root with cancellation: measured 5.4e-14 relative)."""
    pk = tiny_packings[0.84]
    net, (spec, topo, geom) = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    dev = gather_network(topo, geom, jnp.asarray(pk.positions), jnp.asarray(pk.radii), spec)
    assert int(np.asarray(net.invasion.closed).sum()) > 0            # touching throats are exercised
    for a, b in zip(_leaves(net), _leaves(dev)):
        assert a.shape == b.shape and a.dtype == b.dtype
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=0)
        else:
            np.testing.assert_array_equal(b, a)


def test_the_coupled_step_is_pure(tiny_packings):
    """coupled_step is a function of the state: called twice on the same state it returns
    identical states (every leaf, bit for bit: same inputs, same compiled code) and the
    state it was given is unchanged (nothing is edited in place)."""
    pk = tiny_packings[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    c = sim.init_coupled(pk, fluid, options=OPTIONS)
    before = _leaves(c.state)
    (one,), _ = sim.coupled_step(c.system, [c.state], OPTIONS)
    (two,), _ = sim.coupled_step(c.system, [c.state], OPTIONS)
    assert int(one.state.step) == 1 and one.relax is not None         # the grains were relaxed
    for a, b in zip(_leaves(one.state), _leaves(two.state)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(before, _leaves(c.state)):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.asarray(one.state.grain_state.position), np.asarray(c.state.grain_state.position))


def test_the_fused_step_is_one_program_with_no_host_callback(tiny_packings):
    """Between re-triangulations the coupled step is one jitted function of the state
    (device_step): tracing it gives one program whose jaxpr holds no host callback
    (pure_callback, io_callback: the triangulation's host forms), so nothing of the step
    crosses to the host but the flags read after it."""
    from jwet.coupling.device_step import device_step
    from jwet.coupling.follow import table_rows

    pk = tiny_packings[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    c = sim.init_coupled(pk, fluid, options=OPTIONS)
    rows = table_rows(c.state.net.n_pores, 0)
    jaxpr = jax.make_jaxpr(lambda s: device_step(c.system, s, OPTIONS, 4 * OPTIONS.max_flow_steps, rows, False))(
        c.state)
    text = str(jaxpr)
    assert len(jaxpr.jaxpr.eqns) == 1 and "while" in text            # one jitted call, its loops inside
    assert "callback" not in text


@pytest.mark.slow   # compiles the step twice (one program, and the host path's pieces): minutes on 2 cores
def test_the_fused_step_equals_the_host_driven_step(tiny_packings):
    """Two coupling steps through device_step and through host_step (the same pieces as
    separate jitted calls, the host reading flags between them) from the same state: the
    same invasions and statuses, P_inj to 1e-12 relative and positions to 1e-13 m. Not bit
    for bit: XLA fuses the one program otherwise than the separate calls, and 300 DEM steps
    of a loose pack grow that rounding (measured: see the assertion values)."""
    pk = tiny_packings[0.68]
    fluid = fi.paper_fluids(140.0, fi.rate_for_capillary_number(0.5, pk.scene))
    c = sim.init_coupled(pk, fluid, options=OPTIONS)
    out = {}
    for fused in (True, False):
        states, room = [c.state], None
        for _ in range(2):
            steps, room = sim.coupled_step(c.system, states, OPTIONS, room, fused=fused)
            states = [s.state for s in steps]
        out[fused] = states[0]
    a, b = out[True], out[False]
    assert int(a.flow.n_invaded) == int(b.flow.n_invaded) and int(a.status) == int(b.status)
    assert int(a.relax_steps) == int(b.relax_steps)
    np.testing.assert_allclose(float(a.flow.inlet_pressure), float(b.flow.inlet_pressure), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(a.grain_state.position), np.asarray(b.grain_state.position),
                               rtol=0, atol=1e-13)
    np.testing.assert_array_equal(np.asarray(a.flow.pore_state), np.asarray(b.flow.pore_state))


#: A valid material whose grains cannot hold the fluid's load: G and ρ both 1e-6 of the
#: paper's (the same Rayleigh time, so the batch keeps its DEM step) make the pore
#: pressures a million times larger against the contact stiffness and the grain inertia;
#: the first relaxation drives an overlap past half a radius in a few DEM steps (the
#: grains' EXCESSIVE_OVERLAP bit), inside the run.
SOFT = GrainMaterial(shear_modulus=50.0, density=1.04e-3)


@pytest.fixture(scope="module")
def mixed_batch(tiny_packings):
    """Three members padded to one size: different grain counts (φ0 0.84: 222 grains, φ0
    0.68: 180) and different materials (G 50 and 100 MPa, and SOFT, which fails), run as
    one batch and one by one (each member alone through the same loop, at the same padded
    layout and time step)."""
    pks = [tiny_packings[0.84], tiny_packings[0.68], tiny_packings[0.84]]
    q = fi.rate_for_capillary_number(0.5, pks[0].scene)
    fluids = driver.stack_fluids([fi.paper_fluids(t, q) for t in (140.0, 120.0, 140.0)])
    mats = [GrainMaterial(), GrainMaterial(shear_modulus=100e6), SOFT]
    members = sim.init_padded(pks, fluids, mats, OPTIONS)
    batch = sim.run_members(members, OPTIONS)
    alone = [sim.run_members([m], OPTIONS)[0] for m in members]
    return pks, mats, batch, alone


def test_a_batch_of_packings_and_materials_equals_its_members_alone(mixed_batch):
    """Same step count, status and invasions; P_inj to 1e-10 relative and grain positions
    to 1e-12 m: the batched flow (vmapped flow_chunk) and relaxation (batch_relax_chunk,
    the materials stacked per member) sum in another order than the single calls, so the
    members agree to round-off grown by the relaxations, not bit for bit. The failing
    member fails alone as in the batch."""
    pks, mats, batch, alone = mixed_batch
    for pk, mat, b, a in zip(pks, mats, batch, alone):
        assert int(np.asarray(b.final.grains.active).sum()) == pk.n_grains
        assert float(b.final.material.shear_modulus) == mat.shear_modulus
        assert b.final.step == a.final.step and b.status is a.status
        np.testing.assert_array_equal(b.n_invaded, a.n_invaded)
        np.testing.assert_allclose(b.inlet_pressure, a.inlet_pressure, rtol=1e-10)
        if b.status is RunStatus.STEP_CAP:
            np.testing.assert_allclose(np.asarray(b.final.grain_state.position),
                                       np.asarray(a.final.grain_state.position), rtol=0, atol=1e-12)


def test_a_failing_member_reports_while_the_others_finish(mixed_batch):
    """The SOFT member fails inside its first coupling step (valid input: the run, not the
    input check, finds it): status FAILED, the GRAINS bit in the coupling error, a reason
    naming the relaxation and the overlap (its state is the one before the failed
    relaxation: the grains are not taken); the
    other two members run on to the step cap. The statuses stack into one int array."""

    _, _, batch, _ = mixed_batch
    *good, failed = batch
    for g in good:
        assert g.status is RunStatus.STEP_CAP and g.final.step == OPTIONS.max_coupling_steps
    assert failed.status is RunStatus.FAILED and failed.final.step == 1
    assert "grain relaxation failed at coupling step 1" in failed.reason and "overlap" in failed.reason
    assert int(failed.final.state.error) == CouplingError.GRAINS
    statuses = jnp.stack([r.final.state.status for r in batch])
    assert statuses.dtype == jnp.int32
    assert statuses.tolist() == [RunStatus.STEP_CAP, RunStatus.STEP_CAP, RunStatus.FAILED]


@pytest.mark.slow   # 113 s on 2 cores (three members to a step cap of 3, each also alone); seen passing 2026-12-21
def test_finished_members_stay_masked_lanes_of_one_compiled_program(tiny_packings):
    """Three members that finish one after the other (started at coupling steps 2, 1 and 0
    of a cap of 3: 3, then 2, then 1 running) stay lanes of one batch: device_step's jit
    cache does not grow after the batch's first step (before, each drop in the running
    count, 3 → 2 → 1, compiled the step again for the new batch shape), and every member
    equals the same member run alone from the same start: same steps, statuses and
    invasions, P_inj to 1e-10 relative, positions to 1e-12 m (the tolerances of the batch
    test above: the batched and single programs sum in another order)."""
    import dataclasses

    from jwet.coupling.device_step import device_step

    options = dataclasses.replace(OPTIONS, max_coupling_steps=3)
    pks = [tiny_packings[0.84], tiny_packings[0.68], tiny_packings[0.84]]
    q = fi.rate_for_capillary_number(0.5, pks[0].scene)
    fluids = driver.stack_fluids([fi.paper_fluids(t, q) for t in (140.0, 120.0, 150.0)])
    members = sim.init_padded(pks, fluids, [GrainMaterial(), GrainMaterial(shear_modulus=100e6), GrainMaterial()],
                              options)
    starts = []
    for k, m in enumerate(members):          # member k starts k steps into its run
        state, room = m.state, None
        for _ in range(k):
            (s,), room = sim.coupled_step(m.system, [state], options, room)
            state = s.state
        starts.append(m.with_state(state))
    assert [c.step for c in starts] == [0, 1, 2]
    seen = []
    batch = sim.run_members(starts, options, progress=lambda c: seen.append((c.step, device_step._cache_size())))
    assert [step for step, _ in seen] == [1, 2, 3, 2, 3, 3]          # 3, then 2, then 1 member stepping
    assert len({size for _, size in seen}) == 1, seen                  # no compilation after the first step
    alone = [sim.run_members([c], options)[0] for c in starts]
    for b, a in zip(batch, alone):
        assert b.status is a.status is RunStatus.STEP_CAP and b.final.step == a.final.step == 3
        np.testing.assert_array_equal(b.n_invaded, a.n_invaded)
        np.testing.assert_allclose(b.inlet_pressure, a.inlet_pressure, rtol=1e-10)
        np.testing.assert_allclose(np.asarray(b.final.grain_state.position),
                                   np.asarray(a.final.grain_state.position), rtol=0, atol=1e-12)


_SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jwet import io
    from jwet.coupling import simulate as sim
    from jwet.flow import driver, interface as fi
    assert jax.device_count() == 2, jax.devices()
    pk = io.load_packing(sys.argv[1])
    q = fi.rate_for_capillary_number(0.5, pk.scene)
    fluids = driver.stack_fluids([fi.paper_fluids(t, q) for t in (140.0, 120.0)])
    o = sim.CouplingOptions(max_coupling_steps=2, max_relax_steps=300)
    from jwet.coupling import sharding
    assert sharding.batch_devices(2) == 2
    split, plain = [], sharding.over_devices
    def spy(fn, n, batched):                 # records whether each step's program was split
        run = plain(fn, n, batched)
        split.append(run != fn)              # not the program itself (an equal one, cached) but its shard_map
        return run
    sharding.over_devices = spy
    out = {}
    for shard in (True, False):
        split.clear()
        res = sim.simulate_batch(pk, fluids, options=o, shard=shard)
        out["split" + str(shard)] = split[:]
        out[str(shard)] = [dict(n=r.n_invaded.tolist(), p=r.inlet_pressure.tolist(),
                                x=np.asarray(r.final.grain_state.position).tolist()) for r in res]
    print("RESULT" + json.dumps(out))
""")


@pytest.mark.slow   # 300 s on 2 cores (a subprocess with two forced host devices compiles the step twice); seen passing 2026-12-21
def test_the_sharded_batch_equals_the_unsharded_one(tiny_packings, tmp_path):
    """Two members on two forced host devices (XLA_FLAGS=--xla_force_host_platform_device_count=2,
    in a subprocess: the flag must be set before JAX starts): the batch axis split one
    member per device (jax.shard_map: each device runs the batch's program on its own
    member; automatic SPMD partitioning refuses the flow's side-effecting klujax FFI calls)
    gives the unsharded batch's invasions, P_inj and positions to 1e-12 relative (a block
    of one member is compiled apart from the block of two, and may fuse otherwise). The
    subprocess also checks that every step of the sharded batch ran the device-split
    program (sharding.over_devices returned a shard_map) and none of the unsharded one did."""
    from jwet import io

    path = io.save_packing(tmp_path / "packing.h5", tiny_packings[0.84])
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(Path(sim.__file__).parents[2]) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    run = subprocess.run([sys.executable, "-c", _SHARDED, str(path)], env=env, capture_output=True, text=True,
                         timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.split("RESULT", 1)[1])
    assert out["splitTrue"] and all(out["splitTrue"]) and not any(out["splitFalse"])
    for s, u in zip(out["True"], out["False"]):
        assert s["n"] == u["n"]
        np.testing.assert_allclose(s["p"], u["p"], rtol=1e-12)
        np.testing.assert_allclose(s["x"], u["x"], rtol=1e-12, atol=0)

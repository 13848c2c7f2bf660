"""The capillary events after the table speed-ups equal those of the code before them.

Reference: tests/data/paper_pore_events_main_0dc7772.npz, the 9 candidate events
(:func:`jwet.flow.capillary.pore_events`: burst, touch, overlap per throat / shared vertex) of
150 pores of the paper-scene network (φ0 = 0.84, the packing of benchmarks/flow_solve.py,
pores drawn at random, seed 0) at θ = 30, 46, 90, 120, 140, 170°, computed by main at
0dc7772 (before the blocked evaluation of :func:`pore_events`). The blocks change no step
of the search (same grid, same predicate decisions, same bisection and Newton polish), only
the grouping of the work, so every value must agree to 1e-12 of (|κ| + 1/ℓ) (ℓ the pore's
mean grain radius, the curvature scale; measured: bit for bit). 1e-12 and not 0: the
compiled code of a block may round the last bits of a well-conditioned onset differently
(the Newton polish lands on the onset function's root to round-off); a different cell or
mechanism moves κ by ≳ 1e-6.

Why not looser: any change that reorders the predicates' floating-point operations moves
some overlaps in strong imbibition (docs/capillary.md, "Limits"), whose predicate holds on
κ-intervals with ends at round-off distance from grid points. Measured in development on
600 pores × 6 angles: the 2-vector dot product written as a sum instead of a reduction moved
40 of 5400 overlaps at 30° (by up to 1.6 %); a division-free triangle test moved 27 overlaps
at all angles (up to 0.3 %). Such changes need their own justification; this test catches them.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.flow import capillary as cap

REF = Path(__file__).resolve().parents[1] / "data" / "paper_pore_events_main_0dc7772.npz"


@pytest.fixture(scope="module")
def events():
    r = np.load(REF)
    th = r["theta"]
    n = len(r["radii"])
    cen = np.broadcast_to(r["centres"][None], (len(th), n, 3, 2))
    rad = np.broadcast_to(r["radii"][None], (len(th), n, 3))
    tdeg = np.broadcast_to(th[:, None], (len(th), n))
    f = jax.jit(lambda c, rr, t: jnp.stack(cap.pore_events(c, rr, t), axis=-2))
    new = np.asarray(f(cen, rad, tdeg))
    return r, new, (cen, rad, tdeg)


def _rel(new, ref, radii):
    inv_ell = 3.0 / radii.sum(axis=1)
    both = np.isfinite(new) & np.isfinite(ref)
    with np.errstate(invalid="ignore"):   # inf − inf where both never happen
        return np.where(both, np.abs(new - ref) / (np.abs(ref) + inv_ell[None, :, None, None]), 0.0)


def test_events_equal_the_reference(events):
    """Every event to 1e-12 of (|κ| + 1/ℓ), finiteness exactly."""
    r, new, _ = events
    ref = r["events"]
    np.testing.assert_array_equal(np.isfinite(new), np.isfinite(ref))
    err = _rel(new, ref, r["radii"])
    assert err.max() <= 1e-12, (err.max(), np.argwhere(err == err.max())[0])


def test_blocks_do_not_change_values(events, monkeypatch):
    """pore_events evaluates its pores in blocks of EVENT_BLOCK (cache-sized); a block size
    that does not divide the rows (padding) and one block for all rows give the same values
    to 1e-12 (as above; measured: bit for bit). Three of the angles, to keep the test short."""
    r, new, (cen, rad, tdeg) = events
    keep = np.isin(r["theta"], (30.0, 90.0, 140.0))
    for block in (7, 10_000):
        monkeypatch.setattr(cap, "EVENT_BLOCK", block)
        f = jax.jit(lambda c, rr, t: jnp.stack(cap.pore_events(c, rr, t), axis=-2))
        other = np.asarray(f(cen[keep], rad[keep], tdeg[keep]))
        np.testing.assert_array_equal(np.isfinite(other), np.isfinite(new[keep]))
        err = _rel(other, new[keep], r["radii"])
        assert err.max() <= 1e-12, (block, err.max())


def test_refresh_tables_in_blocks_equals_pore_tables(tiny_packings):
    """refresh_tables in blocks of REFRESH_BLOCK rows (one compilation for every row count):
    a refresh of K rows, K not a multiple of the block and with repeated ids, from the host
    and inside a jit, sets exactly the rows pore_tables gives those pores, and keeps the
    others. The tiny 0.68 pack at 46° (imbibition: touches and overlaps)."""
    from jwet.coupling.rigid_network import rigid_flow_network
    from jwet.flow import interface as fi
    from jwet.flow import tables as tb

    pk = tiny_packings[0.68]
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    fluid = fi.paper_fluids(46.0, 1e-10)
    full = fi.pore_tables(net, fluid)
    p = int(net.n_pores)
    # stale tables: every row wrong, so a row the refresh misses shows
    stale = jax.tree.map(lambda a: a + 1 if a.ndim else a, full)
    pores = np.r_[np.arange(0, p, 3), [5, 5, 7]].astype(np.int32)
    assert len(pores) % tb.REFRESH_BLOCK != 0
    touched = np.zeros(p, bool)
    touched[pores] = True
    host = tb.refresh_tables(net, fluid, stale, pores)
    traced = jax.jit(tb.refresh_tables)(net, fluid, stale, jnp.asarray(pores))
    for out in (host, traced):
        for name in ("kappa", "kind", "entry_pressure", "fill_pressure", "capacitor_volume"):
            got, want, old = (np.asarray(getattr(t, name)) for t in (out, full, stale))
            np.testing.assert_array_equal(got[touched], want[touched], err_msg=name)
            np.testing.assert_array_equal(got[~touched], old[~touched], err_msg=name)


def test_initial_tables_equal_pore_tables(tiny_packings):
    """initial_tables (a run's first tables, through the block refresh that its later
    refreshes use, so the table program compiles once per run) equals pore_tables entry for
    entry, battery included: each row is the same computation. Exact equality, because the
    coupled and rigid drivers rely on the same tables bit for bit (frozen runs equal rigid
    runs). The tiny 0.68 pack at 46° and 140° (imbibition and drainage events)."""
    from jwet.coupling.rigid_network import rigid_flow_network
    from jwet.flow import interface as fi
    from jwet.flow import tables as tb

    pk = tiny_packings[0.68]
    net, _ = rigid_flow_network(pk.positions, pk.radii, pk.scene)
    for theta in (46.0, 140.0):
        fluid = fi.paper_fluids(theta, 1e-10)
        full, first = fi.pore_tables(net, fluid), tb.initial_tables(net, fluid)
        for name in ("kappa", "kind", "entry_pressure", "fill_pressure", "capacitor_volume", "battery"):
            got, want = np.asarray(getattr(first, name)), np.asarray(getattr(full, name))
            assert got.dtype == want.dtype, name
            np.testing.assert_array_equal(got, want, err_msg=f"{name} at {theta}")

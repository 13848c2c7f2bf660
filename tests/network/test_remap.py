"""Remap of the invaded fraction across a re-triangulation: exact volume, bounds, locality."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jwet.network import (
    TRIGGER_INVERTED,
    TRIGGER_NONREGULAR,
    network_geometry,
    remap_intensive,
    remap_invaded_fraction,
    remap_jax,
    retriangulation_reasons,
    transfer_plan,
    triangulate,
)


@pytest.fixture(scope="module")
def rebuilt(dense):
    """The dense network, grains moved by 15 µm rms (0.05 d), old and new networks there."""
    rng = np.random.default_rng(5)
    pos = dense.pos + rng.normal(0, 15e-6 / np.sqrt(2), dense.pos.shape)
    old_geom = network_geometry(dense.topo, pos, dense.radii, dense.spec)
    reasons = int(retriangulation_reasons(dense.topo, old_geom, pos, dense.radii, dense.spec))
    # The remap's premise: the old topology is stale (non-regular) but still valid (no pore
    # turned over) at the positions where the rebuild happens.
    assert reasons & TRIGGER_NONREGULAR and not reasons & TRIGGER_INVERTED
    new = triangulate(pos, dense.radii, dense.spec)
    new_geom = network_geometry(new, pos, dense.radii, dense.spec)
    plan = transfer_plan(dense.topo, new, pos, dense.radii, dense.spec)
    return dict(pos=pos, old=dense.topo, old_geom=old_geom, new=new, new_geom=new_geom, plan=plan)


def _invaded_field(geom, mask):
    # An invaded region round the port (s = 1 within 1.2 mm), a front ring of partly
    # filled pores (1.2–1.5 mm) and defending pores beyond.
    rc = np.sqrt((np.asarray(geom.pore_coords) ** 2).sum(1))
    s = np.clip((1.5e-3 - rc) / 0.3e-3, 0.0, 1.0)
    return np.where(np.asarray(mask), s, 0.0)


def test_plan_covers_and_clusters(rebuilt):
    # The overlaps of the changed new triangles add up to their areas (both triangulations
    # tile the same polygon; round-off ~1e-14), several edge flips happened, most pores kept.
    plan = rebuilt["plan"]
    assert plan.coverage_error < 1e-10
    n = int(rebuilt["new"].n_pores)
    assert 0.5 * n < plan.n_kept < n
    assert plan.n_clusters > plan.n_kept


@pytest.mark.parametrize("field", ["front", "random"])
def test_invaded_volume_is_conserved(rebuilt, field):
    # Σ s V is conserved to 1e-9 relative (issue); the scheme is exact up to round-off,
    # measured ~1e-16. 0 ≤ s ≤ 1 everywhere.
    v_old = np.asarray(rebuilt["old_geom"].pore_volume)
    v_new = np.asarray(rebuilt["new_geom"].pore_volume)
    mask = np.asarray(rebuilt["old"].pore_mask)
    if field == "front":
        s = _invaded_field(rebuilt["old_geom"], mask)
    else:
        s = np.where(mask, np.random.default_rng(1).uniform(size=mask.shape), 0.0)
    s_new, info = remap_invaded_fraction(rebuilt["plan"], s, v_old, v_new)
    w_old, w_new = (s * v_old).sum(), (s_new * v_new).sum()
    assert abs(w_new - w_old) <= 1e-9 * w_old
    assert s_new.min() >= 0.0 and s_new.max() <= 1.0
    assert info["unplaced"] == 0.0


def test_untouched_pores_keep_their_state(rebuilt):
    # A pore present in both networks whose volume did not change (to round-off: the same
    # triangle may list its vertices in another order) keeps its fraction, to 1e-12; a
    # fully invaded network stays fully invaded and an empty one empty (to round-off,
    # 1e-12), whatever the clusters do.
    plan = rebuilt["plan"]
    old, new = rebuilt["old"], rebuilt["new"]
    v_old = np.asarray(rebuilt["old_geom"].pore_volume)
    v_new = np.asarray(rebuilt["new_geom"].pore_volume)
    s = _invaded_field(rebuilt["old_geom"], old.pore_mask)
    s_new, _ = remap_invaded_fraction(plan, s, v_old, v_new)
    kept_old, kept_new = plan.old[: plan.n_kept], plan.new[: plan.n_kept]
    same = np.abs(v_old[kept_old] - v_new[kept_new]) <= 1e-12 * v_new[kept_new]
    assert same.mean() > 0.9
    assert np.abs(s_new[kept_new[same]] - s[kept_old[same]]).max() <= 1e-12
    ones, _ = remap_invaded_fraction(plan, np.asarray(old.pore_mask, float), v_old, v_new)
    valid = np.asarray(new.pore_mask)
    assert np.abs(ones[valid] - 1.0).max() < 1e-12
    zeros, _ = remap_invaded_fraction(plan, np.zeros_like(s), v_old, v_new)
    assert (zeros == 0).all()
    # An intensive field that is uniform stays uniform.
    assert np.allclose(remap_intensive(plan, np.full(len(s), 3.5), len(v_new))[valid], 3.5, rtol=1e-13)


def test_fluid_moves_no_further_than_its_cluster(rebuilt):
    # Fill one changed old pore only: the fluid must end in the new pores of its cluster
    # (the same region of the plane), all of it.
    plan = rebuilt["plan"]
    v_old = np.asarray(rebuilt["old_geom"].pore_volume)
    v_new = np.asarray(rebuilt["new_geom"].pore_volume)
    changed = np.setdiff1d(np.flatnonzero(np.asarray(rebuilt["old"].pore_mask)), plan.old[: plan.n_kept])
    i = changed[0]
    s = np.zeros(len(v_old))
    s[i] = 1.0
    s_new, _ = remap_invaded_fraction(plan, s, v_old, v_new)
    where = np.flatnonzero(s_new > 0)
    assert set(plan.cluster_new[where]) == {plan.cluster_old[i]}
    assert (s_new * v_new).sum() == pytest.approx(v_old[i], rel=1e-12)


def test_remap_inside_jit_equals_host(rebuilt, dense):
    # The pure_callback wrapper gives the host result bit for bit.
    s = _invaded_field(rebuilt["old_geom"], rebuilt["old"].pore_mask)
    host, _ = remap_invaded_fraction(rebuilt["plan"], s, rebuilt["old_geom"].pore_volume, rebuilt["new_geom"].pore_volume)
    f = jax.jit(lambda o, n, p, s, vo, vn: remap_jax(o, n, p, jnp.asarray(dense.radii), s, vo, vn, dense.spec))
    dev = f(rebuilt["old"], rebuilt["new"], jnp.asarray(rebuilt["pos"]), jnp.asarray(s),
            rebuilt["old_geom"].pore_volume, rebuilt["new_geom"].pore_volume)
    assert np.array_equal(np.asarray(dev), host)


def test_remap_refuses_an_inverted_old_topology(rebuilt, dense):
    # Where an old pore has turned over, its volume and state mean nothing: the plan must
    # refuse rather than produce a plausible-looking but wrong transfer.
    pos = rebuilt["pos"].copy()
    pv = np.asarray(dense.topo.pore_vertices)
    inner = np.flatnonzero((pv < dense.spec.n_grains).all(1))[0]
    a, b, c = pv[inner]
    pos[a] = pos[b] + pos[c] - pos[a]      # a mirrored through the midpoint of b–c: (a, b, c) turns over
    with pytest.raises(ValueError, match="inverted"):
        transfer_plan(dense.topo, rebuilt["new"], pos, dense.radii, dense.spec)


def test_volume_leaving_full_clusters_goes_to_the_receivers(rebuilt):
    """A sharp front: pores within 1.2 mm fully invaded, none partly filled. The kept
    invaded pores have no room, so a positive residual of their clusters (volume changes of
    kept pores, round-off) must leave them. Without ``receivers`` it is spread over every
    pore with room, the whole defending pack (each holding ~1e-20 of its volume, and so
    counted as a front by the coupling); with them it stays in the receivers (here a ring of
    pores just outside the invaded region) and nowhere else. Σ s V is conserved either way
    (1e-12 relative: round-off of sums over ~1000 pores)."""
    plan = rebuilt["plan"]
    v_old = np.asarray(rebuilt["old_geom"].pore_volume)
    v_new = np.asarray(rebuilt["new_geom"].pore_volume)
    old_mask, new_mask = np.asarray(rebuilt["old"].pore_mask), np.asarray(rebuilt["new"].pore_mask)
    r_old = np.sqrt((np.asarray(rebuilt["old_geom"].pore_coords) ** 2).sum(1))
    r_new = np.sqrt((np.asarray(rebuilt["new_geom"].pore_coords) ** 2).sum(1))
    s = np.where(old_mask & (r_old < 1.2e-3), 1.0, 0.0)
    # make the invaded clusters hold more than fits: the old volumes 1e-6 larger
    v_old_plus = np.where(s > 0, v_old * (1 + 1e-6), v_old)
    far = new_mask & (r_new > 2.0e-3)
    spread, _ = remap_invaded_fraction(plan, s, v_old_plus, v_new)
    assert np.count_nonzero(spread[far]) > 0.9 * far.sum()          # the leak the receivers stop
    ring = new_mask & (r_new > 1.2e-3) & (r_new < 1.5e-3)
    kept, info = remap_invaded_fraction(plan, s, v_old_plus, v_new, receivers=ring)
    assert np.count_nonzero(kept[far]) == 0
    assert kept[ring].max() > 0
    total = (s * v_old_plus).sum()
    for got in (spread, kept):
        assert abs((got * v_new).sum() - total) <= 1e-12 * total
    assert info["unplaced"] == 0.0

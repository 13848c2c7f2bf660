"""Packings at a prescribed φ0: exactness, reproducibility, the grain population, errors."""

import math

import numpy as np
import pytest

from jwet.analysis.density import packing_fraction_window
from jwet.grains.packing import PackingError, draw_radii, pack
from jwet.scene import scene_by_name


@pytest.mark.parametrize("phi0", [0.68, 0.84])
def test_phi0_is_exact(tiny_packings, phi0):
    p = tiny_packings[phi0]
    scene = p.scene
    # By construction Σ π R² / A_cell = φ0 to round-off.
    assert abs(p.packing_fraction - phi0) < 1e-12
    # Measured independently by exact disk-annulus intersection over the whole cell. The
    # loose pack barely touches the walls: the 1e-4 holds. The dense pack is
    # compressed (mean overlap 2.4 % of R in this small cell) and grains pressed into a
    # wall lose the lens beyond it: 3.3e-4 of the cell here, bounded at 1e-3 (φ0 is
    # defined as Σ π R² / A_cell, as in the paper; docs/model.md, 'Packing').
    measured = float(packing_fraction_window(p.positions, p.radii, scene.inner_radius, scene.outer_radius))
    assert measured <= phi0 + 1e-12
    assert abs(measured - phi0) < (1e-4 if phi0 < 0.8 else 1e-3)
    # The grain count follows from φ0 (the paper: 5250 at 0.68, 6480 at 0.84 in its cell).
    assert p.n_grains == scene.grain_count(phi0)


def test_grain_population_matches_the_scene(tiny_packings):
    p = tiny_packings[0.84]
    d = 2 * p.radii
    # mean 300 µm: the φ0 rescaling moves it by ~cv/√N·... well under 1 %
    assert d.mean() == pytest.approx(300e-6, rel=0.01)
    # 10 % spread (truncated at 2.5σ): the sample std of 222 grains is within ±0.02
    assert d.std() / d.mean() == pytest.approx(0.10, abs=0.02)
    r = np.hypot(p.positions[:, 0], p.positions[:, 1])
    # inside the annulus, wall overlaps limited to the packing's max overlap
    assert np.all(r - p.radii >= p.scene.inner_radius - 0.1 * p.radii)
    assert np.all(r + p.radii <= p.scene.outer_radius + 0.1 * p.radii)
    assert p.info["max_overlap_over_radius"] < 0.10


def test_loose_pack_is_unjammed_dense_pack_is_jammed(tiny_packings):
    # The paper's loose end is below jamming (few contacts); its dense end is jammed.
    z_loose = 2 * tiny_packings[0.68].info["n_contacts"] / tiny_packings[0.68].n_grains
    z_dense = 2 * tiny_packings[0.84].info["n_contacts"] / tiny_packings[0.84].n_grains
    assert z_loose < 1.5
    assert z_dense > 3.0


def test_reproducible_from_seed():
    scene = scene_by_name("tiny")
    a = draw_radii(scene, 0.75, np.random.default_rng(11))
    b = draw_radii(scene, 0.75, np.random.default_rng(11))
    c = draw_radii(scene, 0.75, np.random.default_rng(12))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.sum(math.pi * a**2) / scene.cell_area == pytest.approx(0.75, abs=1e-14)


def test_same_seed_same_packing(tiny_packings):
    again = pack(scene_by_name("tiny"), 0.68, seed=7)
    np.testing.assert_array_equal(again.positions, tiny_packings[0.68].positions)
    np.testing.assert_array_equal(again.radii, tiny_packings[0.68].radii)


@pytest.mark.parametrize("phi0", [0.0, -0.1, 0.95, 1.2])
def test_impossible_phi0_is_refused(phi0):
    with pytest.raises(ValueError, match="phi0"):
        pack(scene_by_name("tiny"), phi0)


@pytest.mark.slow
def test_beyond_jamming_is_refused():
    # 0.89 is below the hexagonal limit but far beyond the jamming density of these
    # disordered polydisperse disks: the protocol says so rather than returning a
    # crushed packing.
    with pytest.raises(PackingError, match="cannot be reached"):
        pack(scene_by_name("tiny"), 0.89, seed=1)


@pytest.mark.parametrize("seed", [-1, 1.5, "7", None, True])
def test_bad_seed_is_refused_before_any_work(seed):
    # numpy's generators take non-negative integers only; pack() says so in one line
    # naming the seed (jwet.validate.check_int) instead of a numpy TypeError deep inside.
    from jwet.validate import InputError

    with pytest.raises(InputError, match="seed"):
        pack(scene_by_name("tiny"), 0.68, seed=seed)


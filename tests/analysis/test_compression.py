"""The jamming point at zero load from a real compression series of dry disks.

Frictionless disks swollen in jwet's annulus (jwet.analysis.compression) jam where P leaves
zero; in the bulk of 2-D disordered disk packings that is φ_c ≈ 0.84 (O'Hern et al., PRE 68,
011306 (2003): 0.842 for the 1:1.4 bidisperse mixture; polydisperse disks of 10 % spread
jam near the same value). φ_c is bracketed by the last unloaded and the first loaded
step (0.01 apart here, so ±0.003 from the bracket alone).

Tolerance 0.02 on the interior φ_c: the finite-size spread of φ_c between packings of
N ≈ 100 disks is ≈ 0.01 (O'Hern et al.: width ∝ N^-0.55, 0.01–0.02 at N = 64–256), and
the interior window still holds curved-wall layers at 1.5 d; the whole-cell φ_c must lie
0.02–0.06 below it (wall strips, docs/analysis.md). Slow: ~15 relaxations, ~40 s of CPU.
"""

import numpy as np
import pytest

from jwet.analysis.compression import compression_series, jamming_point_from_compression
from jwet.grains.packing import draw_radii, random_sequential_addition
from jwet.scene import scene_by_name

PHIS = np.r_[0.5, 0.65, 0.72, 0.76, np.arange(0.78, 0.8801, 0.01)]


def _dilute(scene, radii, rng, phi=0.5):
    s = np.sqrt(phi / (np.sum(np.pi * radii**2) / scene.cell_area))
    return random_sequential_addition(s * radii, scene.inner_radius, scene.outer_radius, rng), s * radii


@pytest.mark.slow
@pytest.mark.parametrize("mixture", ["polydisperse", "bidisperse"])
def test_frictionless_compression_jams_near_0_84(mixture):
    scene = scene_by_name("tiny").replace(name="compression", outer_radius=2.0e-3)
    rng = np.random.default_rng(0)
    if mixture == "polydisperse":
        radii = draw_radii(scene, 0.84, rng)
    else:  # O'Hern's 1:1.4 mixture, equal numbers, mean diameter the scene's
        n = scene.grain_count(0.84)
        small = scene.mean_diameter / 1.2 / 2
        radii = rng.permutation(np.r_[np.full(n // 2, small), np.full(n - n // 2, 1.4 * small)])
    pos, r0 = _dilute(scene, radii, rng)
    series = compression_series(pos, r0, scene, phis=PHIS, max_steps=20_000)
    jp = jamming_point_from_compression(series)
    assert abs(jp.phi_c_interior - 0.84) < 0.02, jp.as_dict()
    assert 0.02 < jp.phi_c_interior - jp.phi_c < 0.06, jp.as_dict()
    # below φ_c: no load; above: P grows (Hertz ψ ≈ 1.5) and Z passes 3.5 (isostatic 4, less
    # at the walls and for a finite pack)
    assert np.all(series.pressure[series.phi < jp.phi_c - 0.01] < 1e-6 * series.pressure.max())
    assert 1.2 < jp.psi < 2.0
    assert 3.3 < jp.z_c < 4.3
    print(mixture, jp.as_dict())
    assert np.all(np.diff(series.pressure[series.phi > jp.phi_c]) > 0)


def test_compression_refuses_bad_input():
    from jwet.validate import InputError

    scene = scene_by_name("tiny")
    with pytest.raises(InputError):
        compression_series(np.zeros((2, 2)), np.full(2, 1e-4), scene, friction=-0.1)
    with pytest.raises(ValueError, match="increasing"):
        compression_series(np.zeros((2, 2)), np.full(2, 1e-4), scene, phis=[0.8, 0.7])

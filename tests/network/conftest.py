"""Fixtures of the network tests: packings in the 'tiny' and 'small' scenes, and their networks.

The packings come from :mod:`packings` (random sequential addition, growth and geometric
overlap removal; no DEM), so the network tests do not depend on jwet.grains:

* ``loose``: φ0 = 0.68, polydisperse (cv 10 %), no overlaps beyond 1e-4 R;
* ``dense``: φ0 = 0.84, polydisperse, small overlaps (the removal stalls near random
  close packing, leaving overlaps up to ~10 % of a radius), grains pressed into both walls;
* ``cavity``: the loose packing pushed out radially to open an empty cavity of radius
  1.1 mm round the port (R_in = 0.5 mm: the cavity is 7 grain diameters across, 2 wider
  than the port all round) and relaxed (the ring left is at φ ≈ 0.81); it keeps all
  grains, so it shares the loose case's network size (and jit compilations);
* ``loose_equal`` / ``dense_equal``: the same with equal radii (for the Delaunay check).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from net_packings import open_cavity, random_packing  # noqa: E402

from jwet.scene import scene_by_name  # noqa: E402
from jwet.network import network_geometry, network_spec, triangulate  # noqa: E402


class Case:
    """A packing with its network: scene, positions, radii, spec, topology, geometry."""

    def __init__(self, scene, pos, radii):
        self.scene, self.pos, self.radii = scene, pos, radii
        self.spec = network_spec(scene, len(radii))
        self.topo = triangulate(pos, radii, self.spec)
        self.geom = network_geometry(self.topo, pos, radii, self.spec)


@pytest.fixture(scope="session")
def tiny():
    return scene_by_name("tiny")


@pytest.fixture(scope="session")
def loose(tiny):
    return Case(tiny, *random_packing(tiny, 0.68, seed=1))


@pytest.fixture(scope="session")
def dense(tiny):
    return Case(tiny, *random_packing(tiny, 0.84, seed=2))


@pytest.fixture(scope="session")
def cavity(tiny, loose):
    return Case(tiny, open_cavity(loose.pos, loose.radii, tiny, 1.1e-3), loose.radii)


@pytest.fixture(scope="session")
def loose_equal(tiny):
    return random_packing(tiny, 0.68, seed=3, equal=True)


@pytest.fixture(scope="session")
def dense_equal(tiny):
    return random_packing(tiny, 0.84, seed=4, equal=True)


@pytest.fixture(scope="session", params=["loose", "dense", "cavity"])
def case(request):
    """Each of the three polydisperse configurations in turn."""
    return request.getfixturevalue(request.param)

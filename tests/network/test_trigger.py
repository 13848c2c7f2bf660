"""Re-triangulation trigger: each reason fires when it should and not before."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from jwet.network import (
    TRIGGER_ALL,
    TRIGGER_INVERTED,
    TRIGGER_MOVED,
    TRIGGER_NONREGULAR,
    needs_retriangulation,
    network_geometry,
    network_spec,
    retriangulation_reasons,
    triangulate,
)

A, R = 400e-6, 150e-6
OFFSET = np.array([1.0e-3, 0.8e-3])


def _rhombus(x_left=None, x_right=None, shift=(0.0, 0.0)):
    """Four equal grains on two equilateral triangles sharing the edge 1–2 (side 400 µm)."""
    h = A * math.sqrt(3) / 2
    pos = np.array([[-h if x_left is None else x_left, 0.0], [0.0, A / 2], [0.0, -A / 2],
                    [h if x_right is None else x_right, 0.0]]) + OFFSET
    pos[1] += shift
    return pos, np.full(4, R)


def _reasons(topo, pos, radii, spec):
    geom = network_geometry(topo, pos, radii, spec)
    return int(retriangulation_reasons(topo, geom, pos, radii, spec))


def test_fresh_networks_need_nothing(case):
    # Straight after triangulation nothing has moved, nothing is inverted, every edge is
    # regular (its power margin is positive), so no reason may fire.
    assert _reasons(case.topo, case.pos, case.radii, case.spec) == 0


def test_each_reason(tiny):
    pos, radii = _rhombus()
    spec = network_spec(tiny, 4)
    topo = triangulate(pos, radii, spec)
    assert _reasons(topo, pos, radii, spec) == 0
    # All four grain–grain gaps are 100 µm (above the 34.9 µm floor): w_open = 100 µm and
    # Eq. (1) fires once 2 max|Δx| ≥ w_open/2, i.e. at Δx = 25 µm: 20 µm must not fire,
    # 30 µm must (and moving grain 1 along the edge direction keeps the edge regular).
    assert float(topo.reference_open_width) == pytest.approx(A - 2 * R, rel=1e-12)
    for dy, fires in [(20e-6, False), (30e-6, True)]:
        moved, _ = _rhombus(shift=(0.0, dy))
        r = _reasons(topo, moved, radii, spec)
        assert bool(r & TRIGGER_MOVED) is fires
        assert not r & (TRIGGER_INVERTED | TRIGGER_NONREGULAR)
    # Squeeze the far grains 0 and 3 to 360 µm apart (< the 400 µm of the edge 1–2): the
    # edge 1–2 is no longer Delaunay (grain 3 lies inside the circle of 0, 1, 2; π_q = −1.5e-8 m²)
    # although nothing is inverted. After re-triangulation the edge has flipped to 0–3.
    squeezed, _ = _rhombus(x_left=-180e-6, x_right=180e-6)
    r = _reasons(topo, squeezed, radii, spec)
    assert r & TRIGGER_NONREGULAR and not r & TRIGGER_INVERTED
    new = triangulate(squeezed, radii, spec)
    assert _reasons(new, squeezed, radii, spec) == 0
    edges = {tuple(sorted(e)) for e in np.asarray(new.throat_vertices).tolist()}
    assert (0, 3) in edges and (1, 2) not in edges
    # Push grain 0 across the edge 1–2: its pore turns over.
    crossed, _ = _rhombus(x_left=60e-6)
    r = _reasons(topo, crossed, radii, spec)
    assert r & TRIGGER_INVERTED
    geom = network_geometry(topo, crossed, radii, spec)
    assert int(geom.error) != 0
    # The boolean front end honours the mask.
    assert bool(needs_retriangulation(topo, geom, crossed, radii, spec, mask=TRIGGER_ALL))
    geom0 = network_geometry(topo, pos, radii, spec)
    assert not bool(needs_retriangulation(topo, geom0, jnp.asarray(pos), radii, spec, mask=TRIGGER_ALL))
    moved, _ = _rhombus(shift=(0.0, 30e-6))
    geom1 = network_geometry(topo, moved, radii, spec)
    assert bool(needs_retriangulation(topo, geom1, moved, radii, spec, mask=TRIGGER_ALL))
    assert not bool(needs_retriangulation(topo, geom1, moved, radii, spec, mask=TRIGGER_INVERTED | TRIGGER_NONREGULAR))

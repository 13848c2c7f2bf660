"""What a coupled run measures of its state (the default save function of :mod:`.record`).

τ_max and P from the Love–Weber grain stresses (:mod:`jwet.analysis.stress`), Z
(:mod:`jwet.analysis.contacts`), φ in an annulus (:mod:`jwet.analysis.density`), the
cavity (docs/coupling.md, "Measures"). The analysis layer is imported when a measure is
taken, not with the coupling: the run loop itself never needs it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jwet.flow import trapping as tr
from jwet.grains import dynamics as dyn


def cavity_radius(positions, radii) -> float:
    """Radius of the largest grain-free disk round the port centre, min_i(|x_i| − R_i) [m]."""
    r = np.linalg.norm(np.asarray(positions), axis=1) - np.asarray(radii)
    return float(max(r.min(), 0.0))


def measures(c) -> dict:
    """Measures of the current state: τ_max, P (means over all grains of the per-grain
    Love–Weber stress) [Pa], Z (mean contacts per grain, walls included), φ outside the
    cavity, φ inside the interface, and the cavity: its inscribed radius min_i(|x_i| − R_i)
    and its area, the port plus the void of the invaded pores that have the port's ghost
    vertex as a corner (the fan of pores round the port, which grows as grains are pushed
    away) [m²]. The default save function of a run (:class:`jwet.coupling.record.SaveAt`);
    ``c`` a :class:`jwet.coupling.state.Coupled`."""
    from jwet.analysis import contacts as an_contacts
    from jwet.analysis import stress as an_stress
    from jwet.analysis.density import packing_fraction_window

    _, _, pairs, walls = dyn.contacts_now(c.dem, c.grain_state, c.grains, c.material)
    sigma = an_stress.grain_stress(pairs, walls, c.grains.radius, c.grains.active)
    active = c.grains.active
    tau = an_stress.region_mean(an_stress.max_shear_stress(sigma), active)
    prs = an_stress.region_mean(an_stress.pressure(sigma), active)
    idx = c.grain_state.neighbors.idx
    z = an_contacts.mean_contact_number(pairs, walls, idx, active)
    pos = np.asarray(c.grain_state.position)
    rad = np.asarray(c.grains.radius)
    r_c = cavity_radius(pos, rad)
    d = c.scene.mean_diameter
    lo, hi = max(r_c, c.scene.inner_radius) + d, c.scene.outer_radius - d
    phi = float(packing_fraction_window(jnp.asarray(pos), jnp.asarray(rad), lo, hi)) if hi > lo else float("nan")
    state = np.asarray(c.flow.pore_state)
    inv = (state == tr.INVADED) & np.asarray(c.net.invasion.pore_mask)
    cell = np.abs(np.asarray(c.geometry.pore_cell_area))
    void = np.asarray(c.geometry.pore_area)
    phi_in = float(1.0 - void[inv].sum() / cell[inv].sum()) if inv.any() else float("nan")
    fan = np.any(np.asarray(c.topology.pore_vertices) == c.spec.n_grains, axis=1)
    cav_area = float(void[inv & fan].sum() + np.pi * c.scene.inner_radius ** 2)
    return dict(tau_max=float(tau), pressure=float(prs), contact_number=float(z), phi_outside=phi,
                phi_invaded=phi_in, cavity_radius=r_c, cavity_area=cav_area)

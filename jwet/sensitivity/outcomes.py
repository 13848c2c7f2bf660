"""The paper's run outcomes and their sensitivities by central differences of forward runs.

Over a whole run to breakthrough the event sequence changes with any parameter (which pore
invades next carries no gradient, :mod:`jwet.sensitivity.events`), so the outcomes of a
whole run — P_inj at breakthrough, its maximum, the breakthrough time — are not smooth
functions of the parameters. Their sensitivity is reported as the elasticity of a central
difference over a finite relative step (``rel``, 2 % by default): a secant through the
jumps, not a derivative.
"""

from __future__ import annotations

import numpy as np

from jwet.flow import driver
from jwet.flow import interface as fi
from jwet.sensitivity import events as evs

OUTCOMES = ("p_inj_breakthrough", "p_inj_max", "t_breakthrough", "n_invaded")


def breakthrough_outcomes(net: fi.FlowNetwork, fluid: fi.FluidProperties,
                          options: fi.FlowOptions = fi.FlowOptions()) -> dict:
    """P_inj at breakthrough and its maximum [Pa], the breakthrough time [s], the pores
    invaded, of a rigid-pack run (``jwet.flow.driver.run_interface``)."""
    r = driver.run_interface(net, fluid, options)
    return dict(p_inj_breakthrough=float(r.inlet_pressure[-1]), p_inj_max=float(r.inlet_pressure.max()),
                t_breakthrough=float(r.time[-1]), n_invaded=int(r.final.n_invaded))


def breakthrough_elasticities(net: fi.FlowNetwork, fluid: fi.FluidProperties, rel: float = 0.02,
                              params=("contact_angle", "surface_tension", "viscosity_defending", "injection_rate"),
                              options: fi.FlowOptions = fi.FlowOptions()) -> dict:
    """{param: {outcome: (y(p(1+rel)) − y(p(1−rel))) / (2 rel y(p))}} and the base outcomes."""
    p0 = np.asarray(evs.fluid_vector(fluid))
    base = breakthrough_outcomes(net, fluid, options)
    table = {}
    for name in params:
        i = evs.FLUID_PARAMS.index(name)
        e = np.zeros_like(p0)
        e[i] = rel * p0[i]
        hi = breakthrough_outcomes(net, evs.fluid_from_vector(p0 + e), options)
        lo = breakthrough_outcomes(net, evs.fluid_from_vector(p0 - e), options)
        table[name] = {k: (hi[k] - lo[k]) / (2 * rel * base[k]) for k in OUTCOMES[:3]}
        table[name]["n_invaded_plus_minus"] = [hi["n_invaded"], lo["n_invaded"]]
    return dict(base=base, relative_step=rel, elasticities=table)

"""The paper's run outcomes and their sensitivities by central differences of forward runs.

Over a whole run to breakthrough the event sequence changes with any parameter (which pore
invades next carries no gradient, :mod:`jwet.sensitivity.events`), so the outcomes of a
whole run — P_inj at breakthrough, its maximum, the breakthrough time — are not smooth
functions of the parameters. Their sensitivity is reported as the elasticity of a central
difference over a finite relative step (``rel``, 2 % by default): a secant through the
jumps, not a derivative.

The same holds for the cavity growth of a coupled run (grains moving,
:func:`cavity_growth`): each coupling step is a flow advance to the next invasion (an
event) and a relaxation with its own stopping rule, so the cavity after a fixed injected
volume is read from forward runs and its sensitivity is a central-difference secant too
(:func:`cavity_growth_elasticities`). What has a derivative is one relaxation under fixed
loads (:mod:`jwet.sensitivity.equilibrium`, e.g. the cavity radius of a loaded pack).
"""

from __future__ import annotations

import dataclasses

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


# ------------------------------------------------------------------- coupled runs: cavity growth
#: The outcomes of a coupled run at a fixed injected volume (:func:`cavity_growth`).
CAVITY_OUTCOMES = ("cavity_area_ratio", "cavity_radius", "p_inj", "n_invaded", "phi_outside")


def _at_volume(v, y, v_star):
    """y at injected volume v_star, linear between the two measures that bracket it."""
    v, y = np.asarray(v, float), np.asarray(y, float)
    return float(np.interp(v_star, v, y))


def cavity_growth(packing, fluid: fi.FluidProperties, material, injected_volume: float, *, options=None,
                  max_coupling_steps: int = 400) -> dict:
    """The cavity of a coupled run (grains moving) after the injected volume V* = Q t.

    Runs :func:`jwet.coupling.simulate.simulate` with a measure after every coupling step
    until Q t ≥ V* (``stop``), then reads at V* (linear between the two coupling steps that
    bracket it): the cavity area ratio A_cav / (π r_in²) and the inscribed cavity radius
    (:func:`jwet.coupling.measures.measures`), P_inj, the pores invaded and φ outside the
    cavity. Raises ``ValueError`` if the run ends (breakthrough, failure, cap) before V*.
    """
    from jwet.coupling import simulate as sim
    from jwet.coupling.record import SaveAt

    options = sim.CouplingOptions(max_coupling_steps=max_coupling_steps) if options is None else options
    q = float(fluid.injection_rate)
    reached = [False]

    def progress(c):
        reached[0] = float(c.flow.time) * q >= injected_volume

    res = sim.simulate(packing, fluid, material, options, progress=progress, stop=lambda: reached[0],
                       save=SaveAt(every=1, fn=sim.measures, snapshots=False))
    if not reached[0]:
        raise ValueError(f"the coupled run ended ({res.status.name}: {res.reason}) before the injected "
                         f"volume {injected_volume:.3e} m^3")
    area_port = np.pi * packing.scene.inner_radius ** 2
    v_meas = np.asarray(res.measure_time) * q
    v_step = np.asarray(res.time) * q
    return dict(
        cavity_area_ratio=_at_volume(v_meas, np.asarray(res.cavity_area) / area_port, injected_volume),
        cavity_radius=_at_volume(v_meas, res.cavity_radius, injected_volume),
        phi_outside=_at_volume(v_meas, res.phi_outside, injected_volume),
        p_inj=_at_volume(v_step, res.inlet_pressure, injected_volume),
        n_invaded=_at_volume(v_step, res.n_invaded, injected_volume),
        coupling_steps=int(len(res.time)), wall_s=float(res.wall_time),
        series=dict(injected_volume=v_meas.tolist(), cavity_area_ratio=(np.asarray(res.cavity_area)
                                                                         / area_port).tolist()))


def _scaled(fluid: fi.FluidProperties, material, name: str, factor: float):
    """(fluid, material) with the parameter ``name`` multiplied by ``factor``: a fluid
    parameter (:data:`jwet.sensitivity.events.FLUID_PARAMS`) or a material one
    (``shear_modulus``, ``friction``, ``poisson_ratio``)."""
    if name in evs.FLUID_PARAMS:
        p = np.asarray(evs.fluid_vector(fluid)).copy()
        p[evs.FLUID_PARAMS.index(name)] *= factor
        return evs.fluid_from_vector(p), material
    return fluid, material.replace(**{name: float(getattr(material, name)) * factor})


def cavity_growth_elasticities(packing, fluid: fi.FluidProperties, material, injected_volume: float,
                               rel: float = 0.02, params=("contact_angle", "surface_tension", "injection_rate",
                                                          "shear_modulus", "friction"),
                               options=None, progress=None, base: dict | None = None) -> dict:
    """{param: {outcome: (y(p(1+rel)) − y(p(1−rel))) / (2 rel y(p))}} of :func:`cavity_growth`
    at V* and the base outcomes: central-difference secants (every coupling step is a
    flow advance to the next invasion, an event, and a relaxation with its own stopping
    rule: the outcome jumps with the event sequence, so no derivative exists over the run).
    Fluid parameters (:data:`jwet.sensitivity.events.FLUID_PARAMS`) vary the fluid, the
    others (``shear_modulus``, ``friction``, ``poisson_ratio``) the material. ``base``: the
    outcomes at the nominal parameters when already computed (not rerun)."""
    from jwet.params import GrainMaterial

    material = GrainMaterial() if material is None else material
    if base is None:
        base = cavity_growth(packing, fluid, material, injected_volume, options=options)
        if progress is not None:
            progress("base", base)
    table = {}
    for name in params:
        runs = []
        for sgn in (1.0, -1.0):
            f, m = _scaled(fluid, material, name, 1.0 + sgn * rel)
            runs.append(cavity_growth(packing, f, m, injected_volume, options=options))
            if progress is not None:
                progress(f"{name} {'+' if sgn > 0 else '-'}", runs[-1])
        hi, lo = runs
        table[name] = {k: (hi[k] - lo[k]) / (2 * rel * base[k]) if base[k] != 0 else float("nan")
                       for k in CAVITY_OUTCOMES}
        table[name]["plus_minus"] = {k: [hi[k], lo[k]] for k in CAVITY_OUTCOMES}
    base = {k: v for k, v in base.items() if k != "series"}
    return dict(base=base, relative_step=rel, injected_volume_m3=injected_volume, elasticities=table)


def cavity_growth_ensemble(packing, fluid: fi.FluidProperties, material, injected_volume: float, *,
                           n_runs: int = 6, displacement: float = 1e-12, seed: int = 0, options=None,
                           progress=None, label: str = "run") -> dict:
    """:func:`cavity_growth` over ``n_runs`` copies of the packing, each with every grain
    centre moved by ``displacement`` × R_min × a standard normal vector (1e-12: a few ulps
    of a position; ``seed`` fixes the moves, so two ensembles of one seed start from the
    same packings). Returns the outcomes of every run, their mean, standard deviation
    (ddof 1) and the standard error of the mean.

    A loose pack's coupled run is chaotic: a capped relaxation ends at a state that is not
    an equilibrium, so a perturbation at round-off changes which pore invades next and the
    run departs from the unperturbed one (docs/capillary.md, "Cost and start-up": 76, 96
    and 89 coupling steps to breakthrough on the default tiny run moved by 0, 1e-12 and
    1e-10 R_min). One run is then a sample: its outcome at the nominal parameters has the
    spread ``std`` (the noise floor of a secant, :func:`secant_noise`), and the ensemble
    mean is the outcome whose sensitivity is meaningful."""
    rng = np.random.default_rng(seed)
    pos = np.asarray(packing.positions)
    r_min = float(np.min(np.asarray(packing.radii)))
    runs = []
    for k in range(n_runs):
        moved = dataclasses.replace(packing, positions=pos + displacement * r_min * rng.standard_normal(pos.shape))
        runs.append(cavity_growth(moved, fluid, material, injected_volume, options=options))
        if progress is not None:
            progress(f"{label} {k + 1}/{n_runs}", runs[-1])
    values = {k: [r[k] for r in runs] for k in CAVITY_OUTCOMES}
    std = {k: float(np.std(v, ddof=1)) if n_runs > 1 else float("nan") for k, v in values.items()}
    return dict(displacement_over_r_min=displacement, n_runs=n_runs, seed=seed, runs=values,
                coupling_steps=[r["coupling_steps"] for r in runs],
                mean={k: float(np.mean(v)) for k, v in values.items()}, std=std,
                sem={k: v / np.sqrt(n_runs) for k, v in std.items()})


def cavity_ensemble_elasticities(packing, fluid: fi.FluidProperties, material, injected_volume: float,
                                 rel: float = 0.1, params=("contact_angle", "surface_tension", "injection_rate",
                                                           "shear_modulus", "friction"),
                                 n_runs: int = 6, displacement: float = 1e-12, seed: int = 0, options=None,
                                 progress=None) -> dict:
    """{param: {outcome: (m₊ − m₋) / (2 rel m₀)}} with m the ensemble means of
    :func:`cavity_growth_ensemble` (the same ``seed``: the same moved packings at p₀, p₊ and
    p₋), and each elasticity's standard error √(sem₊² + sem₋²) / (2 rel |m₀|). The secant
    of a chaotic run's mean outcome, not of one sample (:func:`cavity_growth_elasticities`)."""
    from jwet.params import GrainMaterial

    material = GrainMaterial() if material is None else material
    kw = dict(n_runs=n_runs, displacement=displacement, seed=seed, options=options, progress=progress)
    base = cavity_growth_ensemble(packing, fluid, material, injected_volume, label="base", **kw)
    table, err = {}, {}
    for name in params:
        ends = []
        for sgn in (1.0, -1.0):
            f, m = _scaled(fluid, material, name, 1.0 + sgn * rel)
            ends.append(cavity_growth_ensemble(packing, f, m, injected_volume,
                                               label=f"{name} {'+' if sgn > 0 else '-'}", **kw))
        hi, lo = ends
        m0 = base["mean"]
        table[name] = {k: float((hi["mean"][k] - lo["mean"][k]) / (2 * rel * m0[k])) for k in CAVITY_OUTCOMES}
        err[name] = {k: float(np.hypot(hi["sem"][k], lo["sem"][k]) / (2 * rel * abs(m0[k]))) for k in CAVITY_OUTCOMES}
        table[name]["plus_minus_mean"] = {k: [hi["mean"][k], lo["mean"][k]] for k in CAVITY_OUTCOMES}
    return dict(base=base, relative_step=rel, injected_volume_m3=injected_volume, elasticities=table,
                standard_errors=err)


def cavity_growth_noise(packing, fluid: fi.FluidProperties, material, injected_volume: float, **kwargs) -> dict:
    """The round-off noise floor of :func:`cavity_growth`: :func:`cavity_growth_ensemble`
    at the nominal parameters (its ``std``)."""
    return cavity_growth_ensemble(packing, fluid, material, injected_volume, label="noise", **kwargs)


def secant_noise(noise: dict, base: dict, rel: float) -> dict:
    """{outcome: √2 σ_y / (2 rel |y|)}: the standard deviation of a central-difference
    elasticity at step ``rel`` of one run per point that the round-off noise σ_y
    (:func:`cavity_growth_noise`) alone gives, at the base value y."""
    return {k: float(np.sqrt(2.0) * noise["std"][k] / (2.0 * rel * abs(base[k]))) if base[k] != 0 else float("nan")
            for k in CAVITY_OUTCOMES}

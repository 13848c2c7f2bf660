"""The one place where a sweep calls the coupled model: :func:`run_members`.

A batch of members goes to :func:`jwet.coupling.simulate.simulate_batch` in one call: one
packing per member (padded there to one grain count), a stacked
:class:`~jwet.flow.interface.FluidProperties` and one :class:`~jwet.params.GrainMaterial`
per member (members of one batch may differ in μ and G; the relaxation stacks them).
"""

from __future__ import annotations


def coupling_options(**kwargs):
    """``CouplingOptions(**kwargs)`` of the coupling."""
    from jwet.coupling.simulate import CouplingOptions

    return CouplingOptions(**kwargs)


def regime_info(result, packing) -> dict:
    """The regime classification of a finished member (as ``jwet run`` writes it in run.h5's
    info), or {} when the run has no step."""
    import dataclasses

    from jwet.analysis.regimes import REGIMES, classify
    from jwet.coupling.regimes import regime_evidence, regime_thresholds

    if not len(result.time):
        return {}
    ev = regime_evidence(result, packing)
    label, reasons = classify(ev, regime_thresholds())
    return {"regime": label, "regime_name": REGIMES[label], "reasons": reasons,
            "regime_provisional": str(result.status) != "breakthrough", "evidence": dataclasses.asdict(ev)}


def run_members(packings, fluids, materials, options, *, progress=None) -> list:
    """Run one batch: member i on ``packings[i]`` with fluid i of the stacked ``fluids`` and
    ``materials[i]``, in one :func:`~jwet.coupling.simulate.simulate_batch` call. Returns one
    SimulationResult per member, in order. A failing member reports in its status
    (``throw=False``); the others finish."""
    from jwet.coupling.simulate import simulate_batch

    return list(simulate_batch(list(packings), fluids, list(materials), options, progress=progress, throw=False))

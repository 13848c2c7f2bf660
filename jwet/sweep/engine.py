"""The one place where a sweep calls the coupled model: :func:`run_members`.

A batch of members goes to the batch engine, ``simulate_batch(packings, fluids, material,
options, progress=..., throw=False)`` (:mod:`jwet.coupling`), one packing per member (padded
there to one grain count) and a stacked :class:`~jwet.flow.interface.FluidProperties`.
Members of one batch may differ in material (μ, G): an engine that takes one material per
member (a list) gets the whole batch in one call; an engine that takes a single material
gets one call per distinct material (:func:`engine_takes_member_materials` says which).
"""

from __future__ import annotations

import inspect


def _engine():
    """(simulate_batch, CouplingOptions, module) of the coupling package, wherever they live."""
    try:
        from jwet.coupling import CouplingOptions, simulate_batch

        import jwet.coupling as mod
    except ImportError:
        from jwet.coupling import simulate as mod
        from jwet.coupling.simulate import CouplingOptions, simulate_batch
    return simulate_batch, CouplingOptions, mod


def coupling_options(**kwargs):
    """``CouplingOptions(**kwargs)`` of the coupling package."""
    return _engine()[1](**kwargs)


def engine_takes_member_materials() -> bool:
    """True when the batch engine accepts one :class:`~jwet.params.GrainMaterial` per member
    (its ``material`` parameter annotated with a sequence/list type, or documented as
    "one per member"); False for an engine that takes a single material."""
    fn = _engine()[0]
    try:
        ann = inspect.signature(fn).parameters["material"].annotation
    except (KeyError, TypeError, ValueError):
        return False
    text = ann if isinstance(ann, str) else repr(ann)
    if any(w in text for w in ("list", "Sequence", "tuple")):
        return True
    doc = inspect.getdoc(fn) or ""
    return "material per member" in doc or "one GrainMaterial per member" in doc


def regime_info(result, packing) -> dict:
    """The regime classification of a finished member (as ``jwet run`` writes it in run.h5's
    info), or {} when the run has no step or the coupling package has no classifier."""
    import dataclasses

    from jwet.analysis.regimes import REGIMES, classify

    mod = _engine()[2]
    evidence_of = getattr(mod, "regime_evidence", None)
    thresholds = getattr(mod, "regime_thresholds", None)
    if evidence_of is None or thresholds is None:
        from jwet.coupling import simulate as mod

        evidence_of, thresholds = mod.regime_evidence, mod.regime_thresholds
    if not len(result.time):
        return {}
    ev = evidence_of(result, packing)
    label, reasons = classify(ev, thresholds())
    return {"regime": label, "regime_name": REGIMES[label], "reasons": reasons,
            "regime_provisional": str(result.status) != "breakthrough", "evidence": dataclasses.asdict(ev)}


def run_members(packings, fluids, materials, options, *, progress=None) -> list:
    """Run one batch: member i on ``packings[i]`` with fluid i of the stacked ``fluids`` and
    ``materials[i]``. Returns one SimulationResult per member, in order. A failing member
    reports in its status (``throw=False``); the others finish."""
    import jax

    simulate_batch = _engine()[0]
    n = len(packings)
    if engine_takes_member_materials() or len({_key(m) for m in materials}) == 1:
        mat = list(materials) if engine_takes_member_materials() else materials[0]
        return list(simulate_batch(list(packings), fluids, mat, options, progress=progress, throw=False))
    # fallback: one batched call per distinct material, results put back in member order
    groups: dict = {}
    for i, m in enumerate(materials):
        groups.setdefault(_key(m), []).append(i)
    out = [None] * n
    for idx in groups.values():
        sub = jax.tree.map(lambda a, idx=idx: a[jax.numpy.asarray(idx)], fluids)
        res = simulate_batch([packings[i] for i in idx], sub, materials[idx[0]], options, progress=progress,
                             throw=False)
        for i, r in zip(idx, res):
            out[i] = r
    return out


def _key(material) -> tuple:
    import dataclasses

    import numpy as np

    return tuple(float(np.asarray(getattr(material, f.name))) for f in dataclasses.fields(material))

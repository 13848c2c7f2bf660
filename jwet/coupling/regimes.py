"""The regime classifier's inputs from a coupled run: its thresholds and evidence
(:mod:`jwet.analysis.regimes`, imported when called; docs/analysis.md)."""

from __future__ import annotations

import numpy as np

from jwet.flow import trapping as tr


#: The cavity counts as expanded (regime I) once its area has grown by this factor.
CAVITY_GROWTH = 2.0


def regime_thresholds():
    """The classifier's thresholds for a coupled run: the cavity criterion is ``CAVITY_GROWTH``
    × the cavity before any invasion, which is the port alone (:func:`measures` counts the
    port plus the invaded port-fan pores), so 2 port areas; invading the port-fan pores
    without moving a grain gives ~1.14. It means "the cavity keeps expanding" (the paper's
    regime I) in any cell size; the 5 port areas of the default thresholds were paper-scale
    and more than the small cells allow before breakthrough (the tiny drainage run reached
    3.74). Chosen after the first regime runs; see docs/analysis.md. A constant, not the
    record's first measure: a leg restarted from a checkpoint starts with the cavity it has
    grown (16.7 port areas at step 243 of the paper-scene 0.77 run), and twice that judged
    the leg, not the run."""
    from jwet.analysis.regimes import RegimeThresholds

    return RegimeThresholds(cavity_area_ratio=CAVITY_GROWTH)


def regime_evidence(result, packing, gamma: float | None = None):
    """The measured quantities of :class:`jwet.analysis.regimes.RegimeEvidence` of a run.

    Displacements over all grains in units of d (maximum, median and 99th percentile);
    P* = P_inj/(γ/d) over the coupling steps
    (mean weighted by duration); cavity area (port + invaded port-fan pores) over the
    port area at the end (see :func:`measures`); Δφ the change
    of φ outside the cavity (φ inside the interface minus φ0 when the mean P* < 0, as the
    paper measures capillary compaction); box-counting dimension and finger width
    (:func:`jwet.analysis.patterns.finger_width`, in d) of the invaded pores.
    ``gamma`` (the γ of P*) defaults to the run's own surface tension.
    """
    from jwet.analysis.patterns import box_counting_dimension, finger_width
    from jwet.analysis.regimes import RegimeEvidence

    scene = packing.scene
    d = scene.mean_diameter
    c = result.final
    gamma = float(c.fluid.surface_tension) if gamma is None else float(gamma)
    disp = np.linalg.norm(np.asarray(c.grain_state.position) - c.initial_positions, axis=1) / d
    disp = disp[np.asarray(c.grains.active)]      # padding grains of a batch never move
    t = np.concatenate([[0.0], result.time])
    w = np.diff(t)
    p_star = result.inlet_pressure / (gamma / d)
    mean_p = float(np.sum(p_star * w) / max(np.sum(w), 1e-300)) if p_star.size else float("nan")
    if mean_p < 0 and np.isfinite(result.phi_invaded[-1]):
        dphi = float(result.phi_invaded[-1] - packing.phi0)
    else:
        dphi = float(result.phi_outside[-1] - result.phi_outside[0])
    state = np.asarray(c.flow.pore_state)
    inv = (state == tr.INVADED) & np.asarray(c.net.invasion.pore_mask)
    try:
        dim = float(box_counting_dimension(np.asarray(c.net.pore_coords),
                                           np.abs(np.asarray(c.geometry.pore_cell_area)), inv)[0])
    except ValueError:
        dim = float("nan")
    width = finger_width(np.asarray(c.net.pore_coords), np.abs(np.asarray(c.geometry.pore_cell_area)), inv,
                         scene.inner_radius) / d
    return RegimeEvidence(
        max_grain_displacement=float(disp.max()), median_grain_displacement=float(np.median(disp)),
        moving_grain_displacement=float(np.quantile(disp, 0.99)),
        min_injection_pressure_star=float(p_star.min()), final_injection_pressure_star=float(p_star[-1]),
        mean_injection_pressure_star=mean_p,
        cavity_area_ratio=float(result.cavity_area[-1] / (np.pi * scene.inner_radius ** 2)),
        packing_density_change=dphi, finger_width=width, fractal_dimension=dim,
        contact_angle_deg=float(c.fluid.contact_angle))

"""Automatic classification of a run into the paper's four invasion regimes.

The paper (Meng et al. 2020) describes the regimes as follows:

I. Cavity expansion and fracturing — "When the injection pressure from fluid injection is
   sufficient to push particles outwards, the cavity keeps expanding until the energy input
   becomes insufficient to compact the granular pack further; the point at which fractures
   emerge."
II. Frictional fingers — "At only weakly-wetting conditions, the injection pressure is
   positive but smaller than in drainage. In this case, the injected fluid pushes away
   particles in certain directions, preferably those with loosely packed particles, and
   develops frictional fingers."
III. Capillary invasion — "When particles have been densely packed initially, a small
   injection pressure (either positive or negative) is insufficient to overcome the
   established chains of contact forces, and thus particles do not move."
IV. Capillary compaction — "In strong imbibition the injection pressure is negative, and for
   sufficiently loose granular packs, particles are dragged into the invading fluid under the
   out-of-plane curvature effect, leading to capillary compaction." (φ is measured "for the
   region inside the fluid-fluid interface" in this regime.)

The measured quantities come in a :class:`RegimeEvidence` (built by the simulation layer);
:func:`classify` applies the rules below, in this order, with the thresholds of
:class:`RegimeThresholds`:

1. **III** if the collective grain displacement (the 99th percentile over the grains, or the
   maximum where the percentile is not given) < ``still_displacement`` (0.1 d): grains do
   not move, whatever the sign of the pressure.
2. If the mean injection pressure is negative (P̄* < ``suction_pressure_star`` = 0, i.e. the
   pressure is negative for most of the run):
   **IV** if the pack compacts (Δφ > ``compaction_dphi`` = 0.005); otherwise **III**
   (borderline: a few grains moved under suction but the pack did not compact; local
   rearrangement of rattlers is not capillary compaction).
3. Positive mean pressure, grains move: **I** if the grain-free cavity at the port exceeds
   ``cavity_area_ratio`` (5) port areas; otherwise **II** (frictional fingers). A finger width
   above ``narrow_finger_width`` (5 d) is reported in the reasons as a borderline II/I.

A deciding measure within ``BORDERLINE`` (30 %) of its threshold adds a "borderline …" reason.

Thresholds, and why:
  - 0.1 d for "no motion": elastic compression of a dense Hertzian pack under capillary loads
    (γ/d ≈ 43 Pa against G = 50 MPa) moves grains by ≪ 0.01 d, while a rearrangement moves
    them by a sizeable fraction of d. The 99th percentile is used, not the maximum: a
    rattler (a grain outside the force network, free in its cage) is pushed across its cage
    by the fluid at any pressure, and one such grain must not make a dense pack a moving one.
    The paper-scene run at θ = 120°, φ0 = 0.84 ends with 2 of 6480 grains past 0.1 d (the
    largest 0.20 d) and a 99th percentile of 0.019 d; the small-scene runs labelled I, II and IV have
    99th percentiles of 0.96–3.3 d (hundreds of grains past 0.1 d). With 1 % of the grains
    allowed to move, a run "moves" when at least ~2 (tiny scene) to ~65 (paper scene) grains
    have moved by 0.1 d.
  - Δφ > 0.005: a tenth of the compaction of the paper's regime IV (φ0 ≈ 0.68–0.77 to
    ≈ 0.83), and far above what elastic compression alone gives (strain ~ P/G ~ 1e-6).
  - 5 port areas: a cavity of radius √5 R_in ≈ 1.1 mm ≈ 3.7 d. Fingers (II) and capillary
    patterns (III) leave at most a few grains' worth of void at the port; cavity expansion (I)
    grows the cavity to many port areas before fracturing.
  - 5 d for "narrow" fingers: frictional fingers are a few grains wide.
The contact angle is not used in the decision (it is an input, not a measurement); it is
reported in the reasons next to the paper's range for the chosen regime.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

REGIMES = {
    "I": "cavity expansion and fracturing",
    "II": "frictional fingers",
    "III": "capillary invasion",
    "IV": "capillary compaction",
}

#: Relative distance to a threshold within which classify() flags the decision as borderline.
BORDERLINE = 0.3

_REQUIRED = ("max_grain_displacement", "median_grain_displacement",
             "min_injection_pressure_star", "final_injection_pressure_star",
             "mean_injection_pressure_star", "cavity_area_ratio", "packing_density_change")


@dataclass(frozen=True)
class RegimeEvidence:
    """Measured quantities of one run (dimensionless).

    Attributes:
      max_grain_displacement: largest grain displacement since the start / mean diameter d
        (over the grains of the invaded region, or all grains).
      median_grain_displacement: median displacement / d, same grains.
      moving_grain_displacement: 99th percentile of the displacement / d, same grains: the
        displacement that 1 % of the grains exceed (NaN: not measured; the maximum decides).
      min_injection_pressure_star, final_injection_pressure_star, mean_injection_pressure_star:
        P_inj / (γ/d): minimum, at the end (breakthrough), and time average over the run.
      cavity_area_ratio: area of the grain-free void connected to the port / (π R_in²)
        (1 or less: no cavity beyond the port).
      packing_density_change: φ(end) − φ0, outside the cavity (inside the fluid-fluid
        interface for capillary compaction).
      finger_width: mean finger width / d (NaN if not measured).
      fractal_dimension: box-counting dimension of the pattern (NaN if not measured).
      contact_angle_deg: θ through the invading fluid (NaN if unknown), for the reasons only.
    """

    max_grain_displacement: float
    median_grain_displacement: float
    min_injection_pressure_star: float
    final_injection_pressure_star: float
    mean_injection_pressure_star: float
    cavity_area_ratio: float
    packing_density_change: float
    finger_width: float = math.nan
    fractal_dimension: float = math.nan
    contact_angle_deg: float = math.nan
    moving_grain_displacement: float = math.nan

    @property
    def collective_displacement(self) -> float:
        """The displacement rule 1 compares: the 99th percentile if measured, else the maximum."""
        m = self.moving_grain_displacement
        return self.max_grain_displacement if math.isnan(m) else m

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            try:
                v = float(v)
            except (TypeError, ValueError) as err:
                raise ValueError(f"RegimeEvidence.{f.name} must be a number, got {v!r}") from err
            object.__setattr__(self, f.name, v)
            if f.name in _REQUIRED and not math.isfinite(v):
                raise ValueError(f"RegimeEvidence.{f.name} must be finite, got {v}")
        if self.max_grain_displacement < 0 or self.median_grain_displacement < 0:
            raise ValueError("grain displacements must be non-negative")
        if self.median_grain_displacement > self.max_grain_displacement:
            raise ValueError("median grain displacement exceeds the maximum")
        m = self.moving_grain_displacement
        if not math.isnan(m) and not (self.median_grain_displacement <= m <= self.max_grain_displacement):
            raise ValueError("the 99th-percentile grain displacement must lie between the median and "
                             f"the maximum, got {m} (median {self.median_grain_displacement}, "
                             f"max {self.max_grain_displacement})")
        if self.cavity_area_ratio < 0:
            raise ValueError("cavity_area_ratio must be non-negative")


@dataclass(frozen=True)
class RegimeThresholds:
    """Decision thresholds of :func:`classify` (module docstring for the reasons).

    Attributes:
      still_displacement: 99th-percentile (else max) displacement / d below which grains
        "do not move" (III).
      suction_pressure_star: mean P* below which the run is under suction (IV or III).
      compaction_dphi: Δφ above which the pack compacts (IV).
      cavity_area_ratio: cavity / port area above which the cavity has expanded (I).
      narrow_finger_width: finger width / d up to which fingers are narrow (II).
    """

    still_displacement: float = 0.1
    suction_pressure_star: float = 0.0
    compaction_dphi: float = 0.005
    cavity_area_ratio: float = 5.0
    narrow_finger_width: float = 5.0


def _theta_note(label, theta):
    if math.isnan(theta):
        return None
    kind = "drainage" if theta > 90 else ("neutral wetting" if theta == 90 else "imbibition")
    expected = {"I": "drainage to weak imbibition (75°–140° at φ0 = 0.77 in the paper)",
                "II": "weakly wetting conditions",
                "III": "dense packs at any θ",
                "IV": "strong imbibition"}[label]
    return f"θ = {theta:g}° ({kind}); the paper finds regime {label} in {expected}"


def classify(evidence: RegimeEvidence, thresholds: RegimeThresholds = RegimeThresholds()):
    """Regime label 'I' | 'II' | 'III' | 'IV' and the reasons for it (module docstring).

    Returns:
      (label, reasons): reasons is a non-empty list of sentences quoting the measured values
      against the thresholds, first the deciding ones, then borderline notes.
    """
    e, t = evidence, thresholds
    reasons = []
    if math.isnan(e.moving_grain_displacement):
        disp = (f"max grain displacement {e.max_grain_displacement:.3g} d "
                f"(median {e.median_grain_displacement:.3g} d)")
    else:
        disp = (f"grain displacement 99th percentile {e.moving_grain_displacement:.3g} d "
                f"(max {e.max_grain_displacement:.3g} d, median {e.median_grain_displacement:.3g} d)")
    pressure = (f"mean P*_inj = {e.mean_injection_pressure_star:.3g} "
                f"(min {e.min_injection_pressure_star:.3g}, final "
                f"{e.final_injection_pressure_star:.3g})")
    dphi = f"Δφ = {e.packing_density_change:+.4f}"
    cavity = f"cavity = {e.cavity_area_ratio:.3g} port areas"

    still = e.collective_displacement < t.still_displacement
    under_suction = e.mean_injection_pressure_star < t.suction_pressure_star
    if still:
        label = "III"
        reasons.append(f"{disp} < {t.still_displacement:g} d: grains do not move")
        reasons.append(f"{pressure}: not enough to overcome the contact-force chains")
    elif under_suction:
        reasons.append(f"{pressure} < {t.suction_pressure_star:g}: injection under suction for "
                       "most of the run")
        if e.packing_density_change > t.compaction_dphi:
            label = "IV"
            reasons.append(f"{disp} ≥ {t.still_displacement:g} d and {dphi} > "
                           f"{t.compaction_dphi:g}: grains dragged into the invading fluid, "
                           "the pack compacts")
        else:
            label = "III"
            reasons.append(f"{disp} ≥ {t.still_displacement:g} d but {dphi} ≤ "
                           f"{t.compaction_dphi:g}: no compaction (borderline III/IV: local "
                           "rearrangement only)")
    else:
        reasons.append(f"{disp} ≥ {t.still_displacement:g} d: grains move")
        reasons.append(f"{pressure} ≥ {t.suction_pressure_star:g}: grains pushed outwards")
        if e.cavity_area_ratio > t.cavity_area_ratio:
            label = "I"
            reasons.append(f"{cavity} > {t.cavity_area_ratio:g}: the cavity expanded")
        else:
            label = "II"
            reasons.append(f"{cavity} ≤ {t.cavity_area_ratio:g}: no cavity expansion; fingers "
                           "push grains aside")
            if math.isnan(e.finger_width):
                reasons.append("finger width not measured")
            elif e.finger_width <= t.narrow_finger_width:
                reasons.append(f"finger width {e.finger_width:.3g} d ≤ "
                               f"{t.narrow_finger_width:g} d: narrow frictional fingers")
            else:
                reasons.append(f"finger width {e.finger_width:.3g} d > "
                               f"{t.narrow_finger_width:g} d: wide fingers (borderline II/I)")
    borderline = (  # (measure, value, threshold, labels it separates, labels it decides)
        ("grain displacement", e.collective_displacement, t.still_displacement,
         "III vs moving grains", ("I", "II", "III", "IV")),
        ("cavity area ratio", e.cavity_area_ratio, t.cavity_area_ratio, "I/II", ("I", "II")),
        ("Δφ", e.packing_density_change, t.compaction_dphi, "III/IV",
         ("III", "IV") if under_suction and not still else ()),
    )
    for name, value, thr, pair, decides in borderline:
        if label in decides and thr > 0 and abs(value - thr) <= BORDERLINE * thr:
            reasons.append(f"borderline {pair}: {name} {value:.3g} within "
                           f"{BORDERLINE:.0%} of its threshold {thr:g}")
    if label in ("I", "II") and e.packing_density_change <= 0:
        reasons.append(f"note: {dphi} ≤ 0 although grains were pushed outwards")
    if not math.isnan(e.fractal_dimension):
        reasons.append(f"fractal dimension {e.fractal_dimension:.3g} (reported, not used)")
    note = _theta_note(label, e.contact_angle_deg)
    if note:
        reasons.append(note)
    return label, reasons

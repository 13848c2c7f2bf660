"""Regime classification from synthetic evidence, one case per regime and the borderlines."""

import dataclasses
import math

import pytest

from jwet.analysis.regimes import REGIMES, RegimeEvidence, RegimeThresholds, classify

# Representative evidence, modelled on the paper's descriptions and Figs. 1, 2 and 4.
CASES = {
    # Drainage in a loose pack: large cavity, grains pushed by many d, P* of a few.
    "I": RegimeEvidence(max_grain_displacement=8.0, median_grain_displacement=0.6,
                        min_injection_pressure_star=1.2, final_injection_pressure_star=3.0,
                        mean_injection_pressure_star=2.0, cavity_area_ratio=40.0,
                        packing_density_change=0.06, finger_width=3.0,
                        fractal_dimension=1.7, contact_angle_deg=140.0),
    # Weak wetting: positive but lower pressure, narrow fingers, small cavity.
    "II": RegimeEvidence(max_grain_displacement=2.0, median_grain_displacement=0.05,
                         min_injection_pressure_star=-0.2, final_injection_pressure_star=0.8,
                         mean_injection_pressure_star=0.6, cavity_area_ratio=2.0,
                         packing_density_change=0.02, finger_width=2.5,
                         contact_angle_deg=75.0),
    # Dense pack: grains do not move (elastic only), either sign of pressure.
    "III": RegimeEvidence(max_grain_displacement=0.01, median_grain_displacement=0.001,
                          min_injection_pressure_star=-0.5, final_injection_pressure_star=0.4,
                          mean_injection_pressure_star=0.3, cavity_area_ratio=1.0,
                          packing_density_change=0.0, fractal_dimension=1.8,
                          contact_angle_deg=120.0),
    # Strong imbibition, loose pack: negative pressure, grains dragged inwards, compaction.
    "IV": RegimeEvidence(max_grain_displacement=1.5, median_grain_displacement=0.3,
                         min_injection_pressure_star=-1.2, final_injection_pressure_star=-0.5,
                         mean_injection_pressure_star=-0.7, cavity_area_ratio=1.0,
                         packing_density_change=0.1, contact_angle_deg=46.0),
}


@pytest.mark.parametrize("label", list(CASES))
def test_one_case_per_regime(label):
    got, reasons = classify(CASES[label])
    assert got == label, reasons
    assert reasons and all(isinstance(r, str) and r for r in reasons)
    assert not any(r.startswith("borderline") for r in reasons)  # clear cases
    assert label in REGIMES


def test_no_motion_wins_over_pressure_sign():
    # Regime III: "a small injection pressure (either positive or negative)"; no motion with
    # suction and even a (measurement-noise) Δφ is still III.
    e = dataclasses.replace(CASES["IV"], max_grain_displacement=0.05,
                            median_grain_displacement=0.01)
    label, reasons = classify(e)
    assert label == "III" and "do not move" in reasons[0]


def test_one_rattler_does_not_make_a_dense_pack_move():
    """Rule 1 compares the 99th-percentile displacement, not the maximum.

    The numbers are the paper-scene run's (θ = 120°, φ0 = 0.84, step 1075): one grain at
    0.20 d (a rattler pushed across its cage), 99th percentile 0.012 d, median 2.3e-4 d. On
    the maximum this dense pack would be a moving one (II); on the percentile it is III. When
    the percentile itself passes 0.1 d (many grains moved), the run moves.
    """
    dense = dataclasses.replace(CASES["III"], max_grain_displacement=0.1995,
                                median_grain_displacement=2.35e-4, moving_grain_displacement=0.012,
                                mean_injection_pressure_star=12.0)
    label, reasons = classify(dense)
    assert label == "III" and "99th percentile 0.012 d" in reasons[0] and "max 0.2 d" in reasons[0]
    on_the_max = dataclasses.replace(dense, moving_grain_displacement=math.nan)
    assert classify(on_the_max)[0] == "II"
    moving = dataclasses.replace(dense, moving_grain_displacement=0.12)
    label, reasons = classify(moving)
    assert label == "II" and any("borderline III vs moving" in r for r in reasons)
    with pytest.raises(ValueError, match="99th-percentile"):
        dataclasses.replace(dense, moving_grain_displacement=0.3)   # above the maximum
    with pytest.raises(ValueError, match="99th-percentile"):
        dataclasses.replace(dense, moving_grain_displacement=1e-5)  # below the median


def test_borderline_cases():
    t = RegimeThresholds()
    # Displacement just at the threshold counts as motion (< is strict) and is flagged.
    e = dataclasses.replace(CASES["III"], max_grain_displacement=t.still_displacement)
    label, reasons = classify(e)
    assert label == "II" and any("borderline III vs moving" in r for r in reasons)
    # Suction with motion but no compaction: III, flagged as a III/IV borderline.
    e = dataclasses.replace(CASES["IV"], packing_density_change=0.002)
    label, reasons = classify(e)
    assert label == "III" and any("borderline III/IV" in r for r in reasons)
    # Just past the compaction threshold: IV, flagged.
    e = dataclasses.replace(CASES["IV"], packing_density_change=0.006)
    label, reasons = classify(e)
    assert label == "IV" and any(r.startswith("borderline III/IV") for r in reasons)
    # A cavity of exactly 5 port areas is not "> 5": II, flagged; 5.5 is I, flagged.
    e = dataclasses.replace(CASES["I"], cavity_area_ratio=5.0)
    assert classify(e)[0] == "II" and any("borderline I/II" in r for r in classify(e)[1])
    e = dataclasses.replace(CASES["I"], cavity_area_ratio=5.5)
    assert classify(e)[0] == "I" and any("borderline I/II" in r for r in classify(e)[1])
    # Wide fingers with a small cavity: II, noted as borderline II/I.
    e = dataclasses.replace(CASES["II"], finger_width=12.0)
    label, reasons = classify(e)
    assert label == "II" and any("borderline II/I" in r for r in reasons)
    # Zero mean pressure is not suction: the moving branch (I/II).
    e = dataclasses.replace(CASES["IV"], mean_injection_pressure_star=0.0)
    assert classify(e)[0] == "II"


def test_thresholds_are_parameters():
    strict = RegimeThresholds(cavity_area_ratio=50.0)
    assert classify(CASES["I"], strict)[0] == "II"
    loose = RegimeThresholds(still_displacement=3.0)
    assert classify(CASES["II"], loose)[0] == "III"


def test_evidence_validation():
    with pytest.raises(ValueError, match="finite"):
        dataclasses.replace(CASES["I"], mean_injection_pressure_star=math.nan)
    with pytest.raises(ValueError, match="exceeds"):
        dataclasses.replace(CASES["I"], median_grain_displacement=10.0)
    with pytest.raises(ValueError, match="non-negative"):
        dataclasses.replace(CASES["I"], cavity_area_ratio=-1.0)
    e = dataclasses.replace(CASES["I"], finger_width=math.nan, fractal_dimension=math.nan,
                            contact_angle_deg=math.nan)  # optional fields may be NaN
    assert classify(e)[0] == "I"
    with pytest.raises(dataclasses.FrozenInstanceError):
        CASES["I"].cavity_area_ratio = 1.0

"""The radial Hele-Shaw cell: geometry of the annulus and of the grain population.

Everything here is static (Python floats and ints): it fixes array shapes and capacities,
so it lives apart from the array parameters of :mod:`jwet.params` that are swept and
differentiated. SI units throughout.

Named scenes
------------
``paper``   the cell of Meng et al. (2020): R_in 0.5 mm, R_out 13.25 mm, h 330 µm,
            d 300 µm ± 10 %; about 5250 grains at φ0 = 0.68 and 6480 at 0.84.
``medium``  same grains, R_out 5.5 mm (about 1100 grains at φ0 = 0.84): benchmarks.
``small``   same grains, R_out 4.0 mm (about 580 grains at φ0 = 0.84): the default run.
``tiny``    same grains, R_out 2.5 mm (about 220 grains at φ0 = 0.84): unit tests.
``large``   same grains, R_out 26.5 mm (about 26 000 grains at φ0 = 0.84): scaling.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from jwet.validate import InputError, check_range, read_toml, warn_outside


@dataclass(frozen=True)
class Scene:
    """Static geometry of the annulus and of the grain size distribution (SI units).

    Attributes:
      name: a label.
      inner_radius: R_in, radius of the injection port [m].
      outer_radius: R_out, radius of the outlet rim [m].
      gap: h, the Hele-Shaw gap between the plates [m].
      mean_diameter: d, mean grain diameter [m].
      diameter_cv: standard deviation of the diameter over its mean (0.10 in the paper).
      diameter_truncation: diameters are drawn from a normal law truncated at
        ± ``diameter_truncation`` standard deviations (a choice: the paper gives only the
        mean and the spread; truncation keeps the smallest grain, and so the time step,
        bounded).
    """

    name: str = "custom"
    inner_radius: float = 0.5e-3
    outer_radius: float = 13.25e-3
    gap: float = 330e-6
    mean_diameter: float = 300e-6
    diameter_cv: float = 0.10
    diameter_truncation: float = 2.5

    def __post_init__(self):
        where = f"Scene {self.name!r}"
        if not isinstance(self.name, str):
            raise InputError(f"Scene name = {self.name!r}: expected a string")
        for f in ("inner_radius", "outer_radius", "gap", "mean_diameter"):
            check_range(f, getattr(self, f), 0.0, None, lo_open=True, unit="m", source=where)
        check_range("diameter_cv", self.diameter_cv, 0.0, 0.5, hi_open=True, source=where)
        check_range("diameter_truncation", self.diameter_truncation, 0.0, None, source=where)
        if not self.inner_radius < self.outer_radius:
            raise InputError(
                f"{where}: need inner_radius < outer_radius, got {self.inner_radius:g} m and {self.outer_radius:g} m"
            )
        if self.diameter_truncation * self.diameter_cv >= 0.9:
            raise InputError(
                f"{where}: diameter_truncation × diameter_cv = {self.diameter_truncation * self.diameter_cv:g} "
                "must be < 0.9 (the smallest grain, d (1 − truncation × cv), must keep a tenth of d)"
            )
        if self.outer_radius - self.inner_radius < 4 * self.mean_diameter:
            raise InputError(
                f"{where}: the annulus ({self.outer_radius - self.inner_radius:.3g} m wide) "
                f"must be at least 4 grain diameters wide ({4 * self.mean_diameter:.3g} m)"
            )

    # ----------------------------------------------------------------- derived geometry
    @property
    def cell_area(self) -> float:
        """Area of the annulus, π (R_out² − R_in²) [m²]."""
        return math.pi * (self.outer_radius**2 - self.inner_radius**2)

    @property
    def max_diameter(self) -> float:
        return self.mean_diameter * (1.0 + self.diameter_truncation * self.diameter_cv)

    @property
    def min_diameter(self) -> float:
        return self.mean_diameter * (1.0 - self.diameter_truncation * self.diameter_cv)

    def mean_grain_area(self) -> float:
        """E[π R²] of the (untruncated) diameter law: π d² (1 + cv²) / 4."""
        return math.pi * self.mean_diameter**2 * (1.0 + self.diameter_cv**2) / 4.0

    def grain_count(self, phi0: float) -> int:
        """Number of grains that fill the annulus to packing fraction ``phi0``.

        N = round(φ0 · A_cell / E[π R²]); the packing generator then rescales the drawn
        radii so that Σ π R_i² = φ0 · A_cell exactly.
        """
        check_phi0(phi0)
        return max(1, int(round(phi0 * self.cell_area / self.mean_grain_area())))

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: The densest packing of equal disks, π / (2√3); no disordered packing reaches it.
PHI_HEXAGONAL = math.pi / (2.0 * math.sqrt(3.0))


#: The φ0 range of the paper (and of jwet's checks against it).
PHI0_CHECKED = (0.68, 0.84)


def check_phi0(phi0: float, source: str | None = None, *, warn: bool = False) -> None:
    """Refuse a packing fraction that no disordered disk packing can have; with ``warn``,
    warn when it lies outside the paper's 0.68–0.84 (allowed, but unchecked)."""
    check_range("phi0", phi0, 0.0, PHI_HEXAGONAL, lo_open=True, hi_open=True, source=source)
    if warn:
        warn_outside("phi0", phi0, *PHI0_CHECKED, why="the paper's range, on which jwet was checked",
                     source=source)


_NAMED = {
    "paper": Scene(name="paper"),
    "medium": Scene(name="medium", outer_radius=5.5e-3),
    "small": Scene(name="small", outer_radius=4.0e-3),
    "tiny": Scene(name="tiny", outer_radius=2.5e-3),
    "large": Scene(name="large", outer_radius=26.5e-3),
}

SCENE_NAMES = tuple(_NAMED)


def scene_by_name(name: str) -> Scene:
    """One of the named scenes (``paper``, ``medium``, ``small``, ``tiny``, ``large``)."""
    try:
        return _NAMED[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown scene {name!r}; named scenes are {', '.join(SCENE_NAMES)}, "
                         "or give a .toml file") from None


_FLOAT_FIELDS = ("inner_radius", "outer_radius", "gap", "mean_diameter", "diameter_cv", "diameter_truncation")


def scene_from_dict(table: dict, source: str | None = None) -> Scene:
    """A scene from a mapping; ``base = "<name>"`` starts from a named scene. Values are
    type-checked (numbers for lengths, a string for the name) with ``source`` in the message."""
    if not isinstance(table, dict):
        raise InputError(f"scene{_at(source)}: expected a table of scene keys, got {type(table).__name__}")
    table = dict(table)
    base = table.pop("base", None)
    fields = {f.name for f in dataclasses.fields(Scene)}
    unknown = set(table) - fields
    if unknown:
        raise InputError(f"unknown scene keys {sorted(unknown)}{_at(source)}; known keys are {sorted(fields)}")
    for k in _FLOAT_FIELDS:
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(f"scene key {k} = {v!r}{_at(source)}: expected a number (SI units)")
            table[k] = float(v)
    if "name" in table and not isinstance(table["name"], str):
        raise InputError(f"scene key name = {table['name']!r}{_at(source)}: expected a string")
    if base is not None and not isinstance(base, str):
        raise InputError(f"scene key base = {base!r}{_at(source)}: expected a scene name")
    start = scene_by_name(base) if base else Scene()
    try:
        return start.replace(**table)
    except InputError as err:
        if not source:
            raise
        raise InputError(f"{err} (in {source})") from None


def _at(source):
    return f" (from {source})" if source else ""


def load_scene(path_or_name: str | Path) -> Scene:
    """A scene from a TOML file (its ``[scene]`` table) or by name.

    Example file::

        [scene]
        base = "paper"          # optional: start from a named scene
        outer_radius = 6.0e-3   # metres

    Raises :class:`~jwet.validate.InputError` (one line) for a missing, unreadable or
    malformed file, a folder, an unknown name or a value of the wrong type or range.
    """
    p = Path(path_or_name)
    if p.is_dir():
        raise InputError(f"scene {str(path_or_name)!r} is a folder: give a scene name or a .toml file")
    if p.suffix == ".toml" or p.exists():
        doc = read_toml(p, "scene file")
        return scene_from_dict(doc.get("scene", doc), source=str(p))
    return scene_by_name(str(path_or_name))

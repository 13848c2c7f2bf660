"""The grid of a sweep: its TOML file, checked, and its members.

A sweep is the product θ × φ0 × seed × μ × G (contact angle through the invading fluid,
initial packing fraction, packing seed, grain friction, grain shear modulus) on one scene
at one capillary number Ca* (docs/model.md §R1 for θ and Ca*, §R2 for μ and G). Example::

    [sweep]
    scene = "tiny"            # a named scene, or a [scene] table as in a scene file
    ca = 0.5                  # Ca* = η_def Q R_out / (γ h d²) > 0
    batch_size = 4            # members per batched call

    [grid]
    contact_angle = [46, 120, 150]   # deg, each in (0, 180)
    phi0 = [0.77, 0.84]              # each in (0, π/(2√3))
    seed = [0]                       # packing seeds, integers >= 0
    friction = [0.3]                 # μ >= 0 (default [0.3])
    shear_modulus = [50e6]           # G > 0 [Pa] (default [50e6])

    [options]                 # CouplingOptions of every member (all optional)
    max_coupling_steps = 20000
    time_step = 1e-7          # DEM step [s]; default: 0.2 T_R of the smallest grain of the sweep

Members are numbered in that product order, θ slowest and G fastest (:meth:`SweepGrid.members`).
Every value is checked here, before JAX is imported: a bad one raises
:class:`jwet.validate.InputError` with one line naming the key, the range and the file.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

from jwet.validate import MATERIAL_RANGES, InputError, check_int, check_range, read_toml

#: The grid axes, in member order (slowest first), with their defaults (None: required).
AXES = ("contact_angle", "phi0", "seed", "friction", "shear_modulus")
_AXIS_DEFAULTS = {"contact_angle": None, "phi0": None, "seed": [0], "friction": [0.3], "shear_modulus": [50e6]}

#: [options] keys: CouplingOptions fields a grid may set, and their kind.
OPTION_KINDS = {"max_coupling_steps": "int>=1", "invasions_per_step": "int>=1", "max_flow_steps": "int>=1",
                "max_relax_steps": "int>=0", "relax_chunk": "int>=1", "measure_every": "int>=1",
                "relax_tolerance": "float>0", "time_step": "float>0", "frozen": "bool"}

_SWEEP_KEYS = ("scene", "ca", "batch_size")


@dataclass(frozen=True)
class MemberSpec:
    """One member of a sweep: its index in the grid's product order and its values."""

    index: int
    contact_angle: float
    phi0: float
    seed: int
    friction: float
    shear_modulus: float

    @property
    def name(self) -> str:
        """The member's group name in the sweep file (unique: it starts with the index)."""
        return (f"m{self.index:04d}_theta{self.contact_angle:g}_phi{self.phi0:.2f}_seed{self.seed}"
                f"_mu{self.friction:g}_G{self.shear_modulus:g}")

    @property
    def packing_key(self) -> tuple:
        """Members with the same key share a packing (the packing's friction is the paper's
        0.3: friction enters only the final relaxation of :func:`jwet.grains.packing.pack`,
        and a sweep over μ compares materials on the same grains)."""
        return (round(self.phi0, 12), self.seed)

    @property
    def material_key(self) -> tuple:
        return (self.friction, self.shear_modulus)


@dataclass(frozen=True)
class SweepGrid:
    """A checked sweep grid (:func:`parse_grid`). ``scene`` is a :class:`jwet.scene.Scene`."""

    scene: object
    ca: float
    contact_angle: tuple
    phi0: tuple
    seed: tuple = (0,)
    friction: tuple = (0.3,)
    shear_modulus: tuple = (50e6,)
    batch_size: int = 4
    options: dict = field(default_factory=dict)

    def members(self) -> list[MemberSpec]:
        """Every member, in the product order of :data:`AXES` (θ slowest)."""
        prod = itertools.product(*(getattr(self, a) for a in AXES))
        return [MemberSpec(k, *vals) for k, vals in enumerate(prod)]

    @property
    def n_members(self) -> int:
        return math.prod(len(getattr(self, a)) for a in AXES)

    def to_dict(self) -> dict:
        """A plain mapping that :func:`grid_from_dict` reads back (stored in the sweep file)."""
        return {"sweep": {"scene": self.scene.to_dict(), "ca": self.ca, "batch_size": self.batch_size},
                "grid": {a: list(getattr(self, a)) for a in AXES}, "options": dict(self.options)}

    def same_runs(self, other: "SweepGrid") -> bool:
        """True when ``other`` asks for the same member runs (batch size aside: a resume may
        change it only if the batches stay the same, which :mod:`jwet.sweep.run` checks)."""
        a, b = self.to_dict(), other.to_dict()
        a["sweep"].pop("batch_size"), b["sweep"].pop("batch_size")
        return a == b


def _where(source):
    return f" (in {source})" if source else ""


def _axis(name: str, value, source) -> tuple:
    if not isinstance(value, list):
        value = [value]
    if not value:
        raise InputError(f"grid.{name} is an empty list{_where(source)}: give at least one value")
    out = []
    for v in value:
        if name == "seed":
            check_int(f"grid.seed", v, 0, None, source=source)
            out.append(int(v))
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"grid.{name} = {v!r}{_where(source)}: expected a number or a list of numbers")
        v = float(v)
        if name == "contact_angle":
            check_range("grid.contact_angle", v, 0.0, 180.0, lo_open=True, hi_open=True, unit="deg", source=source)
        elif name == "phi0":
            from jwet.scene import check_phi0

            check_phi0(v, source=source, warn=True)
        else:
            lo, hi, lo_open, hi_open, unit = next(r[1:] for r in MATERIAL_RANGES if r[0] == name)
            check_range(f"grid.{name}", v, lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, source=source)
        out.append(v)
    if len(set(out)) != len(out):
        raise InputError(f"grid.{name} = {value!r}{_where(source)} repeats a value: each member would run twice")
    return tuple(out)


def _option(name: str, value, source):
    kind = OPTION_KINDS.get(name)
    if kind is None:
        raise InputError(f"unknown option {name!r}{_where(source)}; known options are {sorted(OPTION_KINDS)}")
    if kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"options.{name} = {value!r}{_where(source)}: expected true or false")
        return value
    if kind.startswith("int"):
        check_int(f"options.{name}", value, int(kind[-1]), None, source=source)
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"options.{name} = {value!r}{_where(source)}: expected a number")
    check_range(f"options.{name}", value, 0.0, None, lo_open=True, source=source)
    return float(value)


def grid_from_dict(doc: dict, source: str | None = None) -> SweepGrid:
    """A :class:`SweepGrid` from the tables of a grid file (module docstring), checked."""
    from jwet.scene import scene_by_name, scene_from_dict

    if not isinstance(doc, dict):
        raise InputError(f"a sweep grid{_where(source)} must be a TOML document of tables")
    unknown = set(doc) - {"sweep", "grid", "options"}
    if unknown:
        raise InputError(f"unknown table(s) {sorted(unknown)}{_where(source)}; a grid file has [sweep], [grid], "
                         "[options]")
    for t in ("sweep", "grid", "options"):
        if not isinstance(doc.get(t, {}), dict):
            raise InputError(f"{t}{_where(source)} must be a table ([{t}])")
    sw, gr, op = doc.get("sweep", {}), doc.get("grid", {}), doc.get("options", {})
    bad = set(sw) - set(_SWEEP_KEYS)
    if bad:
        raise InputError(f"unknown key(s) {sorted(bad)} in [sweep]{_where(source)}; known keys are {list(_SWEEP_KEYS)}")
    bad = set(gr) - set(AXES)
    if bad:
        raise InputError(f"unknown key(s) {sorted(bad)} in [grid]{_where(source)}; known axes are {list(AXES)}")
    scene = sw.get("scene", "tiny")
    if isinstance(scene, str):
        try:
            scene = scene_by_name(scene)
        except InputError as err:
            raise InputError(f"sweep.scene: {err}{_where(source)}") from None
    elif isinstance(scene, dict):
        scene = scene_from_dict(scene, source=source)
    else:
        raise InputError(f"sweep.scene = {scene!r}{_where(source)}: expected a scene name or a table")
    ca = sw.get("ca", 0.5)
    if isinstance(ca, bool) or not isinstance(ca, (int, float)):
        raise InputError(f"sweep.ca = {ca!r}{_where(source)}: expected a number")
    check_range("sweep.ca", ca, 0.0, None, lo_open=True, source=source)
    batch = sw.get("batch_size", 4)
    check_int("sweep.batch_size", batch, 1, None, source=source)
    axes = {}
    for a in AXES:
        if a not in gr and _AXIS_DEFAULTS[a] is None:
            raise InputError(f"[grid] lacks {a}{_where(source)}: give a value or a list of values")
        axes[a] = _axis(a, gr.get(a, _AXIS_DEFAULTS[a]), source)
    options = {k: _option(k, v, source) for k, v in op.items()}
    return SweepGrid(scene=scene, ca=float(ca), batch_size=int(batch), options=options, **axes)


def load_grid(path: str | Path) -> SweepGrid:
    """Read and check a grid file (TOML). Missing, unreadable or malformed files and bad
    values raise :class:`jwet.validate.InputError` with one line."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"grid file {str(p)!r} is a folder, not a TOML file")
    doc = read_toml(p, "grid file")
    return grid_from_dict(doc, source=str(p))

"""Checks of user-facing values at the boundary (CLI, TOML, constructors, files).

Every check raises :class:`InputError` with one line that names the value, the allowed
range and where the value came from, before any heavy import or compilation. Values that
are JAX tracers (a constructor called inside ``jit``/``vmap``/``grad``) are not checked:
their values are not known there, and the concrete values were checked where they entered.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from pathlib import Path

import numpy as np


#: (field, lo, hi, lo open, hi open, unit) of :class:`jwet.params.GrainMaterial`. ν up to
#: 0.5 (the paper's quasi-incompressible grains; E* and G* stay finite there); Cundall
#: damping α in [0, 1); friction μ ≥ 0.
MATERIAL_RANGES = (("shear_modulus", 0.0, None, True, False, "Pa"),
                   ("poisson_ratio", 0.0, 0.5, False, False, ""),
                   ("friction", 0.0, None, False, False, ""),
                   ("density", 0.0, None, True, False, "kg/m^3"),
                   ("local_damping", 0.0, 1.0, False, True, ""))


class InputError(ValueError):
    """A user-facing value outside what jwet accepts. The message is one line."""


class OutsideCheckedRangeWarning(UserWarning):
    """A value jwet accepts but was not checked on (e.g. φ0 outside the paper's 0.68–0.84)."""


def _is_traced(value) -> bool:
    import sys

    jax = sys.modules.get("jax")        # no tracer exists before JAX is imported: do not import it
    if jax is None:
        return False
    try:
        return isinstance(value, jax.core.Tracer)
    except Exception:  # pragma: no cover
        return False


def is_checkable(value) -> bool:
    """True when ``value`` is concrete data a constructor should check: a Python or numpy
    number, a string or bool (refused by the checks), a numpy array or a concrete JAX
    array. False for tracers and for the placeholder objects JAX's pytree machinery
    passes to constructors (``None``, ``object()``)."""
    import sys

    if isinstance(value, (bool, int, float, str, np.ndarray, np.number)):
        return True
    jax = sys.modules.get("jax")
    return jax is not None and isinstance(value, jax.Array) and not _is_traced(value)


def _concrete(value):
    """``value`` as a float numpy array, or None when it is traced (not checkable)."""
    if _is_traced(value):
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def _where(source: str | None) -> str:
    return f" (from {source})" if source else ""


def check_number(name: str, value, *, source: str | None = None) -> None:
    """Refuse a value that is not a real number (or array of them): NaN, inf, a string."""
    if _is_traced(value):
        return
    if isinstance(value, bool):
        raise InputError(f"{name} = {value!r}{_where(source)}: expected a number, got a bool")
    arr = _concrete(value)
    if arr is None:
        raise InputError(f"{name} = {value!r}{_where(source)}: expected a number")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} = {value!r}{_where(source)}: must be a finite number")


def check_range(
    name: str,
    value,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    source: str | None = None,
) -> None:
    """Refuse ``value`` (scalar or array, every entry) outside [lo, hi].

    ``lo_open``/``hi_open`` make that end exclusive. ``None`` leaves that side unbounded.
    NaN and inf are refused first (:func:`check_number`).
    """
    if _is_traced(value):
        return
    check_number(name, value, source=source)
    arr = np.asarray(value, dtype=float)
    bad = np.zeros(arr.shape, dtype=bool)
    if lo is not None:
        bad |= (arr <= lo) if lo_open else (arr < lo)
    if hi is not None:
        bad |= (arr >= hi) if hi_open else (arr > hi)
    if np.any(bad):
        u = f" {unit}" if unit else ""
        left = "(" if lo_open or lo is None else "["      # an unbounded side: inf is refused too
        right = ")" if hi_open or hi is None else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        shown = value if arr.ndim == 0 else arr[bad].ravel()[0]
        raise InputError(
            f"{name} = {float(shown):g}{u}{_where(source)} is outside the allowed range "
            f"{left}{lo_s}, {hi_s}{right}{u}"
        )


def warn_outside(
    name: str, value, lo: float, hi: float, *, why: str, source: str | None = None
) -> bool:
    """Warn (once per call) when ``value`` is outside [lo, hi], the range jwet was checked on.

    Returns True when it warned. ``why`` says what the range is (e.g. "the paper's φ0 range").
    """
    arr = _concrete(value)
    if arr is None or not np.all(np.isfinite(arr)):
        return False
    if np.any(arr < lo) or np.any(arr > hi):
        shown = float(arr.ravel()[np.argmax((arr < lo) | (arr > hi))])
        warnings.warn(
            f"{name} = {shown:g}{_where(source)} is outside {lo:g}–{hi:g}, {why}; "
            "results there are unchecked",
            OutsideCheckedRangeWarning,
            stacklevel=3,
        )
        return True
    return False


def check_int(name: str, value, lo: int | None = None, hi: int | None = None, *,
              source: str | None = None) -> None:
    """Refuse a value that is not an integer in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            value = int(value)
        else:
            raise InputError(f"{name} = {value!r}{_where(source)}: expected an integer")
    check_range(name, value, lo, hi, source=source)


def read_toml(path, what: str) -> dict:
    """The TOML document at ``path``; a missing, unreadable or malformed file raises
    :class:`InputError` with one line naming ``what`` it was meant to be (e.g. "scene file")."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{what} {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{what} {str(p)!r} cannot be read: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{what} {str(p)!r} is not valid TOML: {err}") from None

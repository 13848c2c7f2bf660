"""Error codes: int32 bit fields in the state of every layer, read by the host.

Every layer keeps its error bits as an :class:`enum.IntFlag` in its state (the flow:
:class:`jwet.flow.status.FlowError`, the grains: :class:`jwet.grains.state.GrainError`,
the coupled run: :class:`jwet.coupling.state.CouplingError`). Inside compiled code
(``jit``, ``vmap``, ``lax`` loops) nothing can raise: a failure sets its bit and the run
stops (a batch member freezes alone). The host drivers read the bits between compiled
chunks and, with ``throw=True``, raise with :func:`failure_line` (the spirit of diffrax's
``throw=`` and equinox's ``error_if``, whose checks also happen where the host sees the
value, not per member inside a ``vmap``).
"""

from __future__ import annotations

import enum


def describe_bits(code: int, names: dict) -> str:
    """'ok' for 0, else the names of the bits set in ``code``, joined by '; '."""
    code = int(code)
    if code == 0:
        return "ok"
    return "; ".join(name for bit, name in names.items() if code & bit)


def flag_names(code: int, flag: type[enum.IntFlag]) -> str:
    """The member names of the bits of ``flag`` set in ``code``, 'A|B' ('0' for none);
    a bit that ``flag`` does not define is written as its value."""
    code = int(code)
    known = [m for m in flag if m.value and (m.value & (m.value - 1)) == 0 and code & m.value]
    rest = code & ~sum(m.value for m in known)
    parts = [m.name for m in known] + ([str(rest)] if rest else [])
    return "|".join(parts) if parts else "0"


def failure_line(layer: str, code: int, flag: type[enum.IntFlag], names: dict, where: str = "") -> str:
    """One line for a failed run of ``layer``: its error bits by name and in words.

    ``failure_line("two-phase flow", 3, FlowError, ERROR_NAMES, "at t = 1 s")`` →
    ``"two-phase flow failed at t = 1 s: error bits 3 (SINGULAR|TRAPPED_FRONT): singular …; every …"``.
    """
    where = f" {where}" if where else ""
    return f"{layer} failed{where}: error bits {int(code)} ({flag_names(code, flag)}): {describe_bits(code, names)}"

"""One status vocabulary for the flow layer: why a run stopped (IntEnum) and its error bits.

Every loop of :mod:`jwet.flow` (the quasi-static invasion, the moving-capacitor dynamics)
reports its state with these values, so a status read on the host means the same thing
whichever loop produced it. A status other than RUNNING is final: no step turns it back.
"""

from __future__ import annotations

import enum


class FlowStatus(enum.IntEnum):
    """Why a run stopped (int32 in the states)."""

    RUNNING = 0
    BREAKTHROUGH = 1      #: an outlet pore was invaded
    FAILED = 2            #: the dynamics cannot go on (error bits say why)
    MAX_STEPS = 3         #: the step cap was reached
    NO_FRONT = 4          #: quasi-static invasion: no front pore left before breakthrough


STATUS_NAMES = {FlowStatus.RUNNING: "running", FlowStatus.BREAKTHROUGH: "breakthrough",
                FlowStatus.FAILED: "failed", FlowStatus.MAX_STEPS: "step cap reached",
                FlowStatus.NO_FRONT: "no front pore left"}


class FlowError(enum.IntFlag):
    """Error bits (int32) of the moving-capacitor state (:mod:`jwet.flow.interface`)."""

    SINGULAR = 1          #: the inlet is not connected to the rim: Q has nowhere to go
    TRAPPED_FRONT = 2     #: every front pore is trapped: the invasion cannot go on
    SOLVE = 4             #: a pressure solve failed (not converged, non-finite, bad factorisation)
    EVENT_SEARCH = 8      #: no breakpoint found (no front pore advances, or the root search failed)
    EVENT_LOG = 16        #: the event log overflowed (raise ``event_capacity``)


# Plain int aliases of the moving-capacitor dynamics (jwet.flow.interface re-exports them).
RUNNING, BREAKTHROUGH, FAILED, MAX_STEPS = (int(FlowStatus.RUNNING), int(FlowStatus.BREAKTHROUGH),
                                            int(FlowStatus.FAILED), int(FlowStatus.MAX_STEPS))
ERR_SINGULAR = int(FlowError.SINGULAR)
ERR_TRAPPED_FRONT = int(FlowError.TRAPPED_FRONT)
ERR_SOLVE = int(FlowError.SOLVE)
ERR_EVENT_SEARCH = int(FlowError.EVENT_SEARCH)
ERR_EVENT_LOG = int(FlowError.EVENT_LOG)

#: One line per error bit of the dynamics' state.
ERROR_NAMES = {
    ERR_SINGULAR: "singular pressure system: the inlet is not connected to the rim",
    ERR_TRAPPED_FRONT: "every front pore is trapped: no path for the invading fluid",
    ERR_SOLVE: "a pressure solve failed (not converged or non-finite)",
    ERR_EVENT_SEARCH: "no next event found (no front pore advances)",
    ERR_EVENT_LOG: "event log overflow",
}


def describe_error(code: int) -> str:
    """Human-readable list of the bits set in a flow error code ('ok' for 0)."""
    from jwet.errors import describe_bits

    return describe_bits(code, ERROR_NAMES)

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

"""Status and error vocabulary shared outside the flow layer, and the command's exit codes.

Every layer keeps its error *bits* as an :class:`enum.IntFlag` (several can be set at once)
and the reason a run ended as an :class:`enum.IntEnum` (exactly one). A status other than
``RUNNING`` is final: once a run has stopped it never goes back (:func:`settle`).
"""

from __future__ import annotations

import enum


class RunStatus(enum.IntEnum):
    """Why a coupled run (:func:`jwet.coupling.simulate.simulate`) ended.

    ``SimulationResult.status`` holds one; the reason (which layer failed, and how) is in
    ``SimulationResult.reason``. For code written when the status was a string, a member
    also compares equal to its :attr:`label` (``status == "breakthrough"``).
    """

    RUNNING = 0
    BREAKTHROUGH = 1      #: the invading fluid reached the rim
    STEP_CAP = 2          #: max_coupling_steps reached (what the caller asked for)
    STOPPED = 3           #: stopped from outside (stop() returned True: SIGINT, SIGTERM)
    FAILED = 4            #: a layer failed (flow, grains, network); see the reason

    @property
    def label(self) -> str:
        return _LABELS[self]

    @property
    def finished(self) -> bool:
        return self is not RunStatus.RUNNING

    def __str__(self) -> str:
        return self.label

    def __eq__(self, other):
        if isinstance(other, str):
            return other == self.label or (self is RunStatus.FAILED and other.startswith("failed"))
        return int.__eq__(self, other)

    def __ne__(self, other):
        return not self.__eq__(other)

    __hash__ = int.__hash__


_LABELS = {RunStatus.RUNNING: "running", RunStatus.BREAKTHROUGH: "breakthrough",
           RunStatus.STEP_CAP: "coupling-step cap reached", RunStatus.STOPPED: "stopped",
           RunStatus.FAILED: "failed"}


def settle(current: RunStatus, new: RunStatus) -> RunStatus:
    """The status after ``new`` is reported: a finished status never goes back."""
    return current if current.finished else RunStatus(new)


class ExitCode(enum.IntEnum):
    """Exit codes of the ``jwet`` command (documented in README.md and ``jwet --help``)."""

    OK = 0            #: done: breakthrough, the step cap asked for, or a file written
    FAILED = 2        #: refused input (a one-line message) or a run that failed (record written)
    STOPPED = 3       #: stopped by SIGINT/SIGTERM: the record of the completed steps is written
    ABORTED = 130     #: a second signal: ended at once, nothing more written


def exit_code(status: RunStatus) -> ExitCode:
    """The exit code of ``jwet run`` for a run that ended with ``status``."""
    if status in (RunStatus.BREAKTHROUGH, RunStatus.STEP_CAP):
        return ExitCode.OK
    if status is RunStatus.STOPPED:
        return ExitCode.STOPPED
    return ExitCode.FAILED

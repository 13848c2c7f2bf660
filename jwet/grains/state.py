"""Pytrees of the grain model: fixed grain properties, the dynamic state, error codes.

All are frozen dataclasses registered with JAX, so they pass through ``jit``, ``vmap``
and ``lax`` loops; static sizes (N, neighbour capacity) are array shapes, fixed when the
state is created.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import jax
import numpy as np
from jax_md import partition

from jwet.errors import describe_bits


class GrainError(enum.IntFlag):
    """Bits of ``GrainState.error``; the host checks them between jitted chunks."""

    NONE = 0
    #: a neighbour-list rebuild found more neighbours than the capacity: the step was
    #: rejected (state left as before it) and the list must be re-allocated on the host.
    NEIGHBOR_OVERFLOW = 1
    #: a position, velocity or force became NaN or infinite.
    NONFINITE = 2
    #: the stiffest contact's frequency ω satisfies ω Δt > 2, beyond the stability limit
    #: of velocity Verlet: the time step is too large for the loads applied.
    UNSTABLE_TIMESTEP = 4
    #: some overlap exceeds half the smaller radius: the contact law is meaningless there.
    EXCESSIVE_OVERLAP = 8

    @staticmethod
    def describe(code: int) -> str:
        return "no error" if int(code) == 0 else describe_bits(code, _GRAIN_ERROR_NAMES)


_GRAIN_ERROR_NAMES = {
    GrainError.NEIGHBOR_OVERFLOW: "neighbour list overflow (re-allocate the list)",
    GrainError.NONFINITE: "non-finite positions, velocities or forces",
    GrainError.UNSTABLE_TIMESTEP: "time step beyond the stability limit of the stiffest contact (ω Δt > 2)",
    GrainError.EXCESSIVE_OVERLAP: "an overlap exceeds half a grain radius",
}


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Grains:
    """Fixed properties of the (padded) grain population.

    Attributes:
      radius: (N,) [m]; parked (inactive) grains have a tiny positive radius.
      active: (N,) bool; False for padding grains parked outside the cell.
    Mass and moment of inertia are those of beads (spheres), see :func:`bead_mass`.
    """

    radius: jax.Array
    active: jax.Array


def bead_mass(radius, density):
    """m = ρ (4/3) π R³: the grains are beads in the Hele-Shaw gap (docs/model.md, 'Mass')."""
    return density * (4.0 / 3.0) * math.pi * radius**3


def bead_inertia(radius, density):
    """I = (2/5) m R² of a solid sphere."""
    return 0.4 * bead_mass(radius, density) * radius**2


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class GrainState:
    """Dynamic state of the grains (SI units).

    Attributes:
      position: (N, 2) centres, origin at the cell centre [m].
      velocity: (N, 2) [m/s].
      spin: (N,) angular velocity about z [rad/s].
      angle: (N,) rotation angle about z [rad] (for pictures and rolling analysis).
      force: (N, 2) damped total force of the last evaluation (drives the next half kick).
      torque: (N,) damped total torque of the last evaluation.
      pair_history: (N, M) tangential contact force per neighbour slot [N].
      wall_history: (N, 2) tangential force on each grain from the inner/outer wall [N].
      neighbors: jax-md Dense neighbour list (row capacity M).
      unbalanced_ratio: mean |unbalanced force| / mean |contact force| at the last step.
      error: int32 bit set of :class:`GrainError`.
      step: number of steps taken.
    """

    position: jax.Array
    velocity: jax.Array
    spin: jax.Array
    angle: jax.Array
    force: jax.Array
    torque: jax.Array
    pair_history: jax.Array
    wall_history: jax.Array
    neighbors: partition.NeighborList
    unbalanced_ratio: jax.Array
    error: jax.Array
    step: jax.Array

    def replace(self, **changes) -> "GrainState":
        return dataclasses.replace(self, **changes)


def check_error(code, where: str = "") -> None:
    """Raise a readable error for a non-zero code other than a recoverable overflow."""
    code = int(np.asarray(code))
    fatal = code & ~int(GrainError.NEIGHBOR_OVERFLOW)
    if fatal:
        prefix = f"{where}: " if where else ""
        raise FloatingPointError(f"{prefix}grain dynamics failed: {GrainError.describe(fatal)}")

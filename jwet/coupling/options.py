"""Options and the error of a coupled run (docs/coupling.md, "The staggered quasi-static scheme")."""

from __future__ import annotations

from dataclasses import dataclass, field

from jwet.flow import interface as fi


class SimulationError(RuntimeError):
    """The coupled run cannot go on (the message says which layer failed and why)."""


@dataclass(frozen=True)
class CouplingOptions:
    """Static options of the staggered scheme.

    Attributes:
      invasions_per_step: pores invaded per flow advance before the grains relax.
      max_flow_steps: breakpoints allowed in one flow advance.
      mobility: how the grains advance between flow advances. ``"quasistatic"`` (default):
        Cundall-damped relaxation to ``relax_tolerance`` or ``max_relax_steps`` (no time).
        ``"drag"`` (opt-in, run on the host path; passes the tiny loose-pack steps where it
        used to fail, not yet measured on the small scene): overdamped beads with the
        two-plate lubrication drag of the defending fluid, integrated over the flow time of
        the advance (:mod:`jwet.grains.mobility`); ``max_relax_steps`` then counts Newton
        iterations of all sub-steps.
      mobility_substeps: least backward-Euler sub-steps per flow advance (``"drag"``; more
        are taken where a grain would drift over 0.1 R_min per sub-step under its load).
      relax_tolerance: residual (``"drag"``) or unbalanced-force (``"quasistatic"``) ratio
        that ends a relaxation.
      max_relax_steps: iterations (DEM steps) allowed per relaxation: with ``"drag"`` a guard,
        whose hits are counted (``Coupled.capped_relaxations``) and warned about.
      relax_chunk: DEM steps per jitted chunk.
      frozen: grains held fixed (the rigid flow model).
      time_step: DEM time step [s]; None: 0.2 T_R of the smallest grain (of all members
        in a padded batch, which share one step).
      measure_every: coupling steps between measures (τ_max, P, Z, φ) and snapshots.
      max_coupling_steps: cap on coupling steps.
      flow: :class:`~jwet.flow.interface.FlowOptions`.
    """

    invasions_per_step: int = 1
    max_flow_steps: int = 128
    mobility: str = "quasistatic"
    mobility_substeps: int = 1
    relax_tolerance: float = 1e-3
    max_relax_steps: int = 4000
    relax_chunk: int = 1000
    frozen: bool = False
    time_step: float | None = None
    measure_every: int = 5
    max_coupling_steps: int = 20_000
    flow: fi.FlowOptions = field(default_factory=fi.FlowOptions)

    def __post_init__(self):
        from jwet.validate import InputError, check_int, check_range

        src = "CouplingOptions"
        check_int("invasions_per_step", self.invasions_per_step, 1, source=src)
        check_int("max_flow_steps", self.max_flow_steps, 1, source=src)
        check_int("mobility_substeps", self.mobility_substeps, 1, source=src)
        check_int("max_relax_steps", self.max_relax_steps, 0, source=src)
        check_int("relax_chunk", self.relax_chunk, 1, source=src)
        check_int("measure_every", self.measure_every, 1, source=src)
        check_range("relax_tolerance", self.relax_tolerance, 0.0, None, lo_open=True, source=src)
        if self.time_step is not None:
            check_range("time_step", self.time_step, 0.0, None, lo_open=True, unit="s", source=src)
        try:
            check_int("max_coupling_steps", self.max_coupling_steps, 1, source=src)
        except InputError as err:
            raise InputError(f"{err} (a run of no step has nothing to record)") from None
        if self.mobility not in ("drag", "quasistatic"):
            raise InputError(f"mobility = {self.mobility!r} (from {src}): must be 'drag' or 'quasistatic'")


#: Re-triangulations allowed within one coupling step (grains that travel far in one relaxation).
MAX_REBUILDS_PER_STEP = 32

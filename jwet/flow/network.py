"""What the moving-capacitor dynamics needs of a network (:class:`FlowNetwork`) and its static
options (:class:`FlowOptions`); docs/interface.md, docs/model.md §R5."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax

from jwet.flow import pressure as ps
from jwet.flow.quasistatic import InvasionNetwork


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class FlowNetwork:
    """What the dynamics needs of a network (padded arrays; P pores, T throats).

    Attributes:
      invasion: the :class:`~jwet.flow.quasistatic.InvasionNetwork` (pore triangles,
        neighbours, throats, inlet/outlet flags).
      transmissivity: (T,) k = g η [m³], the throat conductance per unit fluidity.
      pore_volume: (P,) V [m³] (> 0 on real pores).
      pore_coords: (P, 2) pore centres [m] (for pictures and measures).
      inscribed_radius: (P,) r_ins [m] of each pore.
      pore_volume_rate: (P,) dV/dt [m³/s] where grains move the pore walls (0 on a rigid
        pack): a source −dV/dt at the pore's node; the invaded pores' share is drawn from
        the injected fluid (the growing cavity consumes it).
    """

    invasion: InvasionNetwork
    transmissivity: jax.Array
    pore_volume: jax.Array
    pore_coords: jax.Array
    inscribed_radius: jax.Array
    pore_volume_rate: jax.Array

    @property
    def n_pores(self) -> int:
        return self.invasion.n_pores

    @property
    def n_throats(self) -> int:
        return self.invasion.throat_conns.shape[0]


@dataclass(frozen=True)
class FlowOptions:
    """Static options of the dynamics (hashable; a static argument of jit).

    Attributes:
      events: "all" (burst, touch, overlap) or "burst".
      min_capacitor_fraction, max_capacitor_fraction: the clip of v_c as fractions of V.
      event_tol: breakpoints within this fraction of a pore volume fire together.
      max_step_fraction: a step advances no front pore by more than this fraction of its
        volume (1: pure event stepping; smaller values resolve the charging in time).
      max_root_iter: evaluations (pressure solves) allowed in one breakpoint search.
      max_pin_iter: active-set passes of the pinning rule per evaluation.
      solver: the CG options of :mod:`jwet.flow.pressure`.
      coarse_grid: n, the cells per side of the two-level preconditioner's aggregates (an
        n × n grid over the network, each meniscus node in its pore's cell); 0: Jacobi
        only; −1 (default): :func:`coarse_grid_for` the network's pore capacity.
      scheme: "implicit" (backward-Euler capacitors, the default) or "explicit" (the
        capacitor jump frozen at v^n: for the stability comparison only).
    """

    events: str = "all"
    min_capacitor_fraction: float = 0.05
    max_capacitor_fraction: float = 0.5
    event_tol: float = 1e-7
    max_step_fraction: float = 1.0
    max_root_iter: int = 60
    max_pin_iter: int = 4
    # max_degree 5: a pore has 3 neighbour throats, at most one port throat and its
    # capacitor link; a meniscus node at most 4 meniscus throats and the link
    solver: ps.SolverOptions = field(default_factory=lambda: ps.SolverOptions(rtol=1e-13, max_degree=5))
    scheme: str = "implicit"
    coarse_grid: int = -1

    def __post_init__(self):
        if self.events not in ("all", "burst"):
            raise ValueError("events must be 'all' or 'burst'")
        if self.scheme not in ("implicit", "explicit"):
            raise ValueError("scheme must be 'implicit' or 'explicit'")
        if not 0 < self.min_capacitor_fraction <= self.max_capacitor_fraction < 1:
            raise ValueError("need 0 < min_capacitor_fraction <= max_capacitor_fraction < 1")
        if not 0 < self.max_step_fraction <= 1:
            raise ValueError("max_step_fraction must lie in (0, 1]")
        if self.coarse_grid < -1:
            raise ValueError("coarse_grid must be >= 0, or -1 (automatic)")

"""Disordered polydisperse packings of disks in the annulus at a prescribed φ0.

Protocol (docs/model.md §2, “Packings at φ0”: radius expansion from a dilute random placement, with damping,
then exact rescaling):

1. N = round(φ0 A_cell / E[π R²]) diameters are drawn from the scene's truncated normal
   law; all are rescaled by one factor so that Σ π R_i² = φ0 A_cell exactly (the mean
   diameter moves by ~cv/√N, a fraction of a percent).
2. The grains, shrunk by a common factor s0 to packing fraction ``phi_start``, are placed
   by random sequential addition (no overlap, largest first) in the annulus.
3. The radii grow back in stages of Δφ (``phi_step``); after each stage the frictionless
   grains relax by FIRE (:mod:`jwet.grains.minimize`) to a loose tolerance.
4. At full size they relax by FIRE to ``tolerance``, then once more with the real friction
   and Cundall damping (the quasi-static solver); velocities are zeroed (at rest).

Frictionless growth reaches the dense end of the paper's range (0.84, the random close
packing of these disks) with small overlaps; the loose end (0.68) is unjammed, few grains
touch, as in the paper. φ0 is exact by construction: the final radii are the rescaled
ones, and φ0 = Σ π R² / A_cell. A φ0 that the protocol cannot reach (outside (0, 0.9069),
or only with overlaps beyond ``max_overlap`` of a radius) raises :class:`PackingError`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import jax.numpy as jnp
import numpy as np

from jwet.config import require_x64
from jwet.grains import dynamics as dyn
from jwet.grains.minimize import fire_relax
from jwet.grains.state import Grains
from jwet.params import GrainMaterial
from jwet.scene import Scene, check_phi0
from jwet.validate import check_int


class PackingError(ValueError):
    """A packing at the requested φ0 cannot be made."""


@dataclass(frozen=True)
class Packing:
    """A packing: grain centres and radii in the scene, at rest.

    Attributes:
      positions: (N, 2) grain centres [m], origin at the cell centre.
      radii: (N,) [m].
      scene: the cell.
      phi0: the packing fraction Σ π R² / A_cell (exact).
      seed: the random seed that made it.
      info: generation diagnostics (steps, final unbalanced ratio, overlaps, seconds).
    """

    positions: np.ndarray
    radii: np.ndarray
    scene: Scene
    phi0: float
    seed: int = 0
    info: dict = field(default_factory=dict)

    @property
    def n_grains(self) -> int:
        return int(self.radii.shape[0])

    @property
    def packing_fraction(self) -> float:
        return float(np.sum(math.pi * self.radii**2) / self.scene.cell_area)

    def grains(self) -> Grains:
        return Grains(radius=jnp.asarray(self.radii), active=jnp.ones(self.n_grains, bool))


def draw_radii(scene: Scene, phi0: float, rng: np.random.Generator) -> np.ndarray:
    """Radii from the scene's truncated normal diameter law, rescaled to φ0 exactly."""
    n = scene.grain_count(phi0)
    d = np.empty(0)
    while d.size < n:
        z = rng.standard_normal(2 * n)
        z = z[np.abs(z) <= scene.diameter_truncation]
        d = np.concatenate([d, scene.mean_diameter * (1.0 + scene.diameter_cv * z)])
    radii = 0.5 * d[:n]
    radii *= math.sqrt(phi0 * scene.cell_area / np.sum(math.pi * radii**2))
    return radii


def random_sequential_addition(radii: np.ndarray, inner: float, outer: float, rng: np.random.Generator,
                               max_tries: int = 20_000) -> np.ndarray:
    """Non-overlapping random centres for disks of ``radii`` in the annulus, largest first."""
    order = np.argsort(-radii)
    cell = 2.0 * radii.max()
    grid: dict[tuple[int, int], list[int]] = {}
    pos = np.full((radii.size, 2), np.nan)
    for i in order:
        r = radii[i]
        lo, hi = (inner + r) ** 2, (outer - r) ** 2
        for _ in range(max_tries):
            rho = math.sqrt(lo + (hi - lo) * rng.random())
            ang = 2.0 * math.pi * rng.random()
            p = np.array([rho * math.cos(ang), rho * math.sin(ang)])
            key = (int(p[0] // cell), int(p[1] // cell))
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for j in grid.get((key[0] + dx, key[1] + dy), ()):
                        if (p[0] - pos[j, 0]) ** 2 + (p[1] - pos[j, 1]) ** 2 < (r + radii[j]) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[i] = p
                grid.setdefault(key, []).append(i)
                break
        else:
            raise PackingError(f"random sequential addition found no room for grain {i} after {max_tries} tries")
    return pos


def pack(scene: Scene, phi0: float, seed: int = 0, material: GrainMaterial | None = None, *,
         phi_start: float = 0.35, phi_step: float = 0.01, stage_tolerance: float = 1e-2,
         stage_steps: int = 4_000, tolerance: float = 1e-4, max_steps: int = 400_000,
         max_overlap: float = 0.10, progress: Callable[[str], None] | None = None) -> Packing:
    """A packing of ``scene`` at packing fraction ``phi0``, reproducible from ``seed``.

    ``seed`` must be a non-negative integer (an integral float such as 3.0 is taken as 3);
    anything else raises :class:`jwet.validate.InputError` before any work.

    Args:
      material: grain material (paper values by default); its friction is used in the
        final relaxation only (growth is frictionless).
      phi_start: packing fraction of the random placement (below RSA jamming, 0.547).
      phi_step: Δφ between growth stages.
      stage_tolerance, stage_steps: relaxation tolerance and step cap of a growth stage.
      tolerance, max_steps: final relaxation tolerance and step cap.
      max_overlap: largest overlap, as a fraction of the smaller radius, that the final
        packing may have; beyond it φ0 is declared unreachable (10 %: past that the
        small-strain Hertz law has no meaning; the paper's densest pack, 0.84, needs
        about 2.5 % on average and 6 % at most in the 'tiny' scene, less in larger ones,
        where the walls take a smaller share of the cell).
      progress: called with a short text after each stage.
    """
    require_x64()
    check_phi0(phi0)
    check_int("seed", seed, lo=0)          # numpy seeds are non-negative integers
    seed = int(seed)
    material = GrainMaterial() if material is None else material
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    radii = draw_radii(scene, phi0, rng)
    n = radii.size
    phi_start = min(phi_start, 0.9 * phi0)
    s = math.sqrt(phi_start / phi0)
    pos = random_sequential_addition(s * radii, scene.inner_radius, scene.outer_radius, rng)

    dem = dyn.make_dem(scene.inner_radius, scene.outer_radius, n, float(radii.max()), n_parked=0)
    frictionless = material.replace(friction=0.0, local_damping=0.0).as_arrays()
    active = jnp.ones(n, bool)
    grains = Grains(radius=jnp.asarray(s * radii), active=active)
    dt = dyn.default_time_step(Grains(jnp.asarray(radii), active), material)
    state = dyn.init_state(dem, pos, grains, frictionless)
    total_steps = 0
    phi = phi_start
    while phi < phi0:
        phi = min(phi + phi_step, phi0)
        grains = Grains(radius=jnp.asarray(math.sqrt(phi / phi0) * radii), active=active)
        state, res = fire_relax(dem, state, grains, frictionless, dt, tolerance=stage_tolerance,
                                max_steps=stage_steps)
        total_steps += res.steps
        if res.outcome == dyn.RelaxOutcome.FAILED:
            raise PackingError(f"growth to phi = {phi:.3f} failed: {res.message}")
        if progress:
            progress(f"phi {phi:.3f}: {res.message}")
    grains = Grains(radius=jnp.asarray(radii), active=active)

    def report(stage):
        if progress is None:
            return None
        return lambda steps, ratio: progress(f"{stage}: {steps} steps, unbalanced-force ratio {ratio:.3g}")

    state, res = fire_relax(dem, state, grains, frictionless, dt, tolerance=tolerance, max_steps=max_steps,
                            progress=report("frictionless relaxation (FIRE)"))
    total_steps += res.steps
    if res.outcome != dyn.RelaxOutcome.CONVERGED:
        raise PackingError(f"phi0 = {phi0}: the frictionless packing did not settle ({res.message})")
    mat = material.as_arrays()
    state = state.replace(velocity=jnp.zeros_like(state.velocity), spin=jnp.zeros_like(state.spin))
    state, res_f = dyn.relax(dem, state, grains, mat, dt, tolerance=tolerance, max_steps=max_steps,
                             progress=report("frictional relaxation"))
    total_steps += res_f.steps
    if res_f.outcome != dyn.RelaxOutcome.CONVERGED:
        raise PackingError(f"phi0 = {phi0}: the frictional packing did not settle ({res_f.message})")

    _, _, pairs, walls = dyn.contacts_now(dem, state, grains, mat)
    idx = np.asarray(state.neighbors.idx)
    rj = radii[np.minimum(idx, n - 1)]
    rel_pair = np.asarray(pairs["overlap"]) / np.minimum(radii[:, None], rj)
    rel_wall = np.asarray(walls["overlap"]) / radii[:, None]
    worst = float(max(rel_pair.max(initial=0.0), rel_wall.max(initial=0.0)))
    if worst > max_overlap:
        raise PackingError(
            f"phi0 = {phi0} cannot be reached by this protocol without overlaps of {100 * worst:.1f} % of a "
            f"radius (limit {100 * max_overlap:.0f} %): it lies beyond the jamming density of these disks. "
            "The paper's range is 0.68 to 0.84.")
    info = dict(
        steps=int(total_steps), unbalanced_ratio=float(state.unbalanced_ratio), max_overlap_over_radius=worst,
        mean_overlap_over_radius=float(rel_pair[np.asarray(pairs["in_contact"])].mean())
        if np.asarray(pairs["in_contact"]).any() else 0.0,
        n_contacts=int(np.asarray(pairs["in_contact"]).sum() // 2 + np.asarray(walls["in_contact"]).sum()),
        seconds=time.perf_counter() - t0, time_step=float(dt), phi_start=float(phi_start), phi_step=float(phi_step),
    )
    return Packing(positions=np.asarray(state.position), radii=radii, scene=scene, phi0=float(phi0), seed=int(seed),
                   info=info)

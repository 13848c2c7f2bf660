"""The jamming point at zero load: a quasi-static isotropic compression of dry grains.

The paper: "At zero external load (P_inj = 0), our system jams at the random close packing
fraction φ_c ≈ φ_rcp ≈ 0.84." This module measures that point for the grains of a run,
with jwet's grain model (:mod:`jwet.grains.dynamics`), no fluid:

1. The radii are scaled by one common factor so that φ = Σ π R_i² / A_cell steps from the
   pack's φ to ``phi_stop`` by ``phi_step`` (isotropic compression by swelling at fixed
   walls — the protocol of O'Hern et al., PRE 68, 011306 (2003), in the annulus).
2. At each φ the grains relax: frictionless (μ = 0) by FIRE to an unbalanced-force ratio
   below ``tolerance`` (:mod:`jwet.grains.minimize`); frictional (μ > 0) by the quasi-static
   solver with Cundall damping (:func:`jwet.grains.dynamics.relax`), whose friction keeps
   the tangential springs (a history-dependent packing, as in the runs).
3. Measured: P = mean over the grains of tr σ (Love–Weber, :mod:`jwet.analysis.stress`),
   τ_max likewise, Z with the rattlers removed and Z over all grains
   (:mod:`jwet.analysis.contacts`), and φ both over the whole cell and in an interior
   annulus ``interior`` mean diameters away from each wall.

**Walls.** A wall contact is one constraint on the grain that touches it: it counts once
in that grain's contact number (a grain-grain contact counts for both grains), so
Z = (2 N_gg + N_w)/N over the non-rattlers. A grain resting on a wall is not a rattler
if its grain and wall contacts together reach the threshold. **Walls in φ.** The layer of
grains next to a flat or curved wall is ordered and leaves a void strip of ≈ (1 − π/4)·d/2
per unit wall length (disks touching a line), so the global φ of a small cell reads low:
in the tiny scene (walls 2π(R_in + R_out) = 18.8 mm long against an area of 18.8 mm²) the
strip costs ≈ 0.02–0.04 in φ. The interior φ (default: more than 1.5 d from both walls)
excludes those layers; it is the one to compare with bulk values (φ_rcp ≈ 0.84 for 2-D
polydisperse disks). The runs measure φ "outside the cavity" from one d beyond the cavity to
one d inside the rim (:func:`jwet.coupling.simulate.measures`), between the two.

**φ_c.** Below jamming the relaxed grains carry no load (P = 0 to round-off); above it P
rises as a power of φ − φ_c (Hertzian contacts: ψ ≈ 1.5, P ∝ δ^{3/2} with δ ∝ φ − φ_c), and
the rattler-free Z jumps from 0 to Z_c (4 for frictionless disks, between 3 and 4 with
friction). φ_c is bracketed by the last unloaded and the first loaded step (both P and
Z − Z_c leave zero there); the joint hinge fit P = A max(φ − φ_c, 0)^ψ
(:func:`jwet.analysis.jamming.hinge_fit`, background 0) is reported beside it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import jax.numpy as jnp
import numpy as np

from jwet.analysis import contacts as an_contacts
from jwet.analysis import stress as an_stress
from jwet.analysis.density import packing_fraction_window
from jwet.analysis.jamming import HingeFit, PowerLawFit, hinge_fit, power_law_fit
from jwet.grains import dynamics as dyn
from jwet.grains.minimize import fire_relax
from jwet.grains.state import Grains
from jwet.params import GrainMaterial
from jwet.validate import check_range


@dataclass(frozen=True)
class CompressionSeries:
    """A compression series (one row per φ step; SI units).

    Attributes:
      phi: Σ π R² / A_cell over the whole cell.
      phi_interior: φ in the annulus ``interior`` d from both walls.
      pressure, tau_max: means over the grains of tr σ and τ_max [Pa].
      z: mean contact number without rattlers (walls as one constraint each).
      z_all: over all grains.
      rattler_fraction: fraction of grains that are rattlers.
      unbalanced_ratio, steps, converged: the relaxation at each φ.
      friction: μ; min_contacts: the rattler threshold used.
    """

    phi: np.ndarray
    phi_interior: np.ndarray
    pressure: np.ndarray
    tau_max: np.ndarray
    z: np.ndarray
    z_all: np.ndarray
    rattler_fraction: np.ndarray
    unbalanced_ratio: np.ndarray
    steps: np.ndarray
    converged: np.ndarray
    friction: float
    min_contacts: int

    def as_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}


def _measure(dem, state, grains, material, scene, interior, min_contacts):
    _, _, pairs, walls = dyn.contacts_now(dem, state, grains, material)
    sigma = an_stress.grain_stress(pairs, walls, grains.radius, grains.active)
    p = float(an_stress.region_mean(an_stress.pressure(sigma), grains.active))
    tau = float(an_stress.region_mean(an_stress.max_shear_stress(sigma), grains.active))
    idx = state.neighbors.idx
    z = float(an_contacts.mean_contact_number(pairs, walls, idx, grains.active, exclude_rattlers=True,
                                              min_contacts=min_contacts))
    z_all = float(an_contacts.mean_contact_number(pairs, walls, idx, grains.active))
    ratt = float(jnp.mean(an_contacts.rattlers(pairs, walls, idx, grains.active, min_contacts)))
    d = scene.mean_diameter
    lo, hi = scene.inner_radius + interior * d, scene.outer_radius - interior * d
    phi_in = float(packing_fraction_window(state.position, grains.radius, lo, hi)) if hi > lo else math.nan
    return p, tau, z, z_all, ratt, phi_in


def compression_series(positions, radii, scene, *, friction: float = 0.0, phi_start: float | None = None,
                       phi_stop: float = 0.90, phi_step: float = 0.005, tolerance: float = 1e-5,
                       max_steps: int = 100_000, interior: float = 1.5, min_contacts: int | None = None,
                       material: GrainMaterial | None = None, phis=None, progress=None) -> CompressionSeries:
    """Compress the grains (``positions``, ``radii`` in ``scene``) by swelling (module docstring).

    Args:
      friction: μ of the compression (0: frictionless, FIRE; > 0: damped quasi-static).
      phi_start: first φ (default: the pack's own φ; must not exceed it by much, the grains
        are placed without overlap only at the pack's size).
      phi_stop, phi_step: last φ and the step.
      phis: an explicit increasing sequence of φ instead (e.g. coarse steps far below
        jamming, fine ones near it); ``phi_start``/``phi_step`` are then ignored.
      tolerance, max_steps: relaxation at each φ.
      interior: the interior φ window, in mean diameters from each wall.
      min_contacts: the rattler threshold (default d + 1 = 3 without friction, 2 with:
        a frictional disk can rest on two contacts).
    """
    check_range("friction", friction, 0.0, 10.0, source="compression_series")
    check_range("phi_step", phi_step, 1e-5, 0.05, source="compression_series")
    radii = np.asarray(radii, dtype=float)
    positions = np.asarray(positions, dtype=float)
    phi_pack = float(np.sum(np.pi * radii**2) / scene.cell_area)
    if phis is not None:
        phis = np.asarray(phis, dtype=float)
        if phis.ndim != 1 or phis.size < 2 or np.any(np.diff(phis) <= 0):
            raise ValueError("phis must be an increasing sequence of at least 2 packing fractions")
        phi_start, phi_stop = float(phis[0]), float(phis[-1])
    phi_start = phi_pack if phi_start is None else float(phi_start)
    check_range("phi_stop", phi_stop, phi_start, 0.9069, source="compression_series")
    if min_contacts is None:
        min_contacts = 3 if friction == 0.0 else 2
    base = GrainMaterial() if material is None else material
    if friction == 0.0:
        mat = base.replace(friction=0.0, local_damping=0.0).as_arrays()
    else:
        mat = base.replace(friction=float(friction)).as_arrays()
    n = radii.size
    scale = lambda phi: radii * math.sqrt(phi / phi_pack)  # noqa: E731
    dem = dyn.make_dem(scene.inner_radius, scene.outer_radius, n, float(scale(phi_stop).max()), n_parked=0)
    active = jnp.ones(n, bool)
    dt = dyn.default_time_step(Grains(jnp.asarray(scale(min(phi_start, phi_pack))), active), mat)
    if phis is None:
        phis = np.arange(phi_start, phi_stop + 0.5 * phi_step, phi_step)
    rows = []
    state = None
    for phi in phis:
        grains = Grains(radius=jnp.asarray(scale(phi)), active=active)
        if state is None:
            state = dyn.init_state(dem, positions, grains, mat)
        else:
            state = state.replace(velocity=jnp.zeros_like(state.velocity), spin=jnp.zeros_like(state.spin))
        if friction == 0.0:
            state, res = fire_relax(dem, state, grains, mat, dt, tolerance=tolerance, max_steps=max_steps)
        else:
            state, res = dyn.relax(dem, state, grains, mat, dt, tolerance=tolerance, max_steps=max_steps)
        if res.outcome == dyn.RelaxOutcome.FAILED:
            raise RuntimeError(f"compression at φ = {phi:.4f} failed: {res.message}")
        m = _measure(dem, state, grains, mat, scene, interior, min_contacts)
        rows.append((float(phi), m[5], m[0], m[1], m[2], m[3], m[4], float(res.unbalanced_ratio), int(res.steps),
                     res.outcome == dyn.RelaxOutcome.CONVERGED))
        if progress is not None:
            progress(rows[-1])
    cols = list(zip(*rows))
    return CompressionSeries(phi=np.array(cols[0]), phi_interior=np.array(cols[1]), pressure=np.array(cols[2]),
                             tau_max=np.array(cols[3]), z=np.array(cols[4]), z_all=np.array(cols[5]),
                             rattler_fraction=np.array(cols[6]), unbalanced_ratio=np.array(cols[7]),
                             steps=np.array(cols[8]), converged=np.array(cols[9]), friction=float(friction),
                             min_contacts=int(min_contacts))


@dataclass(frozen=True)
class ZeroLoadJamming:
    """The jamming point of a dry compression (:func:`jamming_point_from_compression`).

    Attributes:
      phi_c, phi_c_stderr: where P leaves zero: the midpoint between the last unloaded φ
        (P ≤ ``unloaded`` × max P) and the first loaded one, against the whole-cell φ, with
        the standard deviation of a uniform law over that bracket (width/√12).
      phi_c_interior, phi_c_interior_stderr: the same bracket in the interior φ.
      psi: P = A (φ − φ_c)^ψ over the loaded points (φ_c held, no background).
      z_c: the rattler-free Z of the first loaded state (the one closest to jamming).
      beta: Z − Z_c = A (φ − φ_c)^β over the loaded points (Z_c held); NaN if too few.
      hinge, hinge_interior: the joint fits of φ_c and ψ (:func:`hinge_fit`, background 0),
        a cross-check: they weigh the large pressures most, so rearrangements deep in the
        jammed state (P dropping between steps in a small pack) move them.
    """

    phi_c: float
    phi_c_stderr: float
    phi_c_interior: float
    phi_c_interior_stderr: float
    psi: float
    z_c: float
    beta: float
    hinge: HingeFit | None
    hinge_interior: HingeFit | None
    pressure_fit: PowerLawFit | None
    contact_fit: PowerLawFit | None

    def as_dict(self) -> dict:
        nan = math.nan
        return dict(phi_c=self.phi_c, phi_c_stderr=self.phi_c_stderr, phi_c_interior=self.phi_c_interior,
                    phi_c_interior_stderr=self.phi_c_interior_stderr, psi=self.psi, z_c=self.z_c, beta=self.beta,
                    phi_c_hinge=self.hinge.phi_c if self.hinge else nan,
                    psi_hinge=self.hinge.exponent if self.hinge else nan,
                    phi_c_interior_hinge=self.hinge_interior.phi_c if self.hinge_interior else nan)


def jamming_point_from_compression(series: CompressionSeries, *, unloaded: float = 1e-6,
                                   min_above: int = 4) -> ZeroLoadJamming:
    """φ_c where P leaves zero (and Z jumps), ψ, Z_c and β above it (see :class:`ZeroLoadJamming`)."""
    phi, p = np.asarray(series.phi), np.asarray(series.pressure)
    loaded = p > unloaded * max(float(p.max()), 1e-300)
    if not loaded.any() or loaded.all():
        raise ValueError("the compression never jams in its range (no unloaded-to-loaded step)")
    k = int(np.argmax(loaded))                    # first loaded state
    if loaded[:k].any() or k == 0:
        raise ValueError("no clean bracket: a loaded state precedes the first unloaded one")

    def bracket(x):
        return float(0.5 * (x[k - 1] + x[k])), float(abs(x[k] - x[k - 1]) / math.sqrt(12.0))

    pc, se = bracket(phi)
    pci, sei = bracket(np.asarray(series.phi_interior))
    above = np.arange(phi.size) >= k
    try:
        pf = power_law_fit(phi[above], p[above], pc, y_c=0.0)
    except ValueError:
        pf = None
    z_c = float(series.z[k])
    try:
        zf = power_law_fit(phi[above], series.z[above], pc, y_c=z_c, below="drop") if above.sum() > 3 else None
    except ValueError:
        zf = None
    hinges = []
    for x in (phi, np.asarray(series.phi_interior)):
        try:
            ok = np.isfinite(x)
            hinges.append(hinge_fit(x[ok], p[ok], y0=0.0, min_above=min_above))
        except ValueError:
            hinges.append(None)
    return ZeroLoadJamming(phi_c=pc, phi_c_stderr=se, phi_c_interior=pci, phi_c_interior_stderr=sei,
                           psi=pf.exponent if pf else math.nan, z_c=z_c, beta=zf.exponent if zf else math.nan,
                           hinge=hinges[0], hinge_interior=hinges[1], pressure_fit=pf, contact_fit=zf)

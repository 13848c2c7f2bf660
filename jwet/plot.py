"""Figures. Functions return a matplotlib Figure and save it when given a path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402


def _cell_axes(ax, scene, mm=1e3):
    """The two walls, equal axes in mm, limits just past the rim."""
    for r_wall in (scene.inner_radius, scene.outer_radius):
        ax.add_patch(Circle((0, 0), r_wall * mm, fill=False, color="0.3", linewidth=1.0))
    lim = scene.outer_radius * mm * 1.03
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")


def plot_packing(positions, radii, scene, *, values=None, label: str = "", title: str = "", path=None,
                 cmap: str = "viridis", vmin=None, vmax=None):
    """Grains as disks in the annulus, coloured by ``values`` (default: diameter in µm)."""
    positions = np.asarray(positions)
    radii = np.asarray(radii)
    if values is None:
        values, label = 2e6 * radii, label or "diameter [µm]"
    mm = 1e3
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=150)
    disks = [Circle((x * mm, y * mm), r * mm) for (x, y), r in zip(positions, radii)]
    coll = PatchCollection(disks, cmap=cmap, edgecolor="k", linewidth=0.2)
    coll.set_array(np.asarray(values))
    coll.set_clim(vmin, vmax)
    ax.add_collection(coll)
    _cell_axes(ax, scene)
    if title:
        ax.set_title(title, fontsize=10)
    fig.colorbar(coll, ax=ax, label=label, shrink=0.85)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def _save(fig, path):
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def plot_invasion_pattern(positions, radii, scene, pore_triangles, pore_state, *, invasion_time=None,
                          title: str = "", path=None):
    """The invaded pores (coloured by invasion time when given) and trapped pores (grey)
    under the grains (white disks): the pattern of a two-phase run.

    ``pore_triangles``: (P, 3, 2) vertex positions of each pore [m] (the network's
    ``invasion.centres``); ``pore_state``: (P,) states of :mod:`jwet.flow.trapping`.
    """
    from matplotlib.collections import PolyCollection

    mm = 1e3
    tri = np.asarray(pore_triangles) * mm
    state = np.asarray(pore_state)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=150)
    inv = state == 2
    if invasion_time is not None:
        t = np.asarray(invasion_time)[inv]
        coll = PolyCollection(tri[inv], cmap="plasma", edgecolor="none")
        coll.set_array(t)
        ax.add_collection(coll)
        fig.colorbar(coll, ax=ax, label="invasion time [s]", shrink=0.85)
    else:
        ax.add_collection(PolyCollection(tri[inv], facecolor="tab:blue", edgecolor="none"))
    ax.add_collection(PolyCollection(tri[state == 3], facecolor="0.6", edgecolor="none"))
    ax.add_collection(PolyCollection(tri[state == 1], facecolor="tab:cyan", edgecolor="none", alpha=0.6))
    disks = [Circle((x * mm, y * mm), r * mm) for (x, y), r in zip(np.asarray(positions), np.asarray(radii))]
    ax.add_collection(PatchCollection(disks, facecolor="white", edgecolor="k", linewidth=0.15))
    _cell_axes(ax, scene)
    ax.set_title(title or "invaded (colour: time), front (cyan), trapped (grey)", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_injection_pressure(series: dict, *, pressure_scale: float = 13e-3 / 300e-6, path=None, title: str = ""):
    """P*_inj = P_inj/(γ/d) against injected volume fraction or time, one line per run.

    ``series``: {label: (time [s], inlet pressure [Pa])}.
    """
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=150)
    for label, (t, p) in series.items():
        ax.plot(np.asarray(t), np.asarray(p) / pressure_scale, lw=0.8, label=label, drawstyle="steps-post")
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$P^*_{inj} = P_{inj}/(\gamma/d)$")
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_run_signals(result, *, pressure_scale: float = 13e-3 / 300e-6, phi0=None, path=None, title: str = ""):
    """The paper's Fig. 2 signals of a coupled run: P*_inj(t) and φ(t) (outside the cavity,
    and inside the interface), with the mean contact number Z(t)."""
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 6.4), dpi=150, sharex=True)
    ax = axes[0]
    ax.plot(result.flow_time, result.flow_inlet_pressure / pressure_scale, lw=0.6, color="tab:blue",
            drawstyle="steps-post", label="flow steps")
    ax.plot(result.time, result.inlet_pressure / pressure_scale, ".", ms=2, color="k", label="coupling steps")
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.set_ylabel(r"$P^*_{inj}$")
    ax.legend(fontsize=7)
    ax = axes[1]
    ax.plot(result.measure_time, result.phi_outside, "-o", ms=2, label="outside the cavity")
    ax.plot(result.measure_time, result.phi_invaded, "-s", ms=2, label="inside the interface")
    if phi0 is not None:
        ax.axhline(phi0, color="0.5", lw=0.5, ls="--", label=r"$\phi_0$")
    ax.set_ylabel(r"$\phi$")
    ax.legend(fontsize=7)
    ax = axes[2]
    ax.plot(result.measure_time, result.contact_number, "-o", ms=2, color="tab:green")
    ax.set_ylabel("Z")
    ax.set_xlabel("time [s]")
    if title:
        axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)

"""Figures. Functions return a matplotlib Figure and save it when given a path."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402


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
    for r_wall in (scene.inner_radius, scene.outer_radius):
        ax.add_patch(Circle((0, 0), r_wall * mm, fill=False, color="0.3", linewidth=1.0))
    lim = scene.outer_radius * mm * 1.03
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    if title:
        ax.set_title(title, fontsize=10)
    fig.colorbar(coll, ax=ax, label=label, shrink=0.85)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig

"""Pictures of a pore network over its grains (matplotlib; nothing here writes files)."""

from __future__ import annotations

import numpy as np

from jwet.network.conductance import default_floor_aperture
from jwet.network.triangulate import vertex_arrays


def plot_network(ax, topology, geometry, spec, positions, radii, *, show_triangles=True,
                 show_boundary_throats=True, cmap="viridis", floor_aperture=None):
    """Draw grains, walls, the triangulation and the throats of a network on ``ax``.

    Throats are segments between the two pore centres, coloured and sized by the
    hydraulic aperture max(w, w_floor) in units of d; inlet throats (to the port) are red,
    outlet throats (to the rim) orange. Pore centres are black dots. Coordinates in mm.
    Returns the ``LineCollection`` of the pore–pore throats (for a colour bar).
    """
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle, Wedge

    mm = 1e3
    d = spec.mean_diameter
    if floor_aperture is None:
        floor_aperture = default_floor_aperture(spec)
    pos = np.asarray(positions)
    rad = np.asarray(radii)
    pm = np.asarray(topology.pore_mask)
    tm = np.asarray(topology.throat_mask)
    t_in = np.asarray(topology.throat_inlet) & tm
    t_out = np.asarray(topology.throat_outlet) & tm
    t_int = tm & ~t_in & ~t_out
    xy = np.asarray(geometry.pore_coords) * mm
    conns = np.asarray(topology.throat_conns)

    cell = Wedge((0, 0), spec.outer_radius * mm, 0, 360, width=(spec.outer_radius - spec.inner_radius) * mm,
                 facecolor="#eef4fb", edgecolor="none", zorder=0)
    ax.add_patch(cell)
    if show_triangles:
        vpos, _ = vertex_arrays(pos, rad, spec)
        tri = vpos[np.asarray(topology.pore_vertices)[pm]] * mm
        segs = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        lc = LineCollection(segs, colors="#9db7d5", linewidths=0.3, zorder=1)
        ax.add_collection(lc)
        lc.set_clip_path(cell)
    # Grains on top of the throats, half transparent: a throat segment joins two pore
    # centres across the gap between two grains, so drawn over opaque grains the dual
    # network would outline every grain like a polygon.
    ax.add_collection(PatchCollection([Circle(p * mm, r * mm) for p, r in zip(pos, rad)],
                                      facecolor="#bdb5a8", edgecolor="#6d665c", linewidths=0.4, alpha=0.75,
                                      zorder=6))
    for radius in (spec.inner_radius, spec.outer_radius):
        ax.add_patch(Circle((0, 0), radius * mm, fill=False, edgecolor="k", linewidth=1.0, zorder=3))

    aperture = np.maximum(np.asarray(geometry.throat_width), floor_aperture) / d
    seg = np.stack([xy[conns[t_int, 0]], xy[conns[t_int, 1]]], axis=1)
    lc = LineCollection(seg, cmap=cmap, linewidths=0.5 + 2.0 * np.clip(aperture[t_int], 0, 1), zorder=4)
    lc.set_array(aperture[t_int])
    lc.set_clim(0.0, 1.0)
    ax.add_collection(lc)
    if show_boundary_throats:
        p_in = xy[conns[t_in, 0]]
        ax.add_collection(LineCollection(np.stack([np.zeros_like(p_in), p_in], axis=1), colors="tab:red",
                                         linewidths=0.8, zorder=4))
        p_out = xy[conns[t_out, 0]]
        rim = p_out * (spec.outer_radius * mm / np.linalg.norm(p_out, axis=1))[:, None]
        ax.add_collection(LineCollection(np.stack([p_out, rim], axis=1), colors="tab:orange",
                                         linewidths=0.8, zorder=4))
    ax.plot(xy[pm, 0], xy[pm, 1], ".", color="k", markersize=1.2, zorder=5)
    ax.set_aspect("equal")
    lim = spec.rim_radius * mm
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    return lc


def network_cavity_figure(topology, geometry, spec, positions, radii, *, zoom_radius=None, title=None):
    """Two panels: the whole cell, and a close-up of the cavity round the port."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 6.2), constrained_layout=True)
    lc = plot_network(axes[0], topology, geometry, spec, positions, radii)
    plot_network(axes[1], topology, geometry, spec, positions, radii)
    z = (zoom_radius or 4 * spec.mean_diameter + spec.inner_radius) * 1e3
    axes[1].set_xlim(-z, z)
    axes[1].set_ylim(-z, z)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="#9db7d5", lw=1, label="triangles (pores)"),
               Line2D([], [], color="tab:red", lw=1.5, label="inlet throats (port)"),
               Line2D([], [], color="tab:orange", lw=1.5, label="outlet throats (rim)"),
               Line2D([], [], color="k", marker=".", lw=0, label="pore centres")]
    axes[1].legend(handles=handles, loc="lower left", fontsize=8, framealpha=0.9).set_zorder(10)
    axes[0].set_title("pore network over the grains")
    axes[1].set_title("close-up: the cavity round the port")
    fig.colorbar(lc, ax=axes, shrink=0.8, extend="max", label="throat aperture max(w, w_floor) / d")
    if title:
        fig.suptitle(title)
    return fig

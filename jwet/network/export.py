"""Export a pore network in OpenPNM's naming, to a dict and to HDF5.

OpenPNM (Gostick et al., Comput. Sci. Eng. 18, 2016) stores a network as flat arrays
named ``pore.<prop>`` and ``throat.<prop>``, with boolean arrays as labels. The export
drops padded lanes and renumbers:

* pores 0 … n−1: the network pores (label ``pore.internal``);
* pore n: the port (label ``pore.inlet``), at the cell centre, volume π R_in² h;
* pores n+1 …: one boundary pore per outlet throat, on the rim at the point nearest the
  pore centre, zero volume (label ``pore.outlet``), as OpenPNM's boundary pores.

So the flow problem of jwet is ``StokesFlow`` with a rate BC on ``pore.inlet`` and a
value BC p = 0 on ``pore.outlet``, using ``throat.hydraulic_conductance``.

Coordinates are 3-D as OpenPNM wants them (z = h/2, the mid-plane of the gap). Names:

``pore.coords`` (Np, 3), ``pore.volume``, ``pore.void_area``, ``pore.cell_area``,
``pore.grains`` (Np, 3; −1 for a ghost), ``pore.internal``, ``pore.inlet``,
``pore.outlet``; ``throat.conns`` (Nt, 2; sorted rows), ``throat.width`` (signed in-plane
gap w), ``throat.diameter`` (the hydraulic aperture max(w, w_floor)),
``throat.length``, ``throat.cross_sectional_area`` (diameter × h),
``throat.hydraulic_conductance`` (for ``viscosity``), ``throat.grains`` (Nt, 2),
``throat.internal``, ``throat.inlet``, ``throat.outlet``.

The HDF5 layout is OpenPNM's own (``openpnm.io.project_to_hdf5``): group
``/<name>/pore/coords`` etc.; :func:`read_openpnm_hdf5` returns the flat dict, which
``openpnm.io.network_from_porespy`` turns into an ``openpnm.network.Network``.
"""

from __future__ import annotations

import math

import numpy as np

from jwet.network import spec as sp
from jwet.network.conductance import VISCOSITY_OIL, default_floor_aperture, throat_conductance
from jwet.network.triangulate import grain_ids


def openpnm_dict(topology, geometry, spec: sp.NetworkSpec, *, viscosity=VISCOSITY_OIL,
                 floor_aperture=None, min_length=None) -> dict:
    """The network as a flat dict of numpy arrays in OpenPNM's naming (module docstring)."""
    if floor_aperture is None:
        floor_aperture = default_floor_aperture(spec)
    g = np.asarray(throat_conductance(topology, geometry, spec, viscosity,
                                      floor_aperture=floor_aperture, min_length=min_length))
    pmask = np.asarray(topology.pore_mask)
    tmask = np.asarray(topology.throat_mask)
    t_in = np.asarray(topology.throat_inlet)[tmask]
    t_out = np.asarray(topology.throat_outlet)[tmask]
    conns = np.asarray(topology.throat_conns)[tmask].astype(np.int64)
    pores = np.flatnonzero(pmask)
    n = len(pores)
    new_id = -np.ones(spec.max_pores, np.int64)
    new_id[pores] = np.arange(n)
    n_out = int(t_out.sum())
    inlet = n
    a = new_id[conns[:, 0]]
    b = np.where(t_in, inlet, np.where(t_out, 0, new_id[np.clip(conns[:, 1], 0, spec.max_pores - 1)]))
    b[t_out] = n + 1 + np.arange(n_out)
    conns_out = np.sort(np.column_stack([a, b]), axis=1)

    h = spec.gap
    xy = np.asarray(geometry.pore_coords)[pores]
    rim_of = xy[a[t_out]]
    rim_xy = rim_of * (spec.outer_radius / np.maximum(np.sqrt((rim_of**2).sum(1)), 1e-300))[:, None]
    coords2 = np.vstack([xy, np.zeros((1, 2)), rim_xy])
    n_p = len(coords2)
    coords = np.column_stack([coords2, np.full(n_p, 0.5 * h)])

    def pore_field(x, inlet_value=0.0, fill=0.0):
        x = np.asarray(x)[pores]
        tail = np.full((1 + n_out,) + x.shape[1:], fill, dtype=x.dtype)
        tail[0] = inlet_value
        return np.concatenate([x, tail])

    label = lambda m, k: np.isin(np.arange(k), m)  # noqa: E731
    w = np.asarray(geometry.throat_width)[tmask]
    boundary = t_in | t_out
    diam = np.where(boundary, w, np.maximum(w, floor_aperture))
    out = {
        "pore.coords": coords,
        "pore.volume": pore_field(geometry.pore_volume, inlet_value=math.pi * spec.inner_radius**2 * h),
        "pore.void_area": pore_field(geometry.pore_area, inlet_value=math.pi * spec.inner_radius**2),
        "pore.cell_area": pore_field(geometry.pore_cell_area, inlet_value=math.pi * spec.inner_radius**2),
        "pore.grains": pore_field(grain_ids(np.asarray(topology.pore_vertices), spec), inlet_value=-1, fill=-1),
        "pore.internal": label(np.arange(n), n_p),
        "pore.inlet": label([inlet], n_p),
        "pore.outlet": label(np.arange(n + 1, n_p), n_p),
        "throat.conns": conns_out,
        "throat.width": w,
        "throat.diameter": diam,
        "throat.length": np.asarray(geometry.throat_length)[tmask],
        "throat.cross_sectional_area": diam * h,
        "throat.hydraulic_conductance": g[tmask],
        "throat.grains": grain_ids(np.asarray(topology.throat_vertices), spec)[tmask],
        "throat.internal": ~boundary,
        "throat.inlet": t_in,
        "throat.outlet": t_out,
    }
    return out


def write_openpnm_hdf5(path, topology, geometry, spec: sp.NetworkSpec, *, name="network",
                       positions=None, radii=None, viscosity=VISCOSITY_OIL, floor_aperture=None,
                       min_length=None) -> dict:
    """Write :func:`openpnm_dict` to ``path`` in OpenPNM's HDF5 layout; returns the dict.

    Grain centres and radii, when given, go to ``/grains/positions`` and ``/grains/radii``
    (outside OpenPNM's tree). The root carries the units and the scene as attributes.
    """
    import h5py

    d = openpnm_dict(topology, geometry, spec, viscosity=viscosity, floor_aperture=floor_aperture,
                     min_length=min_length)
    with h5py.File(path, "w") as f:
        f.attrs["units"] = "SI"
        f.attrs["format"] = "OpenPNM naming (project_to_hdf5 layout)"
        for k in ("inner_radius", "outer_radius", "gap", "mean_diameter", "n_grains"):
            f.attrs[k] = getattr(spec, k)
        f.attrs["viscosity"] = float(viscosity)
        for key, val in d.items():
            f.create_dataset(f"{name}/{key.replace('.', '/')}", data=val)
        if positions is not None:
            f.create_dataset("grains/positions", data=np.asarray(positions))
        if radii is not None:
            f.create_dataset("grains/radii", data=np.asarray(radii))
    return d


def read_openpnm_hdf5(path, name="network") -> dict:
    """The flat ``pore.*`` / ``throat.*`` dict of one network group of an HDF5 file."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        grp = f[name]
        for element in ("pore", "throat"):
            if element in grp:
                for key, ds in grp[element].items():
                    out[f"{element}.{key}"] = ds[()]
    return out

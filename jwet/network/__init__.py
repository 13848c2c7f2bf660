"""The pore network of a deforming packing (docs/network.md; docs/model.md §R3).

Layers, each one concept:

* :mod:`.spec`         static layout: vertex numbering, ghost vertices, capacities, error bits;
* :mod:`.regular`      the regular (weighted Delaunay) triangulation by the lifting map (host);
* :mod:`.triangulate`  pores, throats, inlet and outlet in padded arrays (host, or a callback);
* :mod:`.circles`      exact disk/triangle/segment primitives (pure JAX);
* :mod:`.geometry`     pore areas and volumes, throat widths and lengths on a fixed topology;
* :mod:`.conductance`  the Hele-Shaw-like throat conductance with a floor aperture;
* :mod:`.trigger`      when to re-triangulate;
* :mod:`.overlap`      triangle–triangle intersection areas (host);
* :mod:`.remap`        invaded fraction from an old network to a new one, volume-conserving;
* :mod:`.export`       OpenPNM naming, HDF5;
* :mod:`.figures`      pictures.
"""

from jwet.network.conductance import (  # noqa: F401
    VISCOSITY_OIL,
    VISCOSITY_WATER,
    bead_floor_aperture,
    default_floor_aperture,
    default_min_length,
    hydraulic_conductance,
    throat_conductance,
)
from jwet.network.geometry import Geometry, network_geometry  # noqa: F401
from jwet.network.remap import (  # noqa: F401
    TransferPlan,
    remap_intensive,
    remap_invaded_fraction,
    remap_jax,
    transfer_plan,
)
from jwet.network.spec import NetworkSpec, describe_error, network_spec  # noqa: F401
from jwet.network.triangulate import Topology, grain_ids, triangulate, triangulate_jax  # noqa: F401
from jwet.network.trigger import (  # noqa: F401
    TRIGGER_ALL,
    TRIGGER_INVERTED,
    TRIGGER_MOVED,
    TRIGGER_NONREGULAR,
    needs_retriangulation,
    retriangulation_reasons,
)

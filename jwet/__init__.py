"""jwet: fluid injection into wet granular media, in JAX.

A "moving capacitor" pore-network model of two-phase flow coupled two ways with a
discrete element model of frictional Hertz-Mindlin disks in a radial Hele-Shaw cell
(Meng, Primkulov, Yang, Kwok & Juanes, Phys. Rev. Research 2, 022012, 2020).

The package never changes JAX's global configuration at import. Float64 is the default
precision; entry points check that ``jax_enable_x64`` is on (see :mod:`jwet.config`).

Importing ``jwet`` (or the light modules :mod:`jwet.validate`, :mod:`jwet.scene`,
:mod:`jwet.status`) does not import JAX: the command line checks its inputs before the
heavy imports. The names below are loaded on first use; ``jwet.sweep(grid, out)`` runs a
sweep (:mod:`jwet.sweep`, a callable package).
"""

__version__ = "0.1.0"

_LAZY = {"require_x64": "jwet.config", "x64_enabled": "jwet.config", "Scene": "jwet.scene",
         "scene_by_name": "jwet.scene", "load_scene": "jwet.scene", "GrainMaterial": "jwet.params"}


def __getattr__(name):
    if name == "sweep":
        import importlib

        return importlib.import_module("jwet.sweep")
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'jwet' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY) + ["sweep"])

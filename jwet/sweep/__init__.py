"""Sweeps: θ × φ0 × seed × μ × G grids of coupled runs, in batched calls, one file per sweep.

``jwet.sweep(grid, out)`` (this package is callable: it is :func:`jwet.sweep.run.sweep`) or
``jwet sweep grid.toml``. Modules, one concept each: :mod:`~jwet.sweep.grid` (the TOML grid,
checked, and its members), :mod:`~jwet.sweep.engine` (the one call into the batch engine),
:mod:`~jwet.sweep.run` (batches, resume, progress), :mod:`~jwet.sweep.file` (the sweep file),
:mod:`~jwet.sweep.distributed` (a sweep split across processes with ``jax.distributed``).
docs/sweeps.md has the grid keys, the file layout and the command lines. Importing this
package does not import JAX.
"""

from __future__ import annotations

import sys
import types

from jwet.sweep.grid import AXES, MemberSpec, SweepGrid, grid_from_dict, load_grid  # noqa: F401


def sweep(grid, out, **kwargs):
    """Run a sweep: :func:`jwet.sweep.run.sweep` (its docstring has the arguments)."""
    from jwet.sweep.run import sweep as run_sweep

    return run_sweep(grid, out, **kwargs)


def load(path):
    """A sweep file read back: :func:`jwet.sweep.file.load`."""
    from jwet.sweep.file import load as load_file

    return load_file(path)


class _CallableModule(types.ModuleType):
    """``jwet.sweep(...)`` calls :func:`sweep`; ``jwet.sweep.grid`` etc. stay modules."""

    def __call__(self, grid, out, **kwargs):
        return sweep(grid, out, **kwargs)


sys.modules[__name__].__class__ = _CallableModule

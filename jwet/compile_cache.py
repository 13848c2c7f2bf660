"""The persistent XLA compilation cache of the ``jwet`` command.

A first ``jwet run`` spends part of its start-up compiling the jitted entry points (the
grain step, the capillary tables, the flow chunk). JAX can keep compiled executables on disk
and load them in a later process (``jax_compilation_cache_dir``); a second run of the same
scene and options then skips those compilations. The command line turns the cache on; the
library itself never changes JAX's configuration at import (see :mod:`jwet`).

Where: ``$JWET_COMPILATION_CACHE`` if set (a folder; ``off``, ``0`` or an empty value turns
the cache off), else ``$XDG_CACHE_HOME/jwet/xla`` (``~/.cache/jwet/xla``). Only executables
that took at least ``jax_persistent_cache_min_compile_time_secs`` (JAX's default, 1 s) to
compile are stored.

Log noise: jaxlib 0.10.1 logs, at C++ level ERROR, one "machine feature … not supported on the
host" line per tuning pseudo-feature (``+prefer-no-gather``, ``+prefer-no-scatter``) for every
executable it loads from the cache, although the instruction sets match (about a thousand
lines per run). Those lines are C++ logs, read by jaxlib when it is first imported, so
:func:`configure` must run before JAX is imported; it sets ``TF_CPP_MIN_LOG_LEVEL=3`` unless
the user set that variable. Python-level JAX errors are exceptions and are not affected.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV = "JWET_COMPILATION_CACHE"
_OFF = {"", "0", "off", "no", "false", "none"}


def cache_dir() -> Path | None:
    """The cache folder the command line would use, or None when turned off."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in _OFF else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jwet" / "xla"


def configure() -> Path | None:
    """Turn the persistent compilation cache on for this process (and its children).

    Sets JAX's configuration through its environment variables, so it takes effect when JAX
    is imported; returns the folder, or None when the cache is off, the folder cannot be
    created, or JAX was already imported (then nothing is changed: the running JAX keeps its
    own configuration, and the C++ log level can no longer be set).
    """
    if "jax" in sys.modules or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return None
    folder = cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    return folder

"""Precision policy.

jwet computes in float64 by default: a position near the rim (13 mm) resolves only
0.93 nm in float32, about one quasi-static step (docs/model.md §R2.4). JAX computes in
float32 unless ``jax_enable_x64`` is on, and flipping that flag at import would change
the behaviour of every other JAX code in the user's process, so jwet checks instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def x64_enabled() -> bool:
    """True when JAX creates float64 arrays."""
    return bool(jax.config.read("jax_enable_x64"))


def require_x64(dtype=jnp.float64) -> None:
    """Raise a clear error when float64 is asked for but JAX is in 32-bit mode.

    Call at the start of every run-level entry point (packing, relaxation, CLI).
    ``dtype=float32`` passes always: it is an explicit choice of lower precision.
    """
    if jnp.dtype(dtype) == jnp.float64 and not x64_enabled():
        raise RuntimeError(
            "jwet computes in float64 by default, but JAX is in 32-bit mode. Enable it once at "
            "the start of your program, before creating arrays:\n"
            "    import jax; jax.config.update('jax_enable_x64', True)\n"
            "or set JAX_ENABLE_X64=1 in the environment (the `jwet` command does this itself), "
            "or pass dtype=jnp.float32 explicitly to accept float32."
        )

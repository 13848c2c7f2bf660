"""Test configuration: float64 on, as at the start of every jwet run.

jwet itself never flips ``jax_enable_x64`` at import (it checks it at run start, see
jwet.config); the tests enable it once here, before any array is created.
"""

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def tiny_packings():
    """DEM packings of the 'tiny' scene (R_out 2.5 mm) at the two ends of the paper's range.

    Made once per test session (about 20 s each on 2 cores): {0.68: Packing, 0.84: Packing}.
    """
    from jwet.grains.packing import pack
    from jwet.scene import scene_by_name

    scene = scene_by_name("tiny")
    return {phi: pack(scene, phi, seed=7) for phi in (0.68, 0.84)}


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop JAX's compiled executables after each test module.

    The default run compiles some thousands of XLA programs in one process; on this CPU the
    JIT's code mappings then ran out (LLVM "Cannot allocate memory", then a segfault at 87 %
    of the run). Clearing the caches between modules frees them; a module recompiles what
    it shares with another (a few seconds in all).
    """
    yield
    import gc

    jax.clear_caches()
    gc.collect()

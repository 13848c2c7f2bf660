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


#: Memory mappings of this process above which compiled code is released (Linux's default
#: limit, vm.max_map_count, is 65530; one test module adds at most ~9000, measured).
MAX_MAPPINGS = 30_000


def _n_mappings() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:          # not Linux: release after every module
        return MAX_MAPPINGS + 1


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop JAX's compiled executables after a test module when the process holds many.

    The default run compiles some thousands of XLA programs in one process; on this CPU the
    JIT's code mappings then ran out (LLVM "Cannot allocate memory", then a segfault at 87 %
    of the run). Clearing the caches frees them. Clearing after every module made each
    module recompile what it shares with the others (the coupled run alone, ~80 s), so the
    caches are cleared only past ``MAX_MAPPINGS`` mappings.
    """
    yield
    if _n_mappings() > MAX_MAPPINGS:
        import gc

        jax.clear_caches()
        gc.collect()

"""Test configuration: float64 on, as at the start of every jwet run.

jwet itself never flips ``jax_enable_x64`` at import (it checks it at run start, see
jwet.config); the tests enable it once here, before any array is created.
"""

import os
import tempfile

#: One persistent XLA cache per test run, shared by its xdist workers: modules on two
#: workers compile many of the same programs (the tiny scene's fused coupling step in the
#: CLI, reliability and coupling modules), and the second worker then loads the executable
#: the first stored (the same binary: results do not change). The controller makes the
#: folder and removes it at the end (:func:`pytest_sessionfinish`); the workers inherit it
#: through the environment and turn the cache on before JAX is imported. The C++ log level
#: hides jaxlib 0.10.1's "machine feature" lines on every cache load (jwet.compile_cache).
_CACHE_ENV = "JWET_TEST_XLA_CACHE"
_OWN_CACHE = None
if "PYTEST_XDIST_WORKER" not in os.environ and _CACHE_ENV not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="jwet-tests-xla-")
    os.environ[_CACHE_ENV] = _OWN_CACHE
if "PYTEST_XDIST_WORKER" in os.environ and _CACHE_ENV in os.environ and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[_CACHE_ENV]
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import jax  # noqa: E402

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


def pytest_sessionfinish(session):
    """The process that made the run's XLA cache folder (the controller) removes it."""
    if _OWN_CACHE is not None:
        import shutil

        shutil.rmtree(_OWN_CACHE, ignore_errors=True)

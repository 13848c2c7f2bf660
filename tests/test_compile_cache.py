"""The command line's persistent compilation cache (:mod:`jwet.compile_cache`).

Checks, in fresh processes (the cache and the C++ log level are read when JAX is imported):
a second process loads the executable the first one stored, gives the same numbers, and
prints none of jaxlib's "machine feature ... not supported" lines that a warm cache
otherwise writes for every executable it loads (issue: ~1 100 lines per run with jaxlib
0.10.1); and the cache can be turned off.
"""

import os
import subprocess
import sys
import textwrap

import pytest

from jwet import compile_cache

SCRIPT = textwrap.dedent("""
    from jwet import compile_cache
    folder = compile_cache.configure()
    import jax, jax.numpy as jnp
    jax.config.update("jax_enable_x64", True)
    f = jax.jit(lambda x: jnp.sin(x) @ x.T + 1.0)
    print("folder", folder)
    print("value %.17g" % float(f(jnp.linspace(0.0, 1.0, 64).reshape(8, 8)).sum()))
""")


def _run(env):
    full = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "TF_CPP_MIN_LOG_LEVEL")}
    full.update(JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0", **env)
    return subprocess.run([sys.executable, "-c", SCRIPT], env=full, capture_output=True, text=True,
                          timeout=300)


def test_second_process_loads_the_cache_silently(tmp_path):
    folder = tmp_path / "xla"
    first = _run({compile_cache.ENV: str(folder)})
    assert first.returncode == 0, first.stderr
    assert any(folder.iterdir()), "the first process stored nothing"
    second = _run({compile_cache.ENV: str(folder)})
    assert second.returncode == 0, second.stderr
    assert "cpu_aot_loader" not in second.stderr and "machine feature" not in second.stderr
    # With the C++ log level a user sets, the lines come back: the silence above is configure()'s.
    loud = _run({compile_cache.ENV: str(folder), "TF_CPP_MIN_LOG_LEVEL": "0"})
    assert loud.returncode == 0, loud.stderr
    if "machine feature" not in loud.stderr:
        pytest.skip("this jaxlib/host logs no machine-feature lines from a warm cache")
    value = [line for line in first.stdout.splitlines() if line.startswith("value")]
    assert value and value == [line for line in second.stdout.splitlines() if line.startswith("value")]


@pytest.mark.parametrize("off", ["off", "0", ""])
def test_cache_can_be_turned_off(monkeypatch, off):
    monkeypatch.setenv(compile_cache.ENV, off)
    assert compile_cache.cache_dir() is None


def test_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.cache_dir() == tmp_path / "jwet" / "xla"


def test_configure_leaves_an_imported_jax_alone(monkeypatch, tmp_path):
    """In a process that already imported JAX (this one), nothing is changed."""
    import jax  # noqa: F401

    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "x"))
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert compile_cache.configure() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ

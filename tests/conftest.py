"""Shared pytest setup.

* JAX's persistent compilation cache is opt-in (``MCARL_JAX_CACHE``; see below why it is off).
* Compiled functions are shared across test modules through session-scoped fixtures defined in
  the test modules themselves (or here when several modules need them).
"""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import hashlib  # noqa: E402
import platform  # noqa: E402

import jax  # noqa: E402


def _machine_key() -> str:
    """Cache entries compiled for another CPU can SIGILL: key the cache by CPU + jax version."""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = "".join(sorted({l for l in f if l.startswith(("model name", "flags"))}))
    except OSError:
        cpu = platform.processor()
    return hashlib.sha1(f"{platform.machine()}|{cpu}|{jax.__version__}".encode()).hexdigest()[:12]


# Opt-in only (MCARL_JAX_CACHE=<dir> or =1 for the default dir): with the cache on, a fresh-clone
# run of the suite segfaulted inside jax's cache read (compilation_cache.get_executable_and_time)
# when tests/test_safety.py loaded an executable an earlier test had written in the same run.
_CACHE = os.environ.get("MCARL_JAX_CACHE", "")
if _CACHE:
    if _CACHE == "1":
        _CACHE = os.path.join(os.path.expanduser("~"), ".cache", "mcarl", "jax-" + _machine_key())
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

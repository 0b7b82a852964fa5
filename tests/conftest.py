"""Shared pytest setup.

* Compiled functions are shared between the tests of a module through module-scoped fixtures.
* After each module every compiled program is released (``_release_compiled_programs``): XLA's
  CPU JIT maps ~3 memory regions per compiled function, and a whole-suite run kept every program
  alive until the segfault at Linux's default ``vm.max_map_count`` of 65,530 (fresh-clone
  ``.ci/run``: 23k maps at 22 % of the suite, the crash inside an XLA compile at 87 %; an
  earlier crash inside JAX's cache read was the same limit).
* JAX's persistent compilation cache is on for the run, in a directory of its own (a mkdtemp
  shared by the xdist workers and by the subprocesses tests start: launch/train.py resumed
  after SIGKILL, the launch scripts), so a program compiled twice in one run -- the same tiny
  training run in several modules, a resumed process -- is compiled once. The directory is
  removed at the end.
  ``MCARL_JAX_CACHE=<dir>`` keeps a cache across runs (``=1``: a per-machine default under
  ~/.cache/mcarl), ``MCARL_JAX_CACHE=0`` turns it off. mcarl's own start-up cache
  (``MCARL_CACHE_DIR``, mcarl/_diskcache.py: each env model's analysis, one trace of mjx.step
  per model) lives in the same directory, so the workers and subprocesses analyse each model
  once, and a user's ~/.cache/mcarl is never read.
* ``MCARL_TEST_COMPILE_LOG=<prefix>``: every XLA compile and persistent-cache hit or write,
  with its time and the test that caused it, goes to ``<prefix>.<pid>`` (one file per xdist
  worker) -- where the suite's time goes, as it is compile-bound.
"""
import hashlib
import os
import platform
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Compile for the tests at XLA's backend optimisation level 0: the suite is compile-bound (tiny
# batches, a few iterations), and level 0 cuts a training program's compile by ~40 % (p3 at the
# test size: 56 s -> 41 s end to end, tracing included). The numbers are the same programs' (no
# fast-math either way); ``MCARL_TEST_XLA_OPT=default`` compiles as users do. LLVM's expensive
# passes are skipped too (what jax_disable_most_optimizations sets besides the level):
# tests/test_paper_recipe.py 102 / 106 s -> 83 / 90 s, two pairs alternated on a loaded
# machine. (Tried and left out: XLA:CPU's classic emitters, --xla_cpu_use_fusion_emitters=false,
# compile the env's step ~44 % faster, but two programs of the same float32 math then differ
# far more -- batch_step vs vmap(step) on one state: qvel 5e-5 apart (9e-5 relative), against
# 8e-6 for any leaf with the default emitters -- and the equivalence tests (tests/test_env.py,
# test_ppo_sharding.py) fail; tests would no longer compile as users do. XLA:CPU's classic
# runtime, --xla_cpu_use_thunk_runtime=false: tests/test_env.py 80 / 82 s against 85 / 79 s
# with the default runtime, alternated on a quiet machine: no gain.)
if os.environ.get("MCARL_TEST_XLA_OPT", "0") != "default":
    _flags = {"xla_backend_optimization_level": os.environ.get("MCARL_TEST_XLA_OPT", "0"),
              "xla_llvm_disable_expensive_passes": "true"}
    for _name, _value in _flags.items():
        if _name not in os.environ.get("XLA_FLAGS", ""):
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                       f" --{_name}={_value}").strip()


def _machine_key() -> str:
    """Cache entries compiled for another CPU can SIGILL: key the cache by CPU + jax version."""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = "".join(sorted({l for l in f if l.startswith(("model name", "flags"))}))
    except OSError:
        cpu = platform.processor()
    from importlib.metadata import version
    return hashlib.sha1(f"{platform.machine()}|{cpu}|{version('jax')}".encode()).hexdigest()[:12]


_CACHE = os.environ.get("MCARL_JAX_CACHE", "")
_RUN_CACHE = None  # the per-run directory this process made (removed at the end)
if _CACHE == "1":
    _CACHE = os.path.join(os.path.expanduser("~"), ".cache", "mcarl", "jax-" + _machine_key())
elif not _CACHE:
    # one directory per test run: the controller makes it before it starts the xdist workers,
    # which inherit MCARL_TEST_RUN_CACHE
    _CACHE = os.environ.get("MCARL_TEST_RUN_CACHE", "")
    if not _CACHE:
        _CACHE = _RUN_CACHE = tempfile.mkdtemp(prefix="mcarl-test-jax-cache-")
        os.environ["MCARL_TEST_RUN_CACHE"] = _CACHE
if _CACHE == "0":
    for _k in ("JAX_COMPILATION_CACHE_DIR", "MCARL_TEST_RUN_CACHE"):
        os.environ.pop(_k, None)
    os.environ["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    os.environ.setdefault("MCARL_CACHE_DIR", "0")
else:
    # mcarl's own start-up cache (mcarl/_diskcache.py: the env's per-model analysis) in the
    # same directory: the tests never read a user's ~/.cache/mcarl, and the workers and
    # subprocesses of a run share it
    os.environ.setdefault("MCARL_CACHE_DIR", os.path.join(_CACHE, "mcarl"))
    # environment variables, read when JAX is imported, here and in every subprocess
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1.0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import gc  # noqa: E402
import logging  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

if os.environ.get("MCARL_TEST_COMPILE_LOG"):
    jax.config.update("jax_log_compiles", True)

    class _CompileRecords(logging.Filter):
        """Compile and cache records only, tagged with the running test."""

        def filter(self, record):
            msg = record.getMessage()
            record.test = os.environ.get("PYTEST_CURRENT_TEST", "-").split(" ")[0]
            return ("Finished XLA compilation" in msg or "compilation cache" in msg
                    or "Finished tracing" in msg)

    _handler = logging.FileHandler(f"{os.environ['MCARL_TEST_COMPILE_LOG']}.{os.getpid()}")
    _handler.setFormatter(logging.Formatter("%(created).2f\t%(test)s\t%(message)s"))
    _handler.addFilter(_CompileRecords())
    _handler.setLevel(logging.DEBUG)
    logging.getLogger("jax").addHandler(_handler)
    logging.getLogger("jax").setLevel(logging.DEBUG)


# The order in which the xdist workers take the modules (the README command runs with
# --dist loadfile --no-loadscope-reorder, which keeps this order): longest first, so that no
# long module starts last while the other worker runs out of work (xdist's own order is by
# test count, which puts the single-test ppo_sharding and paper_recipe modules last; the
# fresh-clone .ci/run before this kept 1.77 of the 2 cores busy on average, pip included:
# user + sys 1509 s over 853 s). Measured with --durations=0 on
# 2 cores; tests/test_evaluate.py first, as it trains the tiny run the sim2sim module reads
# (tests/test_api.py: tiny_workdir) and compiles the programs test_run.py and test_safety.py
# then load from the persistent cache; the two single-test modules that share nothing with it
# (the 2-device subprocess, the paper recipe) beside it on the other worker, so that
# test_run.py and test_safety.py, next, start once the tiny run is compiled. Modules not listed
# run after these, in collection order.
MODULE_ORDER = (
    "test_evaluate.py", "test_ppo_sharding.py", "test_paper_recipe.py", "test_run.py",
    "test_safety.py", "test_ppo_train.py", "test_api.py", "test_env.py",
    "test_sim2sim.py", "test_deploy.py", "test_systems_physics.py", "test_curriculum_in_learner.py",
    "test_curriculum.py", "test_env_terrain.py", "test_systems_edit.py", "test_env_actuators.py",
    "test_env_contacts.py", "test_networks.py", "test_checkpoint.py", "test_ppo_losses.py",
    "test_render.py", "test_rewards.py", "test_systems_specs.py", "test_env_config.py",
    "test_ablation.py", "test_write_results.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(MODULE_ORDER)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))


def pytest_sessionfinish(session, exitstatus):
    """The process that made the run's cache directory (the controller) removes it."""
    if _RUN_CACHE and not hasattr(session.config, "workerinput"):
        shutil.rmtree(_RUN_CACHE, ignore_errors=True)


def _map_count() -> int:
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return -1


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop jit caches (and with them the executables' code mappings) when a module is done.

    Module fixtures are torn down before this one (it is requested first), so nothing in the
    finished module still holds a compiled program."""
    yield
    jax.clear_caches()
    gc.collect()
    if os.environ.get("MCARL_TEST_MAPS"):
        print(f"\n[maps after module: {_map_count()}]")

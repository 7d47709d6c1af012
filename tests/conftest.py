"""Shared test setup: JAX on the CPU with the persistent compilation cache, and XLA's
backend optimisation level 0 instead of its default 3.

The suite is dominated by compiling, not running, its programs. At level 0, LLVM spends least
time on each kernel: the default env's 256-env, 200-step rollout with HDSS resets compiles in
13.2 s instead of 19.3 s at level 1 and runs four times slower (0.44 s instead of 0.11 s;
`benchmarks/compile_levels.py`); the whole suite took 6 min 20 s instead of 8 min 0 s in a
fresh clone (benchmarks/RESULTS.md, "Test suite"). The level goes into XLA_FLAGS before JAX starts, so subprocesses (the CLI
tests) and notebook kernels inherit it, and it is part of the persistent cache's key. A level
already set in XLA_FLAGS is kept. (test_shipped_policy runs its evaluation at XLA's default
level, as a user does: other levels round differently.)
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_backend_optimization_level" not in _flags:
    os.environ["XLA_FLAGS"] = (_flags + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402

_CACHE = os.environ.get("ASTER_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# The heaviest files first (seconds of CPU on the 2-core machine, cold compilation cache), so
# that pytest-xdist's --dist loadfile does not leave one worker alone with a long file at the
# end; the other files follow in their usual order.
_HEAVY_FIRST = ("test_train.py", "test_env.py", "test_hdss.py", "test_export.py", "test_expert.py",
                "test_evaluate.py", "test_ppo.py", "test_notebooks_eval.py", "test_shipped_policy.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within a file kept

"""Shared test configuration.

float32 is JAX's default and the library's default; tests that need float64
(finite differences, tight references) use the ``x64`` fixture, which turns
it on for that test only. Parameters and manoeuvres must be built *inside*
the test (after the fixture) to get float64 leaves.

JAX 0.10's trace caches do not key on the x64 flag: a jitted function
traced in float32 and traced again under ``jax.enable_x64`` (new argument
dtypes) fails inside ``jnp`` indexing with a numpy index ("lax.add requires
arguments to have the same dtypes, got int32, int64"); which tests fail then
depends on the order they run in. So, for the tests, ``jax.enable_x64``
clears JAX's caches when it switches the flag on and off (the library never
switches it).

Compiling is about three quarters of the suite's CPU time (measured with
``jax.monitoring``'s compile-duration events: 906 of 1260 CPU seconds), and
some programs compile more than once: after those cache clears, and where
two tests build the same rollout. So the test run keeps a persistent XLA
compilation cache in a fresh temporary folder, shared by pytest-xdist's
workers (the folder is named in ``EVJAX_TEST_XLA_CACHE``, set before the
workers start) and removed at the end: every run starts cold, so a test's
compile time is never hidden by an earlier run. Command lines run in
subprocesses use the same folder (``EVJAX_COMPILE_CACHE``), not the user's
``~/.cache/evjax/xla``.
"""

import atexit
import contextlib
import os
import shutil
import tempfile

import jax
import pytest

# LLVM's expensive passes (loop vectorisation and unrolling among them) cost
# compile time and buy run time; the tests compile hundreds of programs that
# each run briefly. Without them a compile-bound test took 45 s instead of 54 s
# (tests/test_simulator.py::test_brake_model_left_out_only_without_brake_torque,
# 2-core machine). They change no value: XLA's CPU code keeps IEEE semantics
# (no fast-math reassociation) either way. Command lines run in subprocesses
# inherit the flag; the tests that set XLA_FLAGS themselves do not.
_FAST_COMPILE = "--xla_llvm_disable_expensive_passes=true"
if _FAST_COMPILE not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FAST_COMPILE).strip()

if "EVJAX_TEST_XLA_CACHE" not in os.environ:
    _cache_dir = tempfile.mkdtemp(prefix="evjax-test-xla-")
    os.environ["EVJAX_TEST_XLA_CACHE"] = _cache_dir
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
os.environ["EVJAX_COMPILE_CACHE"] = os.environ["EVJAX_TEST_XLA_CACHE"]
jax.config.update("jax_compilation_cache_dir", os.environ["EVJAX_TEST_XLA_CACHE"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

_enable_x64 = jax.enable_x64


@contextlib.contextmanager
def _enable_x64_fresh(new_val: bool = True):
    jax.clear_caches()
    try:
        with _enable_x64(new_val):
            yield
    finally:
        jax.clear_caches()


jax.enable_x64 = _enable_x64_fresh


@pytest.fixture
def x64():
    """Run the test with float64 enabled (restored afterwards)."""
    with jax.enable_x64(True):
        yield

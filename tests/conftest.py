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
"""

import contextlib

import jax
import pytest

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

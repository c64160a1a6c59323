"""Shared test configuration.

float32 is JAX's default and the library's default; tests that need float64
(finite differences, tight references) use the ``x64`` fixture, which turns
it on for that test only. Parameters and manoeuvres must be built *inside*
the test (after the fixture) to get float64 leaves.
"""

import jax
import pytest


@pytest.fixture
def x64():
    """Run the test with float64 enabled (restored afterwards)."""
    with jax.enable_x64(True):
        yield

"""Fixtures shared by the tests of evjax.maneuvers.

``batch``, 64 random manoeuvres of 2 s, is drawn once for the package:
the random tests (test_random.py) and the validation tests
(test_signals.py) read it and never change it.
"""

import jax
import pytest

import evjax
from evjax import maneuvers as mv
from tests.maneuvers._cases import N_RANDOM


@pytest.fixture(scope="package")
def params():
    return evjax.default_params()


@pytest.fixture(scope="package")
def batch():
    return mv.random_batch(jax.random.PRNGKey(0), N_RANDOM, duration=2.0)

"""Fixtures shared by the command-line tests."""

import pytest

from tests import _fit_cases


@pytest.fixture(scope="module")
def dugoff_log():
    """The Dugoff log of tests/_fit_cases.py (simulated once per process) and its truth."""
    return _fit_cases.dugoff_log()

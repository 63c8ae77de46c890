"""Fixtures shared by the systems' test modules."""

import pytest
from pydrake.geometry import Meshcat


@pytest.fixture(scope="module")
def meshcat() -> Meshcat:
    """One Meshcat server per test module (its controls and scene are cleared by the tests that
    need a clean one)."""
    return Meshcat()

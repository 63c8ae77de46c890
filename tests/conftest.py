"""Test-suite settings shared by every module.

Property tests (hypothesis) run derandomized by default: the same generated inputs on every
machine and every run, so CI cannot fail on an input no developer has seen. Set
``HYPOTHESIS_PROFILE=explore`` to search afresh (random inputs, more of them); a failure found
that way is printed with its ``@reproduce_failure`` blob and belongs in the test as an
``@example``.
"""

import os

import pytest
from hypothesis import settings

from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import Scenario
from tests.support import PICK

settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture(scope="module")
def pick() -> Scenario:
    """The default scenario (diagrams/pick_four_blocks.yaml), loaded once per test module: a test
    may change it for the module's later tests, never for another module's."""
    return load_scenario(PICK)

"""Fixtures shared by the learning tests: the rotated-blocks scenario (yaw mode) and one 4-D MPC
rollout of it, built once for the session (the tests read them, none changes them)."""

import numpy as np
import pytest

from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.learning.demonstrations import sample_demonstrations
from maples_drake.learning.point_mass_driver import MpcSetup, run_lockstep
from tests.support import REPO

ROTATED = REPO / "diagrams" / "pick_rotated_blocks.yaml"


@pytest.fixture(scope="session")
def rotated() -> Scenario:
    """diagrams/pick_rotated_blocks.yaml: four-fold blocks turned, yaw mode on."""
    return load_scenario(ROTATED)


@pytest.fixture(scope="session")
def yaw_rollout(rotated):
    """8 demonstrations of the rotated-blocks scenario through the 4-D MPC, with samples:
    ``(demonstrations, LockstepResult)``."""
    demos = sample_demonstrations(rotated, 8, np.random.default_rng(3))
    return demos, run_lockstep(MpcSetup.from_scenario(rotated), demos)

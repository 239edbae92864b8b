"""Coarse, short simulations so the simulator tests take seconds."""

import pytest
from bag_dynamics_training.sim.episode import Simulator
from support import FAST_SIM as FAST

__all__ = ["FAST"]


@pytest.fixture(scope="module")
def simulator():
    return Simulator(FAST)

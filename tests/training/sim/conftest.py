"""Coarse, short simulations so the simulator tests take seconds."""

import pytest
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings, Simulator

FAST = SimSettings(shape=BagShape(spacing=0.03), frames=11, settle_s=0.5, preroll_s=0.1, inside_radii=(0.04,))


@pytest.fixture(scope="module")
def simulator():
    return Simulator(FAST)

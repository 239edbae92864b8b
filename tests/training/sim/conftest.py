"""Coarse, short simulations so the simulator tests take seconds."""

import pytest
from bag_dynamics_training.sim.bag_mesh import BagShape
from bag_dynamics_training.sim.episode import SimSettings, Simulator

# The coarse mesh creeps longer than the default one: a standing bag with its
# right handle released still moves at 1.2 mm/s on average after 6 s (measured),
# so its rest thresholds are twice the default ones.
FAST = SimSettings(
    shape=BagShape(spacing=0.03),
    frames=11,
    settle_s=0.5,
    preroll_s=0.1,
    inside_radii=(0.04,),
    rest_speed=0.002,
    rest_peak_speed=0.012,
)


@pytest.fixture(scope="module")
def simulator():
    return Simulator(FAST)

# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""
Exceptions raised at the ROS boundary of bag_dynamics_predictor.

They are bag_dynamics_training's, so a caller catches one type wherever the
bad input was detected.
"""

from bag_dynamics_training.errors import BagDynamicsError, PointCloudError

__all__ = ["BagDynamicsError", "PointCloudError"]
